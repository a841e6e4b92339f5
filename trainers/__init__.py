"""Trainers for pico_gym: PICO and its baselines (TACO, CTC, BC) over a shared core.

* ``trainers.core``: data, networks, configs, metrics, checkpoints, the training
  loop, evaluation, the policy wrapper (``TrainedPolicy``) and the method registry;
* ``trainers.methods``: one module per method (pico, library, bc, taco, ctc);
* ``trainers.cli`` (``pico-train``), ``experiments``, ``demo`` and
  ``rounds`` (discovery, DAgger, DART): commands and procedures over the registry.

See docs/methods.md and docs/experiments.md.
"""

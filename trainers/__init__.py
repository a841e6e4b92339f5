"""Trainers for pico_gym: PICO (trainers.pico), behavior cloning (trainers.bc) and the shared pieces.

See docs/trainers.md. The CLI is ``pico-train`` (trainers.cli); a trained model
becomes a Gym policy with ``trainers.policy.PicoPolicy``.
"""

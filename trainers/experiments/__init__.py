"""The paper's tables and figures from one command: ``pico-train experiment NAME`` (docs/results.md).

- [`presets`][trainers.experiments.presets]: the named settings behind every headline number (also ``fit``/``pretrain --preset``).
- [`store`][trainers.experiments.store]: one run (pretrain, fit, rollout, expert, latent), content-addressed and resumable.
- [`catalog`][trainers.experiments.catalog]: each experiment as jobs + how its table is read off them; the profiles (full, quick).
- [`figures`][trainers.experiments.figures]: the PNG figures.
- [`runner`][trainers.experiments.runner]: the sweep (local pool or Ray), reports, the CLI.
"""

"""The README's main job in one command (``pico-train demo``, ``bash scripts/demo.sh``).

A small, fast version of the paper's reproduction, through the same runner as
``pico-train experiment`` ([`trainers.experiments`][trainers.experiments]): it collects a small
Husky+UR5 dataset with DART noise, pretrains the primitive library, fits PICO
(frozen library, ``husky-closed-loop`` preset: the metacontroller does not see
the traces of the expert's previous commands), TACO and CTC (MLP) on the same
split, rolls PICO and TACO out closed loop with ``evaluate_policy``, and prints
a side-by-side table and the path of the label-trace figure. Run again, it
reuses what is complete.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from trainers.experiments.catalog import PROFILES
from trainers.experiments.runner import run_experiments

__all__ = ["run_demo"]


def run_demo(
    episodes: int | None = None,
    epochs: int | None = None,
    rollouts: int | None = None,
    jobs: int = 1,
    out: str | None = None,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Run the ``demo`` experiment (defaults: the ``demo`` profile) and print its report; returns the runner's result."""
    base = PROFILES["demo"]
    env = next(iter(base.episodes))
    profile = dataclasses.replace(
        base,
        episodes={env: base.episodes[env] if episodes is None else episodes},
        seeds=(seed,),
        rollouts=base.rollouts if rollouts is None else rollouts,
        scale={**base.scale, **({} if epochs is None else {"epochs": epochs})},
    )
    t0 = time.perf_counter()
    r = run_experiments(["demo"], profile, out=out, jobs=jobs, progress=progress, command="pico-train demo")
    folder = f"{out or profile.out}/demo"
    print("\n==== pico_gym demo report ====\n")
    print(r["tables"]["demo"].split("\n### ", 1)[1].split("\n![")[0].rstrip())
    print(
        f"\nfigure: {folder}/label_traces.png; tables: {folder}/table.md, {folder}/table.csv; runs: {out or profile.out}/runs/"
    )
    print(
        f"wall time: {(time.perf_counter() - t0) / 60:.1f} min. The full reproduction: pico-train experiment all (docs/results.md)"
    )
    return r


def main(argv: list[str] | None = None) -> None:
    """``python -m trainers.demo``: ``pico-train demo`` (the same options, ``trainers.commands.DemoOptions``)."""
    from pico_gym.datasets import available_cores
    from trainers.commands import DemoOptions
    from trainers.core.options import add_dataclass_arguments, parse_options

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_dataclass_arguments(p, DemoOptions)
    a = parse_options(DemoOptions, p.parse_args(argv))
    jobs = available_cores() if a.jobs is None else a.jobs
    run_demo(a.episodes, a.epochs, a.rollouts, jobs, a.out, a.seed, progress=a.progress)


if __name__ == "__main__":
    main()

"""The README walkthrough in one command (``pico-train demo`` / ``python -m trainers.demo``).

Collects a small Husky+UR5 dataset, pretrains the primitive library, fits
PICO with the frozen library on the Husky's ``control`` feature set (the
metacontroller does not see the traces of the previous commands, which is
what closed loop needs: docs/trainers.md), evaluates label accuracy and action
MSE on the test demos, rolls the policy out closed loop and prints a report. The
defaults are sized for a few minutes on 2 CPU cores, not for the paper's
numbers (see docs/results.md for those commands).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

__all__ = ["run_demo"]

HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"
FEATURES = "control"


def run_demo(episodes: int = 20, epochs: int = 20, rollouts: int = 5, workers: int = 2, out: str = "runs/demo", seed: int = 0) -> dict:
    from pico_gym import datasets
    from trainers.methods.library import PretrainConfig, pretrain_library
    from trainers.core.evaluation import format_report
    from trainers.methods.pico import PicoConfig, env_defaults, fit_pico
    from trainers.core.policy import PicoPolicy, evaluate_closed_loop, format_failures

    t0 = time.perf_counter()
    out_dir = Path(out)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    data_path = out_dir / f"husky_{episodes}.npz"
    if data_path.is_file():
        print(f"[1/5] using existing {data_path}")
        ds = datasets.load(data_path)
    else:
        print(f"[1/5] collecting {episodes} Husky demos -> {data_path}")
        ds = datasets.collect(HUSKY, episodes=episodes, seed=seed, workers=workers)
        datasets.save(ds, data_path)
    print(datasets.summarize(ds))
    print("[2/5] pretraining the primitive library (BC on labeled steps)")
    lib, lib_summary = pretrain_library(
        PretrainConfig(data=str(data_path), seed=seed, epochs=epochs, features=FEATURES, run_dir=str(out_dir), name=f"library__{stamp}"), ds
    )
    print("[3/5] fitting PICO with the frozen library")
    cfg = PicoConfig(data=str(data_path), seed=seed, library=lib_summary["library"], run_dir=str(out_dir), name=f"pico__{stamp}")
    cfg = dataclasses.replace(cfg, **env_defaults(HUSKY))
    cfg = dataclasses.replace(cfg, epochs=epochs)
    trained, summary = fit_pico(cfg, ds)
    print("[4/5] test-split metrics")
    print(format_report(summary["test"]))
    print(f"[5/5] closed loop: {rollouts} episodes with evaluate_policy")
    closed = evaluate_closed_loop(PicoPolicy(trained), episodes=rollouts, seed=seed + 1000)
    dt = time.perf_counter() - t0
    report = [
        "",
        "==== PICO demo report ====",
        f"dataset:              {data_path} ({len(ds)} demos, {ds.num_steps} steps)",
        f"library test MSE:     " + ", ".join(f"{k} {v:.4g}" for k, v in lib_summary["test"]["primitive_mse"].items()),
        f"PICO run:             {summary['run']} (features {FEATURES!r})",
        f"label accuracy:       {summary['test']['label_accuracy']:.3f}",
        f"action MSE:           {summary['test']['action_mse']:.5f}",
        f"closed-loop success:  {closed['success_rate']:.0%} of {closed['episodes']} (mean length {closed['mean_length']:.0f}; "
        + f"failures: {format_failures(closed['outcomes'])})",
        f"wall time:            {dt / 60:.1f} min",
    ]
    print("\n".join(report))
    return {"library": lib_summary, "pico": summary, "closed_loop": closed}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--rollouts", type=int, default=5)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    run_demo(a.episodes, a.epochs, a.rollouts, a.workers, a.out, a.seed)


if __name__ == "__main__":
    main()

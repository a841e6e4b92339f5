"""The full sweep's run time, then and now: ``pico-train experiment all``'s runs by type, with the recorded run time of
each type (the committed ``results/*/runs.json``, measured by earlier code) beside the run time measured in a store
of runs by this code.

A run type is a run without its seed (``husky__taco-rnn``, ``dial__pico-causal__rollout``, as ``--plan`` groups
them); each side's figure is the median over the seeds it has. The totals weigh each type by how many runs of it the
sweep has: over the types measured on both sides (their ratio is the speed-up), and over every recorded type,
where a type not yet measured by this code counts at its recorded time (so that total is an upper bound). The
recorded rows are the tables' rows only: a table's inputs (libraries) have no recorded run time, and are listed
apart. The recorded times were measured in other sessions, two runs at a time, beside unknown other load.

    python benchmarks/sweep_cost.py --store STORE/runs --data-dir STORE/data

``--data-dir`` holds the sweep's datasets (``husky.npz``, ``dial.npz``, ...: the sweep's job list needs them, and
nothing is collected); ``--store`` is a run store (``OUT/runs`` of ``pico-train experiment ... --out OUT``).
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
from pathlib import Path

from trainers.experiments.catalog import EXPERIMENTS, PROFILES, Context
from trainers.experiments.runner import _dependencies, _label, _run_type, ensure_datasets, measured_run_times


def recorded_run_times(results: Path) -> dict[str, list[float]]:
    """Run time (s) of every recorded run in ``results/*/runs.json``, by run type (a run shared by tables counts once)."""
    seen: dict[str, tuple[str, float]] = {}
    for f in sorted(results.glob("*/runs.json")):
        for row in json.loads(f.read_text()):
            r = row.get("result")
            if r and r.get("wall_s") is not None:
                seen[r["job"]] = (_run_type(_label(r["job"])), float(r["wall_s"]))
    times: dict[str, list[float]] = {}
    for t, s in seen.values():
        times.setdefault(t, []).append(s)
    return times


def sweep_run_types(data_dir: Path) -> collections.Counter:
    """How many runs of each type ``pico-train experiment all`` (the full profile) has."""
    profile = PROFILES["full"]
    names = [n for n, e in EXPERIMENTS.items() if e.in_all]
    envs = sorted({e for n in names for e in EXPERIMENTS[n].envs})
    ctx = Context(profile, ensure_datasets(profile, envs, data_dir, 1, False, collect=False))
    jobs = _dependencies(j for n in names for j in EXPERIMENTS[n].jobs(ctx).values())
    return collections.Counter(_run_type(j.label) for j in jobs)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--store", type=Path, required=True, help="run store measured by this code (OUT/runs)")
    p.add_argument("--data-dir", type=Path, required=True, help="the sweep's datasets (nothing is collected)")
    p.add_argument("--results", type=Path, default=Path("results"), help="the recorded runs (default: results/)")
    a = p.parse_args(argv)
    counts = sweep_run_types(a.data_dir)
    old = {t: statistics.median(v) for t, v in recorded_run_times(a.results).items()}
    new_all = measured_run_times(a.store)
    new = {t: statistics.median(v) for t, v in new_all.items()}
    print("| run type | runs in the sweep | recorded s (median) | now s (median, seeds) | recorded / now |")
    print("|---|---|---|---|---|")
    both_old = both_new = whole_old = whole_new = 0.0
    unrecorded = []
    for t, n in sorted(counts.items(), key=lambda kv: -kv[1] * old.get(kv[0], 0.0)):
        o, m = old.get(t), new.get(t)
        if o is None:
            unrecorded.append(t)
        else:
            whole_old += n * o
            whole_new += n * (m if m is not None else o)
        if o is not None and m is not None:
            both_old, both_new = both_old + n * o, both_new + n * m
        if m is not None:
            print(
                f"| {t} | {n} | {'-' if o is None else f'{o:.0f}'} | {m:.0f} ({len(new_all[t])}) | {'-' if o is None else f'{o / m:.2f}x'} |"
            )
    measured = [t for t in counts if t in new]
    print(
        f"\nrun types measured now: {len(measured)} of {len(counts)} ({sum(counts[t] for t in measured)} of {sum(counts.values())} runs)"
    )
    if both_new:
        print(
            f"the types measured on both sides, weighted by their runs: {both_old / 60:.0f} min recorded, {both_new / 60:.0f} min now: "
            f"{both_old / both_new:.2f}x"
        )
    print(
        f"the recorded types of the whole sweep: {whole_old / 60:.0f} min of run time recorded; now at most {whole_new / 60:.0f} min "
        f"({whole_old / max(whole_new, 1e-9):.2f}x; those not measured now at their recorded time)"
    )
    if unrecorded:
        seen = [t for t in unrecorded if t in new]
        print(
            f"types with no recorded run time (a table's inputs, or never run; in neither total): {len(unrecorded)}, "
            f"{sum(counts[t] for t in unrecorded)} runs; measured now: {len(seen)} types, "
            f"{sum(counts[t] * new[t] for t in seen) / 60:.0f} min for all their runs"
        )


if __name__ == "__main__":
    main()

"""The cost of a fit of each segmentation method against TACO (MLP) on the same data, measured in the same run.

Each method trains ``--epochs`` epochs (its env's defaults otherwise: batch size, sizes) on the same demos, one
torch thread; the script prints seconds per epoch, the epochs its env's defaults train at most, the estimated full
fit (seconds per epoch x those epochs) and both as a ratio to TACO (MLP)'s. The target for a new method: a full fit
at most 2x TACO (MLP)'s.

    python benchmarks/fit_cost.py                                  # 60 dial demos collected to a temp file
    python benchmarks/fit_cost.py --data data/dial.npz --methods taco-mlp ompn compile pico
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from pico_gym import datasets
from trainers.core.options import config_from_dict, flat_fields
from trainers.core.registry import get_method


def _fit_seconds(method: str, data: str, dataset, epochs: int, run_dir: str) -> tuple[float, int, int]:
    """(wall seconds, epochs run, the most epochs its env's defaults train) of one fit."""
    spec = get_method(method)
    defaults = spec.defaults_for(dataset.env_id)
    fields = {f.name for f in flat_fields(spec.config_class)}
    full = defaults.get("epochs", next(f.default for f in flat_fields(spec.config_class) if f.name == "epochs"))
    settings = {**defaults, "data": data, "epochs": epochs, "run_dir": run_dir, "progress": False, "name": method}
    settings["patience"] = epochs + 1  # every epoch runs
    if "bc_epochs" in fields:
        settings["bc_epochs"] = max(1, epochs)
    cfg = config_from_dict(spec.config_class, settings)
    t0 = time.perf_counter()
    _, summary = spec.fit_function(cfg, dataset)
    return time.perf_counter() - t0, int(summary.get("epochs_run") or epochs), int(full)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=None, help="a dataset (default: --episodes dial demos collected to a temp file)")
    p.add_argument("--episodes", type=int, default=60, help="dial demos to collect without --data")
    p.add_argument("--epochs", type=int, default=2, help="epochs each method trains here")
    p.add_argument("--methods", nargs="+", default=["taco-mlp", "ompn", "compile"], help="taco-mlp first: the baseline")
    a = p.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            data = str(Path(tmp) / "dial.npz")
            ds = datasets.collect("pico_gym/JacoDial-v0", episodes=a.episodes, seed=0, workers=1, progress=False)
            datasets.save(ds, data)
        dataset = datasets.load_any(data)
        print(f"{data}: {len(dataset)} demos, {dataset.num_steps} steps; {a.epochs} epochs each, 1 torch thread")
        rows = {m: _fit_seconds(m, data, dataset, a.epochs, tmp) for m in a.methods}
    base_epoch = rows[a.methods[0]][0] / rows[a.methods[0]][1]
    base_full = base_epoch * rows[a.methods[0]][2]
    print(f"{'method':<12} {'s/epoch':>9} {'ratio':>7} {'epochs':>7} {'full fit s':>11} {'ratio':>7}")
    for m, (wall, run, full) in rows.items():
        per = wall / run
        print(f"{m:<12} {per:9.2f} {per / base_epoch:7.2f} {full:7d} {per * full:11.1f} {per * full / base_full:7.2f}")


if __name__ == "__main__":
    main()

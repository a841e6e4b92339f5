"""The paper's experiments over several seeds, printed as mean +- std tables (docs/results.md).

Each seed re-splits the demos 80/20 with that seed (the paper's "five trials
with randomly chosen training and validation sets"), pretrains the library on
that split, then fits PICO::

    python -m trainers.experiments library DATA --seeds 0 1 2 3 4          # frozen pretrained library
    python -m trainers.experiments gap DATA --seeds 0 1 2 3 4              # + each primitive replaced by a gap primitive
    python -m trainers.experiments closed-loop DATA --seeds 0 --episodes 100 [--features control]
    python -m trainers.experiments baselines DATA --seeds 0 1 2 3 4 --workers 2   # TACO, CTC (MLP, RNN) on each seed's split

Extra ``--set key=value`` pairs override PicoConfig fields (e.g. ``--set epochs=100``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np

from pico_gym import datasets
from trainers.methods.library import PretrainConfig, pretrain_library
from trainers.core.config import config_from_dict
from trainers.methods.pico import PicoConfig, env_defaults, fit_pico

__all__ = ["BASELINES", "main", "run_baselines_experiment", "run_library_experiment"]

#: the paper's baselines, in its table's order
BASELINES = ("taco-mlp", "taco-rnn", "ctc-mlp", "ctc-rnn")


def _fmt(values: list[float]) -> str:
    v = np.asarray(values, dtype=np.float64)
    return f"{v.mean():.4f} +- {v.std():.4f}"


def _library_seed(data: str, seed: int, gap: bool, run_dir: str, overrides: dict[str, Any], features: str | None, progress: bool, stamp: str) -> dict[str, dict[str, Any]]:
    """One seed of the library experiment: pretrain on the seed's split, fit frozen (and each gap); test metrics."""
    ds = datasets.load(data)
    lib_cfg = PretrainConfig(data=data, seed=seed, split_seed=seed, features=features, run_dir=run_dir, name=f"exp{stamp}__library__s{seed}", progress=progress)
    _, lib = pretrain_library(lib_cfg, ds)
    base = config_from_dict(PicoConfig, {**env_defaults(ds.env_id), **overrides})
    base = dataclasses.replace(base, data=data, seed=seed, split_seed=seed, library=lib["library"], run_dir=run_dir, progress=progress)
    out = {"frozen": fit_pico(dataclasses.replace(base, name=f"exp{stamp}__frozen__s{seed}"), ds)[1]["test"]}
    if gap:
        for n in ds.primitive_names:
            out[f"missing {n}"] = fit_pico(dataclasses.replace(base, missing=(n,), name=f"exp{stamp}__missing_{n}__s{seed}"), ds)[1]["test"]
    return out


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _map_seeds(fn, args: list[tuple], workers: int) -> list[Any]:
    """``fn(*a)`` for each ``a`` in order; in ``workers`` spawned processes when > 1 (results do not depend on it).

    A SIGTERM to this process ends the workers too: by default it would die at once and leave them
    running their jobs, orphaned (their command line is multiprocessing's, so ``pkill -f`` misses them).
    """
    if workers <= 1 or len(args) <= 1:
        return [fn(*a) for a in args]
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        with mp.get_context("spawn").Pool(min(workers, len(args))) as pool:  # leaving the block terminates the workers
            return pool.starmap(fn, args, chunksize=1)
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_library_experiment(
    data: str,
    seeds: list[int],
    gap: bool,
    run_dir: str,
    overrides: dict[str, Any],
    features: str | None = None,
    progress: bool = True,
    workers: int = 1,
) -> dict[str, Any]:
    """Frozen-library PICO (and, with ``gap``, one fit per missing primitive) for each seed."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    per_seed = _map_seeds(_library_seed, [(data, s, gap, run_dir, overrides, features, progress and workers <= 1, stamp) for s in seeds], workers)
    results: dict[str, list[dict[str, Any]]] = {k: [r[k] for r in per_seed] for k in per_seed[0]}
    lines = [f"{data}: {len(seeds)} seeds {seeds}", f"{'setting':<18s} {'label accuracy':>20s} {'action MSE':>20s}  gap primitive MSE / pretrained"]
    for key, runs in results.items():
        row = f"{key:<18s} {_fmt([r['label_accuracy'] for r in runs]):>20s} {_fmt([r['action_mse'] for r in runs]):>20s}"
        if key.startswith("missing "):
            n = key[len("missing ") :]
            ratios = [g["primitive_mse"][n] / f["primitive_mse"][n] for g, f in zip(runs, results["frozen"])]
            row += f"  {_fmt(ratios)}  (gap {_fmt([g['primitive_mse'][n] for g in runs])})"
        lines.append(row)
    table = "\n".join(lines)
    print(table)
    return {"results": results, "table": table}


def _closed_loop_seed(
    data: str, seed: int, episodes: int, run_dir: str, overrides: dict[str, Any], features: str | None, progress: bool, stamp: str, mode: str | None = None
) -> dict[str, Any]:
    from trainers.core.policy import PicoPolicy, evaluate_closed_loop, format_failures

    ds = datasets.load(data)
    lib_cfg = PretrainConfig(data=data, seed=seed, features=features, run_dir=run_dir, name=f"exp{stamp}__cl_library__s{seed}", progress=progress)
    _, lib = pretrain_library(lib_cfg, ds)
    cfg = config_from_dict(PicoConfig, {**env_defaults(ds.env_id), **overrides})
    cfg = dataclasses.replace(cfg, data=data, seed=seed, library=lib["library"], run_dir=run_dir, progress=progress, name=f"exp{stamp}__cl_pico__s{seed}")
    trained, s = fit_pico(cfg, ds)
    policy = PicoPolicy(trained, mode=mode)
    r = evaluate_closed_loop(policy, episodes=episodes, seed=10_000 + seed)
    print(f"seed {seed}: success {r['success_rate']:.1%}, return {r['mean_return']:.2f}, length {r['mean_length']:.0f}, failures: {format_failures(r['outcomes'])} ({s['run']})", flush=True)
    return {**r, "env_id": ds.env_id, "mode": policy.mode}


def run_closed_loop(
    data: str,
    seeds: list[int],
    episodes: int,
    run_dir: str,
    overrides: dict[str, Any],
    features: str | None,
    progress: bool = True,
    workers: int = 1,
    mode: str | None = None,
) -> str:
    """Frozen-library PICO per seed, then ``evaluate_policy`` for ``episodes`` episodes."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    rows = _map_seeds(_closed_loop_seed, [(data, s, episodes, run_dir, overrides, features, progress and workers <= 1, stamp, mode) for s in seeds], workers)
    table = f"closed loop {rows[0]['env_id']} ({rows[0]['mode']}), {episodes} episodes x {len(seeds)} seeds: success {_fmt([r['success_rate'] for r in rows])}"
    print(table)
    return table


def _method_seed(data: str, method: str, seed: int, run_dir: str, overrides: dict[str, Any], progress: bool, stamp: str, episodes: int) -> dict[str, Any]:
    """One registered method on seed ``seed``'s split (``seed = split_seed``), with the method's per-env defaults; test metrics.

    With ``episodes`` > 0 a model that acts is also rolled out closed loop (``evaluate_policy``, env seeds from 10,000 + seed).
    """
    from trainers.core.policy import PicoPolicy, evaluate_closed_loop
    from trainers.core.registry import get_method

    spec = get_method(method)
    ds = datasets.load(data)
    cfg = config_from_dict(spec.config_class, {**spec.defaults_for(ds.env_id), **overrides})
    cfg = dataclasses.replace(cfg, **dict(spec.preset), data=data, seed=seed, split_seed=seed, run_dir=run_dir, progress=progress,
                              name=f"exp{stamp}__{method}__s{seed}")
    trained, s = spec.fit_function(cfg, ds)
    out = {"method": method, "seed": seed, "run": s["run"], "epochs": s["epochs_run"], **{k: s["test"][k] for k in ("label_accuracy", "action_mse") if k in s["test"]}}
    if episodes > 0 and hasattr(trained.model, "act"):
        r = evaluate_closed_loop(PicoPolicy(trained), episodes=episodes, seed=10_000 + seed)
        out.update(success_rate=r["success_rate"], outcomes=r["outcomes"])
    print(f"{method} seed {seed}: " + ", ".join(f"{k} {v:.4g}" for k, v in out.items() if isinstance(v, float)) + f" ({s['run']})", flush=True)
    return out


def run_baselines_experiment(
    data: str, methods: list[str], seeds: list[int], run_dir: str, overrides: dict[str, Any], progress: bool = True, workers: int = 1, episodes: int = 0
) -> dict[str, Any]:
    """Every method x seed (independent jobs, ``workers`` processes), then a mean +- std table per method."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    jobs = [(data, m, s, run_dir, overrides, progress and workers <= 1, stamp, episodes) for m in methods for s in seeds]
    rows = _map_seeds(_method_seed, jobs, workers)
    cols = ["label_accuracy", "action_mse"] + (["success_rate"] if any("success_rate" in r for r in rows) else [])
    lines = [f"{data}: {len(seeds)} seeds {seeds}", f"{'method':<10s} " + " ".join(f"{c:>20s}" for c in cols)]
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        lines.append(f"{m:<10s} " + " ".join(f"{_fmt([r[c] for r in mine if c in r]) if any(c in r for r in mine) else '-':>20s}" for c in cols))
    table = "\n".join(lines)
    print(table)
    return {"rows": rows, "table": table}


def _parse_set(items: list[str]) -> dict[str, Any]:
    out = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("experiment", choices=["library", "gap", "closed-loop", "baselines"], help="which experiment")
    p.add_argument("--methods", nargs="+", default=list(BASELINES), help="baselines: registered methods to run (trainers.core.registry)")
    p.add_argument("data", help="dataset file (.npz)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds (and train/test splits)")
    p.add_argument("--features", default=None, help="feature set (default: the env's 'paper' set; use 'control' for dial closed loop)")
    p.add_argument("--episodes", type=int, default=None, help="closed-loop episodes per seed (default: 100 for closed-loop, 0 = none for baselines)")
    p.add_argument("--run-dir", default="runs", help="parent folder of the runs")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides (JSON values): PicoConfig's, or with baselines every method's")
    p.add_argument("--out", default=None, help="also append the table to this file")
    p.add_argument("--json", default=None, help="baselines: also write every run's metrics to this JSON file")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.add_argument("--workers", type=int, default=1, help="seeds run in this many processes at once (same results)")
    p.add_argument("--mode", choices=["blend", "argmax"], default=None, help="closed loop: blended or most-likely primitive's action (default: argmax on the dial, blend elsewhere)")
    a = p.parse_args(argv)
    overrides = _parse_set(a.set)
    if a.features is not None:
        overrides.setdefault("features", a.features)
    if a.experiment == "baselines":
        res = run_baselines_experiment(a.data, a.methods, a.seeds, a.run_dir, overrides, not a.no_progress, a.workers, a.episodes or 0)
        table = res["table"]
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    elif a.experiment == "closed-loop":
        overrides.pop("features", None)
        table = run_closed_loop(a.data, a.seeds, 100 if a.episodes is None else a.episodes, a.run_dir, overrides, a.features, not a.no_progress, a.workers, a.mode)
    else:
        overrides.pop("features", None)
        table = run_library_experiment(a.data, a.seeds, a.experiment == "gap", a.run_dir, overrides, a.features, not a.no_progress, a.workers)["table"]
    if a.out:
        with open(a.out, "a") as fh:
            fh.write(table + "\n\n")


if __name__ == "__main__":
    main()

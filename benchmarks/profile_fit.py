"""Where a fit's time goes: every registered method on both envs, split into phases, beside an estimate of its limit.

For each env (a small DART dataset collected here, or ``--husky`` / ``--dial`` files) and each
method of ``trainers.core.registry.METHODS`` with its per-env defaults (PICO on the library
pretrained here, frozen), it trains ``--epochs`` epochs on one thread and reads the phases every
epoch records in ``metrics.jsonl`` (``trainers.core.loop.PHASES``): getting the batches, the loss
(the model's forward and the method's loss), backward, optimizer step, validation. ``align`` is
the part of the loss and backward spent in the stay-or-advance alignment (TACO, CTC: its forward
timed on every call, its backward from a replay of the last batch's alignment).

The limit: the floating-point operations of one training batch's forward and backward
(``torch.utils.flop_counter``, matmuls and the like; elementwise work is not counted), per step,
times the epoch's steps, divided by what a 1024 x 1024 float32 matmul reaches on one thread in
the same run. ``x limit`` = (loss + backward + step) / that time: 1 would be a fit running at the
matmul rate.

    python benchmarks/profile_fit.py                    # collects 16 Husky and 48 dial demos (a few minutes)
    python benchmarks/profile_fit.py --husky data/husky.npz --dial data/dial.npz --epochs 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from pico_gym import datasets
from pico_gym.datasets.collect import collect
from trainers.core import alignment
from trainers.core import fit as sequence_fit
from trainers.core.registry import METHODS
from trainers.methods import ctc, library, taco

HUSKY, DIAL = "pico_gym/HuskyUR5ReachGraspLift-v0", "pico_gym/JacoDial-v0"
#: trainers.core.loop.PHASES (spelled out: benchmarks/old_vs_new.py runs this script on older code, whose epochs record only epoch_s)
PHASES = ("batch_s", "loss_s", "backward_s", "step_s", "val_s")


def matmul_flops_per_s(n: int = 1024, repeats: int = 20) -> float:
    """float32 FLOP/s of an ``n x n`` matmul on the current thread count (best of ``repeats``)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2.0 * n**3 / best


class Probe:
    """Captures the training loop's closures (to count one batch's FLOPs) and times the alignment."""

    def __init__(self):
        self.loops: list[tuple] = []
        self.align_forward_s = 0.0
        self.last_align: tuple | None = None
        self._patched: list[tuple] = []

    def install(self):
        real_loop = sequence_fit.train_loop

        def train_loop(trained, cfg, run, epoch_batches, batch_loss, validate, **kw):
            self.loops.append((trained, epoch_batches, batch_loss))
            return real_loop(trained, cfg, run, epoch_batches, batch_loss, validate, **kw)

        real_ll = alignment.monotonic_log_likelihood

        def timed_ll(emission, stay, advance, *args, **kw):
            t = time.perf_counter()
            out = real_ll(emission, stay, advance, *args, **kw)
            if torch.is_grad_enabled():
                self.align_forward_s += time.perf_counter() - t
                self.last_align = tuple(None if x is None else x.detach() for x in (emission, stay, advance)) + (
                    args,
                    kw,
                )
            return out

        for module, name, value in (
            (sequence_fit, "train_loop", train_loop),
            (library, "train_loop", train_loop),
            (taco, "monotonic_log_likelihood", timed_ll),
            (ctc, "monotonic_log_likelihood", timed_ll),
        ):
            self._patched.append((module, name, getattr(module, name)))
            setattr(module, name, value)
        return self

    def remove(self):
        for module, name, value in reversed(self._patched):
            setattr(module, name, value)

    def align_backward_ratio(self) -> float:
        """(forward + backward) / forward of the last training batch's alignment, replayed."""
        if self.last_align is None:
            return 0.0
        e, s, a, args, kw = self.last_align
        times = []
        for backward in (False, True):
            best = float("inf")
            for _ in range(3):
                leaves = [None if x is None else x.clone().requires_grad_(True) for x in (e, s, a)]
                t = time.perf_counter()
                out = alignment.monotonic_log_likelihood(*leaves, *args, **kw)
                if backward:
                    out.sum().backward()
                best = min(best, time.perf_counter() - t)
            times.append(best)
        return times[1] / max(times[0], 1e-9)


def batch_flops(trained, epoch_batches, batch_loss) -> tuple[float, int]:
    """FLOPs of one training batch's loss forward + backward, and its real steps."""
    batch = next(iter(epoch_batches(np.random.default_rng(0))))
    model = trained.model
    model.train()
    with FlopCounterMode(display=False) as counter:
        loss, _ = batch_loss(batch, None)
        if loss.requires_grad:
            loss.backward()
    model.zero_grad(set_to_none=True)
    steps = int(batch.mask.sum()) if hasattr(batch, "mask") else len(batch.labels)
    return float(counter.get_total_flops()), steps


def profile(name: str, spec, cfg, dataset, rate: float) -> dict:
    probe = Probe().install()
    try:
        t = time.perf_counter()
        trained_out, summary = spec.fit_function(cfg, dataset)
        wall = time.perf_counter() - t
        align_forward = probe.align_forward_s
        ratio = probe.align_backward_ratio()
        trained, epoch_batches, batch_loss = probe.loops[0]  # the method's main training loop
        flops, steps = batch_flops(trained, epoch_batches, batch_loss)
    finally:
        probe.remove()
    hist = summary["history"]
    per_epoch = {k: float(np.mean([h.get(k, np.nan) for h in hist])) for k in PHASES}
    per_epoch["epoch_s"] = float(np.mean([h["epoch_s"] for h in hist]))
    epoch_steps = float(np.mean([h["steps_per_s"] * h["epoch_s"] for h in hist]))
    align = align_forward * ratio / max(len(hist), 1)
    limit = flops / max(steps, 1) * epoch_steps / rate
    compute = per_epoch["epoch_s"] - (0.0 if np.isnan(per_epoch["batch_s"]) else per_epoch["batch_s"])
    return {
        "method": name,
        **per_epoch,
        "align_s": align,
        "limit_s": limit,
        "x_limit": compute / max(limit, 1e-12),
        "steps": epoch_steps,
        "flops_per_step": flops / max(steps, 1),
        "fit_s": wall,
        "epochs": len(hist),
        "trained": trained_out,
    }


def default_data(env_id: str, episodes: int, folder: Path) -> datasets.DemoDataset:
    path = folder / f"{env_id.split('/')[-1]}.npz"
    ds = collect(env_id, episodes, seed=0, workers=1, progress=False)
    datasets.save(ds, path)
    return datasets.load_any(str(path))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--husky", default=None, help="Husky dataset (.npz); default: collect --husky-episodes demos")
    p.add_argument("--dial", default=None, help="dial dataset (.npz); default: collect --dial-episodes demos")
    p.add_argument("--husky-episodes", type=int, default=16)
    p.add_argument("--dial-episodes", type=int, default=48)
    p.add_argument("--epochs", type=int, default=2, help="epochs per fit (phases are averaged over them)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--envs", nargs="+", default=["husky", "dial"], choices=["husky", "dial"])
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    a = p.parse_args(argv)
    rows = []
    torch.set_num_threads(1)
    rate = matmul_flops_per_s()
    print(f"1024x1024 float32 matmul, 1 thread: {rate / 1e9:.1f} GFLOP/s\n")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for env in a.envs:
            env_id, given, n = (HUSKY, a.husky, a.husky_episodes) if env == "husky" else (DIAL, a.dial, a.dial_episodes)
            ds = datasets.load_any(given) if given else default_data(env_id, n, tmp)
            print(
                f"## {env_id}: {len(ds.episodes)} demos, {sum(len(e.actions) for e in ds.episodes)} steps; {a.epochs} epochs a fit\n"
            )
            print(
                "| method | epoch s | batch s | loss s | backward s | step s | val s | align s | limit s | x limit | FLOP/step | fit s |"
            )
            print("|---|---|---|---|---|---|---|---|---|---|---|---|")
            lib_path = tmp / f"{env}_library.pt"
            order = ["library"] + [m for m in a.methods if m != "library"]
            for name in order:
                spec = METHODS[name]
                base = dict(data="", run_dir="", progress=False, epochs=a.epochs, threads=1)
                fields = {f.name for f in dataclasses.fields(spec.config_class)}
                kw = {**spec.defaults_for(env_id), **base}
                if name == "pico":
                    kw["library"] = str(lib_path)
                cfg = spec.config_class(**{k: v for k, v in kw.items() if k in fields})
                r = profile(name, spec, cfg, ds, rate)
                if name == "library":
                    r["trained"].save(lib_path)
                    if "library" not in a.methods:
                        continue
                rows.append({"env": env, **{k: v for k, v in r.items() if k != "trained"}})
                print(
                    f"| {name} | {r['epoch_s']:.2f} | {r['batch_s']:.2f} | {r['loss_s']:.2f} | {r['backward_s']:.2f} | "
                    f"{r['step_s']:.2f} | {r['val_s']:.2f} | "
                    f"{r['align_s']:.2f} | {r['limit_s']:.3f} | {r['x_limit']:.0f} | {r['flops_per_step'] / 1e6:.2f} M | {r['fit_s']:.1f} |",
                    flush=True,
                )
            print()
    if a.json:
        Path(a.json).write_text(json.dumps({"matmul_flops_per_s": rate, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

"""Every method fitted on the CPU and on a GPU from the same seed: the same losses and metrics, and the time of each.

For each env (small DART datasets collected here, seed 0, or ``--husky`` / ``--dial`` files) it pretrains
the library and fits every method of ``trainers.core.registry.METHODS`` for ``--epochs`` epochs on the
CPU and on ``--device``, and prints the first epoch's training loss, the best validation MSE, the test
label accuracy and action MSE of both, their relative difference, and the seconds each fit took. The
two runs start from the same weights and minibatches; float rounding differs between the devices, so
the figures agree closely but not bit for bit. It exits 1 when a relative difference exceeds ``--rtol``,
2 when torch sees no GPU. ``scripts/gpu_check.sh`` runs it.

    python benchmarks/gpu_check.py                      # CPU against cuda
    python benchmarks/gpu_check.py --device cpu --envs dial --methods bc   # the script itself, anywhere
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import torch

from pico_gym import datasets
from trainers.core.devices import resolve_device
from trainers.core.options import ConfigError
from trainers.core.registry import METHODS

ENVS = {"husky": "pico_gym/HuskyUR5ReachGraspLift-v0", "dial": "pico_gym/JacoDial-v0"}
FIGURES = ("first_train_loss", "best_val", "label_accuracy", "action_mse")


def fit(spec, env_id: str, dataset, device: str, epochs: int, library: str | None) -> tuple[dict, float, object]:
    fields = {f.name for f in dataclasses.fields(spec.config_class)}
    kw = {
        **spec.defaults_for(env_id),
        "data": "",
        "run_dir": "",
        "progress": False,
        "epochs": epochs,
        "threads": 1,
        "device": device,
    }
    if library is not None:
        kw["library"] = library
    cfg = spec.config_class(**{k: v for k, v in kw.items() if k in fields})
    t = time.perf_counter()
    trained, summary = spec.fit_function(cfg, dataset)
    if device != "cpu":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t
    test = summary.get("test", {})
    figures = {
        "first_train_loss": summary["history"][0]["train_loss"],
        "best_val": summary["best_val"],
        "label_accuracy": test.get("label_accuracy", float("nan")),
        "action_mse": test.get("action_mse", float("nan")),
    }
    return figures, seconds, trained


def relative(a: float, b: float) -> float:
    if math.isnan(a) and math.isnan(b):
        return 0.0
    return abs(a - b) / max(abs(a), abs(b), 1e-12)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--device",
        default="cuda",
        help="the device to compare with the CPU (cuda, cuda:N; cpu checks the script itself)",
    )
    p.add_argument("--husky", default=None)
    p.add_argument("--dial", default=None)
    p.add_argument("--husky-episodes", type=int, default=12)
    p.add_argument("--dial-episodes", type=int, default=40)
    p.add_argument("--epochs", type=int, default=1)
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=list(ENVS))
    p.add_argument(
        "--methods",
        nargs="+",
        default=[m for m in METHODS if m != "library"],
        choices=[m for m in METHODS if m != "library"],
    )
    p.add_argument(
        "--rtol", type=float, default=0.05, help="largest relative difference of a figure between the devices"
    )
    a = p.parse_args(argv)
    try:
        device = str(resolve_device(a.device))
    except ConfigError as exc:
        print(f"gpu_check: {exc}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    name = torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "CPU"
    print(f"CPU against {device} ({name}); torch {torch.__version__}; {a.epochs} epoch(s) a fit\n")
    print("| env | method | figure | cpu | " + device + " | rel. diff |\n|---|---|---|---|---|---|")
    worst, times = 0.0, []
    with tempfile.TemporaryDirectory() as tmp:
        for env in a.envs:
            env_id = ENVS[env]
            given = a.husky if env == "husky" else a.dial
            if given:
                ds = datasets.load_any(given)
            else:
                path = Path(tmp) / f"{env}.npz"
                datasets.save(
                    datasets.collect(
                        env_id, a.husky_episodes if env == "husky" else a.dial_episodes, seed=0, progress=False
                    ),
                    path,
                )
                ds = datasets.load(path)
            libs = {}
            for dev in ("cpu", device):
                _, _, lib = fit(METHODS["library"], env_id, ds, dev, a.epochs, None)
                libs[dev] = str(Path(tmp) / f"{env}_{dev.replace(':', '_')}_library.pt")
                lib.save(libs[dev])
            for m in a.methods:
                spec = METHODS[m]
                runs = {
                    dev: fit(spec, env_id, ds, dev, a.epochs, libs[dev] if m == "pico" else None)
                    for dev in ("cpu", device)
                }
                for f in FIGURES:
                    x, y = runs["cpu"][0][f], runs[device][0][f]
                    worst = max(worst, relative(x, y))
                    print(f"| {env} | {m} | {f} | {x:.6g} | {y:.6g} | {relative(x, y):.2e} |")
                times.append((env, m, runs["cpu"][1], runs[device][1]))
    print("\n| env | method | cpu s | " + device + " s | speed-up |\n|---|---|---|---|---|")
    for env, m, t_cpu, t_dev in times:
        print(f"| {env} | {m} | {t_cpu:.1f} | {t_dev:.1f} | {t_cpu / t_dev:.2f}x |")
    print(f"\nlargest relative difference: {worst:.2e} (allowed {a.rtol:g})")
    return 0 if worst <= a.rtol else 1


if __name__ == "__main__":
    sys.exit(main())

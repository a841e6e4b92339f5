"""Every method's fit on older code against this checkout, in one run, on the same data and machine.

It checks out ``--old`` (a commit) into a temporary git worktree, collects the two datasets once, and
runs ``benchmarks/profile_fit.py`` on them with the old package first and this checkout's second (the
same script, the package chosen by ``PYTHONPATH``). It prints each method's training seconds per epoch
(all but validation) and validation seconds under both, the speed-up, and the new code's distance to
its matmul limit (``x limit``, see ``profile_fit.py``), after the new code's whole profile table.

    python benchmarks/old_vs_new.py --old 208c7ed
    python benchmarks/old_vs_new.py --old 208c7ed --husky data/husky.npz --dial data/dial.npz --epochs 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_profile(code: Path, args: list[str], out: Path, show: bool = False) -> dict:
    """``profile_fit.py`` with the package at ``code``; ``show`` passes its table through."""
    env = {**os.environ, "PYTHONPATH": str(code), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "profile_fit.py"), *args, "--json", str(out)],
        check=True,
        env=env,
        cwd=code,
        stdout=None if show else subprocess.DEVNULL,
    )
    return json.loads(out.read_text())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True, help="the commit to compare with (e.g. the one before a change)")
    p.add_argument("--husky", default=None, help="Husky dataset (.npz); default: collect --husky-episodes demos")
    p.add_argument("--dial", default=None, help="dial dataset (.npz); default: collect --dial-episodes demos")
    p.add_argument("--husky-episodes", type=int, default=16)
    p.add_argument("--dial-episodes", type=int, default=48)
    p.add_argument("--epochs", type=int, default=2)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sys.path.insert(0, str(REPO))
        from pico_gym import datasets

        files = {}
        for env, env_id, given, n in (
            ("husky", "pico_gym/HuskyUR5ReachGraspLift-v0", a.husky, a.husky_episodes),
            ("dial", "pico_gym/JacoDial-v0", a.dial, a.dial_episodes),
        ):
            if given:
                files[env] = given
            else:
                files[env] = str(tmp / f"{env}.npz")
                datasets.save(datasets.collect(env_id, n, seed=0, progress=False), files[env])
        old = tmp / "old"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(old), a.old], check=True)
        try:
            common = ["--husky", files["husky"], "--dial", files["dial"], "--epochs", str(a.epochs)]
            before = run_profile(old, common, tmp / "old.json")
            print("this checkout's profile (benchmarks/profile_fit.py):\n", flush=True)
            after = run_profile(REPO, common, tmp / "new.json", show=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)], check=True)
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        f"old {a.old} against {sha}; {a.epochs} epochs a fit; matmul {after['matmul_flops_per_s'] / 1e9:.0f} GFLOP/s (old run "
        f"{before['matmul_flops_per_s'] / 1e9:.0f})\n"
    )
    print("| env | method | old train s/epoch | new train s/epoch | speed-up | old val s | new val s | new x limit |")
    print("|---|---|---|---|---|---|---|---|")
    old_rows = {(r["env"], r["method"]): r for r in before["rows"]}
    for r in after["rows"]:
        o = old_rows.get((r["env"], r["method"]))
        if o is None:
            continue
        print(
            f"| {r['env']} | {r['method']} | {o['epoch_s']:.2f} | {r['epoch_s']:.2f} | {o['epoch_s'] / r['epoch_s']:.2f}x | "
            f"{o['val_s']:.2f} | {r['val_s']:.2f} | {r['x_limit']:.0f} |"
        )


if __name__ == "__main__":
    main()

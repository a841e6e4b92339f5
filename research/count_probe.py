"""Can reconstruction tell how many behaviours a group of primitives is? (docs/results.md, "How many primitives are missing?")

For each group of ground-truth primitives and each network size, fits one MLP to all of the group's steps and one
MLP per primitive to its own steps (``trainers.rounds.discovery.split_gain``), and prints the validation MSE of both and the
gain of splitting: the most that any reconstruction criterion (``pico-train discover``'s included) could see.

    python research/count_probe.py data/husky.npz --group grasp lift --group reach grasp lift --hidden 8 --hidden 32 --hidden 256 256

(``pico-train collect pico_gym/HuskyUR5ReachGraspLift-v0 --out data/husky.npz`` makes the data.)

Deterministic for a seed on one machine (single-threaded torch).
"""

from __future__ import annotations

import argparse
import sys

import torch

from pico_gym import datasets
from pico_gym.progress import progress_bar
from trainers.rounds.discovery import split_gain


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="a labeled dataset (.npz, or a Minari id with --minari-root)")
    p.add_argument(
        "--group",
        nargs="+",
        action="append",
        required=True,
        metavar="PRIMITIVE",
        help="primitives fitted together (repeat for more groups)",
    )
    p.add_argument(
        "--hidden",
        nargs="*",
        type=int,
        action="append",
        metavar="SIZE",
        help="hidden layer sizes of one network (repeat; none = linear); default 256 256",
    )
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--minari-root", default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        ds = datasets.load_any(a.data, a.minari_root)
    except (OSError, ValueError, KeyError) as e:
        print(f"count_probe: cannot read {a.data}: {e}", file=sys.stderr)
        return 2
    sizes = a.hidden or [[256, 256]]
    print(f"{a.data}: {len(ds)} demos, sha256 {ds.sha256[:12]}; {a.epochs} epochs, seed {a.seed}")
    print("| group | hidden | one network | one per primitive | gain of splitting |")
    print("|---|---|---|---|---|")
    jobs = [(g, h) for h in sizes for g in a.group]
    with progress_bar(len(jobs), desc="probe fits") as bar:
        for g, h in jobs:
            try:
                r = split_gain(ds, g, h, epochs=a.epochs, seed=a.seed)
            except ValueError as e:
                print(f"count_probe: {e}", file=sys.stderr)
                return 2
            bar.update()
            bar.write(
                f"| {' + '.join(g)} | {tuple(h) or 'linear'} | {r['merged']:.4f} | {r['separate']:.4f} | {r['gain']:+.1%} |",
                file=sys.stdout,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Husky+UR5 scripted expert: success rate, episode lengths, steps per primitive and label order.

    python benchmarks/husky_expert_success.py [--seeds 10000 10200] [--noise 0 0.2]

Seeds 10000-10199 were never used while developing the expert (development
used seeds < 10000). Each episode is rolled out with ``pico_gym.datasets.run_episode``
(the dataset collector: stops at the first success, i.i.d. Gaussian noise of
std ``level x action range`` added to every executed action, i.i.d. by default, ``--hold``
to keep each sample for several steps as the dataset defaults do).
"In order" counts successful episodes whose labels go reach..., grasp..., lift...
with no recovery.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from pico_gym.progress import progress_bar

import pico_gym
from pico_gym import datasets

ENV_ID = "pico_gym/HuskyUR5ReachGraspLift-v0"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", nargs=2, type=int, default=[10000, 10200], metavar=("FIRST", "END"))
    p.add_argument("--noise", nargs="*", type=float, default=[0.0, 0.2], help="noise std as a fraction of the action range")
    p.add_argument("--hold", nargs=2, type=int, default=[1, 1], metavar=("LO", "HI"),
                   help="keep each noise sample for U{LO..HI} steps (1 1: i.i.d.; the dataset default is 5 20)")
    args = p.parse_args()
    env = gym.make(ENV_ID)
    names = env.unwrapped.primitive_names
    expert = pico_gym.make_expert(env)
    seeds = range(*args.seeds)
    for level in args.noise:
        t0, steps = time.perf_counter(), 0
        ok, lengths, in_order, counts, failed = [], [], [], [], []
        for seed in progress_bar(total=len(seeds), iterable=seeds, desc=f"noise {level:g}", leave=False):
            ep = datasets.run_episode(env, seed, datasets.DartNoise(levels=(level,), hold_steps=tuple(args.hold)), expert=expert)
            steps += ep.length
            ok.append(ep.success)
            if not ep.success:
                failed.append(seed)
                continue
            lab = ep.primitives
            lengths.append(ep.length)
            counts.append(np.bincount(lab, minlength=len(names)))
            in_order.append(bool(np.all(np.diff(lab) >= 0) and set(lab.tolist()) == set(range(len(names)))))
        ok_a, len_a, cnt = np.array(ok), np.array(lengths), np.array(counts)
        dt = time.perf_counter() - t0
        print(f"noise {level:g}: success {ok_a.mean():.1%} ({ok_a.sum()}/{ok_a.size}), in order {sum(in_order)}/{ok_a.sum()}")
        if len(len_a):
            print(f"  length mean {len_a.mean():.0f} std {len_a.std():.0f} min {len_a.min()} max {len_a.max()} "
                  f"(10-90%: {np.percentile(len_a, 10):.0f}-{np.percentile(len_a, 90):.0f})")
            print("  steps/primitive mean (min-max): " + ", ".join(
                f"{n} {cnt[:, k].mean():.0f} ({cnt[:, k].min()}-{cnt[:, k].max()})" for k, n in enumerate(names)))
        print(f"  {steps / dt:.0f} env+expert steps/s")
        if failed:
            print("  failed seeds:", failed[:30])


if __name__ == "__main__":
    main()

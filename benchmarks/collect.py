"""Dataset collection throughput with 1 and 2 worker processes, and default dataset build times.

    python benchmarks/collect.py [--episodes 8] [--full]

Prints collected control steps per second with 1 and 2 workers on the same
episodes (same seed, so the same work) and their ratio (target >= 1.8 on 2
cores). ``--full`` also times building both paper-default datasets with 2
workers (Husky: 100 demos; Dial: 1480 demos).
"""

from __future__ import annotations

import argparse
import time

from pico_gym import datasets


def timed_collect(env_id: str, episodes: int, workers: int, seed: int = 0):
    t0 = time.perf_counter()
    ds = datasets.collect(env_id, episodes=episodes, seed=seed, workers=workers, progress=False)
    dt = time.perf_counter() - t0
    return ds, dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=8, help="episodes per measurement")
    p.add_argument("--full", action="store_true", help="also time both default datasets")
    p.add_argument("--out-dir", default=None, help="with --full: save them there as husky.npz and dial.npz")
    p.add_argument("--skip-ratio", action="store_true", help="skip the 1-vs-2-worker measurement")
    args = p.parse_args()
    for env_id in () if args.skip_ratio else ("pico_gym/HuskyUR5ReachGraspLift-v0", "pico_gym/JacoDial-v0"):
        n = args.episodes if "Husky" in env_id else args.episodes * 4
        ds1, t1 = timed_collect(env_id, n, 1)
        ds2, t2 = timed_collect(env_id, n, 2)
        assert ds1.num_steps == ds2.num_steps
        sps1, sps2 = ds1.num_steps / t1, ds2.num_steps / t2
        print(
            f"{env_id}: {n} demos, {ds1.num_steps} steps | 1 worker {sps1:,.0f} steps/s ({t1:.1f}s) | "
            f"2 workers {sps2:,.0f} steps/s ({t2:.1f}s) | speed-up {sps2 / sps1:.2f}x"
        )
    if args.full:
        for env_id in ("pico_gym/HuskyUR5ReachGraspLift-v0", "pico_gym/JacoDial-v0"):
            ds, t = timed_collect(env_id, None, 2)
            c = ds.metadata["collection"]
            print(
                f"default {env_id}: {len(ds)} demos, {ds.num_steps} steps in {t:.0f}s with 2 workers "
                f"({c['attempts']} attempts, {c['failures']} failures)"
            )
            if args.out_dir:
                name = "husky.npz" if "Husky" in env_id else "dial.npz"
                print("  saved", datasets.save(ds, f"{args.out_dir}/{name}"))


if __name__ == "__main__":
    main()

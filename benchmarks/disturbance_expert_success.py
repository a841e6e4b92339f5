"""Scripted-expert success rates under each env's ``disturbance`` setting, over held-out seeds.

    python benchmarks/disturbance_expert_success.py [--seeds 10000 10020] [--noise 0] [--workers 2]

Seeds 10000 and up were never used while developing the experts or the
disturbances. Each episode is ``pico_gym.datasets.run_episode`` (the dataset
collector: it stops at the first success or at the registered time limit; with
``--noise``, i.i.d. Gaussian noise of std ``level x action range`` on every
executed action) on ``gym.make(env_id, disturbance=setting)``. Prints per env
and setting: success rate, how many episodes were disturbed before they ended,
episode lengths, how many successful episodes went back to an earlier
primitive (a re-plan: e.g. reach again after a drop) and the failed seeds.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

SETTINGS = {
    "pico_gym/HuskyUR5ReachGraspLift-v0": ("cube_shift", "drop"),
    "pico_gym/JacoDial-v0": ("impulse", "reshuffle"),
}


def _one(job):
    env_id, disturbance, seed, level = job
    import gymnasium as gym

    import pico_gym  # noqa: F401
    from pico_gym import datasets

    env = gym.make(env_id, disturbance=disturbance)
    ep = datasets.run_episode(env, seed, datasets.DartNoise(levels=(level,), hold_steps=(1, 1)))
    disturbed = env.unwrapped.disturbed
    env.close()
    # Husky labels only go up (reach, grasp, lift) without a re-plan; dial labels are task digits, not ordered
    replanned = bool(np.any(np.diff(ep.primitives) < 0)) if env_id.startswith("pico_gym/Husky") else False
    return ep.success, disturbed, ep.length, replanned


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--seeds", nargs=2, type=int, default=[10000, 10020], metavar=("FIRST", "END"))
    p.add_argument("--noise", nargs="*", type=float, default=[0.0], help="noise std as a fraction of the action range")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    seeds = range(*args.seeds)
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for env_id in args.env:
            for disturbance in SETTINGS[env_id]:
                for level in args.noise:
                    t0 = time.perf_counter()
                    res = pool.map(_one, [(env_id, disturbance, s, level) for s in seeds], chunksize=1)
                    ok, hit, lengths, replanned = (np.array(col) for col in zip(*res))
                    print(
                        f"{env_id} disturbance={disturbance} noise {level:g}: success {ok.mean():.1%} ({ok.sum()}/{ok.size}); "
                        f"disturbed {hit.sum()}/{hit.size}; length mean {lengths.mean():.0f} max {lengths.max()}"
                        + (f"; re-planned {replanned[ok].sum()}/{ok.sum()}" if env_id.startswith("pico_gym/Husky") else "")
                        + f"  [{time.perf_counter() - t0:.0f}s]"
                    )
                    if (~ok).any():
                        print("  failed seeds:", [s for s, r in zip(seeds, ok) if not r][:20])


if __name__ == "__main__":
    main()

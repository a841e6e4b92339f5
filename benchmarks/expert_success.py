"""Scripted-expert success rates over held-out seeds, without and with DART noise.

    python benchmarks/expert_success.py [--seeds 10000 10200] [--noise 0 0.2] [--workers 2]

Seeds 10000-10199 were never used while developing the experts. Noise is
i.i.d. Gaussian per step with std ``level x action range`` (``hold_steps=(1, 1)``),
the setting of the issue's ">= 95% at 0.2" target. Prints success rate,
episode lengths and steps per primitive.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

import pico_gym
from pico_gym import datasets


def _one(job):
    env_id, seed, level = job
    import gymnasium as gym

    import pico_gym  # noqa: F401

    env = gym.make(env_id)
    ep = datasets.run_episode(env, seed, datasets.DartNoise(levels=(level,), hold_steps=(1, 1)))
    env.close()
    return ep.success, ep.length, np.bincount(ep.primitives, minlength=len(env.unwrapped.primitive_names))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", nargs="*", default=["pico_gym/HuskyUR5ReachGraspLift-v0", "pico_gym/JacoDial-v0"])
    p.add_argument("--seeds", nargs=2, type=int, default=[10000, 10200], metavar=("FIRST", "END"))
    p.add_argument("--noise", nargs="*", type=float, default=[0.0, 0.2], help="noise std as a fraction of the action range")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for env_id in args.env:
            import gymnasium as gym

            names = gym.make(env_id).unwrapped.primitive_names
            for level in args.noise:
                t0 = time.perf_counter()
                res = pool.map(_one, [(env_id, s, level) for s in range(*args.seeds)], chunksize=1)
                ok = np.array([r[0] for r in res])
                lengths = np.array([r[1] for r in res])
                per_prim = np.sum([r[2] for r in res if r[0]], axis=0) / max(ok.sum(), 1)
                print(
                    f"{env_id} noise {level:g}: success {ok.mean():.1%} ({ok.sum()}/{ok.size}); "
                    f"length mean {lengths[ok].mean():.0f} min {lengths[ok].min()} max {lengths[ok].max()}; "
                    "steps/primitive " + ", ".join(f"{n} {c:.0f}" for n, c in zip(names, per_prim) if c > 0)
                    + f"  [{time.perf_counter() - t0:.0f}s]"
                )
                if (~ok).any():
                    print("  failed seeds:", [s for s, r in zip(range(*args.seeds), ok) if not r][:20])


if __name__ == "__main__":
    main()

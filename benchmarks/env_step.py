"""Env step throughput and overhead over raw MuJoCo stepping.

For each registered env: steps per second of ``env.step`` (unwrapped and via
``gym.make``'s wrappers), the ratio of ``env.step`` time to raw ``mujoco.mj_step``
time for the same number of physics steps on the same model (target overhead
<= 25%), and the scripted expert's cost per step.

    python benchmarks/env_step.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import pico_gym


def _time(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def bench(env_id: str, steps: int, repeats: int) -> dict[str, float]:
    wrapped = gym.make(env_id)
    env = wrapped.unwrapped
    obs, _ = wrapped.reset(seed=0)
    expert = pico_gym.make_expert(wrapped)
    # record a realistic action sequence from the expert first
    actions = []
    for _ in range(steps):
        a, _ = expert.act(obs)
        actions.append(a)
        obs, _, term, trunc, _ = wrapped.step(a)
        if term or trunc:
            obs, _ = wrapped.reset(seed=len(actions))

    def time_env_step() -> tuple[float, list[np.ndarray]]:
        """env.step over the recorded actions, keeping the controls it wrote for the raw replay."""
        env.reset(seed=0)
        ctrls = []
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
            ctrls.append(env.data.ctrl.copy())
        return (time.perf_counter() - t0) / steps, ctrls

    def time_raw(ctrls) -> float:
        """Raw MuJoCo: the same physics steps from the same state with the same controls."""
        env.reset(seed=0)
        m, d, n_sub = env.model, env.data, env.n_substeps
        t0 = time.perf_counter()
        for c in ctrls:
            d.ctrl[:] = c
            mujoco.mj_step(m, d, nstep=n_sub)
        return (time.perf_counter() - t0) / steps

    # interleave repeats and keep the best of each: the machine is shared and noisy
    t_unwrapped, t_raw = np.inf, np.inf
    for _ in range(repeats):
        t, ctrls = time_env_step()
        t_unwrapped = min(t_unwrapped, t)
        t_raw = min(t_raw, time_raw(ctrls))

    wrapped.reset(seed=0)
    n_wrapped = min(steps, wrapped.spec.max_episode_steps - 1)
    it = iter(actions)
    t_wrapped = _time(lambda: wrapped.step(next(it)), n_wrapped)

    env.reset(seed=0)
    obs = env._get_obs()
    t_expert = _time(lambda: expert.act(obs), min(steps, 1000))
    return {
        "unwrapped_sps": 1 / t_unwrapped,
        "wrapped_sps": 1 / t_wrapped,
        "raw_sps": 1 / t_raw,
        "overhead": t_unwrapped / t_raw - 1,
        "wrapped_overhead": t_wrapped / t_raw - 1,
        "expert_us": t_expert * 1e6,
        "n_substeps": env.n_substeps,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000, help="control steps timed per measurement")
    p.add_argument("--repeats", type=int, default=5, help="interleaved repeats; the best of each is kept")
    args = p.parse_args()
    print(f"{'env':42s} {'env.step/s':>11s} {'gym.make/s':>11s} {'raw mj/s':>10s} {'overhead':>9s} {'wrapped':>8s} {'expert':>10s}")
    for env_id, *_ in pico_gym.ENV_SPECS:
        r = bench(env_id, args.steps, args.repeats)
        print(
            f"{env_id:42s} {r['unwrapped_sps']:11.0f} {r['wrapped_sps']:11.0f} {r['raw_sps']:10.0f} "
            f"{r['overhead']:8.1%} {r['wrapped_overhead']:8.1%} {r['expert_us']:8.0f}us"
        )
    print("overhead = env.step time / raw mj_step time for the same physics steps - 1 (target <= 25%);")
    print("'wrapped' includes gym.make's TimeLimit/OrderEnforcing/PassiveEnvChecker wrappers; expert = expert.act per step.")


if __name__ == "__main__":
    main()

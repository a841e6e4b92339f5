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


def bench(env_id: str, steps: int, repeats: int, chunk: int = 100) -> dict[str, float]:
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

    # the controls env.step writes for these actions, replayed by the raw loop (recorded untimed)
    env.reset(seed=0)
    ctrls = []
    for a in actions:
        env.step(a)
        ctrls.append(env.data.ctrl.copy())

    # env.step (unwrapped and through gym.make's wrappers) and raw mj_step alternate in chunks of `chunk`
    # control steps from the same MuJoCo state, so all three see the same machine load; the best time of
    # each chunk over the repeats is kept
    m, d, n_sub = env.model, env.data, env.n_substeps
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    start = np.empty(mujoco.mj_stateSize(m, spec))
    n_chunks = -(-steps // chunk)
    best = {k: np.full(n_chunks, np.inf) for k in ("env", "wrapped", "raw")}

    def timed(key: str, c: int, fn, items) -> None:
        mujoco.mj_setState(m, d, start, spec)
        t0 = time.perf_counter()
        for x in items:
            fn(x)
        best[key][c] = min(best[key][c], time.perf_counter() - t0)

    def raw_step(ctrl) -> None:
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d, nstep=n_sub)

    for _ in range(repeats):
        wrapped.reset(seed=0)
        for c in range(n_chunks):
            lo, hi = c * chunk, min(steps, (c + 1) * chunk)
            mujoco.mj_getState(m, d, start, spec)
            timed("wrapped", c, wrapped.step, actions[lo:hi])
            timed("raw", c, raw_step, ctrls[lo:hi])
            timed("env", c, env.step, actions[lo:hi])  # the env goes on from its own state
    t_unwrapped, t_wrapped, t_raw = (best[k].sum() / steps for k in ("env", "wrapped", "raw"))

    env.reset(seed=0)
    obs = env._get_obs()
    t_expert = min(_time(lambda: expert.act(obs), min(steps, 1000)) for _ in range(repeats))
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
    p.add_argument("--repeats", type=int, default=7, help="repeats; the best time of each chunk is kept")
    p.add_argument("--chunk", type=int, default=100, help="control steps per interleaved env/raw chunk")
    args = p.parse_args()
    print(
        f"{'env':42s} {'env.step/s':>11s} {'gym.make/s':>11s} {'raw mj/s':>10s} {'overhead':>9s} {'wrapped':>8s} {'expert':>10s}"
    )
    for env_id, *_ in pico_gym.ENV_SPECS:
        r = bench(env_id, args.steps, args.repeats, args.chunk)
        print(
            f"{env_id:42s} {r['unwrapped_sps']:11.0f} {r['wrapped_sps']:11.0f} {r['raw_sps']:10.0f} "
            f"{r['overhead']:8.1%} {r['wrapped_overhead']:8.1%} {r['expert_us']:8.0f}us"
        )
    print("overhead = env.step time / raw mj_step time for the same physics steps - 1 (target <= 25%);")
    print(
        "'wrapped' includes gym.make's TimeLimit/OrderEnforcing/PassiveEnvChecker wrappers; expert = expert.act per step."
    )


if __name__ == "__main__":
    main()

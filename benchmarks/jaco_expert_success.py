"""Measure the JacoDial scripted expert: success rate, episode lengths, steps per press, env speed.

    python benchmarks/jaco_expert_success.py --seeds 10000:10200 --noise 0.0 0.4 [--dart]

``--noise`` is the std of i.i.d. Gaussian noise added to every executed action in
normalized units (0.4 = 0.2 x the action range [-1, 1]), clipped to [-1, 1].
``--dart`` also runs the collector's default held DART noise for the dial
(``pico_gym.datasets.DEFAULTS``: per-episode level 0, 0.2 or 0.3 x range, each
sample held 5-30 steps), overall and per level, as ``pico-train collect`` runs it.
The final figures of the env were measured on seeds 10000-10199, which
development never used.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import pico_gym


def run_expert(seeds, noise: float, progress_bar: bool = True) -> dict:
    env = gym.make("pico_gym/JacoDial-v0")
    expert = pico_gym.make_expert(env)
    rng = np.random.default_rng(12345)
    successes, lengths, wrong = [], [], 0
    iterator = seeds
    if progress_bar:
        from pico_gym.progress import progress_bar as bar

        iterator = bar(total=len(seeds), desc=f"noise {noise}", leave=False, iterable=seeds)
    for seed in iterator:
        obs, info = env.reset(seed=seed)
        steps = 0
        while True:
            action, _ = expert.act(obs)
            if noise > 0:
                action = np.clip(action + rng.normal(0.0, noise, action.shape), -1.0, 1.0)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if terminated or truncated:
                break
        successes.append(bool(info["is_success"]))
        wrong += bool(info["wrong_press"])
        lengths.append(steps)
    env.close()
    ok = np.array(successes)
    lens = np.array(lengths)[ok] if ok.any() else np.array([0])
    return {
        "noise": noise,
        "episodes": len(ok),
        "success_rate": float(ok.mean()),
        "wrong_press_failures": wrong,
        "len_mean": float(lens.mean()),
        "len_min": int(lens.min()),
        "len_max": int(lens.max()),
        "steps_per_press": float(lens.mean() / 4),
    }


def run_dart(seeds) -> list[dict]:
    """Success under the collector's default DART noise: overall, then one row per noise level."""
    from pico_gym import datasets

    noise = datasets.DEFAULTS["pico_gym/JacoDial-v0"]["noise"]
    env = gym.make("pico_gym/JacoDial-v0")
    eps = [datasets.run_episode(env, seed, noise) for seed in seeds]
    env.close()
    rows = []
    for level in (None, *sorted(set(noise.levels))):
        sel = [e for e in eps if level is None or e.noise_level == level]
        ok = np.array([e.success for e in sel])
        lens = np.array([e.length for e in sel])[ok] if ok.any() else np.array([0])
        rows.append(
            {
                "level": "all" if level is None else f"{level:g}",
                "episodes": len(sel),
                "success_rate": float(ok.mean()) if len(sel) else float("nan"),
                "len_mean": float(lens.mean()),
                "steps_per_press": float(lens.mean() / 4),
            }
        )
    return rows


def step_overhead(n_steps: int = 2000) -> dict:
    """env.step time vs the bare ``mj_step(nstep=20)`` it wraps (random actions)."""
    env = gym.make("pico_gym/JacoDial-v0").unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, env.action_size)).astype(np.float32)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, _, _ = env.step(a)
        if terminated:
            env.reset()
    t_env = time.perf_counter() - t0
    model, data = env.model, env.data
    t0 = time.perf_counter()
    for a in actions:
        data.ctrl[:] = a
        mujoco.mj_step(model, data, nstep=env.n_substeps)
    t_raw = time.perf_counter() - t0
    return {"env_steps_per_s": n_steps / t_env, "raw_steps_per_s": n_steps / t_raw, "overhead": t_env / t_raw - 1}


def noise_desc(level: str) -> str:
    return "levels {0, 0.2, 0.3} held 5-30 steps" if level == "all" else f"level {level}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="10000:10200", help="seed range start:stop")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.4], help="action noise std(s), normalized")
    parser.add_argument("--dart", action="store_true", help="also measure under the collector's default held DART noise")
    parser.add_argument("--no-speed", action="store_true", help="skip the env.step overhead measurement")
    args = parser.parse_args()
    start, stop = (int(x) for x in args.seeds.split(":"))
    for noise in args.noise:
        r = run_expert(range(start, stop), noise)
        print(
            f"noise std {r['noise']:.2f}: success {r['success_rate'] * 100:.1f}% of {r['episodes']} "
            f"(wrong-press failures {r['wrong_press_failures']}); successful episode length "
            f"mean {r['len_mean']:.1f} min {r['len_min']} max {r['len_max']}; {r['steps_per_press']:.1f} steps/press"
        )
    if args.dart:
        for r in run_dart(range(start, stop)):
            print(
                f"DART {noise_desc(r['level'])}: success {r['success_rate'] * 100:.1f}% of {r['episodes']}; "
                f"successful episode length mean {r['len_mean']:.1f}; {r['steps_per_press']:.1f} steps/press"
            )
    if not args.no_speed:
        s = step_overhead()
        print(
            f"env.step {s['env_steps_per_s']:.0f} steps/s, raw mj_step x20 {s['raw_steps_per_s']:.0f}/s, "
            f"overhead {s['overhead'] * 100:.1f}%"
        )


if __name__ == "__main__":
    main()

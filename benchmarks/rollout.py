"""Closed-loop evaluation cost: one env at a time (the code before batching) against the batched rollout and the env's own cost.

For each policy (a run folder or checkpoint of a method that acts) it runs ``--episodes`` episodes
three ways, in one process, one torch thread:

* ``one env``: ``evaluate_closed_loop`` with ``n_envs=1``, one policy forward per step (how it ran before
  it batched: the same episodes as a seeded one-env ``DummyVecEnv``, ``tests/test_trainers_policy.py``);
* ``batched``: ``trainers.core.closed_loop.evaluate_closed_loop`` with its default ``n_envs``;
* ``env only``: the same number of ``env.step`` calls (through ``gym.make``'s wrappers and
  ``StopOnSuccess``) with the scripted expert's actions, untimed expert: what stepping the env costs.

It prints both evaluations' success rates and mean lengths (the same episodes; a batched forward rounds
differently from a one-row one, so an episode may end a few steps apart), the times and the ratios
``one env / batched`` and ``batched / env only`` (target at most 1.5).

    python benchmarks/rollout.py runs/demo/runs/husky__taco-mlp__s0__*/run runs/demo/runs/husky__husky-closed-loop__s0__*/run

(those two run folders are the TACO and PICO fits that ``pico-train demo``, i.e. ``bash scripts/demo.sh``, makes)
"""

from __future__ import annotations

import argparse
import time

import torch

import pico_gym
from trainers.core.closed_loop import evaluate_closed_loop, make_env
from trainers.core.policy import TrainedPolicy


def env_only(env_id: str, env_kwargs: dict | None, steps: int, seed: int) -> float:
    """Seconds of ``steps`` env steps (expert actions, the expert's own time not counted)."""
    env = make_env(env_id, env_kwargs)
    obs, _ = env.reset(seed=seed)
    expert = pico_gym.make_expert(env)
    spent = 0.0
    for _ in range(steps):
        action, _ = expert.act(obs)
        t = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        spent += time.perf_counter() - t
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return spent


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="run folders or checkpoints of methods that act")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=10000)
    p.add_argument(
        "--skip-one-env", action="store_true", help="skip the unbatched baseline (its time is the slow part)"
    )
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(
        "| policy | success one env / batched | mean length one env / batched | env steps | one env s | batched s | env only s | "
        "one env / batched | batched / env only |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for path in a.policies:
        policy = TrainedPolicy(path)
        t = time.perf_counter()
        r = evaluate_closed_loop(policy, episodes=a.episodes, seed=a.seed)
        t_batched = time.perf_counter() - t
        steps = int(round(r["mean_length"] * r["episodes"]))
        t_env = env_only(policy.trained.env_id, policy.trained.env_kwargs, steps, a.seed)
        one, t_one = {"success_rate": float("nan"), "mean_length": float("nan")}, float("nan")
        if not a.skip_one_env:
            t = time.perf_counter()
            one = evaluate_closed_loop(policy, episodes=a.episodes, n_envs=1, seed=a.seed)
            t_one = time.perf_counter() - t
        name = f"{policy.trained.kind} {policy.trained.env_id.split('/')[-1]}"
        print(
            f"| {name} ({path}) | {one['success_rate']:.0%} / {r['success_rate']:.0%} | {one['mean_length']:.2f} / {r['mean_length']:.2f} | "
            f"{steps} | {t_one:.1f} | {t_batched:.1f} | {t_env:.1f} | {t_one / t_batched:.2f} | {t_batched / t_env:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()

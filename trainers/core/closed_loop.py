"""Closed-loop evaluation: a policy in its env for many seeded episodes, and the scripted expert on the same ones.

[`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop] runs stable-baselines3's ``evaluate_policy`` over a ``DummyVecEnv`` of
``n_envs`` envs with one batched policy forward per step; the episodes are those of one env seeded once
([`episode_starts`][trainers.core.closed_loop.episode_starts],
[`ScheduledEpisodes`][trainers.core.closed_loop.ScheduledEpisodes]), whatever ``n_envs``.
[`evaluate_expert`][trainers.core.closed_loop.evaluate_expert] runs the
scripted expert on the same stream, [`trace_episode`][trainers.core.closed_loop.trace_episode] records one episode step by step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import pico_gym  # registers the envs
from trainers.core.policy import TrainedPolicy

__all__ = [
    "DEFAULT_N_ENVS",
    "RolloutInterrupted",
    "ScheduledEpisodes",
    "StopOnSuccess",
    "episode_outcome",
    "episode_starts",
    "evaluate_closed_loop",
    "evaluate_expert",
    "format_failures",
    "make_env",
    "trace_episode",
]


class StopOnSuccess(gym.Wrapper):
    """Terminate an episode at the first step with ``info["is_success"]`` (how the demos were recorded)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if info.get("is_success", False):
            terminated = True
        return obs, reward, terminated, truncated, info


def make_env(
    env_id: str, env_kwargs: dict[str, Any] | None = None, stop_on_success: bool = True, **make_kwargs
) -> gym.Env:
    """``gym.make`` a pico_gym env (registered by importing pico_gym), optionally stopping at success."""
    env = gym.make(env_id, **{**(env_kwargs or {}), **make_kwargs})
    return StopOnSuccess(env) if stop_on_success else env


#: closed-loop episodes stepped at once when ``n_envs`` is not given: one batched policy forward serves them all
#: (a Husky or dial step costs 0.2-0.3 ms, a policy forward 0.5-1 ms whatever the batch up to about 20), and 20
#: divides the usual 100 episodes, so no env idles at the end (``benchmarks/rollout.py``)
DEFAULT_N_ENVS = 20


def episode_starts(
    env_id: str, episodes: int, seed: int, env_kwargs: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """The random-generator states that start episodes ``0 .. episodes - 1`` of one env seeded once with ``seed``.

    Episode 0 starts from ``seed``; each later one continues the env's random stream (what a seeded
    one-env ``DummyVecEnv`` runs). Every pico_gym env draws all its randomness (initial state, goal,
    dial layout, disturbance) in ``reset``, so resetting alone walks the stream: episode ``k`` is the
    same whichever env slot runs it and however long the earlier episodes were.
    """
    from gymnasium.utils import seeding

    env = make_env(env_id, env_kwargs)
    try:
        starts = [seeding.np_random(seed)[0].bit_generator.state]
        env.reset(seed=seed)
        for _ in range(1, episodes):
            starts.append(env.unwrapped.np_random.bit_generator.state)
            env.reset()
    finally:
        env.close()
    return starts


class ScheduledEpisodes(gym.Wrapper):
    """Run exactly the given episodes, in order, then park.

    ``starts`` are random-generator states ([`episode_starts`][trainers.core.closed_loop.episode_starts]): each reset starts the next one
    (a reset's ``seed`` is ignored). Once they are used up, the next reset parks the env: ``step``
    returns the observation of that reset, zero reward and no end, without stepping the simulation.
    ``evaluate_policy`` steps every env of a vector env until all have run their share of episodes;
    a parked env then costs no simulation time.
    """

    def __init__(self, env: gym.Env, starts: list[dict[str, Any]]):
        super().__init__(env)
        self._starts = list(starts)
        self._parked: tuple | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if not self._starts:
            obs, info = self.env.reset(options=options)
            self._parked = (obs, info)
            return obs, info
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = self._starts.pop(0)
        self.env.unwrapped.np_random = rng
        self._parked = None
        return self.env.reset(options=options)

    def step(self, action):
        if self._parked is not None:
            return self._parked[0], 0.0, False, False, {}
        return self.env.step(action)


def evaluate_closed_loop(
    policy: TrainedPolicy,
    episodes: int = 100,
    n_envs: int | None = None,
    seed: int = 0,
    stop_on_success: bool = True,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """Run ``evaluate_policy`` on the checkpoint's env; returns mean return, success rate, episode length.

    ``n_envs`` envs (default `DEFAULT_N_ENVS`, at most ``episodes``) step together in one
    ``DummyVecEnv`` with one batched policy forward per step. The episodes do not depend on ``n_envs``:
    episode ``k`` starts from the ``k``-th start of the env seeded once with ``seed`` ([`episode_starts`][trainers.core.closed_loop.episode_starts]),
    env slot ``i`` runs its consecutive share of them (``evaluate_policy``'s per-env counts) and then parks
    ([`ScheduledEpisodes`][trainers.core.closed_loop.ScheduledEpisodes]), so no simulation step is spent past the requested episodes.

    ``env_kwargs`` are added to the env settings the model was trained with (e.g. ``{"disturbance": "drop"}``).

    ``outcomes`` counts how the episodes ended: ``success``, ``wrong_press``
    (the dial's failing termination), ``time_limit`` (truncated) or ``other``.
    """
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    n_envs = DEFAULT_N_ENVS if n_envs is None else n_envs
    for name, value, low in (("episodes", episodes, 1), ("n_envs", n_envs, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    n_envs = min(n_envs, episodes)  # an env without an episode would only idle
    tm = policy.trained
    kwargs = {**(tm.env_kwargs or {}), **(env_kwargs or {})}
    starts = episode_starts(tm.env_id, episodes, seed, kwargs)
    counts = [(episodes + i) // n_envs for i in range(n_envs)]  # evaluate_policy's episodes per env
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)

    def env_fn(i: int):
        return lambda: Monitor(
            ScheduledEpisodes(make_env(tm.env_id, kwargs, stop_on_success), starts[first[i] : first[i] + counts[i]])
        )

    venv = DummyVecEnv([env_fn(i) for i in range(n_envs)])
    finished: tuple[list, list] = (
        [],
        [],
    )  # the returns and lengths of the episodes finished so far (for an interrupted run)
    successes: list[bool] = []
    outcomes = {"success": 0, "wrong_press": 0, "time_limit": 0, "other": 0}

    def on_step(locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        if locals_["done"]:
            i, info = locals_["i"], locals_["info"]
            if locals_["episode_counts"][i] < locals_["episode_count_targets"][i] and "episode" in info:
                outcome = episode_outcome(info)
                finished[0].append(float(info["episode"]["r"]))
                finished[1].append(int(info["episode"]["l"]))
                successes.append(bool(info.get("is_success", False)))
                outcomes[outcome] += 1

    try:
        rewards, lengths = evaluate_policy(
            policy,
            venv,
            n_eval_episodes=episodes,
            deterministic=True,
            return_episode_rewards=True,
            callback=on_step,
            warn=False,
        )
    except KeyboardInterrupt:
        raise RolloutInterrupted(
            {**_episode_summary(*finished, successes, outcomes), "requested_episodes": episodes}
        ) from None
    finally:
        venv.close()
    return _episode_summary(rewards, lengths, successes, outcomes)


class RolloutInterrupted(KeyboardInterrupt):
    """Ctrl-C during [`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop]: ``partial`` is the
    summary of the episodes that had finished
    (``episodes`` of them, out of ``requested_episodes``)."""

    def __init__(self, partial: dict[str, Any]):
        super().__init__(f"interrupted after {partial['episodes']} of {partial['requested_episodes']} episodes")
        self.partial = partial


def _episode_summary(rewards, lengths, successes: list[bool], outcomes: dict[str, int]) -> dict[str, Any]:
    """What [`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop] and
    [`evaluate_expert`][trainers.core.closed_loop.evaluate_expert] return (NaN figures for no episode)."""
    nan = float("nan")
    return {
        "episodes": len(rewards),
        "mean_return": float(np.mean(rewards)) if len(rewards) else nan,
        "std_return": float(np.std(rewards)) if len(rewards) else nan,
        "success_rate": float(np.mean(successes)) if successes else nan,
        "mean_length": float(np.mean(lengths)) if len(lengths) else nan,
        "outcomes": outcomes,
    }


def evaluate_expert(
    env_id: str, episodes: int = 100, seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> dict[str, float]:
    """The scripted expert on the episodes [`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop] runs
    with the same ``seed`` (one env).

    The first reset takes ``seed``, the later ones continue the env's random
    stream, as a seeded ``DummyVecEnv`` does; the keys of the result are those of
    [`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop].
    """
    env = make_env(env_id, env_kwargs)
    rewards, lengths, successes = [], [], []
    outcomes = {"success": 0, "wrong_press": 0, "time_limit": 0, "other": 0}
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed if i == 0 else None)
            expert = pico_gym.make_expert(env)
            total, n, done = 0.0, 0, False
            while not done:
                action, _ = expert.act(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                total, n, done = total + float(reward), n + 1, terminated or truncated
            info = {**info, "TimeLimit.truncated": bool(truncated and not terminated)}
            rewards.append(total)
            lengths.append(n)
            successes.append(bool(info.get("is_success", False)))
            outcomes[episode_outcome(info)] += 1
    finally:
        env.close()
    return _episode_summary(rewards, lengths, successes, outcomes)


def trace_episode(policy: TrainedPolicy, seed: int, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """One closed-loop episode of ``policy`` with the scripted expert shadowing it: what each chose, step by step.

    Returns ``policy`` (the index of the policy's most likely primitive per step, in the env's
    ``primitive_names``; -1 where the model has no primitive of that name), ``expert`` (the label the
    expert gives the same observation: what the task needs there), ``disturbed_at`` (the step
    ``info["disturbed"]`` turned True, or None) and ``success``. Only models that report their primitive
    distribution (PICO) can be traced.
    """
    tm = policy.trained
    env = make_env(tm.env_id, {**(tm.env_kwargs or {}), **(env_kwargs or {})})
    names = list(env.unwrapped.primitive_names)
    index = [names.index(n) if n in names else -1 for n in policy.primitive_names]
    obs, _ = env.reset(seed=seed)
    expert = pico_gym.make_expert(env)
    state, start = None, np.ones(1, dtype=bool)
    chosen, needed, disturbed_at, done, info = [], [], None, False, {}
    try:
        while not done:
            needed.append(int(expert.act(obs)[1]))
            action, state = policy.predict(obs, state, start)
            if policy.last_lambda is None:
                raise ValueError(
                    f"a {tm.method!r} policy does not report which primitive it runs (its act gives no lambda): it cannot be traced"
                )
            chosen.append(index[int(policy.last_lambda[0].argmax())])
            start = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, info = env.step(action)
            if disturbed_at is None and info.get("disturbed", False):
                disturbed_at = len(chosen) - 1
            done = terminated or truncated
    finally:
        env.close()
    return {
        "seed": seed,
        "policy": chosen,
        "expert": needed,
        "disturbed_at": disturbed_at,
        "success": bool(info.get("is_success", False)),
        "primitive_names": names,
    }


def format_failures(outcomes: dict[str, int]) -> str:
    """``"wrong_press 3, time_limit 2"`` from [`evaluate_closed_loop`][trainers.core.closed_loop.evaluate_closed_loop]'s
    ``outcomes`` (``"none"`` without failures)."""
    return ", ".join(f"{k} {v}" for k, v in outcomes.items() if k != "success" and v) or "none"


def episode_outcome(info: dict[str, Any]) -> str:
    """How an episode ended, from its last ``info``: success, wrong_press, time_limit or other."""
    if info.get("is_success", False):
        return "success"
    if info.get("wrong_press", False):
        return "wrong_press"
    return "time_limit" if info.get("TimeLimit.truncated", False) else "other"

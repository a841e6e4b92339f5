"""DAgger (Ross et al., 2011): the learner acts, the scripted expert labels the states it visits.

Behavior cloning from expert demos alone leaves the learner in states the expert
never visits. On the Husky task the typical one is a missed primitive switch:
a metacontroller that learned to recognise ``grasp`` partly from the gripper
starting to close (the trace of the expert's own grasp command, one step after
the switch: offline the label lags the truth by 1-2 steps, which costs nothing)
descends past the grasp pose with the gripper open and waits there forever.
DAgger puts exactly those states into the data, labeled by the expert:

* :func:`run_dagger_episode` runs one episode with the trained policy acting
  (or the expert, per step, with probability ``beta``) and the scripted expert
  *shadowing* it: the expert sees every observation, so its phase logic follows
  the learner's trajectory, and its clean action and primitive are recorded as
  the targets. If the learner's action stays far from the expert's (max
  absolute difference over the action dimensions above ``takeover_threshold``)
  for ``takeover_steps`` steps in a row, the expert takes over for the rest of
  the episode, so a stuck learner adds one short stuck stretch and then the
  expert's recovery, not thousands of identical steps.
* :func:`aggregate` appends such episodes to a dataset as training-only data:
  ``metadata["aggregation"]`` records how many leading episodes are the
  original demos, and :func:`trainers.core.data.make_splits` splits only those
  (the test split stays expert demos, so offline metrics stay comparable) and
  appends the rest to ``train``.

``pico-train dagger CHECKPOINT --episodes 50 --out data/husky_dagger1.npz``
collects and aggregates; retrain on the new file with the same split seed.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from pico_gym.datasets import DemoDataset, Episode, episode_seed
from pico_gym.datasets.collect import EpisodeRecorder
from pico_gym.datasets.format import OBS_KEYS
from pico_gym.progress import progress_bar
from trainers.core.checkpoint import TrainedModel
from trainers.core.policy import PicoPolicy, make_env

__all__ = ["aggregate", "base_episode_count", "collect_dagger", "run_dagger_episode"]


def run_dagger_episode(
    policy: PicoPolicy,
    env,
    expert,
    ep_seed: int,
    beta: float = 0.0,
    takeover_steps: int = 25,
    takeover_threshold: float = 0.5,
    stop_on_success: bool = True,
) -> tuple[Episode, dict[str, Any]]:
    """One on-policy episode labeled by ``expert``; returns it and ``{"takeover_step": int | None}``.

    ``Episode.actions`` and ``primitives`` are the expert's clean actions and
    labels at the visited states; ``executed_actions`` what was sent to the env;
    ``noise_level`` is NaN (no DART noise: the deviation is the learner's own).
    """
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    if takeover_steps < 1:
        raise ValueError(f"takeover_steps must be >= 1, got {takeover_steps}")
    rng = np.random.default_rng([int(ep_seed), 0xDA66])
    obs, _ = env.reset(seed=int(ep_seed))
    state, start = None, np.ones(1, dtype=bool)
    rec = EpisodeRecorder()
    far, takeover, t = 0, None, 0
    done = False
    while not done:
        clean, primitive = expert.act(obs)
        executed = clean
        if takeover is None:
            learner, state = policy.predict({k: np.asarray(v)[None] for k, v in obs.items()}, state, start)
            start = np.zeros(1, dtype=bool)
            far = far + 1 if np.abs(learner[0] - clean).max() > takeover_threshold else 0
            if far >= takeover_steps:
                takeover = t
            elif rng.random() >= beta:
                executed = learner[0]
        obs, done = rec.step(env, obs, clean, executed, primitive, stop_on_success)
        t += 1
    ep = rec.episode(obs, seed=ep_seed, noise_level=float("nan"))
    return ep, {"takeover_step": takeover}


def collect_dagger(
    trained: TrainedModel,
    episodes: int,
    seed: int = 1,
    mode: str | None = None,
    beta: float = 0.0,
    takeover_steps: int = 25,
    takeover_threshold: float = 0.5,
    progress: bool = True,
) -> tuple[list[Episode], dict[str, Any]]:
    """``episodes`` on-policy episodes of ``trained``'s env (reset seeds ``episode_seed(seed, i)``).

    Returns the episodes and a summary: learner successes (episodes that
    succeeded with no takeover), takeovers, steps.
    """
    import pico_gym

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    policy = PicoPolicy(trained, mode=mode)
    env = make_env(trained.env_id, trained.env_kwargs, stop_on_success=False)
    expert = pico_gym.make_expert(env)
    out: list[Episode] = []
    learner_successes = takeovers = 0
    bar = None
    if progress:
        bar = progress_bar(total=episodes, desc="dagger", unit="ep")
    try:
        for i in range(episodes):
            ep, info = run_dagger_episode(policy, env, expert, episode_seed(seed, i), beta, takeover_steps, takeover_threshold)
            out.append(ep)
            took = info["takeover_step"] is not None
            takeovers += took
            learner_successes += ep.success and not took
            if bar is not None:
                bar.set_postfix(learner_success=f"{learner_successes / (i + 1):.0%}", takeovers=takeovers, refresh=False)
                bar.update(1)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    summary = {
        "episodes": episodes,
        "seed": int(seed),
        "mode": policy.mode,
        "beta": float(beta),
        "takeover_steps": int(takeover_steps),
        "takeover_threshold": float(takeover_threshold),
        "learner_successes": int(learner_successes),
        "takeovers": int(takeovers),
        "steps": int(sum(e.length for e in out)),
    }
    return out, summary


def base_episode_count(dataset: DemoDataset) -> int:
    """How many leading episodes are the original demos (all of them if nothing was aggregated)."""
    return int(dataset.metadata.get("aggregation", {}).get("base_episodes", len(dataset)))


def aggregate(dataset: DemoDataset, episodes: list[Episode], info: dict[str, Any]) -> DemoDataset:
    """A new dataset: ``dataset`` plus ``episodes`` as training-only data (``info`` goes into the metadata)."""
    if not episodes:
        raise ValueError("nothing to aggregate: no episodes")
    ref = dataset.episodes[0]
    for ep in episodes:
        for k in OBS_KEYS:
            if ep.observations[k].shape[1:] != ref.observations[k].shape[1:]:
                raise ValueError(f"episode {k} has shape {ep.observations[k].shape[1:]}, the dataset's {ref.observations[k].shape[1:]}")
        if ep.actions.shape[1:] != ref.actions.shape[1:]:
            raise ValueError(f"episode actions have shape {ep.actions.shape[1:]}, the dataset's {ref.actions.shape[1:]}")
    meta = copy.deepcopy(dataset.metadata)
    agg = meta.setdefault("aggregation", {"base_episodes": len(dataset), "rounds": []})
    agg["rounds"].append(dict(info, first_episode=len(dataset), episodes=len(episodes)))
    all_eps = list(dataset.episodes) + list(episodes)
    splits = {k: np.asarray(v, dtype=np.int64) for k, v in dataset.splits.items()}
    splits["train"] = np.concatenate([splits.get("train", np.zeros(0, np.int64)), np.arange(len(dataset), len(all_eps))])
    return DemoDataset(episodes=all_eps, metadata=meta, splits=splits)

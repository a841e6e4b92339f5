"""Collect demonstration datasets from the scripted experts with DART noise.

DART (Laskey et al., 2017): the env *executes* ``clean + noise`` while the
dataset *records* the expert's clean action as the label (and also stores the
executed action). Noise is Gaussian, either isotropic with a per-episode level
drawn from a set (a fraction of the action range, like the original dial data's
``{0, 0.2, 0.3}``) or with a full covariance matrix (the iterative DART mode,
where ``trainers`` estimates the covariance from a learner's errors). A noise
sample is held for a random number of steps (``hold_steps``) before it is
redrawn, as in the original dial data.

Every attempt ``i`` of a collection gets its own seed derived from
``(seed, i)``; successful attempts are kept in attempt order, so the dataset is
the same whatever the number of worker processes.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np

import pico_gym  # registers the envs (also in spawned workers)
from pico_gym.datasets.format import OBS_KEYS, DemoDataset, Episode, split_indices
from pico_gym.pools import spawn_pool
from pico_gym.progress import progress_bar

__all__ = ["DartNoise", "CollectionError", "collect", "episode_seed", "run_episode", "replay_episode"]


class CollectionError(RuntimeError):
    """Collection could not produce the requested number of successful demos."""


@dataclasses.dataclass(frozen=True)
class DartNoise:
    """DART action noise, in normalized action units (actions live in ``[-1, 1]``).

    Attributes:
        levels: per-episode noise std as a fraction of the action range
            (``high - low = 2``); each episode draws one level uniformly from
            this set. ``(0.0,)`` means no noise.
        hold_steps: ``(lo, hi)``: a noise sample is kept for ``k ~ U{lo..hi}``
            control steps, then redrawn. ``(1, 1)`` is i.i.d. per-step noise.
        covariance: optional ``A x A`` covariance (normalized units). When
            given it replaces ``levels`` (iterative DART); the recorded noise
            level is then ``sqrt(trace / A) / 2``.
    """

    levels: tuple[float, ...] = (0.0,)
    hold_steps: tuple[int, int] = (1, 1)
    covariance: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self):
        if not self.levels or any((not np.isfinite(x)) or x < 0 for x in self.levels):
            raise ValueError(f"DART noise levels must be finite and >= 0, got {self.levels}")
        lo, hi = self.hold_steps
        if not (1 <= lo <= hi):
            raise ValueError(f"hold_steps must satisfy 1 <= lo <= hi, got {self.hold_steps}")
        if self.covariance is not None:
            c = np.asarray(self.covariance, dtype=np.float64)
            if (
                c.ndim != 2
                or c.shape[0] != c.shape[1]
                or not np.allclose(c, c.T)
                or np.linalg.eigvalsh(c).min() < -1e-9
            ):
                raise ValueError("DART covariance must be a symmetric positive semi-definite square matrix")

    def to_json(self) -> dict[str, Any]:
        return {"levels": list(self.levels), "hold_steps": list(self.hold_steps), "covariance": self.covariance}


def defaults_for(env_id: str) -> dict[str, Any]:
    """Default collection settings of an env id, from its task spec ([`pico_gym.task_spec`][pico_gym.task_spec], ``demos``):
    ``{"episodes": int, "noise": DartNoise, "splits": {name: fraction}}`` (a generic 100-demo, 80/20 setting for an
    env that declares none)."""
    d = pico_gym.task_spec(env_id).demos
    return {
        "episodes": d.episodes,
        "noise": DartNoise(levels=d.noise_levels, hold_steps=d.hold_steps),
        "splits": dict(d.splits),
    }


def episode_seed(seed: int, attempt: int) -> int:
    """The env-reset seed of attempt ``attempt`` of a collection seeded ``seed`` (32-bit)."""
    return int(np.random.SeedSequence([int(seed), int(attempt)]).generate_state(1, np.uint32)[0])


def _noise_rng(ep_seed: int) -> np.random.Generator:
    # a stream distinct from the env's own (gymnasium seeds PCG64 from the bare seed)
    return np.random.default_rng([ep_seed, 0xDA27])


def run_episode(env: gym.Env, ep_seed: int, noise: DartNoise, expert=None, stop_on_success: bool = True) -> Episode:
    """Roll the scripted expert out for one episode with DART noise.

    The episode ends when the env terminates or truncates, or (by default) at
    the first step with ``info["is_success"]``.
    """
    rng = _noise_rng(ep_seed)
    action_dim = env.action_space.shape[0]
    if noise.covariance is not None:
        cov = np.asarray(noise.covariance, dtype=np.float64)
        if cov.shape != (action_dim, action_dim):
            raise ValueError(
                f"DART covariance must be {action_dim}x{action_dim} for {env.spec.id if env.spec else env}"
            )
        w, v = np.linalg.eigh(cov)
        chol = v * np.sqrt(np.clip(w, 0.0, None))  # a square root of cov that tolerates singular matrices
        level = float(np.sqrt(np.trace(cov) / action_dim) / 2.0)
    else:
        level = float(noise.levels[rng.integers(len(noise.levels))])
        chol = np.eye(action_dim) * (level * 2.0)  # std = level x action range (2)
    expert = expert if expert is not None else pico_gym.make_expert(env)

    obs, info = env.reset(seed=ep_seed)
    rec = EpisodeRecorder()
    held = np.zeros(action_dim)
    hold_left = 0
    lo, hi = noise.hold_steps
    while True:
        clean, primitive = expert.act(obs)
        if hold_left == 0:
            held = chol @ rng.standard_normal(action_dim) if level > 0 else np.zeros(action_dim)
            hold_left = int(rng.integers(lo, hi + 1))
        hold_left -= 1
        executed = np.clip(clean + held, -1.0, 1.0).astype(np.float32)
        obs, done = rec.step(env, obs, clean, executed, primitive, stop_on_success)
        if done:
            return rec.episode(obs, seed=ep_seed, noise_level=level)


class EpisodeRecorder:
    """Accumulates one episode's steps: the observation before each action, the recorded (clean) and the
    executed action, the primitive label and the reward; ``episode`` packs them into an [`Episode`][pico_gym.datasets.format.Episode]."""

    def __init__(self) -> None:
        self.obs: dict[str, list] = {k: [] for k in OBS_KEYS}
        self.clean: list = []
        self.executed: list = []
        self.primitives: list = []
        self.rewards: list = []
        self.success = False

    def step(
        self, env: gym.Env, obs: dict, clean, executed, primitive: int, stop_on_success: bool = True
    ) -> tuple[dict, bool]:
        """Record ``obs`` and the actions, step ``env`` with ``executed``; returns ``(next obs, episode over)``."""
        for k in OBS_KEYS:
            self.obs[k].append(obs[k])
        self.clean.append(clean)
        self.executed.append(np.asarray(executed, dtype=np.float32))
        self.primitives.append(primitive)
        obs, reward, terminated, truncated, info = env.step(executed)
        self.rewards.append(reward)
        self.success = bool(info.get("is_success", False))
        return obs, bool(terminated or truncated or (stop_on_success and self.success))

    def episode(self, final_obs: dict, seed: int, noise_level: float) -> Episode:
        return Episode(
            observations={k: np.asarray(v, dtype=np.float64) for k, v in self.obs.items()},
            final_observation={k: np.asarray(final_obs[k], dtype=np.float64) for k in OBS_KEYS},
            actions=np.asarray(self.clean, dtype=np.float32),
            executed_actions=np.asarray(self.executed, dtype=np.float32),
            primitives=np.asarray(self.primitives, dtype=np.int64),
            rewards=np.asarray(self.rewards, dtype=np.float32),
            success=self.success,
            seed=int(seed),
            noise_level=float(noise_level),
        )


# ---------------------------------------------------------------- worker processes


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one, else ``os.cpu_count()``): the
    default number of collection workers and of ``pico-train experiment`` / ``demo`` jobs."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


_WORKER_ENV: dict[str, Any] = {}


def _worker_env(env_id: str, env_kwargs: dict) -> gym.Env:
    key = repr((env_id, sorted(env_kwargs.items())))
    if key not in _WORKER_ENV:
        _WORKER_ENV.clear()
        _WORKER_ENV[key] = gym.make(env_id, **env_kwargs)
    return _WORKER_ENV[key]


def _attempt(job: tuple[str, dict, int, DartNoise, bool]) -> Episode:
    env_id, env_kwargs, ep_seed, noise, stop_on_success = job
    return run_episode(_worker_env(env_id, env_kwargs), ep_seed, noise, stop_on_success=stop_on_success)


def _env_metadata(env_id: str, env_kwargs: dict) -> dict[str, Any]:
    """The dataset metadata read off one env: its id and options, primitives, observation layout, action size, control period."""
    probe = gym.make(env_id, **env_kwargs)
    base = probe.unwrapped
    try:
        return {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "pico_gym_version": pico_gym.__version__,
            "primitive_names": list(base.primitive_names),
            "obs_layout": [dataclasses.asdict(f) for f in base.obs_layout.fields],
            "action_size": int(probe.action_space.shape[0]),
            "control_dt": float(base.dt),
            "max_episode_steps": probe.spec.max_episode_steps if probe.spec else None,
        }
    finally:
        probe.close()


def _keep_demos(
    jobs: Iterator[tuple], episodes: int, workers: int, only_success: bool, bar
) -> tuple[list[Episode], int, int]:
    """Run the attempts ``jobs`` (in order, on ``workers`` processes) until ``episodes`` demos are kept or the attempts
    run out: ``(kept demos, attempts, failures)``. The demos kept do not depend on ``workers``: results come back
    in attempt order, and each attempt's episode depends only on its own seed.

    The pool ends gracefully once every attempt it was given has come back (the ones still running when the last
    demo needed arrives are waited for): ``Pool.terminate`` kills a worker that may be sending its episode, and the
    lock of the result pipe it held stays taken, so that terminate never returns. It is used only when the
    collection stops early (an error, Ctrl-C)."""
    kept: list[Episode] = []
    attempts = failures = steps = 0
    t0 = time.perf_counter()
    pool = spawn_pool(workers) if workers > 1 else None  # a Ctrl-C is this process's alone
    finished = False
    try:
        while len(kept) < episodes:
            # a batch sized for the demos still missing, in attempt order
            batch = list(itertools.islice(jobs, max(episodes - len(kept), workers * 2)))
            if not batch:
                break
            episodes_of_batch = pool.imap(_attempt, batch) if pool is not None else map(_attempt, batch)
            for ep in episodes_of_batch:
                attempts, steps, failures = attempts + 1, steps + ep.length, failures + (not ep.success)
                if (ep.success or not only_success) and len(kept) < episodes:
                    kept.append(ep)
                    if bar is not None:
                        bar.update(1)
                if bar is not None:
                    rate = steps / max(time.perf_counter() - t0, 1e-9)
                    bar.set_postfix(
                        success=f"{(attempts - failures) / attempts:.1%}", steps_per_s=f"{rate:.0f}", refresh=False
                    )
                if len(kept) >= episodes:
                    break
            if pool is not None:
                for _ in episodes_of_batch:  # the batch's attempts still running: let them come back (not counted)
                    pass
        finished = True
    finally:
        if pool is not None:
            if finished:
                pool.close()  # every attempt is back: the idle workers end on their own
            else:
                pool.terminate()
            pool.join()
    return kept, attempts, failures


def collect(
    env_id: str,
    episodes: int | None = None,
    seed: int = 0,
    noise: DartNoise | None = None,
    workers: int = 1,
    env_kwargs: dict | None = None,
    only_success: bool = True,
    splits: dict[str, float] | None = None,
    max_attempts: int | None = None,
    progress: bool = True,
    stop_on_success: bool = True,
) -> DemoDataset:
    """Collect ``episodes`` expert demonstrations of ``env_id``.

    Args:
        env_id: a registered pico_gym env id.
        episodes: number of demos to keep (default: the env's, [`defaults_for`][pico_gym.datasets.collect.defaults_for]).
        seed: collection seed; attempt ``i`` resets the env with ``episode_seed(seed, i)``.
        noise: DART noise (default: the env's default).
        workers: worker processes (the result does not depend on it; ``pico-train collect`` uses
        [`available_cores`][pico_gym.datasets.collect.available_cores]).
            More than one spawns processes, so a script that calls this needs an ``if __name__ == "__main__":`` guard.
        env_kwargs: keyword arguments for ``gym.make``.
        only_success: keep only successful demos (failures are counted in the metadata).
        splits: named split fractions, seeded by ``seed`` (default 80/20 or the env's default).
        max_attempts: give up after this many attempts (default ``2 * episodes + 20``).
        progress: show a progress bar.
    """
    pico_gym.env_class(env_id)  # ValueError listing the pico_gym envs (e.g. for CartPole-v1)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    d = defaults_for(env_id)
    episodes = d["episodes"] if episodes is None else int(episodes)
    noise = d["noise"] if noise is None else noise
    splits = d["splits"] if splits is None else splits
    env_kwargs = dict(env_kwargs or {})
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    max_attempts = 2 * episodes + 20 if max_attempts is None else int(max_attempts)
    meta = _env_metadata(env_id, env_kwargs)
    jobs = ((env_id, env_kwargs, episode_seed(seed, i), noise, stop_on_success) for i in range(max_attempts))
    bar = progress_bar(total=episodes, desc=f"collect {env_id}", unit="demo") if progress else None
    try:
        kept, attempts, failures = _keep_demos(jobs, episodes, workers, only_success, bar)
    finally:
        if bar is not None:
            bar.close()
    if len(kept) < episodes:
        raise CollectionError(
            f"{env_id}: only {len(kept)} successful demos after {attempts} attempts ({failures} failures); "
            "raise max_attempts or lower the noise"
        )
    meta["collection"] = {
        "seed": int(seed),
        "episodes": episodes,
        "noise": noise.to_json(),
        "only_success": bool(only_success),
        "stop_on_success": bool(stop_on_success),
        "attempts": attempts,
        "failures": failures,
        "split_fractions": dict(splits),
    }
    return DemoDataset(episodes=kept, metadata=meta, splits=split_indices(len(kept), splits, seed))


def replay_episode(dataset: DemoDataset, index: int) -> Episode:
    """Re-run episode ``index`` of a collected dataset from its seed and noise settings."""
    meta = dataset.metadata
    c = meta["collection"]
    n = c["noise"]
    ep = dataset.episodes[index]
    noise = DartNoise(
        levels=tuple(n["levels"]),
        hold_steps=tuple(n["hold_steps"]),
        covariance=None if n["covariance"] is None else tuple(tuple(r) for r in n["covariance"]),
    )
    env = gym.make(meta["env_id"], **meta["env_kwargs"])
    try:
        return run_episode(env, ep.seed, noise, stop_on_success=c.get("stop_on_success", True))
    finally:
        env.close()


def summarize(dataset: DemoDataset) -> str:
    """A human-readable summary (what ``pico-train dataset-info`` prints)."""
    lengths = np.array([e.length for e in dataset.episodes])
    prims = np.concatenate([e.primitives for e in dataset.episodes])
    names = dataset.primitive_names
    counts = np.bincount(prims[prims >= 0], minlength=len(names))
    c = dataset.metadata.get("collection", {})
    lines = [f"source:         {dataset.source}"] if dataset.source else []
    lines += [
        f"env:            {dataset.env_id} {dataset.metadata.get('env_kwargs', {})}",
        f"episodes:       {len(dataset)}",
        f"steps:          {int(lengths.sum())}",
        f"length:         mean {lengths.mean():.1f}, min {lengths.min()}, max {lengths.max()}",
        f"success rate:   {np.mean([e.success for e in dataset.episodes]):.1%} of kept demos; "
        f"collection: {c.get('attempts', '?')} attempts, {c.get('failures', '?')} failures",
        f"noise:          {c.get('noise', '?')}",
        "noise levels:   "
        + ", ".join(
            f"{lv:g}: {n}" for lv, n in zip(*np.unique([e.noise_level for e in dataset.episodes], return_counts=True))
        ),
        "steps per primitive:" if names else "steps per primitive: none (no ground-truth primitive labels)",
    ]
    lines += [
        f"  {i:2d} {name:<12s} {counts[i]:8d} ({counts[i] / max(counts.sum(), 1):.1%})" for i, name in enumerate(names)
    ]
    lines.append("splits:         " + ", ".join(f"{k}: {len(v)}" for k, v in sorted(dataset.splits.items())))
    agg = dataset.metadata.get("aggregation")
    if agg:
        lines.append(
            f"aggregated:     {len(dataset) - agg['base_episodes']} on-policy episodes after the {agg['base_episodes']} demos "
            f"(training data only; noise level nan), {len(agg['rounds'])} round(s)"
        )
    from pico_gym.datasets.format import FORMAT_VERSION

    version = dataset.metadata.get("format_version", FORMAT_VERSION)  # absent until the dataset is saved
    lines.append(f"format version: {version}, pico_gym {dataset.metadata.get('pico_gym_version', '?')}")
    if dataset.sha256:  # what a training run records and eval / dart / dagger check
        lines.append(f"sha256:         {dataset.sha256}")
    return "\n".join(lines)

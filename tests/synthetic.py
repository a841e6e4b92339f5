"""A tiny env-free two-primitive dataset for tests, benchmarks and quick experiments.

A point in the plane first moves to target ``g0`` (primitive ``to_first``),
then to target ``g1`` (primitive ``to_second``): ``a = speed * (g - p) / max(|g - p|, r)``
(constant speed, slowing down within ``r`` of the target),
``p <- p + step * executed_action``. The executed action carries DART-like
held Gaussian noise; the recorded action is the clean one. The observation
is ``[position, first target, second target, first target - position,
second target - position]`` (2 each); nothing in it says
which phase the point is in, so a labeler must use the history.
"""

from __future__ import annotations

import numpy as np

from pico_gym.datasets import DemoDataset, Episode, split_indices

__all__ = ["SYNTHETIC_ENV_ID", "two_primitive_dataset"]

SYNTHETIC_ENV_ID = "synthetic/TwoPrimitive-v0"
_LAYOUT = [
    {"name": "position", "size": 2, "unit": "m", "description": "point position"},
    {"name": "first_target", "size": 2, "unit": "m", "description": "target of primitive to_first"},
    {"name": "second_target", "size": 2, "unit": "m", "description": "target of primitive to_second"},
    {"name": "to_first", "size": 2, "unit": "m", "description": "first target - position"},
    {"name": "to_second", "size": 2, "unit": "m", "description": "second target - position"},
]


def _episode(
    rng: np.random.Generator,
    seed: int,
    noise: float,
    speed: float = 0.8,
    slow_radius: float = 0.2,
    step: float = 0.05,
    tol: float = 0.05,
    max_steps: int = 200,
) -> Episode:
    p = rng.uniform(-1, 1, 2)
    g = [rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)]
    phase = 0
    obs, acts, execs, prims = [], [], [], []
    held, hold = np.zeros(2), 0
    success = False
    for _ in range(max_steps):
        if phase == 0 and np.linalg.norm(g[0] - p) < tol:
            phase = 1
        if phase == 1 and np.linalg.norm(g[1] - p) < tol:
            success = True
            break
        d = g[phase] - p
        a = speed * d / max(np.linalg.norm(d), slow_radius)
        if hold == 0:
            held, hold = rng.normal(0, noise, 2), int(rng.integers(3, 8))
        hold -= 1
        e = np.clip(a + held, -1, 1)
        obs.append(np.concatenate([p, g[0], g[1], g[0] - p, g[1] - p]))
        acts.append(a)
        execs.append(e)
        prims.append(phase)
        p = p + step * e
    T = len(acts)
    goal = np.tile(g[1], (T, 1))
    final = np.concatenate([p, g[0], g[1], g[0] - p, g[1] - p])
    return Episode(
        observations={"observation": np.asarray(obs), "achieved_goal": np.asarray(obs)[:, :2], "desired_goal": goal},
        final_observation={"observation": final, "achieved_goal": p.copy(), "desired_goal": g[1].copy()},
        actions=np.asarray(acts, np.float32),
        executed_actions=np.asarray(execs, np.float32),
        primitives=np.asarray(prims, np.int64),
        rewards=np.zeros(T, np.float32),
        success=success,
        seed=seed,
        noise_level=noise,
    )


def two_primitive_dataset(episodes: int = 60, seed: int = 0, noise: float = 0.2) -> DemoDataset:
    """``episodes`` successful demos of the two-target task, split 80/20 (seeded)."""
    rng = np.random.default_rng(seed)
    eps: list[Episode] = []
    attempt = 0
    while len(eps) < episodes:
        ep = _episode(rng, attempt, noise)
        attempt += 1
        if ep.success and ep.length >= 4 and len(set(ep.primitives.tolist())) == 2:
            eps.append(ep)
    meta = {
        "env_id": SYNTHETIC_ENV_ID,
        "env_kwargs": {},
        "primitive_names": ["to_first", "to_second"],
        "obs_layout": _LAYOUT,
        "action_size": 2,
        "control_dt": 0.05,
        "collection": {"seed": seed, "episodes": episodes, "split_fractions": {"train": 0.8, "test": 0.2}},
        "format_version": 1,
    }
    return DemoDataset(episodes=eps, metadata=meta, splits=split_indices(len(eps), {"train": 0.8, "test": 0.2}, seed))

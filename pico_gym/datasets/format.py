"""The on-disk demonstration dataset format (see ``docs/dataset.md``).

A dataset is one ``.npz`` file (a deflated zip of ``.npy`` arrays) that ``numpy.load``
opens with ``allow_pickle=False``. Episodes are stored concatenated along time
with an offsets array; metadata is one JSON string. Files are written
atomically (temporary file + ``os.replace``) with fixed zip timestamps, so the
same data always gives the same bytes.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_NAME = "pico_gym.demos"
FORMAT_VERSION = 1
OBS_KEYS = ("observation", "achieved_goal", "desired_goal")

__all__ = [
    "DatasetError",
    "DemoDataset",
    "Episode",
    "FORMAT_VERSION",
    "load",
    "save",
    "split_indices",
]


class DatasetError(ValueError):
    """A file is not a readable pico_gym dataset (message names the file and the problem)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration of ``T`` control steps.

    Attributes:
        observations: ``{key: (T, d) float64}`` for ``observation``,
            ``achieved_goal`` and ``desired_goal``: the observation *before*
            each action.
        final_observation: ``{key: (d,) float64}``, the observation after the last action.
        actions: ``(T, A) float32`` clean expert actions in ``[-1, 1]`` (the imitation target).
        executed_actions: ``(T, A) float32`` actions sent to the env (clean + DART noise, clipped).
        primitives: ``(T,) int64`` ground-truth primitive label of each step.
        rewards: ``(T,) float32`` env rewards.
        success: whether the episode ended with ``info["is_success"]``.
        seed: the ``env.reset`` seed; with the collection settings it replays the episode exactly.
        noise_level: DART noise std of this episode, as a fraction of the action range.
    """

    observations: dict[str, np.ndarray]
    final_observation: dict[str, np.ndarray]
    actions: np.ndarray
    executed_actions: np.ndarray
    primitives: np.ndarray
    rewards: np.ndarray
    success: bool
    seed: int
    noise_level: float

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    def __len__(self) -> int:
        return self.length


@dataclasses.dataclass(eq=False)
class DemoDataset:
    """Episodes plus metadata and named splits (lists of episode indices)."""

    episodes: list[Episode]
    metadata: dict[str, Any]
    splits: dict[str, np.ndarray]

    @property
    def env_id(self) -> str:
        return self.metadata["env_id"]

    @property
    def primitive_names(self) -> list[str]:
        return list(self.metadata["primitive_names"])

    @property
    def obs_fields(self) -> list[dict[str, Any]]:
        """The env's observation layout: ``[{"name", "size", "unit", "description"}, ...]``."""
        return list(self.metadata["obs_layout"])

    def obs_slice(self, name: str) -> slice:
        """Slice of ``observations["observation"]`` holding the named field."""
        start = 0
        for f in self.metadata["obs_layout"]:
            if f["name"] == name:
                return slice(start, start + int(f["size"]))
            start += int(f["size"])
        raise KeyError(f"unknown observation field {name!r}; fields are {[f['name'] for f in self.obs_fields]}")

    def split(self, name: str) -> list[Episode]:
        """The episodes of split ``name`` (e.g. ``"train"``, ``"test"``)."""
        if name not in self.splits:
            raise KeyError(f"dataset has no split {name!r}; splits are {sorted(self.splits)}")
        return [self.episodes[i] for i in self.splits[name]]

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_steps(self) -> int:
        return int(sum(e.length for e in self.episodes))


def split_indices(n: int, fractions: dict[str, float], seed: int) -> dict[str, np.ndarray]:
    """Seeded random partition of ``range(n)`` by fractions (e.g. ``{"train": .8, "test": .2}``).

    Sizes are rounded so they sum to ``n``; each index list is sorted.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    total = sum(fractions.values())
    if not fractions or any(f < 0 for f in fractions.values()) or not np.isclose(total, 1.0):
        raise ValueError(f"split fractions must be non-negative and sum to 1, got {fractions}")
    perm = np.random.default_rng(seed).permutation(n)
    out: dict[str, np.ndarray] = {}
    start = 0
    names = list(fractions)
    for i, name in enumerate(names):
        size = n - start if i == len(names) - 1 else int(round(fractions[name] * n))
        out[name] = np.sort(perm[start : start + size]).astype(np.int64)
        start += size
    return out


# ---------------------------------------------------------------- writing


def _write_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a deflated npz with fixed timestamps, atomically.

    (The goal vectors are mostly one-hot and compress >20x; deflate level 1 keeps saving fast.)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
                for key, value in arrays.items():
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, np.asarray(value), allow_pickle=False)
                    info = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                    info.external_attr = 0o644 << 16
                    zf.writestr(info, buf.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; datasets are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save(dataset: DemoDataset, path: str | os.PathLike) -> Path:
    """Write ``dataset`` to ``path`` (``.npz``) atomically; returns the path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"dataset path must end in .npz, got {str(path)!r}")
    eps = dataset.episodes
    if not eps:
        raise ValueError("refusing to save a dataset with no episodes")
    lengths = np.array([e.length for e in eps], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    meta = {**dataset.metadata, "format": FORMAT_NAME, "format_version": FORMAT_VERSION}
    arrays: dict[str, np.ndarray] = {
        "metadata": np.array(json.dumps(meta, sort_keys=True)),
        "episode_offsets": offsets,
        "actions": np.concatenate([e.actions for e in eps]).astype(np.float32),
        "executed_actions": np.concatenate([e.executed_actions for e in eps]).astype(np.float32),
        "primitives": np.concatenate([e.primitives for e in eps]).astype(np.int64),
        "rewards": np.concatenate([e.rewards for e in eps]).astype(np.float32),
        "success": np.array([e.success for e in eps], dtype=bool),
        "seed": np.array([e.seed for e in eps], dtype=np.int64),
        "noise_level": np.array([e.noise_level for e in eps], dtype=np.float64),
    }
    for key in OBS_KEYS:
        arrays[f"obs.{key}"] = np.concatenate([e.observations[key] for e in eps]).astype(np.float64)
        arrays[f"final_obs.{key}"] = np.stack([e.final_observation[key] for e in eps]).astype(np.float64)
    for name, idx in sorted(dataset.splits.items()):
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(eps)):
            raise ValueError(f"split {name!r} has indices outside 0..{len(eps) - 1}")
        arrays[f"split.{name}"] = idx
    _write_npz_deterministic(path, arrays)
    return path


# ---------------------------------------------------------------- reading

_REQUIRED = ("metadata", "episode_offsets", "actions", "executed_actions", "primitives", "rewards", "success", "seed", "noise_level")


def load(path: str | os.PathLike) -> DemoDataset:
    """Load a dataset written by :func:`save`.

    Raises:
        FileNotFoundError: no such file.
        DatasetError: the file is truncated or corrupted, not a pico_gym
            dataset, or of an unsupported format version (the message names
            the file and the problem).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset file not found: {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "metadata" not in files:
                raise DatasetError(f"{path}: not a pico_gym dataset (no 'metadata' entry)")
            meta = json.loads(str(z["metadata"][()]))
            if meta.get("format") != FORMAT_NAME:
                raise DatasetError(f"{path}: not a pico_gym dataset (format {meta.get('format')!r})")
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                raise DatasetError(
                    f"{path}: unsupported dataset format version {version!r} "
                    f"(this pico_gym reads version {FORMAT_VERSION})"
                )
            missing = [k for k in _REQUIRED if k not in files] + [
                f"{p}.{k}" for p in ("obs", "final_obs") for k in OBS_KEYS if f"{p}.{k}" not in files
            ]
            if missing:
                raise DatasetError(f"{path}: dataset is missing entries {missing}")
            arrays = {k: z[k] for k in files if k != "metadata"}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: truncated or corrupted dataset file ({type(exc).__name__}: {exc})") from exc
    return _from_arrays(path, meta, arrays)


def _from_arrays(path: Path, meta: dict, a: dict[str, np.ndarray]) -> DemoDataset:
    offsets = a["episode_offsets"]
    n = offsets.size - 1
    total = int(offsets[-1]) if n >= 0 else -1
    per_step = ["actions", "executed_actions", "primitives", "rewards"] + [f"obs.{k}" for k in OBS_KEYS]
    per_episode = ["success", "seed", "noise_level"] + [f"final_obs.{k}" for k in OBS_KEYS]
    if n < 1 or np.any(np.diff(offsets) <= 0) or offsets[0] != 0:
        raise DatasetError(f"{path}: corrupted episode offsets")
    for k in per_step:
        if a[k].shape[0] != total:
            raise DatasetError(f"{path}: entry {k!r} has {a[k].shape[0]} steps, offsets say {total}")
    for k in per_episode:
        if a[k].shape[0] != n:
            raise DatasetError(f"{path}: entry {k!r} has {a[k].shape[0]} episodes, offsets say {n}")
    episodes = []
    for i in range(n):
        s = slice(int(offsets[i]), int(offsets[i + 1]))
        episodes.append(
            Episode(
                observations={k: a[f"obs.{k}"][s] for k in OBS_KEYS},
                final_observation={k: a[f"final_obs.{k}"][i] for k in OBS_KEYS},
                actions=a["actions"][s],
                executed_actions=a["executed_actions"][s],
                primitives=a["primitives"][s],
                rewards=a["rewards"][s],
                success=bool(a["success"][i]),
                seed=int(a["seed"][i]),
                noise_level=float(a["noise_level"][i]),
            )
        )
    splits = {k[len("split.") :]: a[k] for k in a if k.startswith("split.")}
    for name, idx in splits.items():
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise DatasetError(f"{path}: split {name!r} refers to episodes outside 0..{n - 1}")
    return DemoDataset(episodes=episodes, metadata=meta, splits=splits)


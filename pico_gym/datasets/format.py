"""The on-disk demonstration dataset format (see ``docs/dataset.md``).

A dataset is one ``.npz`` file (a deflated zip of ``.npy`` arrays) that ``numpy.load``
opens with ``allow_pickle=False``. Episodes are stored concatenated along time
with an offsets array; metadata is one JSON string. Files are written
atomically ([`pico_gym.files.atomic_write`][pico_gym.files.atomic_write]: temporary file + rename; a killed
writer's leftover temporary is removed by the next write) with fixed zip timestamps,
so the same data always gives the same bytes.

Loading refuses what would train silently on garbage: a non-finite observation or
action (the error names the field, episode and step) and action or observation
widths that do not match the metadata or the registered env's spaces. A loaded
dataset carries the sha256 of its file (``DemoDataset.sha256``), which a training
run records and ``pico-train eval`` / ``dart`` / ``dagger`` check.

A dataset without ground-truth primitive labels (a Minari dataset recorded by
another tool, see [`pico_gym.datasets.minari_import`][pico_gym.datasets.minari_import]) has
``metadata["primitive_names"] == []`` and every label `UNLABELED` (-1);
the loader refuses a file that mixes the two.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import pico_gym
from pico_gym.files import atomic_write, sha256_file

FORMAT_NAME = "pico_gym.demos"
FORMAT_VERSION = 1
OBS_KEYS = ("observation", "achieved_goal", "desired_goal")
#: the label of every step of a dataset without ground-truth primitive labels
UNLABELED = -1

__all__ = [
    "estimate_dataset_bytes",
    "from_arrays",
    "DatasetError",
    "DemoDataset",
    "Episode",
    "FORMAT_VERSION",
    "UNLABELED",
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
        primitives: ``(T,) int64`` ground-truth primitive label of each step
            (`UNLABELED` = -1 everywhere in a dataset without labels).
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
    """Episodes plus metadata and named splits (lists of episode indices).

    ``sha256`` is the hash of the file the dataset was loaded from or last saved to
    (``None`` for a dataset built in memory): what a training run records. For a
    Minari dataset it is the digest of its files (`pico_gym.datasets.minari_import.minari_digest`).
    ``source`` names where it was loaded from: the ``.npz`` path or ``minari:<dataset id>``.
    """

    episodes: list[Episode]
    metadata: dict[str, Any]
    splits: dict[str, np.ndarray]
    sha256: str | None = None
    source: str | None = None

    @property
    def env_id(self) -> str:
        return self.metadata["env_id"]

    @property
    def primitive_names(self) -> list[str]:
        return list(self.metadata["primitive_names"])

    @property
    def labeled(self) -> bool:
        """Whether the steps carry ground-truth primitive labels (``primitive_names`` non-empty)."""
        return bool(self.metadata["primitive_names"])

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


def estimate_dataset_bytes(env_id: str, episodes: int) -> int:
    """An upper bound on the size of ``episodes`` demos of ``env_id`` on disk: every demo as long as the env's
    time limit, every stored array uncompressed float64 (observation, both goals, clean and executed
    actions, reward, label, final observation). Used to check the free space before a collection."""
    cls = pico_gym.env_class(env_id)
    steps = int(gym.registry[env_id].max_episode_steps or 1000)
    per_step = cls.obs_layout.size + 2 * cls.goal_size + 2 * cls.action_size + 2
    return int(episodes) * (steps + 1) * per_step * 8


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


def _write_npz_deterministic(path: Path, arrays: dict[str, np.ndarray], overwrite: bool = True) -> str:
    """Write ``arrays`` as a deflated npz with fixed timestamps, atomically; returns the file's sha256.

    (The goal vectors are mostly one-hot and compress >20x; deflate level 1 keeps saving fast.)
    """
    digest = hashlib.sha256()

    def write(fh) -> None:
        with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
            for key, value in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asarray(value), allow_pickle=False)
                info = zipfile.ZipInfo(key + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
        fh.seek(0)  # hash what was written, before it is renamed into place
        while block := fh.read(1 << 20):
            digest.update(block)

    atomic_write(path, write, overwrite=overwrite, mode=0o666)  # datasets are ordinary files (not 0600)
    return digest.hexdigest()


def save(dataset: DemoDataset, path: str | os.PathLike, overwrite: bool = True) -> Path:
    """Write ``dataset`` to ``path`` (``.npz``) atomically; returns the path.

    With ``overwrite=False`` an existing file is never replaced (``FileExistsError``, also when the
    file appears while this one is written). Sets ``dataset.sha256`` to the written file's hash.
    """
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
    dataset.sha256 = _write_npz_deterministic(path, arrays, overwrite=overwrite)
    return path


# ---------------------------------------------------------------- reading

_REQUIRED = (
    "metadata",
    "episode_offsets",
    "actions",
    "executed_actions",
    "primitives",
    "rewards",
    "success",
    "seed",
    "noise_level",
)


def load(path: str | os.PathLike) -> DemoDataset:
    """Load a dataset written by [`save`][pico_gym.datasets.format.save].

    Raises:
        FileNotFoundError: no such file.
        DatasetError: the file is truncated or corrupted, not a pico_gym
            dataset, of an unsupported format version, holds a non-finite
            observation or action, or arrays whose widths do not match its
            metadata or its env (the message names the file and the problem).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset file not found: {str(path)!r}")
    sha256 = sha256_file(path)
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
    dataset = from_arrays(path, meta, arrays)
    dataset.sha256 = sha256
    dataset.source = str(path)
    return dataset


#: the float arrays a dataset must hold finite values in (DAgger's noise level is NaN by design)
_FINITE = ("actions", "executed_actions") + tuple(f"{p}.{k}" for p in ("obs", "final_obs") for k in OBS_KEYS)


def _describe_entry(key: str, column: int, meta: dict) -> str:
    """``observations['observation'] field 'joint_pos' [2]`` for a column of a stored entry."""
    kind, _, obs_key = key.partition(".")
    if not obs_key:
        return f"{key}[{column}]"
    label = f"{'observations' if kind == 'obs' else 'final_observation'}[{obs_key!r}]"
    if obs_key == "observation":
        start = 0
        for f in meta.get("obs_layout", []):
            if start <= column < start + int(f["size"]):
                return f"{label} field {f['name']!r} [{column - start}]"
            start += int(f["size"])
    return f"{label}[{column}]"


def _check_finite(path: Path, meta: dict, a: dict[str, np.ndarray], offsets: np.ndarray) -> None:
    for key in _FINITE:
        x = a[key]
        if not np.issubdtype(x.dtype, np.floating):
            raise DatasetError(f"{path}: entry {key!r} has dtype {x.dtype}, expected floats")
        finite = np.isfinite(x)
        if finite.all():
            continue
        first = tuple(np.argwhere(~finite)[0])
        row, column = int(first[0]), int(first[1]) if len(first) > 1 else 0
        where = _describe_entry(key, column, meta)
        if key.startswith("final_obs."):
            at = f"episode {row} (its final observation)"
        else:
            ep = int(np.searchsorted(offsets, row, side="right") - 1)
            at = f"episode {ep}, step {row - int(offsets[ep])}"
        raise DatasetError(
            f"{path}: non-finite value {x[first]} in {where} at {at}; "
            f"{int((~finite).sum())} non-finite value(s) in {key!r}; re-collect or repair the dataset"
        )


def _check_widths(path: Path, meta: dict, a: dict[str, np.ndarray]) -> None:
    """Action and observation widths agree with each other, the metadata and the registered env."""
    for key in ("actions", "executed_actions", *(f"obs.{k}" for k in OBS_KEYS)):
        if a[key].ndim != 2:
            raise DatasetError(f"{path}: entry {key!r} has shape {a[key].shape}, expected (steps, width)")
    width = a["actions"].shape[1]
    if a["executed_actions"].shape[1] != width:
        raise DatasetError(f"{path}: executed_actions have {a['executed_actions'].shape[1]} dims, actions {width}")
    if "action_size" in meta and int(meta["action_size"]) != width:
        raise DatasetError(f"{path}: actions have {width} dims, the metadata's action_size is {meta['action_size']}")
    obs_width = a["obs.observation"].shape[1]
    if "obs_layout" in meta and sum(int(f["size"]) for f in meta["obs_layout"]) != obs_width:
        raise DatasetError(
            f"{path}: observations have {obs_width} values, the metadata's obs_layout {sum(int(f['size']) for f in meta['obs_layout'])}"
        )
    env_id = meta.get("env_id")
    if env_id is not None and pico_gym.is_pico_env(env_id):
        cls = pico_gym.env_class(env_id)
        if width != cls.action_size:
            raise DatasetError(f"{path}: actions have {width} dims, but {env_id}'s action space has {cls.action_size}")
        if obs_width != cls.obs_layout.size:
            raise DatasetError(
                f"{path}: observations have {obs_width} values, but {env_id}'s observation has {cls.obs_layout.size}"
            )


def from_arrays(path: Path | str, meta: dict, a: dict[str, np.ndarray]) -> DemoDataset:
    """The entries of a dataset file (docs/dataset.md: ``episode_offsets``, ``actions``, ``obs.observation``...) as a
    checked [`DemoDataset`][pico_gym.datasets.format.DemoDataset] ([`load`][pico_gym.datasets.format.load] and
    [`pico_gym.datasets.minari_import.load_minari`][pico_gym.datasets.minari_import.load_minari] share it);
    ``path`` names the source in the errors."""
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
    _check_widths(path, meta, a)
    _check_finite(path, meta, a, offsets)
    if not meta.get("primitive_names", True) and np.any(a["primitives"] != UNLABELED):
        raise DatasetError(
            f"{path}: the metadata names no primitives (an unlabeled dataset) but 'primitives' holds labels other than {UNLABELED}"
        )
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

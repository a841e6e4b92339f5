"""Read a Minari dataset (Farama's offline-dataset standard) as a [`DemoDataset`][pico_gym.datasets.format.DemoDataset].

Needs the optional extra ``pip install "pico_gym[minari]"`` (minari + h5py). A dataset is
named by its id and read from a local Minari root: ``root``, else ``$MINARI_DATASETS_PATH``,
else ``~/.minari/datasets`` (as [`export_minari`][pico_gym.datasets.minari_export.export_minari]
writes it); nothing is downloaded and the root is never created.

Two kinds of dataset:

* **Written by our exporter** (the Minari metadata key ``pico_gym``): it comes back as the
  ``.npz`` file held it: observations, clean actions, the executed actions, labels and noise
  level from the episodes' ``infos``, the metadata, splits, success and seeds from that key.
  If the ``primitive`` infos were removed, it comes back unlabeled (below).
* **Any other Minari dataset**: observations and ``actions`` from Minari's standard fields;
  ``infos["primitive"]`` / ``infos["executed_action"]`` / ``infos["noise_level"]`` are read
  when present (the executed actions are the actions and the noise level 0 otherwise);
  success is ``infos["is_success"]`` at the episode's last step (without it False, or for a
  pico_gym env's dataset the last termination, as exports older than the ``pico_gym`` key mark it); the seed
  is the reset seed Minari recorded (-1 without one); the split is a seeded (0) 80/20
  train/test split of the episodes.

Observations: Minari stores ``T + 1`` per episode; the first ``T`` are the observations
before each action and the last one the final observation. A foreign observation is
flattened into ``observations["observation"]`` (the goal entries are empty, width 0) in
this fixed order ([`flatten_observation`][pico_gym.datasets.minari_import.flatten_observation]):

1. a dict: the keys ``observation``, ``achieved_goal``, ``desired_goal`` first (those present,
   in that order), then the other keys sorted; the same rule inside nested dicts, depth
   first; a tuple: its entries in order;
2. each leaf array flattened row-major per step.

``metadata["obs_layout"]`` has one field per leaf, named by its key path joined with ``/``
(``observation`` for a plain Box observation), so feature sets and error messages name
them. A dataset recorded on a pico_gym env (a dict of exactly our three keys) keeps the
three keys and the env's own layout, as collected data has them.

Labels: a dataset without ``infos["primitive"]`` is **unlabeled**: ``primitive_names == []``
and every label -1 (`UNLABELED`); methods that need labels
refuse it, PICO trains on reconstruction alone.

Digest (``DemoDataset.sha256``, recorded by training runs and checked by ``eval``):
`minari_digest`, the sha256 over the files of ``<root>/<id>/data/`` in sorted order
of their relative paths, each as its relative path, a NUL byte, its size in bytes, a NUL
byte and its bytes (hidden files skipped).

Safety: reading a dataset never imports or calls anything the dataset's files name. Minari
rebuilds a space the metadata lacks by making the recorded env (``gym.make`` of the file's own
``entry_point`` and ``kwargs``: any code). So before Minari reads it, ``metadata.json`` must hold
both ``observation_space`` and ``action_space``, and both are parsed by [`parse_space`][pico_gym.datasets.minari_import.parse_space] (this
module's own reader of Minari's space JSON: Box, Discrete, MultiDiscrete, MultiBinary, Dict,
Tuple and Text, numeric dtypes only); the storage format must be one of Minari's
(``hdf5``, ``arrow``, ``parquet``). The recorded env spec is read as text (its id and kwargs go
into the metadata); no env is made from it. The episodes are read with h5py / pyarrow, no pickle.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

import pico_gym
from pico_gym.datasets.format import OBS_KEYS, UNLABELED, DatasetError, DemoDataset, from_arrays, split_indices
from pico_gym.datasets.minari_export import (
    MINARI_METADATA_FORMAT,
    MINARI_METADATA_KEY,
    minari_dataset_path,
    require_minari,
)

__all__ = ["FOREIGN_SPLIT", "flatten_observation", "load_minari", "minari_digest", "parse_space"]

#: the split fractions and seed of a Minari dataset that stores none
FOREIGN_SPLIT = ({"train": 0.8, "test": 0.2}, 0)
_DIGEST_TAG = b"pico_gym minari digest v1\0"
#: Minari's storage formats (``metadata["data_format"]``)
STORAGE_FORMATS = ("hdf5", "arrow", "parquet")
#: how deep Dict / Tuple spaces may nest in a dataset's metadata
MAX_SPACE_DEPTH = 16


def minari_digest(data_folder: str | os.PathLike) -> str:
    """Hex sha256 of a Minari dataset's ``data/`` folder: each file in sorted relative-path order as
    ``relative path NUL size NUL bytes`` (hidden files skipped)."""
    folder = Path(data_folder)
    h = hashlib.sha256(_DIGEST_TAG)
    files = sorted(
        (
            p
            for p in folder.rglob("*")
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(folder).parts)
        ),
        key=lambda p: p.relative_to(folder).as_posix(),
    )
    for f in files:
        h.update(f"{f.relative_to(folder).as_posix()}\0{f.stat().st_size}\0".encode())
        with open(f, "rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def _ordered_keys(d: dict) -> list:
    """``observation``, ``achieved_goal``, ``desired_goal`` (those present), then the other keys sorted."""
    return [k for k in OBS_KEYS if k in d] + sorted((k for k in d if k not in OBS_KEYS), key=str)


def flatten_observation(obs: Any, path: str = "") -> list[tuple[str, np.ndarray]]:
    """The leaves of a (nested dict / tuple of) ``(N, ...)`` observation arrays in the documented order, as
    ``[(key path, (N, d) array), ...]``; a plain array is the one leaf ``observation``."""
    if isinstance(obs, dict):
        return [
            leaf for k in _ordered_keys(obs) for leaf in flatten_observation(obs[k], f"{path}/{k}" if path else str(k))
        ]
    if isinstance(obs, (tuple, list)) and not isinstance(obs, np.ndarray):
        return [leaf for i, x in enumerate(obs) for leaf in flatten_observation(x, f"{path}/{i}" if path else str(i))]
    x = np.asarray(obs)
    return [(path or "observation", x.reshape(x.shape[0], -1) if x.ndim else x.reshape(1, 1))]


def load_minari(dataset_id: str, root: str | os.PathLike | None = None) -> DemoDataset:
    """Load the local Minari dataset ``dataset_id`` as a [`DemoDataset`][pico_gym.datasets.format.DemoDataset] (see the module docstring).

    Raises:
        FileNotFoundError: the Minari root or the dataset is not there (the message lists the local ids).
        DatasetError: the dataset cannot be read, has no (or empty, or discrete) actions, non-finite
            values, inconsistent episodes or labels (the message names the dataset id and the problem).
        ImportError: the extra ``pico_gym[minari]`` is not installed.
    """
    require_minari("Reading a Minari dataset")
    from minari import MinariDataset
    from minari.dataset.minari_dataset import parse_dataset_id

    name = f"Minari dataset {dataset_id!r}"
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # 'nope' (no -vN) is a TypeError inside Minari
        raise DatasetError(
            f"{name}: not a Minari dataset id; give one like 'pico_gym/dial/expert-v0' ((namespace/)name-vN)"
        ) from None
    base = minari_dataset_path("", root)
    if not base.is_dir():
        src = (
            "--minari-root"
            if root is not None
            else ("$MINARI_DATASETS_PATH" if os.environ.get("MINARI_DATASETS_PATH") else "the default Minari root")
        )
        raise FileNotFoundError(
            f"{name}: the Minari root {str(base)!r} ({src}) does not exist; pass --minari-root DIR or set MINARI_DATASETS_PATH"
        )
    data = (minari_dataset_path(dataset_id, root) / "data").absolute()
    if (data / "metadata.json").exists() and not (data / "metadata.json").is_file():
        raise DatasetError(
            f"{name}: {str(data / 'metadata.json')!r} is not a file (a folder?); a Minari dataset's metadata is a JSON file"
        )
    if not (data / "metadata.json").is_file():
        local = _local_ids(base)
        raise FileNotFoundError(
            f"{name} not found in the Minari root {str(base)!r}; local datasets there: {local or 'none'}"
        )
    digest = minari_digest(data)
    raw = _read_json(name, data / "metadata.json")
    _check_metadata(name, raw)  # before Minari reads it: nothing the file names is ever made or imported
    _check_stored_fields(name, data, raw)
    try:
        md = MinariDataset(data)
        episodes = list(md.iterate_episodes())
        seeds = [m.get("seed") for m in md.storage.get_episode_metadata(md.episode_indices)]
        env_spec = md.spec.env_spec
    except DatasetError:
        raise
    except Exception as exc:  # Minari / h5py raise assertions, KeyErrors, ValueErrors, OSErrors...
        raise DatasetError(f"{name} ({data}): cannot be read ({type(exc).__name__}: {exc})") from exc
    if not episodes:
        raise DatasetError(f"{name}: holds no episodes")
    stored = raw.get(MINARI_METADATA_KEY)
    if stored is not None:
        meta, arrays = _ours(name, stored, episodes)
    else:
        meta, arrays = _foreign(name, dataset_id, episodes, seeds, env_spec)
    dataset = from_arrays(f"minari:{dataset_id}", meta, arrays)
    dataset.sha256 = digest
    dataset.source = f"minari:{dataset_id}"
    return dataset


def _local_ids(base: Path) -> list[str]:
    """The dataset ids under a Minari root (folders holding ``data/metadata.json``)."""
    return sorted(p.parent.parent.relative_to(base).as_posix() for p in base.rglob("data/metadata.json"))


def _read_json(name: str, path: Path) -> dict:
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{name}: unreadable metadata {str(path)!r} ({type(exc).__name__}: {exc})") from None
    if not isinstance(out, dict):
        raise DatasetError(f"{name}: {str(path)!r} does not hold a JSON object")
    return out


def _check_metadata(name: str, raw: dict) -> None:
    """Both spaces recorded and parsed by [`parse_space`][pico_gym.datasets.minari_import.parse_space], a known storage
    format, env specs as JSON text: then
    Minari reads the spaces from the file and never makes the recorded env (which would run the code it names)."""
    for key in ("action_space", "observation_space"):
        if key not in raw:
            what = " (no actions); pico_gym trains on observations and actions" if key == "action_space" else ""
            raise DatasetError(
                f"{name}: its metadata.json records no {key}{what}; pico_gym reads only datasets that record both spaces "
                "(Minari would rebuild a missing one by making the recorded env, which runs code the file names)"
            )
        if not isinstance(raw[key], str):
            raise DatasetError(
                f"{name}: its metadata.json's {key} is not a serialized space (a JSON string), got {type(raw[key]).__name__}"
            )
        try:
            parse_space(raw[key])
        except ValueError as exc:
            raise DatasetError(f"{name}: its metadata.json's {key} is not a space pico_gym reads: {exc}") from None
    if raw.get("data_format") not in STORAGE_FORMATS:
        raise DatasetError(
            f"{name}: its metadata.json's data_format {raw.get('data_format')!r} is not one of Minari's {list(STORAGE_FORMATS)}"
        )
    for key in ("env_spec", "eval_env_spec"):
        spec = raw.get(key)
        if spec is None:
            continue
        try:
            ok = isinstance(spec, str) and isinstance(json.loads(spec), dict)
        except ValueError:
            ok = False
        if not ok:
            raise DatasetError(f"{name}: its metadata.json's {key} is not an env spec in JSON")


def parse_space(text: str | dict, depth: int = 0):
    """A Gymnasium space from Minari's space JSON; see [`_parse_space`][pico_gym.datasets.minari_import._parse_space]."""
    try:
        return _parse_space(text, depth)
    except (
        TypeError,
        AssertionError,
        OverflowError,
    ) as exc:  # what Gymnasium's constructors raise for values that do not fit
        raise ValueError(f"{type(exc).__name__}: {exc}") from None


class _SpaceFields:
    """The fields of one space's JSON object (``kind`` = its type), each read with a check of its JSON type."""

    def __init__(self, d: dict):
        self.d, self.kind = d, d["type"]

    def __contains__(self, key: str) -> bool:
        return key in self.d

    def field(self, key: str, types: tuple, default: Any = ...) -> Any:
        if key not in self.d:
            if default is ...:
                raise ValueError(f"a {self.kind} space needs {key!r}")
            return default
        v = self.d[key]
        if not isinstance(v, types) or isinstance(v, bool) and bool not in types:
            raise ValueError(
                f"{self.kind} {key!r} must be {' or '.join(t.__name__ for t in types)}, got {type(v).__name__}"
            )
        return v

    def dtype(self, default: str) -> np.dtype:
        text = self.field("dtype", (str,), default)
        try:
            dt = np.dtype(text)
        except TypeError:
            raise ValueError(f"{self.kind} dtype {text!r} is not a numpy dtype") from None
        if dt.kind not in "biuf":
            raise ValueError(f"{self.kind} dtype {text!r} is not numeric")
        return dt

    def ints(self, key: str, default: Any = ...) -> np.ndarray:
        v = np.asarray(self.field(key, (int, list), default))
        if v.dtype == object or (v.size and not np.issubdtype(v.dtype, np.integer)):
            raise ValueError(f"{self.kind} {key!r} must hold integers")
        return v.astype(np.int64)


def _parse_box(f: _SpaceFields):
    from gymnasium import spaces

    dt = f.dtype("float32")
    shape = f.ints("shape")
    if shape.ndim != 1 or (shape < 0).any():
        raise ValueError(f"Box 'shape' must be a list of integers >= 0, got {shape.tolist()}")
    bounds = []
    for key in ("low", "high"):
        try:
            b = np.asarray(f.field(key, (int, float, list)), dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"Box {key!r} must hold numbers") from None
        try:
            bounds.append(np.broadcast_to(b, tuple(shape)))
        except ValueError:
            raise ValueError(f"Box {key!r} of shape {b.shape} does not fit the shape {tuple(shape.tolist())}") from None
    return spaces.Box(low=bounds[0].astype(dt), high=bounds[1].astype(dt), shape=tuple(int(x) for x in shape), dtype=dt)


def _parse_space(text: str | dict, depth: int = 0):
    """A Gymnasium space from Minari's space JSON (``minari.serialization``), parsed without Minari and checked field by field.

    Box, Discrete, MultiDiscrete, MultiBinary, Dict, Tuple and Text; numeric dtypes only; nesting at most
    [`MAX_SPACE_DEPTH`][pico_gym.datasets.minari_import.MAX_SPACE_DEPTH]. Raises ``ValueError`` naming what is wrong;
    never imports or calls anything the text names.
    """
    from gymnasium import spaces

    d = text
    if isinstance(text, str):
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise ValueError(f"not JSON ({exc})") from None
    if depth > MAX_SPACE_DEPTH:
        raise ValueError(f"spaces nested deeper than {MAX_SPACE_DEPTH}")
    if not isinstance(d, dict) or not isinstance(d.get("type"), str):
        raise ValueError("a space must be a JSON object with a 'type'")
    f = _SpaceFields(d)
    kind = f.kind
    if kind == "Box":
        return _parse_box(f)
    if kind == "Discrete":
        f.dtype("int64")
        return spaces.Discrete(n=int(f.field("n", (int,))), start=int(f.field("start", (int,), 0)))
    if kind == "MultiDiscrete":
        dt = f.dtype("int64")
        nvec = f.ints("nvec")
        return spaces.MultiDiscrete(
            nvec, dtype=dt, start=f.ints("start", [0] * nvec.size).reshape(nvec.shape) if "start" in f else None
        )
    if kind == "MultiBinary":
        n = f.ints("n")
        return spaces.MultiBinary(int(n) if n.ndim == 0 else [int(x) for x in n])
    if kind == "Dict":
        return spaces.Dict({str(k): _parse_space(v, depth + 1) for k, v in f.field("subspaces", (dict,)).items()})
    if kind == "Tuple":
        return spaces.Tuple([_parse_space(v, depth + 1) for v in f.field("subspaces", (list,))])
    if kind == "Text":
        return spaces.Text(
            max_length=int(f.field("max_length", (int,))),
            min_length=int(f.field("min_length", (int,), 1)),
            charset=f.field("charset", (str,)),
        )
    raise ValueError(
        f"unknown space type {kind!r} (pico_gym reads Box, Discrete, MultiDiscrete, MultiBinary, Dict, Tuple, Text)"
    )


def _check_stored_fields(name: str, data: Path, raw: dict) -> None:
    """Before Minari reads it: (HDF5) every episode stores actions and observations."""
    main = data / "main_data.hdf5"
    if raw.get("data_format") != "hdf5" or not main.is_file():
        return  # another storage: Minari's own errors are wrapped when it reads
    import h5py  # the extra installs it with minari

    try:
        with h5py.File(main, "r") as f:
            groups = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda k: int(k.split("_")[1]))
            for g in groups:
                for field in ("actions", "observations"):
                    if field not in f[g]:
                        raise DatasetError(
                            f"{name}: {g} stores no {field!r}; pico_gym trains on observations and actions, "
                            f"so a dataset without {field} cannot be used"
                        )
    except DatasetError:
        raise
    except (OSError, ValueError, KeyError) as exc:
        raise DatasetError(f"{name}: cannot read {str(main)!r} ({type(exc).__name__}: {exc})") from None


def _leaf_array(name: str, what: str, x: Any) -> np.ndarray:
    """A float array, or an error naming a field that is not numbers."""
    x = np.asarray(x)
    if x.dtype == object or not (np.issubdtype(x.dtype, np.number) or x.dtype == bool):
        raise DatasetError(f"{name}: {what} holds {x.dtype} values, not numbers")
    return x


def _actions(name: str, i: int, ep) -> np.ndarray:
    """Episode ``i``'s actions as ``(T, A)`` floats; errors for missing, empty or discrete actions."""
    if ep.actions is None:
        raise DatasetError(f"{name}: episode {i} has no actions; pico_gym trains on observations and actions")
    leaves = flatten_observation(ep.actions)
    for _path, x in leaves:
        x = _leaf_array(name, f"episode {i}'s actions", x)
        if not np.issubdtype(x.dtype, np.floating):
            raise DatasetError(
                f"{name}: actions are {x.dtype} (a discrete action space); pico_gym trainers regress continuous actions"
            )
    a = np.concatenate([x for _, x in leaves], axis=1) if len(leaves) > 1 else leaves[0][1]
    T = len(ep.rewards)
    if T == 0 or a.shape[0] == 0:
        raise DatasetError(f"{name}: episode {i} has no steps (empty actions)")
    if a.shape[1] == 0:
        raise DatasetError(
            f"{name}: actions are empty (0 values per step); pico_gym trains on observations and actions"
        )
    if a.shape[0] != T:
        raise DatasetError(f"{name}: episode {i} has {a.shape[0]} actions for {T} rewards")
    return a.astype(np.float32)


def _per_step_info(name: str, i: int, infos: dict, key: str, T: int) -> np.ndarray | None:
    """``infos[key]`` of episode ``i`` without its reset entry (``T`` entries), or None when absent."""
    if key not in infos:
        return None
    x = _leaf_array(name, f"episode {i}'s infos[{key!r}]", infos[key])
    if x.shape[0] != T + 1:
        raise DatasetError(
            f"{name}: episode {i}'s infos[{key!r}] has {x.shape[0]} entries, expected {T + 1} (one per observation)"
        )
    return x[1:]


def _labels(name: str, episodes, n_names: int | None) -> list[np.ndarray] | None:
    """Each episode's ``infos["primitive"]`` labels, None when no episode has them (errors for some only or bad values)."""
    got = [_per_step_info(name, i, ep.infos or {}, "primitive", len(ep.rewards)) for i, ep in enumerate(episodes)]
    have = [i for i, g in enumerate(got) if g is not None]
    if not have:
        return None
    if len(have) != len(got):
        missing = [i for i, g in enumerate(got) if g is None]
        raise DatasetError(
            f"{name}: infos['primitive'] (the labels) is in some episodes only; missing in episodes {missing[:10]}"
        )
    out = []
    for i, g in enumerate(got):
        g = np.asarray(g)
        if (
            not np.issubdtype(g.dtype, np.integer)
            or g.ndim != 1
            or (g.size and g.min() < 0)
            or (n_names is not None and g.size and g.max() >= n_names)
        ):
            valid = f"0..{n_names - 1}" if n_names is not None else "integers >= 0"
            raise DatasetError(
                f"{name}: episode {i}'s infos['primitive'] must hold one label per step in {valid}, got {g.dtype} {g.shape}"
            )
        out.append(g.astype(np.int64))
    return out


def _concat(parts: list[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(parts).astype(dtype)


def _arrays(lengths, acts, execs, labels, rewards, success, seeds, noise, obs, final, splits) -> dict[str, np.ndarray]:
    """The arrays of a pico_gym dataset file from per-episode lists (observations per key of OBS_KEYS)."""
    arrays = {
        "episode_offsets": _offsets(lengths),
        "actions": _concat(acts, np.float32),
        "executed_actions": _concat(execs, np.float32),
        "primitives": _concat(labels, np.int64),
        "rewards": _concat(rewards, np.float32),
        "success": np.array(success, dtype=bool),
        "seed": np.array(seeds, dtype=np.int64),
        "noise_level": np.array(noise, dtype=np.float64),
    }
    for k in OBS_KEYS:
        arrays[f"obs.{k}"] = _concat(obs[k], np.float64)
        arrays[f"final_obs.{k}"] = np.stack(final[k]).astype(np.float64)
    for split, idx in splits.items():
        arrays[f"split.{split}"] = np.asarray(idx, dtype=np.int64)
    return arrays


def _offsets(lengths: list[int]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)


def _ours(name: str, stored: Any, episodes) -> tuple[dict, dict[str, np.ndarray]]:
    """A dataset our exporter wrote: the npz entries back from the Minari fields and the ``pico_gym`` key."""
    try:
        p = json.loads(stored) if isinstance(stored, str) else None
    except ValueError:
        p = None
    if not isinstance(p, dict) or p.get("format") != MINARI_METADATA_FORMAT or p.get("version") != 1:
        raise DatasetError(
            f"{name}: its {MINARI_METADATA_KEY!r} metadata is not pico_gym's (format {MINARI_METADATA_FORMAT!r} version 1)"
        )
    meta = dict(p["metadata"])
    n = len(episodes)
    if len(p.get("success", [])) != n or len(p.get("seed", [])) != n:
        raise DatasetError(
            f"{name}: its {MINARI_METADATA_KEY!r} metadata describes {len(p.get('success', []))} episodes, the dataset holds {n}"
        )
    obs, final, acts, execs, noise, rewards = {k: [] for k in OBS_KEYS}, {k: [] for k in OBS_KEYS}, [], [], [], []
    for i, ep in enumerate(episodes):
        if not isinstance(ep.observations, dict) or any(k not in ep.observations for k in OBS_KEYS):
            raise DatasetError(
                f"{name}: episode {i}'s observations are not a dict of {list(OBS_KEYS)} as pico_gym writes them"
            )
        T = len(ep.rewards)
        a = _actions(name, i, ep)
        for k in OBS_KEYS:
            o = _leaf_array(name, f"episode {i}'s observations[{k!r}]", ep.observations[k]).astype(np.float64)
            if o.shape[0] != T + 1:
                raise DatasetError(
                    f"{name}: episode {i} has {o.shape[0]} observations[{k!r}] for {T} steps (expected {T + 1})"
                )
            obs[k].append(o[:-1])
            final[k].append(o[-1])
        infos = ep.infos or {}
        e = _per_step_info(name, i, infos, "executed_action", T)
        nl = _per_step_info(name, i, infos, "noise_level", T)
        acts.append(a)
        execs.append(a if e is None else e)
        noise.append(0.0 if nl is None or T == 0 else float(nl[0]))
        rewards.append(np.asarray(ep.rewards))
    labels = _labels(name, episodes, len(meta.get("primitive_names", [])))
    lengths = [len(a) for a in acts]
    if labels is None:  # the labels were stripped from the infos: an unlabeled dataset
        meta["primitive_names"] = []
        labels = [np.full(T, UNLABELED, np.int64) for T in lengths]
    splits = {split: np.asarray(idx, dtype=np.int64) for split, idx in p.get("splits", {}).items()}
    return meta, _arrays(lengths, acts, execs, labels, rewards, p["success"], p["seed"], noise, obs, final, splits)


def _json_or_empty(x: Any) -> dict:
    try:
        json.dumps(x)
    except (TypeError, ValueError):
        return {}
    return dict(x) if isinstance(x, dict) else {}


def _pico_env_class(env_id: str):
    """The pico_gym env class of ``env_id``, None for any other env."""
    try:
        return pico_gym.env_class(env_id)
    except ValueError:
        return None


def _foreign(name: str, dataset_id: str, episodes, seeds, env_spec) -> tuple[dict, dict[str, np.ndarray]]:
    """Any other Minari dataset: observations flattened in the documented order, labels only if the infos have them."""
    env_id = env_spec.id if env_spec is not None else f"minari:{dataset_id}"
    cls = _pico_env_class(env_id) if env_spec is not None else None
    first = episodes[0].observations
    keep_keys = cls is not None and isinstance(first, dict) and set(first) == set(OBS_KEYS)
    layout = None
    obs, final, acts, execs, noise, rewards, success = (
        {k: [] for k in OBS_KEYS},
        {k: [] for k in OBS_KEYS},
        [],
        [],
        [],
        [],
        [],
    )
    for i, ep in enumerate(episodes):
        T = len(ep.rewards)
        a = _actions(name, i, ep)
        if keep_keys:
            parts = {
                k: _leaf_array(name, f"episode {i}'s observations[{k!r}]", ep.observations[k]).astype(np.float64)
                for k in OBS_KEYS
            }
        else:
            leaves = flatten_observation(ep.observations)
            fields = [(path, int(x.shape[1])) for path, x in leaves]
            if layout is None:
                layout = fields
            elif fields != layout:
                raise DatasetError(
                    f"{name}: episode {i}'s observation fields {fields} differ from episode 0's {layout}"
                )
            flat = np.concatenate(
                [_leaf_array(name, f"episode {i}'s observation {path!r}", x).astype(np.float64) for path, x in leaves],
                axis=1,
            )
            parts = {"observation": flat, "achieved_goal": flat[:, :0], "desired_goal": flat[:, :0]}
        for k in OBS_KEYS:
            if parts[k].shape[0] != T + 1:
                raise DatasetError(
                    f"{name}: episode {i} has {parts[k].shape[0]} observations for {T} steps (Minari stores {T + 1}: one per step and the final one)"
                )
            obs[k].append(parts[k][:-1])
            final[k].append(parts[k][-1])
        infos = ep.infos or {}
        e = _per_step_info(name, i, infos, "executed_action", T)
        nl = _per_step_info(name, i, infos, "noise_level", T)
        ok = _per_step_info(name, i, infos, "is_success", T)
        acts.append(a)
        execs.append(a if e is None else e.reshape(T, -1))
        noise.append(0.0 if nl is None else float(nl[0]))
        rewards.append(np.asarray(ep.rewards))
        # without is_success: a pico_gym env's episodes end in a termination only on success (how older exports mark it)
        success.append(bool(ok[-1]) if ok is not None else bool(keep_keys and ep.terminations[-1]))
    names = list(cls.primitive_names) if cls is not None else None
    labels = _labels(name, episodes, len(names) if names is not None else None)
    lengths = [len(a) for a in acts]
    if labels is None:
        names, labels = [], [np.full(T, UNLABELED, np.int64) for T in lengths]
    elif names is None:
        names = [f"primitive_{k}" for k in range(int(max(int(g.max()) for g in labels if g.size)) + 1)]
    if keep_keys:
        obs_layout = [dataclasses.asdict(f) for f in cls.obs_layout.fields]
    else:
        obs_layout = [
            {"name": path, "size": size, "unit": "", "description": f"Minari observation {path!r}, flattened row-major"}
            for path, size in layout
        ]
    fractions, split_seed = FOREIGN_SPLIT
    meta = {
        "env_id": env_id,
        "env_kwargs": _json_or_empty(env_spec.kwargs) if env_spec is not None else {},
        "primitive_names": names,
        "obs_layout": obs_layout,
        "action_size": int(acts[0].shape[1]),
        "max_episode_steps": env_spec.max_episode_steps if env_spec is not None else None,
        "minari": {
            "dataset_id": dataset_id,
            "split_seed": split_seed,
            "split_fractions": fractions,
            "observation": "as recorded (pico_gym env)" if keep_keys else "flattened (docs/cli.md, 'Minari datasets')",
        },
    }
    seeds = [-1 if s is None else int(s) for s in seeds]
    return meta, _arrays(
        lengths,
        acts,
        execs,
        labels,
        rewards,
        success,
        seeds,
        noise,
        obs,
        final,
        split_indices(len(episodes), fractions, split_seed),
    )

"""One way to name a dataset wherever a command takes one: a ``.npz`` path or ``minari:<dataset id>``.

>>> ds = load_any("data/dial.npz")                                        # doctest: +SKIP
>>> ds = load_any("minari:pico_gym/dial/expert-v0", minari_root="/data/minari")  # doctest: +SKIP

A Minari dataset is read from ``minari_root``, else ``$MINARI_DATASETS_PATH``, else
``~/.minari/datasets`` ([`pico_gym.datasets.minari_import.load_minari`][pico_gym.datasets.minari_import.load_minari]).
"""

from __future__ import annotations

import os
from pathlib import Path

from pico_gym.datasets.format import DemoDataset, load
from pico_gym.datasets.minari_export import minari_dataset_path
from pico_gym.datasets.minari_import import load_minari

__all__ = ["MINARI_PREFIX", "load_any", "minari_id", "source_bytes"]

#: the prefix that names a Minari dataset instead of a file
MINARI_PREFIX = "minari:"


def minari_id(spec: str | os.PathLike) -> str | None:
    """The Minari dataset id of ``minari:<id>``, None for a file path (an empty id is an error)."""
    spec = str(spec)
    if not spec.startswith(MINARI_PREFIX):
        return None
    dataset_id = spec[len(MINARI_PREFIX) :]
    if not dataset_id:
        raise ValueError(
            f"{spec!r} names no Minari dataset: write minari:<dataset id>, e.g. minari:pico_gym/dial/expert-v0"
        )
    return dataset_id


def load_any(spec: str | os.PathLike, minari_root: str | os.PathLike | None = None) -> DemoDataset:
    """The dataset ``spec`` names: ``minari:<dataset id>`` (from ``minari_root``) or a ``.npz`` file."""
    dataset_id = minari_id(spec)
    if dataset_id is None:
        return load(spec)
    return load_minari(dataset_id, minari_root)


def source_bytes(spec: str | os.PathLike, minari_root: str | os.PathLike | None = None) -> int:
    """Bytes the dataset ``spec`` takes on disk (a Minari dataset: its folder's files)."""
    dataset_id = minari_id(spec)
    if dataset_id is None:
        return Path(spec).stat().st_size
    return sum(p.stat().st_size for p in minari_dataset_path(dataset_id, minari_root).rglob("*") if p.is_file())

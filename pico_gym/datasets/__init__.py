"""Demonstration datasets: DART-noised expert collection and the on-disk format.

>>> from pico_gym import datasets
>>> ds = datasets.collect("pico_gym/JacoDial-v0", episodes=4, seed=0)   # doctest: +SKIP
>>> datasets.save(ds, "data/dial.npz"); ds = datasets.load("data/dial.npz")  # doctest: +SKIP
>>> train = ds.split("train")                                             # doctest: +SKIP
>>> ds = datasets.load_any("minari:pico_gym/dial/expert-v0")             # doctest: +SKIP
"""

from pico_gym.datasets.collect import (
    CollectionError,
    DartNoise,
    available_cores,
    collect,
    defaults_for,
    episode_seed,
    replay_episode,
    run_episode,
    summarize,
)
from pico_gym.datasets.format import (
    FORMAT_VERSION,
    UNLABELED,
    DatasetError,
    DemoDataset,
    Episode,
    load,
    save,
    split_indices,
)
from pico_gym.datasets.sources import MINARI_PREFIX, load_any

__all__ = [
    "FORMAT_VERSION",
    "MINARI_PREFIX",
    "UNLABELED",
    "CollectionError",
    "DartNoise",
    "DatasetError",
    "DemoDataset",
    "Episode",
    "available_cores",
    "collect",
    "defaults_for",
    "episode_seed",
    "load",
    "load_any",
    "replay_episode",
    "run_episode",
    "save",
    "split_indices",
    "summarize",
]

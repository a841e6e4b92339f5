"""A checkpoint on recorded demos: the rules ``pico-train eval`` and ``pico-train segment`` apply, as one Python API.

[`demos_to_score`][trainers.core.offline.demos_to_score] picks the demos a checkpoint is scored on, the same way for
every caller:

* **the dataset**: the one the checkpoint was trained on (the file its config records), which must still hold the same
  content (its sha256, a Minari dataset's digest) as at training time; or ``data``, the caller's explicit choice (no
  content check). Either way its env must be the checkpoint's.
* **the split**: the dataset is split again with the fit's own ``split_seed`` when it is the training dataset (no
  ``data``, or ``data`` with the same sha256), so that its ``test`` split holds no demo the model was trained on;
  ``split_seed`` re-splits a ``data`` file; otherwise the file's stored split is used. ``split="all"`` is every demo.

[`evaluate_checkpoint`][trainers.core.offline.evaluate_checkpoint] scores those demos
([`trainers.core.evaluation.evaluate`][trainers.core.evaluation.evaluate]: label accuracy with the permutation that
matches the ground truth best, action MSE, boundary F1) and
[`segment_checkpoint`][trainers.core.offline.segment_checkpoint] cuts them into segments (the segments file of
``trainers.core.segmentation.SEGMENTS_FORMAT``). ``switch_cost`` is the
decoder's cost per switch in nats: None for the checkpoint's own, ``"auto"`` to choose it again on the run's
validation demos, or a number >= 0.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pico_gym import datasets
from pico_gym.datasets import DemoDataset
from trainers.core import (
    evaluation,  # evaluate is called through its module: what patches it, patches eval
    segmentation,
)
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import make_splits
from trainers.core.evaluation import decode_labels, predict_episodes, switch_cost_of
from trainers.core.metrics import BOUNDARY_TOLERANCE
from trainers.core.model import StepModel
from trainers.core.options import ConfigError, check_config, option
from trainers.core.registry import get_method, labeling_methods

__all__ = [
    "Evaluation",
    "ScoredDemos",
    "Scoring",
    "Segmenting",
    "demos_to_score",
    "evaluate_checkpoint",
    "segment_checkpoint",
    "switch_cost_value",
    "training_dataset",
]


@dataclasses.dataclass(frozen=True)
class ScoredDemos:
    """The demos a checkpoint is scored on: ``dataset``'s episodes ``indices`` (its ``split``), read from ``path``."""

    path: str
    dataset: DemoDataset
    split: str
    indices: tuple[int, ...]

    @property
    def episodes(self) -> list:
        return [self.dataset.episodes[i] for i in self.indices]


def _name(trained: TrainedModel) -> str:
    return trained.source or "the checkpoint"


def _loaded(checkpoint: TrainedModel | str | Path) -> TrainedModel:
    """A checkpoint file or run folder (its ``best.pt``) loaded, or a model already in memory."""
    if isinstance(checkpoint, TrainedModel):
        return checkpoint
    trained = TrainedModel.load(checkpoint)
    trained.source = str(checkpoint)
    return trained


def switch_cost_value(value: float | str | None) -> float | str | None:
    """``switch_cost`` checked: None (the checkpoint's), ``"auto"``, or a finite number of nats >= 0 (as a float)."""
    if value is None or value == "auto":
        return value
    try:
        cost = float(value)
    except (TypeError, ValueError):
        cost = float("nan")
    if not (cost >= 0 and math.isfinite(cost)):
        raise ConfigError(f"--switch-cost must be a finite number >= 0 (nats per switch) or auto, got {value!r}")
    return cost


@dataclasses.dataclass(frozen=True)
class Scoring:
    """Which demos a checkpoint is scored on and how its labels are decoded (module docstring): the rules of
    ``eval`` and ``segment`` and of their functions here, declared once."""

    data: str | None = None
    """dataset file or minari:<id> (default: the one the model was trained on)"""
    split: str = "test"
    """the demos to score: a dataset split, or all"""
    split_seed: int | None = option(None, minimum=0)
    """with --data: re-split with this seed (default: the run's own split when --data is its training file, else the file's)"""
    switch_cost: float | str | None = option(None, metavar="NATS|auto")
    """the decoder's cost per switch in nats, or auto: chosen again on the run's validation demos (default: the fit's)"""
    minari_root: str | None = None
    """Minari's datasets folder for a minari:<id> dataset (default: the training run's)"""

    #: ``--help`` groups
    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "demos and decoding": ("data", "minari_root", "split", "split_seed", "switch_cost", "tolerance")
    }

    def __post_init__(self):
        check_config(self)
        object.__setattr__(self, "switch_cost", switch_cost_value(self.switch_cost))


@dataclasses.dataclass(frozen=True)
class Evaluation(Scoring):
    """[`Scoring`][trainers.core.offline.Scoring] and boundary F1's window: ``eval``'s rules."""

    tolerance: int = option(BOUNDARY_TOLERANCE, minimum=0)
    """boundary F1's tolerance in steps (a predicted switch this close to a true one counts)"""


@dataclasses.dataclass(frozen=True)
class Segmenting(Scoring):
    """[`Scoring`][trainers.core.offline.Scoring] of every demo by default: ``segment``'s rules."""

    split: str = "all"
    """the demos to segment: a dataset split, or all"""


def training_dataset(
    trained: TrainedModel, data: str | Path | None = None, minari_root: str | None = None
) -> tuple[str, DemoDataset]:
    """``(path, dataset)``: ``data``, or the dataset ``trained`` was trained on, content-checked (module docstring)."""
    if data is not None:
        path = str(data)
    else:
        path = trained.config.get("data")
        if not path:
            raise ValueError(
                f"{_name(trained)} does not record its dataset file (trained on a dataset in memory); pass --data"
            )
    root = minari_root if minari_root is not None else trained.config.get("minari_root")
    dataset = datasets.load_any(path, root)
    if data is None and trained.dataset_sha256 and dataset.sha256 != trained.dataset_sha256:
        raise ValueError(
            f"{path} changed since {_name(trained)} was trained on it: sha256 {trained.dataset_sha256} then, "
            f"{dataset.sha256} now; retrain, or pass --data {path} to use its new contents anyway"
        )
    if dataset.env_id != trained.env_id:
        raise ValueError(
            f"the dataset is for {dataset.env_id}, the model for {trained.env_id} ({path}, {_name(trained)}); "
            f"pass a {trained.env_id} dataset"
        )
    return path, dataset


def _split_seed(trained: TrainedModel, data, split_seed: int | None, dataset: DemoDataset) -> int | None:
    if split_seed is not None:
        if data is None:
            raise ValueError(
                "--split-seed re-splits a --data file; without --data the run's own split is used (leave --split-seed out)"
            )
        return split_seed
    if data is None or (trained.dataset_sha256 and dataset.sha256 == trained.dataset_sha256):
        return trained.config.get("split_seed")
    return None


def demos_to_score(
    trained: TrainedModel | str | Path,
    data: str | Path | None = None,
    split: str = "test",
    split_seed: int | None = None,
    minari_root: str | None = None,
) -> ScoredDemos:
    """The demos ``trained`` is scored on (module docstring): ``split`` of its training dataset, or of ``data``.

    ``minari_root``: where a ``minari:<id>`` dataset is read (default: the training run's). Raises ``ValueError`` for
    a model that does not label demonstrations, a changed training file, another env's data, an unknown or empty split.
    ``trained``: a [`TrainedModel`][trainers.core.checkpoint.TrainedModel], or a checkpoint file or run folder.
    """
    trained = _loaded(trained)
    if not isinstance(trained.model, StepModel):
        raise ValueError(
            f"{_name(trained)} is a {get_method(trained.method).display_name} ({trained.method}): it does not label "
            "demonstrations; pass a `fit` checkpoint"
        )
    path, dataset = training_dataset(trained, data, minari_root)
    splits = make_splits(dataset, _split_seed(trained, data, split_seed, dataset))
    splits["all"] = np.arange(len(dataset.episodes))
    if split not in splits:
        raise ValueError(f"dataset has no split {split!r}; splits are {sorted(splits)}")
    if len(splits[split]) == 0:
        raise ValueError(f"split {split!r} of {path} is empty")
    return ScoredDemos(path, dataset, split, tuple(int(i) for i in splits[split]))


def _resolved_cost(trained: TrainedModel, demos: ScoredDemos, data, switch_cost) -> float | None:
    """``switch_cost`` (checked: [`switch_cost_value`][trainers.core.offline.switch_cost_value]) as a number, or None for
    the checkpoint's own; ``"auto"`` chosen again on the validation demos."""
    if switch_cost != "auto":
        return switch_cost
    from trainers.core.fit import choose_switch_cost_again  # fit imports evaluation: kept out of import time

    if data is not None or not trained.config.get("data"):
        raise ValueError(
            "--switch-cost auto chooses on the run's validation demos: leave --data out (the training dataset)"
        )
    return float(choose_switch_cost_again(trained, demos.dataset)["switch_cost"])


def evaluate_checkpoint(
    trained: TrainedModel | str | Path,
    data: str | Path | None = None,
    split: str = "test",
    split_seed: int | None = None,
    tolerance: int = BOUNDARY_TOLERANCE,
    switch_cost: float | str | None = None,
    minari_root: str | None = None,
) -> tuple[dict[str, Any], ScoredDemos]:
    """``pico-train eval``: the metrics of ``trained`` on [`demos_to_score`][trainers.core.offline.demos_to_score]'s
    demos, and those demos. ``tolerance``: boundary F1's window in steps (>= 0); ``switch_cost``: module docstring
    (the metrics record the cost used under ``switch_cost``)."""
    o = Evaluation(data, split, split_seed, switch_cost, minari_root, tolerance)  # checked before anything is read
    trained = _loaded(trained)
    demos = demos_to_score(trained, o.data, o.split, o.split_seed, o.minari_root)
    cost = _resolved_cost(trained, demos, o.data, o.switch_cost)
    m = evaluation.evaluate(
        trained, demos.episodes, tolerance=o.tolerance, label_names=demos.dataset.primitive_names, switch_cost=cost
    )
    return m, demos


def segment_checkpoint(
    trained: TrainedModel | str | Path,
    data: str | Path | None = None,
    split: str = "all",
    split_seed: int | None = None,
    switch_cost: float | str | None = None,
    minari_root: str | None = None,
) -> dict[str, Any]:
    """``pico-train segment``: the segments document (of every demo by default) of ``trained`` on
    [`demos_to_score`][trainers.core.offline.demos_to_score]'s demos
    (``trainers.core.segmentation.SEGMENTS_FORMAT``: per demo its
    ``segments``, ``start`` / ``end`` (exclusive) steps, primitive index and name), ready for JSON."""
    o = Segmenting(data, split, split_seed, switch_cost, minari_root)  # checked before anything is read
    trained = _loaded(trained)
    demos = demos_to_score(trained, o.data, o.split, o.split_seed, o.minari_root)
    if not trained.model.labels_steps:
        raise ValueError(
            f"a {trained.method!r} model does not label steps; segment with a checkpoint of a method that does "
            f"({', '.join(labeling_methods())})"
        )
    cost = _resolved_cost(trained, demos, o.data, o.switch_cost)
    cost = switch_cost_of(trained) if cost is None else cost
    if cost is None and trained.model.decodes_labels:
        raise ValueError(
            f"{_name(trained)} records no switch cost (fitted before the decoder existed); pass --switch-cost C "
            "(nats per switch)"
        )
    episodes = demos.episodes
    preds = predict_episodes(trained, episodes)
    if cost is None:  # a model whose labels are its own segmentation (decodes_labels False): used as they are
        decoded, refined = [p["lam"].argmax(-1) for p in preds], False
    else:
        decoded, refined = decode_labels(trained, preds, episodes, cost)
    names = list(trained.primitive_names)
    per_demo = [
        {
            "episode": i,
            "steps": int(len(z)),
            "raw_switches": int(np.count_nonzero(np.diff(p["lam"].argmax(-1)))),
            "segments": segmentation.segments(z, names),
        }
        for i, z, p in zip(demos.indices, decoded, preds)
    ]
    return {
        "format": segmentation.SEGMENTS_FORMAT,
        "checkpoint": _name(trained),
        "data": demos.path,
        "data_sha256": demos.dataset.sha256,
        "split": split,
        "switch_cost": cost,
        "refined": refined,
        "primitive_names": names,
        "episodes": per_demo,
    }

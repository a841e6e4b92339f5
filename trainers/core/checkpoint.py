"""Self-contained checkpoints: everything needed to rebuild a model and its normalization.

A checkpoint is one ``torch.save`` file holding only tensors, strings and
numbers, so it is read back with ``torch.load(weights_only=True)`` (no
arbitrary code runs on load). Its JSON parts are:

* ``method``: the registered method that trained it (its network class rebuilds the model), and
  ``pico_gym_version``, the package version that wrote the file;
* ``config``: the method config the model was trained with;
* ``model``: the keyword arguments that rebuild the network;
* ``meta``: env id and kwargs, dataset primitive names, the model's primitive
  names, the resolved state features, the state/action normalizers, the
  training episode indices and the sha256 of the dataset file it was trained on.

Files are written atomically ([`pico_gym.files.atomic_write`][pico_gym.files.atomic_write]: temporary
file + rename), so a killed run never leaves a half-written checkpoint, and the
temporary a killed writer leaves behind is removed by the next write. A model with
a non-finite weight is never written. ``train_state`` (optimizer, epoch,
early-stopping counters) is present in ``last.pt`` for resuming.

Format versions: 2 names the method; a version-1 file (which named its network ``kind`` instead) is read through
[`upgrade_payload`][trainers.core.checkpoint.upgrade_payload], the one place that knows the older layout.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

import pico_gym
from pico_gym.files import atomic_write
from trainers.core.data import Normalizer, ResolvedFeatures
from trainers.core.options import config_to_dict, current_names
from trainers.core.registry import get_method

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "TrainedModel",
    "build_model",
    "checkpoint_file",
    "load_checkpoint",
    "save_checkpoint",
    "upgrade_payload",
]

CHECKPOINT_FORMAT = "pico_gym.trainers.core.checkpoint"
CHECKPOINT_VERSION = 2


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, truncated, corrupted or of an unknown kind (message names the file)."""


def build_model(method: str, kwargs: dict[str, Any]) -> nn.Module:
    """Rebuild an (untrained) network of the registered method ``method`` from its constructor keyword arguments."""
    try:
        cls = get_method(method).model_class
    except KeyError as exc:
        raise CheckpointError(f"{exc.args[0]} (is the package that registers it installed?)") from None
    return cls(**kwargs)


#: format 1's network ``kind`` -> the method that trained it (TACO and CTC: the variant is the config's ``network``)
_V1_METHOD_OF_KIND = {
    "pico": "pico",
    "bc_gru": "bc",
    "library": "library",
    "taco": "taco-{network}",
    "ctc": "ctc-{network}",
}


def upgrade_payload(payload: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint payload as the current format (2) has it; the one place that reads older layouts.

    Version 1 named the network class (``kind``: pico, bc_gru, library, taco, ctc), not the method, and its
    first files had no ``env_kwargs``, ``train_episodes``, ``extra`` or ``dataset_sha256`` in ``meta``.
    """
    version = payload.get("version")
    if version == CHECKPOINT_VERSION:
        return payload
    if version != 1:
        raise CheckpointError(
            f"{payload.get('path', '<checkpoint>')}: unsupported checkpoint version {version!r} "
            f"(this pico_gym reads versions 1 and {CHECKPOINT_VERSION})"
        )
    kind = payload.get("kind")
    if kind not in _V1_METHOD_OF_KIND:
        raise CheckpointError(
            f"{payload.get('path', '<checkpoint>')}: unknown model kind {kind!r} in a version-1 checkpoint; "
            f"known kinds are {sorted(_V1_METHOD_OF_KIND)}"
        )
    try:
        network = json.loads(payload["config"]).get("network", "mlp")
        meta = json.loads(payload["meta"])
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise CheckpointError(
            f"{payload.get('path', '<checkpoint>')}: checkpoint contents are inconsistent ({type(exc).__name__}: {exc})"
        ) from exc
    meta = {"env_kwargs": {}, "train_episodes": [], "extra": {}, "dataset_sha256": None, **meta}
    up = {k: v for k, v in payload.items() if k != "kind"}
    return {
        **up,
        "version": CHECKPOINT_VERSION,
        "method": _V1_METHOD_OF_KIND[kind].format(network=network),
        "pico_gym_version": None,
        "meta": json.dumps(meta, sort_keys=True),
    }


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any], overwrite: bool = True) -> Path:
    """Atomically write ``payload`` (tensors, numbers, strings, dicts/lists of those) to ``path``.

    ``overwrite=False``: an existing ``path`` is never replaced, even one that appears while this writes
    (``FileExistsError``; [`pico_gym.files.atomic_write`][pico_gym.files.atomic_write]).

    Raises ``FloatingPointError`` (and writes nothing) when a floating tensor of ``payload["state_dict"]``
    holds a NaN or an infinity: a diverged model is never saved.
    """
    path = Path(path)
    bad = [
        k
        for k, v in payload.get("state_dict", {}).items()
        if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())
    ]
    if bad:
        raise FloatingPointError(
            f"refusing to write {path}: the model has non-finite weights in {bad[:5]}{' ...' if len(bad) > 5 else ''}"
        )
    atomic_write(
        path,
        lambda fh: torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **payload}, fh),
        overwrite=overwrite,
        mode=0o600,
    )
    return path


#: the checkpoint a run folder stands for, in order of preference: the best validation epoch (or the
#: final model), the primitive library, the last epoch (a run killed before its first improvement)
RUN_CHECKPOINTS = ("best.pt", "library.pt", "last.pt")


def checkpoint_file(path: str | os.PathLike) -> Path:
    """The file a checkpoint path means: itself, or for a run folder the first of `RUN_CHECKPOINTS` in it.

    Raises [`CheckpointError`][trainers.core.checkpoint.CheckpointError] when there is none. A caller that wants to tell the user about a
    fallback compares the name (``last.pt``: the last epoch's weights, not the best validation epoch's).
    """
    path = Path(path)
    if path.is_dir():
        for name in RUN_CHECKPOINTS:
            if (path / name).is_file():
                return path / name
        raise CheckpointError(f"no checkpoint in run folder {str(path)!r} (looked for {', '.join(RUN_CHECKPOINTS)})")
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {str(path)!r}")
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint safely (``weights_only=True``); raises [`CheckpointError`][trainers.core.checkpoint.CheckpointError] naming the file.

    A run folder loads its [`checkpoint_file`][trainers.core.checkpoint.checkpoint_file] (``best.pt``, else ``library.pt``, else ``last.pt``).
    """
    path = checkpoint_file(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "Weights only load failed" in str(
            exc
        ):  # torch's several-line advice: one line, and no advice to load it unsafely
            found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
            what = f" ({found.group(1)})" if found else ""
            raise CheckpointError(
                f"{path}: refused: it holds pickled Python objects{what}, and loading them could run code; "
                "a pico_gym checkpoint holds only tensors, numbers and strings"
            ) from None
        raise CheckpointError(
            f"{path}: truncated or corrupted checkpoint (UnpicklingError: {_first_line(exc)})"
        ) from exc
    except Exception as exc:  # torch raises RuntimeError, EOFError, zip errors...
        raise CheckpointError(
            f"{path}: truncated or corrupted checkpoint ({type(exc).__name__}: {_first_line(exc)})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a pico_gym trainers checkpoint")
    payload["path"] = str(path)
    if payload.get("version") == 1 and "kind" not in payload:
        raise CheckpointError(f"{path}: checkpoint is missing entries ['kind']")
    missing = [k for k in ("config", "model", "meta", "state_dict") if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: checkpoint is missing entries {missing}")
    payload = upgrade_payload(payload)
    if "method" not in payload:
        raise CheckpointError(f"{path}: checkpoint is missing entries ['method']")
    return payload


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else ""


@dataclasses.dataclass
class TrainedModel:
    """A trained network plus everything that gives its inputs and outputs meaning."""

    method: str
    """the registered method that trained it (its ``model`` class is the network's)"""
    model: nn.Module
    model_kwargs: dict[str, Any]
    config: dict[str, Any]
    env_id: str
    env_kwargs: dict[str, Any]
    dataset_primitive_names: list[str]
    primitive_names: list[str]
    features: ResolvedFeatures
    state_norm: Normalizer
    action_norm: Normalizer
    train_episodes: list[int]
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    dataset_sha256: str | None = None
    """sha256 of the dataset file trained on (None: trained on a dataset built in memory, or an older checkpoint)"""
    source: str | None = dataclasses.field(default=None, compare=False)
    """where it was loaded from, as the caller named it (messages name it; not saved)"""

    @classmethod
    def for_dataset(
        cls,
        method: str,
        model: nn.Module,
        model_kwargs: dict[str, Any],
        cfg: Any,
        dataset: Any,
        train_idx: Any,
        primitive_names: list[str],
        features: ResolvedFeatures,
        state_norm: Normalizer,
        action_norm: Normalizer,
    ) -> TrainedModel:
        """A model trained on ``dataset``'s episodes ``train_idx`` with config dataclass ``cfg``: the dataset-derived fields filled in."""
        return cls(
            method=method,
            model=model,
            model_kwargs=model_kwargs,
            config=config_to_dict(cfg),
            env_id=dataset.env_id,
            env_kwargs=dict(dataset.metadata.get("env_kwargs", {})),
            dataset_primitive_names=list(dataset.primitive_names),
            primitive_names=list(primitive_names),
            features=features,
            state_norm=state_norm,
            action_norm=action_norm,
            train_episodes=[int(i) for i in train_idx],
            dataset_sha256=getattr(dataset, "sha256", None),
        )

    def meta(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "dataset_primitive_names": self.dataset_primitive_names,
            "primitive_names": self.primitive_names,
            "features": self.features.to_json(),
            "state_norm": self.state_norm.to_json(),
            "action_norm": self.action_norm.to_json(),
            "train_episodes": [int(i) for i in self.train_episodes],
            "extra": self.extra,
            "dataset_sha256": self.dataset_sha256,
        }

    def payload(self, train_state: dict[str, Any] | None = None) -> dict[str, Any]:
        p = {
            "method": self.method,
            "pico_gym_version": pico_gym.__version__,
            "config": json.dumps(self.config, sort_keys=True),
            "model": json.dumps(self.model_kwargs, sort_keys=True),
            "meta": json.dumps(self.meta(), sort_keys=True),
            "state_dict": {
                k: v.detach().to("cpu", copy=True) for k, v in self.model.state_dict().items()
            },  # loads on any machine
        }
        if train_state is not None:
            p["train_state"] = train_state
        return p

    def save(self, path: str | os.PathLike, train_state: dict[str, Any] | None = None, overwrite: bool = True) -> Path:
        return save_checkpoint(path, self.payload(train_state), overwrite=overwrite)

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> TrainedModel:
        path = payload.get("path", "<checkpoint>")
        try:
            kwargs = json.loads(payload["model"])
            meta = json.loads(payload["meta"])
            model = build_model(payload["method"], kwargs)  # an unknown method is refused here, by name
            config = current_names(get_method(payload["method"]).config_class, json.loads(payload["config"]))
            model.load_state_dict(payload["state_dict"])
            tm = cls(
                method=payload["method"],
                model=model,
                model_kwargs=kwargs,
                config=config,
                env_id=meta["env_id"],
                env_kwargs=meta["env_kwargs"],
                dataset_primitive_names=list(meta["dataset_primitive_names"]),
                primitive_names=list(meta["primitive_names"]),
                features=ResolvedFeatures.from_json(meta["features"]),
                state_norm=Normalizer.from_json(meta["state_norm"]),
                action_norm=Normalizer.from_json(meta["action_norm"]),
                train_episodes=list(meta["train_episodes"]),
                extra=meta["extra"],
                dataset_sha256=meta["dataset_sha256"],
            )
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, json.JSONDecodeError) as exc:
            raise CheckpointError(
                f"{path}: checkpoint contents are inconsistent ({type(exc).__name__}: {exc})"
            ) from exc
        model.eval()
        tm.source = payload.get("path")
        return tm

    @classmethod
    def load(cls, path: str | os.PathLike) -> TrainedModel:
        """Load a checkpoint file (or a run folder: its ``best.pt``)."""
        return cls.from_payload(load_checkpoint(path))

"""The primitive library: behavior cloning of each primitive on its ground-truth-labeled steps.

:func:`pretrain_library` is the paper's "pretrained with DART" library:
  primitive ``k`` is regressed on the (DART-collected, clean-labeled) steps
  whose ground-truth label is ``k``. All ``K`` networks train at once as one
  :class:`~trainers.core.nets.StackedMLP`; each step's loss only reaches its own
  primitive, and the loss is the mean over primitives of each one's MSE
  (:func:`balanced_primitive_mse`: rare primitives are not under-trained;
  validation uses the same balance). The result is a ``library.pt`` checkpoint that ``pico-train fit
  --library`` loads (frozen or fine-tuned), with its own state/action
  normalizers and the training episode indices (so a fit can check it uses the
  same split).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from torch import nn

from pico_gym import datasets
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import Normalizer, fit_state_normalizer, require_labels, sequence_data, step_batches
from trainers.core.loop import Run, TrainConfig, filter_by_noise, run_name, seeded_setup, split_train_val, train_loop
from trainers.core.nets import StackedMLP

__all__ = ["PretrainConfig", "balanced_primitive_mse", "own_primitive_actions", "pretrain_library", "slot_inputs", "train_primitives"]


@dataclasses.dataclass
class PretrainConfig(TrainConfig):
    """Primitive library pretraining: one MLP per primitive, BC on its ground-truth-labeled steps."""

    primitive_hidden: tuple[int, ...] = (256, 256)
    """hidden layer sizes of each primitive network"""
    primitive_inputs: str = "state"
    """what each primitive network reads: 'state' (the whole state, the paper) or 'slot' (the feature set's shared features + primitive k's own chunk of its slot field, e.g. the dial's joint angles + digit k's key vector: all the dial expert's action depends on; still K separate networks)"""
    batch_size: int = 256
    """steps per minibatch"""
    epochs: int = 40
    """maximum number of epochs"""
    patience: int = 8
    """early stopping patience in epochs"""
    exp_name: str = "library"
    """experiment name used in the run name"""

    def __post_init__(self):
        super().__post_init__()
        if self.primitive_inputs not in ("state", "slot"):
            raise ValueError(f"primitive_inputs must be 'state' or 'slot', got {self.primitive_inputs!r}")


def own_primitive_actions(net: StackedMLP, s: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Each step's action from its own primitive: ``net(s)[i, y[i]]``."""
    return net(s)[torch.arange(len(y)), y]


def balanced_primitive_mse(net: StackedMLP, s: torch.Tensor, a: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean over primitives of each one's MSE on its own steps (``y[i]`` = the primitive of step ``i``).

    Each step's loss reaches only its own primitive, and a rare primitive
    (grasp: ~4% of Husky steps) trains and early-stops on equal terms with the
    common ones. Primitives without steps in the batch are left out.
    """
    K = net.num
    err = ((own_primitive_actions(net, s, y) - a) ** 2).mean(-1)
    sums = torch.zeros(K, dtype=err.dtype).index_add_(0, y, err)
    counts = torch.bincount(y, minlength=K).to(err.dtype)
    present = counts > 0
    return (sums[present] / counts[present]).mean()


def train_primitives(
    trained: TrainedModel,
    net: StackedMLP,
    cfg: TrainConfig,
    train: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    val: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    run: Run | None = None,
    batch_size: int = 256,
    desc: str = "primitives",
) -> dict[str, Any]:
    """BC of each network of ``net`` on its own steps (:func:`balanced_primitive_mse`), early-stopped on ``val``.

    ``train`` / ``val`` are ``(states, actions, labels)`` of single steps (normalized; label ``k`` = network
    ``k``). Only ``net``'s parameters train: the rest of ``trained.model`` is frozen meanwhile and its
    ``requires_grad`` flags are restored afterwards. Returns :func:`~trainers.core.loop.train_loop`'s summary.
    Used for the library, PICO's gap-primitive refit and CTC's per-segment sub-policies.
    """
    S, A, Y = train
    Sv, Av, Yv = val
    flags = {p: p.requires_grad for p in trained.model.parameters()}
    trained.model.requires_grad_(False)
    net.requires_grad_(True)
    try:
        return train_loop(
            trained,
            cfg,
            run,
            lambda rng: step_batches(S, A, Y, batch_size, rng),
            lambda batch, state: (balanced_primitive_mse(net, batch.states, batch.actions, batch.labels), None),
            lambda: {"val_mse": float(balanced_primitive_mse(net, Sv, Av, Yv))},
            desc=desc,
        )
    finally:
        for p, g in flags.items():
            p.requires_grad_(g)


def slot_inputs(features, num: int) -> list[list[int]]:
    """Per-primitive input indices for ``primitive_inputs='slot'``: shared features + chunk ``k`` of the slot field."""
    if features.slot_range is None:
        raise ValueError(f"--primitive-inputs slot needs a feature set with a slot field; {features.name!r} has none (use the env's 'paper' set)")
    start, stop = features.slot_range
    if (stop - start) % num:
        raise ValueError(f"the slot field {start}:{stop} cannot be split into one chunk per primitive ({num})")
    width = (stop - start) // num
    shared = [i for i in range(features.size) if not start <= i < stop]
    return [shared + list(range(start + k * width, start + (k + 1) * width)) for k in range(num)]


def pretrain_library(cfg: PretrainConfig, dataset: datasets.DemoDataset | None = None) -> tuple[TrainedModel, dict[str, Any]]:
    """Train the primitive library on the train split; returns it and a summary (per-primitive test MSE)."""
    dataset = dataset if dataset is not None else datasets.load_any(cfg.data, cfg.minari_root)
    require_labels(dataset, "library pretraining", "each primitive is regressed on the steps labeled with it")
    splits, features, train_all = seeded_setup(cfg, dataset)
    state_norm = fit_state_normalizer(features, train_all)
    action_norm = Normalizer.fit([e.actions for e in train_all])
    names = dataset.primitive_names
    A = int(dataset.episodes[0].actions.shape[1])
    kwargs = {"num": len(names), "in_size": features.size, "hidden": list(cfg.primitive_hidden), "out_size": A}
    if cfg.primitive_inputs == "slot":
        kwargs["inputs"] = slot_inputs(features, len(names))
    net = StackedMLP(**kwargs)
    trained = TrainedModel.for_dataset(
        "library", net, kwargs, cfg, dataset, splits["train"], names, features, state_norm, action_norm
    )
    name = cfg.name or run_name(dataset.env_id, cfg.exp_name, cfg.seed)
    run = Run(cfg.run_dir, name, cfg, resume=cfg.resume, dataset_sha256=trained.dataset_sha256) if cfg.run_dir else None
    if run is not None and run.finished is not None:  # resumed after it finished: nothing to do
        return TrainedModel.load(run.path / "library.pt"), run.finished
    tr_idx, va_idx = split_train_val(filter_by_noise(dataset, splits["train"], cfg.max_train_noise), cfg.val_fraction, cfg.seed)
    if len(va_idx) == 0:
        va_idx = tr_idx

    def flat(idx):
        d = sequence_data([dataset.episodes[i] for i in idx], features, state_norm, action_norm)
        return (torch.from_numpy(np.concatenate(d.states)), torch.from_numpy(np.concatenate(d.actions)), torch.from_numpy(np.concatenate(d.labels)))

    S, Aa, Y = flat(tr_idx)
    Sv, Av, Yv = flat(va_idx)

    summary = train_primitives(trained, net, cfg, (S, Aa, Y), (Sv, Av, Yv), run, cfg.batch_size, desc=f"pretrain s{cfg.seed}")
    test = [dataset.episodes[i] for i in splits["test"]]
    per_prim = {}
    if test:
        d = sequence_data(test, features, state_norm, action_norm)
        s, a, y = (torch.from_numpy(np.concatenate(x)) for x in (d.states, d.actions, d.labels))
        with torch.no_grad():
            pred = action_norm.denormalize(own_primitive_actions(net, s, y).numpy())
        raw = np.concatenate([e.actions for e in test])
        for k, n in enumerate(names):
            sel = y.numpy() == k
            if sel.any():
                per_prim[n] = float(np.mean((pred[sel] - raw[sel]) ** 2))
    summary["test"] = {"primitive_mse": per_prim}
    summary["dataset_sha256"] = trained.dataset_sha256
    if run is not None:
        run.start()
        trained.save(run.path / "library.pt")
        summary["library"] = str(run.path / "library.pt")
        run.write_json("eval.json", {k: v for k, v in summary.items() if k != "history"})
    summary["run"] = str(run.path) if run is not None else None
    return trained, summary

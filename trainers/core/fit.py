"""Fit any sequence model (PICO, recurrent BC, TACO, CTC) on a dataset's train split and evaluate it on the test split.

The method hands in its loss (``batch_loss(model, batch, carried_state) -> (loss, new_state)``);
this module knows nothing of any one method.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from trainers.core.checkpoint import TrainedModel
from trainers.core.config import TrainConfig
from trainers.core.data import Batch, make_splits, sequence_data, training_batches
from trainers.core.devices import model_device
from trainers.core.evaluation import evaluate, label_mapping, label_scores, predict_sequences
from trainers.core.loop import Run, filter_by_noise, holding, run_name, split_train_val, train_loop
from trainers.core.segmentation import choose_switch_cost

__all__ = ["BatchLoss", "choose_switch_cost_again", "fit_sequence_model"]

#: ``(model, batch, carried recurrent state or None) -> (scalar loss, new state or None)``
BatchLoss = Callable[[torch.nn.Module, Batch, Any], tuple[torch.Tensor, Any]]


def _train_val_indices(dataset, splits: dict[str, np.ndarray], max_train_noise, val_fraction: float, seed: int):
    """The training demos and the validation demos carved out of them (a single training demo: validate on it, tiny smoke runs only)."""
    train_idx, val_idx = split_train_val(filter_by_noise(dataset, splits["train"], max_train_noise), val_fraction, seed)
    return train_idx, (val_idx if len(val_idx) else train_idx)


def _train_val_data(cfg: TrainConfig, dataset, trained: TrainedModel, splits: dict[str, np.ndarray]):
    """``(train indices, validation indices, train data, validation data)``: the validation demos carved out of the
    training split, both normalized, with the model's frozen parts' outputs cached once (PICO's frozen library)."""
    train_idx, val_idx = _train_val_indices(dataset, splits, cfg.max_train_noise, cfg.val_fraction, cfg.seed)
    feats, sn, an = trained.features, trained.state_norm, trained.action_norm
    train = sequence_data([dataset.episodes[i] for i in train_idx], feats, sn, an)
    val = sequence_data([dataset.episodes[i] for i in val_idx], feats, sn, an)
    train.cached.update(trained.model.step_cache(train.states))
    val.cached.update(trained.model.step_cache(val.states))
    return train_idx, val_idx, train, val


def _validator(
    model, trained: TrainedModel, val, batch_loss: BatchLoss, eval_batch: int, monitor: str
) -> Callable[[], dict[str, float]]:
    """The epoch's validation: ``val_mse``, ``val_label_acc`` when the model predicts primitives, ``val_loss`` when monitored."""
    fixed = label_mapping(trained)
    n_pred, n_true = len(trained.primitive_names), len(trained.dataset_primitive_names)

    def validate() -> dict[str, float]:
        preds = predict_sequences(model, val, eval_batch)
        se = sum(float(((p["action"] - a) ** 2).sum()) for p, a in zip(preds, val.actions))
        res = {"val_mse": se / (val.num_steps * val.actions[0].shape[1])}
        if "lam" in preds[0] and n_true:
            res["val_label_acc"] = label_scores(
                [p["lam"].argmax(-1) for p in preds], val.labels, n_pred, n_true, fixed
            )["label_accuracy"]
        if monitor == "val_loss" and all("log_likelihood" in p for p in preds):
            # the loss is minus the demos' log-likelihood per step, which the prediction pass has computed
            res["val_loss"] = -sum(p["log_likelihood"] for p in preds) / max(val.num_steps, 1)
        elif monitor == "val_loss":
            total = steps = 0.0
            for b in training_batches(val, eval_batch, np.random.default_rng(0)):
                loss, _ = batch_loss(model, b.to(model_device(model)), None)
                n = float(b.mask.sum())
                total, steps = total + float(loss) * n, steps + n
            res["val_loss"] = total / max(steps, 1.0)
        return res

    return validate


def _choose_switch_cost(model, val, eval_batch: int) -> dict[str, Any] | None:
    """The segmentation decoder's switch cost, chosen on the validation demos without their labels (None: the model labels no steps)."""
    if not (model.labels_steps and model.decodes_labels):
        return None
    preds = predict_sequences(model, val, eval_batch)
    if "lam" not in preds[0]:
        return None
    return choose_switch_cost([p["lam"] for p in preds], [p["primitive_actions"] for p in preds], val.actions)


def choose_switch_cost_again(trained: TrainedModel, dataset, eval_batch: int = 32) -> dict[str, Any]:
    """The decoder's switch cost chosen now on the validation demos ``trained`` was fitted with (``dataset`` must be its
    training dataset): the same demos and rule as at the end of the fit, for a checkpoint fitted before the rule."""
    cfg = trained.config
    splits = make_splits(dataset, cfg.get("split_seed"))
    _, val_idx = _train_val_indices(
        dataset, splits, cfg.get("max_train_noise"), cfg.get("val_fraction", 0.1), cfg.get("seed", 0)
    )
    val = sequence_data(
        [dataset.episodes[i] for i in val_idx], trained.features, trained.state_norm, trained.action_norm
    )
    choice = _choose_switch_cost(trained.model, val, eval_batch)
    if choice is None:
        raise ValueError(
            f"a {trained.method!r} model does not label steps or does not decode its labels: it has no switch cost to choose"
        )
    return choice


def fit_sequence_model(
    cfg: TrainConfig,
    dataset,
    trained: TrainedModel,
    splits: dict[str, np.ndarray],
    batch_loss: BatchLoss,
    desc: str = "train",
    after_training: Callable[[Any, Any], dict[str, Any]] | None = None,
    monitor: str = "val_mse",
) -> tuple[TrainedModel, dict[str, Any]]:
    """Train ``trained.model`` with ``batch_loss`` on the train split; evaluate on the test split.

    Validation demos are carved out of the training split. Every epoch the
    validation demos give ``val_mse`` (the model's predicted actions against
    the recorded ones), ``val_label_acc`` when the model predicts primitives,
    and ``val_loss`` (``batch_loss`` over whole validation episodes); the
    weights with the lowest ``monitor`` are kept. ``after_training(train, val)``
    (the normalized [`SequenceData`][trainers.core.data.SequenceData] of both) runs
    after that, before the test evaluation, and its summary is stored under
    ``"after"`` (PICO's gap-primitive refit, CTC's sub-policy BC). Writes the
    run folder unless ``cfg.run_dir`` is empty. A finished run resumed with nothing left to do
    (`Run`) returns its saved model and summary (``"already_finished"``) untouched.
    """
    if getattr(cfg, "bidirectional", False) and cfg.window is not None:
        raise ValueError("a bidirectional model needs full sequences: leave --window unset")
    name = cfg.name or run_name(dataset.env_id, cfg.exp_name, cfg.seed)
    run = Run(cfg.run_dir, name, cfg, resume=cfg.resume, dataset_sha256=trained.dataset_sha256) if cfg.run_dir else None
    with holding(run):
        if run is not None and run.finished is not None:
            return TrainedModel.load(run.best), run.finished
        train_idx, val_idx, train, val = _train_val_data(cfg, dataset, trained, splits)
        model = trained.model
        validate = _validator(model, trained, val, batch_loss, cfg.eval_batch_size, monitor)
        eval_batch = cfg.eval_batch_size
        summary = train_loop(
            trained,
            cfg,
            run,
            lambda rng: training_batches(train, cfg.batch_size, rng, cfg.window),
            lambda batch, state: batch_loss(model, batch, state if batch.carry else None),
            validate,
            desc=desc,
            monitor=monitor,
        )
        if after_training is not None:
            summary["after"] = after_training(train, val)
        if len(val):
            choice = _choose_switch_cost(model, val, eval_batch)
            if choice is not None:
                trained.extra["segmentation"] = {"switch_cost": choice["switch_cost"], "rule": choice["rule"]}
                summary["segmentation"] = choice
        test_eps = [dataset.episodes[i] for i in splits["test"]]
        summary["test"] = evaluate(trained, test_eps, eval_batch) if test_eps else {}
        summary["run"] = str(run.path) if run is not None else None
        summary["train_episodes"], summary["val_episodes"] = len(train_idx), len(val_idx)
        summary["dataset_sha256"] = trained.dataset_sha256
        if run is not None:
            run.start()
            trained.save(run.best)
            run.write_json("eval.json", {k: v for k, v in summary.items() if k != "history"})
        return trained, summary

"""Run a trained model over whole episodes and compute the paper's metrics (and a few more).

Causal models are run over each test episode from a zero recurrent state, as
a policy would see it; every real step counts. Actions are compared in the
dataset's action units (de-normalized), the paper's MSE.

Episodes without ground-truth labels (an unlabeled Minari dataset) get the
metrics that need none: the action MSE and each primitive's share of the steps;
the result names the metrics that need labels (`LABEL_METRICS`) under
``needs_labels`` instead of reporting them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from pico_gym.datasets import Episode
from trainers.core import metrics, segmentation
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import SequenceData, pad_batch, sequence_data
from trainers.core.devices import model_device

__all__ = [
    "LABEL_METRICS",
    "decode_labels",
    "evaluate",
    "k_given_scores",
    "label_mapping",
    "mapped_labels",
    "predict_episodes",
    "predict_sequences",
    "switch_cost_of",
]

#: the [`evaluate`][trainers.core.evaluation.evaluate] results that compare with ground-truth labels (absent for episodes without labels)
LABEL_METRICS = (
    "label_accuracy",
    "hungarian_accuracy",
    "boundary_f1",
    "mapping",
    "confusion",
    "switch_lag",
    "blend_mse_by_primitive",
    "primitive_mse",
    "decoded",
)


def decode_labels(
    trained: TrainedModel, preds: Sequence[dict[str, np.ndarray]], episodes: Sequence[Episode], cost: float
) -> tuple[list[np.ndarray], bool]:
    """The decoded labels of ``episodes`` from their [`predict_episodes`][trainers.core.evaluation.predict_episodes]
    outputs ``preds``, and whether their boundaries
    were placed by the recorded actions ([`refine`][trainers.core.segmentation.refine]: models whose lambda reads the states
    only, i.e. PICO)."""
    lam = [p["lam"] for p in preds]
    if trained.model.lam_reads_actions:
        return segmentation.decode(lam, cost), False
    return segmentation.decode(lam, cost, [p["primitive_actions"] for p in preds], [e.actions for e in episodes]), True


def switch_cost_of(trained: TrainedModel) -> float | None:
    """The decoder's switch cost chosen when ``trained`` was fitted ([`trainers.core.segmentation`][trainers.core.segmentation]), or None."""
    seg = trained.extra.get("segmentation") or {}
    return None if seg.get("switch_cost") is None else float(seg["switch_cost"])


@torch.no_grad()
def predict_sequences(model: torch.nn.Module, data: SequenceData, batch_size: int = 32) -> list[dict[str, np.ndarray]]:
    """Per-episode model outputs in normalized units: ``action (T, A)`` and, for models that label primitives, ``lam (T,
    K)``, ``primitive_actions (T, K, A)``;
    ``log_likelihood`` (a float) for the models whose training loss is a demo's negative log-likelihood (TACO, CTC).

    Every model kind implements ``predict_batch(batch)`` on a padded [`Batch`][trainers.core.data.Batch]
    (PICO and BC read the states; TACO and CTC also the actions and the task sketch); its output has
    ``action`` and, when it labels steps, ``lam`` (a distribution over the model's primitives) and
    ``primitive_actions``.
    """
    model.eval()
    device = model_device(model)  # the batches go where the model is (the CPU, or the GPU during training)
    order = np.argsort([len(s) for s in data.states], kind="stable")  # similar lengths together: less padding
    results: dict[int, dict[str, np.ndarray]] = {}
    for i in range(0, len(order), batch_size):
        idx = [int(j) for j in order[i : i + batch_size]]
        b = pad_batch(data, idx)
        o = model.predict_batch(b.to(device))
        action = o.action.cpu().numpy()
        lam, prim = (o.lam.cpu().numpy(), o.primitive_actions.cpu().numpy()) if model.labels_steps else (None, None)
        ll = o.log_likelihood.cpu().numpy() if model.reports_log_likelihood and o.log_likelihood is not None else None
        for r, j in enumerate(idx):
            n = int(b.lengths[r])
            d = {"action": action[r, :n]}
            if lam is not None:
                d["lam"] = lam[r, :n]
                d["primitive_actions"] = prim[r, :n]
            if ll is not None:
                d["log_likelihood"] = float(ll[r])
            results[j] = d
    return [results[j] for j in range(len(data))]


def predict_episodes(
    trained: TrainedModel, episodes: Sequence[Episode], batch_size: int = 32
) -> list[dict[str, np.ndarray]]:
    """Like [`predict_sequences`][trainers.core.evaluation.predict_sequences] on raw episodes, with actions de-normalized to the dataset's units."""
    data = sequence_data(episodes, trained.features, trained.state_norm, trained.action_norm)
    preds = predict_sequences(trained.model, data, batch_size)
    for p in preds:
        p["action"] = trained.action_norm.denormalize(p["action"])
        if "primitive_actions" in p:
            p["primitive_actions"] = trained.action_norm.denormalize(p["primitive_actions"])
    return preds


def label_mapping(trained: TrainedModel, names: Sequence[str] | None = None) -> dict[int, int]:
    """Model primitive index -> dataset label for primitives that carry a dataset name (library primitives);
    ``names`` are the dataset's label names (default: those of the dataset the model was trained on)."""
    names = list(trained.dataset_primitive_names if names is None else names)
    return {j: names.index(n) for j, n in enumerate(trained.primitive_names) if n in names}


def label_scores(
    pred_labels: Sequence[np.ndarray],
    true_labels: Sequence[np.ndarray],
    n_pred: int,
    n_true: int,
    fixed: dict[int, int],
) -> dict[str, Any]:
    """Label accuracy (library primitives pinned, gap primitives Hungarian-matched) and fully Hungarian accuracy."""
    acc, mapping = metrics.hungarian_accuracy(pred_labels, true_labels, n_pred, n_true, fixed=fixed)
    h_acc, h_map = metrics.hungarian_accuracy(pred_labels, true_labels, n_pred, n_true)
    return {"label_accuracy": acc, "mapping": mapping, "hungarian_accuracy": h_acc, "hungarian_mapping": h_map}


def mapped_labels(pred_labels: Sequence[np.ndarray], mapping: dict[int, int]) -> list[np.ndarray]:
    """Predicted labels under ``mapping`` (model primitive -> true label); an unmatched primitive ``j`` becomes
    ``-1 - j``, a label no true step has."""
    n = max([*mapping, *(int(np.max(z, initial=0)) for z in pred_labels)], default=0) + 1
    lut = -1 - np.arange(n, dtype=np.int64)
    for j, g in mapping.items():
        lut[j] = g
    return [lut[np.asarray(z, dtype=np.int64)] for z in pred_labels]


def k_given_scores(preds, truth: Sequence[np.ndarray], tolerance: int = metrics.BOUNDARY_TOLERANCE) -> dict[str, Any]:
    """The K-given protocol ([`trainers.core.metrics`][trainers.core.metrics]): each demo's segment count and order
    given by its true labels, the boundaries placed by the model's lambda
    ([`k_given_labels`][trainers.core.metrics.k_given_labels]). ``task_accuracy`` (OMPN's ``task_acc``),
    ``boundary_f1`` (at ``tolerance``) and the field's metrics of those labels."""
    filled = metrics.k_given_labels_many(
        [np.log(np.clip(p["lam"], 1e-9, None)) for p in preds], [[r[0] for r in metrics.segment_runs(t)] for t in truth]
    )
    return {
        "task_accuracy": metrics.label_accuracy(filled, truth),
        "boundary_f1": metrics.boundary_f1(filled, truth, tolerance=tolerance),
        **metrics.field_scores(filled, truth),
    }


def _field(pred_labels, truth, scores: dict[str, Any]) -> dict[str, Any]:
    """[`metrics.field_scores`][trainers.core.metrics.field_scores] of labels matched as MoF matches them (Hungarian)."""
    return metrics.field_scores(mapped_labels(pred_labels, scores["hungarian_mapping"]), truth)


def evaluate(
    trained: TrainedModel,
    episodes: Sequence[Episode],
    batch_size: int = 32,
    tolerance: int = metrics.BOUNDARY_TOLERANCE,
    label_names: Sequence[str] | None = None,
    switch_cost: float | None = None,
) -> dict[str, Any]:
    """Test metrics of ``trained`` on ``episodes`` (whose labels are named ``label_names``, default: the training dataset's).

    Keys: ``action_mse`` (dataset action units), ``action_mse_normalized``,
    ``steps``; for models that label steps (all but BC) also ``primitive_step_share``
    (model primitive name -> fraction of the steps whose argmax label it is) and, when the
    episodes carry ground-truth labels, ``label_accuracy`` (library primitives keep their
    names, gap primitives are matched to the remaining labels),
    ``hungarian_accuracy`` (all primitives matched freely), ``mapping``
    (model primitive name -> dataset primitive name), ``confusion`` (rows =
    model primitives, columns = dataset primitives), ``boundary_f1``, ``field`` (the segmentation field's
    metrics on the Hungarian-matched labels: [`field_scores`][trainers.core.metrics.field_scores]), ``k_given``
    (the K-given protocol: [`k_given_scores`][trainers.core.evaluation.k_given_scores]),
    ``blend_mse_by_primitive`` (blended-action MSE on the steps of each true
    primitive) and ``primitive_mse`` (MSE of the matched primitive's *own*
    action on the steps of each true primitive). Without labels, ``needs_labels``
    lists those metrics (`LABEL_METRICS`) instead.
    """
    preds = predict_episodes(trained, episodes, batch_size)
    actions = [e.actions for e in episodes]
    truth = [np.asarray(e.primitives) for e in episodes]
    out: dict[str, Any] = {
        "episodes": len(episodes),
        "steps": int(sum(len(a) for a in actions)),
        "action_mse": metrics.action_mse([p["action"] for p in preds], actions),
        "action_mse_normalized": metrics.action_mse(
            [trained.action_norm.normalize(p["action"]) for p in preds],
            [trained.action_norm.normalize(a) for a in actions],
        ),
    }
    if "lam" not in preds[0]:
        return out
    names = list(trained.dataset_primitive_names if label_names is None else label_names)
    model_names = trained.primitive_names
    labels = [p["lam"].argmax(-1) for p in preds]
    shares = metrics.step_shares(labels, len(model_names))
    out["primitive_step_share"] = {n: float(v) for n, v in zip(model_names, shares)}
    if not names or any(np.any(t < 0) for t in truth):
        out["needs_labels"] = list(LABEL_METRICS)
        return out
    fixed = label_mapping(trained, names)
    scores = label_scores(labels, truth, len(model_names), len(names), fixed)
    mapping = scores["mapping"]
    conf = metrics.confusion_matrix(labels, truth, len(model_names), len(names))
    blend_by, prim_by = _mse_by_true_primitive(preds, actions, truth, mapping, names)
    out.update(
        {
            "label_accuracy": scores["label_accuracy"],
            "hungarian_accuracy": scores["hungarian_accuracy"],
            "mapping": {model_names[j]: names[g] for j, g in sorted(mapping.items())},
            "confusion": conf.tolist(),
            "confusion_rows": model_names,
            "confusion_cols": names,
            "boundary_f1": metrics.boundary_f1(labels, truth, tolerance=tolerance),
            "field": _field(labels, truth, scores),
            "k_given": k_given_scores(preds, truth, tolerance),
            "switch_lag": _switch_lag_summary(labels, truth, mapping, names),
            "blend_mse_by_primitive": blend_by,
            "primitive_mse": prim_by,
        }
    )
    cost = switch_cost_of(trained) if switch_cost is None else float(switch_cost)
    if cost is not None:
        out["decoded"] = _decoded_scores(trained, preds, episodes, cost, truth, len(names), fixed, tolerance)
    return out


def _mse_by_true_primitive(
    preds, actions, truth, mapping: dict[int, int], names: Sequence[str]
) -> tuple[dict[str, float], dict[str, float]]:
    """On the steps of each true primitive: the blended action's MSE, and that of the matched model primitive's own action."""
    all_truth = np.concatenate(truth)
    all_pred = np.concatenate([p["action"] for p in preds]).astype(np.float64)
    all_prim = np.concatenate([p["primitive_actions"] for p in preds]).astype(np.float64)
    all_act = np.concatenate(actions).astype(np.float64)
    blend_by, prim_by = {}, {}
    inverse = {g: j for j, g in mapping.items()}
    for g, name in enumerate(names):
        sel = all_truth == g
        if not sel.any():
            continue
        blend_by[name] = float(np.mean((all_pred[sel] - all_act[sel]) ** 2))
        if g in inverse:
            prim_by[name] = float(np.mean((all_prim[sel, inverse[g]] - all_act[sel]) ** 2))
    return blend_by, prim_by


def _decoded_scores(
    trained: TrainedModel, preds, episodes, cost: float, truth, n_labels: int, fixed, tolerance: int
) -> dict[str, Any]:
    """The scores of the labels decoded with switch cost ``cost`` (and, where the model allows, refined by the actions)."""
    decoded, refined = decode_labels(trained, preds, episodes, cost)
    d_scores = label_scores(decoded, truth, len(trained.primitive_names), n_labels, fixed)
    return {
        "switch_cost": cost,
        "refined": refined,
        "label_accuracy": d_scores["label_accuracy"],
        "hungarian_accuracy": d_scores["hungarian_accuracy"],
        "boundary_f1": metrics.boundary_f1(decoded, truth, tolerance=tolerance),
        "field": _field(decoded, truth, d_scores),
    }


def _switch_lag_summary(labels, truth, mapping: dict[int, int], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``{"a->b": {"mean", "median", "found", "missed"}}`` of
    [`trainers.core.metrics.switch_lags`][trainers.core.metrics.switch_lags] (steps; + = late)."""
    lut = np.full(max(mapping, default=-1) + 2, -1, dtype=np.int64)
    for j, g in mapping.items():
        lut[j] = g
    mapped = [lut[np.minimum(np.asarray(z), len(lut) - 1)] for z in labels]
    per = {f"{names[a]}->{names[b]}": lags for (a, b), lags in sorted(metrics.switch_lags(mapped, truth).items())}
    if per:
        per["all"] = [v for lags in per.values() for v in lags]
    out = {}
    for key, lags in per.items():
        found = np.array([v for v in lags if v is not None], dtype=np.float64)
        out[key] = {
            "mean": float(found.mean()) if found.size else float("nan"),
            "median": float(np.median(found)) if found.size else float("nan"),
            "found": int(found.size),
            "missed": int(len(lags) - found.size),
        }
    return out


def _lag_lines(lags: dict[str, dict[str, Any]], most: int = 4):
    """The per-switch entries when there are at most ``most`` kinds of switch, else only ``all``."""
    items = [(k, v) for k, v in lags.items() if k != "all"]
    return items if len(items) <= most else [(k, v) for k, v in lags.items() if k == "all"]


def _at(scores: dict[str, float]) -> str:
    return " / ".join(f"{v:.3f}" for v in scores.values())


def _field_lines(m: dict[str, Any], d: dict[str, Any] | None, side) -> list[str]:
    """The report lines of the field's metrics (none for a summary saved before they were computed)."""
    if "field" not in m:
        return []
    f, g = m["field"], (d or {}).get("field")
    lines = [
        side("boundary F1 @0/1/2:  " + _at(f["boundary_f1_at"])) + (_at(g["boundary_f1_at"]) if g else ""),
        side(f"edit score:          {f['edit']:.3f}") + (f"{g['edit']:.3f}" if g else ""),
        side("F1 @IoU .10/.25/.50: " + _at(f["f1_at_iou"])) + (_at(g["f1_at_iou"]) if g else ""),
    ]
    if "k_given" in m:
        k = m["k_given"]
        lines.append(
            f"K given (segment count and order): task accuracy {k['task_accuracy']:.4f}, boundary F1 "
            f"{k['boundary_f1']['f1']:.3f}, @0/1/2 {_at(k['boundary_f1_at'])}, F1 @IoU {_at(k['f1_at_iou'])}"
        )
    return lines


def format_report(m: dict[str, Any]) -> str:
    """Human-readable lines for an [`evaluate`][trainers.core.evaluation.evaluate] result."""
    lines = [
        f"test episodes: {m['episodes']}, steps: {m['steps']}",
        f"action MSE:          {m['action_mse']:.5f}  (normalized {m['action_mse_normalized']:.4f})",
    ]
    if "primitive_step_share" in m:
        lines.append(
            "primitive step share: "
            + ", ".join(f"{k} {v:.1%}" for k, v in m["primitive_step_share"].items())
            + "  (argmax label)"
        )
    if "needs_labels" in m:
        lines.append(
            "not reported:        label accuracy, Hungarian accuracy and boundary F1 (and the mapping, confusion, "
            "switch lag and per-primitive MSE) need ground-truth primitive labels; these episodes have none"
        )
    if "label_accuracy" in m:
        bf = m["boundary_f1"]
        d = m.get("decoded")
        dbf = d["boundary_f1"] if d else None
        side = (lambda text: f"{text:<62}") if d else (lambda text: text)  # noqa: E731
        lines += [
            side(f"{'':21}raw labels")
            + f"decoded (switch cost {d['switch_cost']:g} nats{', boundaries by the actions' if d.get('refined') else ''})"
            if d
            else None,
            side(f"label accuracy:      {m['label_accuracy']:.4f}") + (f"{d['label_accuracy']:.4f}" if d else ""),
            side(f"hungarian accuracy:  {m['hungarian_accuracy']:.4f}")
            + (f"{d['hungarian_accuracy']:.4f}" if d else ""),
            side(f"boundary F1:         {bf['f1']:.3f} (precision {bf['precision']:.3f}, recall {bf['recall']:.3f})")
            + (f"{dbf['f1']:.3f} (precision {dbf['precision']:.3f}, recall {dbf['recall']:.3f})" if d else ""),
            *_field_lines(m, d, side),
            "mapping:             " + ", ".join(f"{k}->{v}" for k, v in m["mapping"].items()),
            "switch lag (steps):  "
            + (
                ", ".join(
                    f"{k} {v['mean']:+.1f} ({v['found']} found, {v['missed']} missed)"
                    for k, v in _lag_lines(m.get("switch_lag", {}))
                )
                or "-"
            )
            + "  (+ = late; nearest predicted switch within 25 steps)",
            "per true primitive:  "
            + ", ".join(
                f"{k}: blend {m['blend_mse_by_primitive'][k]:.4g} / own {m['primitive_mse'].get(k, float('nan')):.4g}"
                for k in m["blend_mse_by_primitive"]
            ),
            "confusion (rows model " + str(m["confusion_rows"]) + ", cols true " + str(m["confusion_cols"]) + "):",
        ]
        lines += ["  " + " ".join(f"{v:7d}" for v in row) for row in m["confusion"]]
    return "\n".join(line for line in lines if line is not None)

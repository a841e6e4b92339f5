"""Segmentation and imitation metrics (numpy in, floats out), computed over all test steps.

* [`action_mse`][trainers.core.metrics.action_mse]: mean over steps and action dimensions (the paper's MSE).
* [`label_accuracy`][trainers.core.metrics.label_accuracy]: matching labels / all steps (indices must already agree).
* [`confusion_matrix`][trainers.core.metrics.confusion_matrix]: ``C[p, g]`` = steps predicted ``p`` with ground truth ``g``
  (rectangular: ``n_pred x n_true``).
* [`hungarian_accuracy`][trainers.core.metrics.hungarian_accuracy]: accuracy after the one-to-one relabelling of
  predicted primitives that maximizes matched steps (``linear_sum_assignment``);
  predicted primitives left unmatched count as errors. ``fixed`` pins known
  primitives (e.g. a pretrained library's) to their ground-truth label, so only
  gap primitives are matched.
* [`boundary_f1`][trainers.core.metrics.boundary_f1]: precision/recall/F1 of segment boundaries, a predicted
  boundary counting as a hit if an unused true boundary lies within ``tolerance`` steps.
* [`step_shares`][trainers.core.metrics.step_shares]: the fraction of steps given to each predicted primitive (needs no labels).

The metric set of the segmentation field, beside ours (predicted labels already mapped to the true ids, e.g. by
the Hungarian mapping; [`field_scores`][trainers.core.metrics.field_scores] computes them all):

* boundary F1 at tolerance 0, 1 and 2 steps (``FIELD_TOLERANCES``), as OMPN
  and CompILE report it;
* MoF (mean over frames) is the per-step accuracy with the labels matched: ``hungarian_accuracy``;
* [`edit_score`][trainers.core.metrics.edit_score]: the segmental edit score (1 - the Levenshtein distance between
  the predicted and true segment label sequences / the longer one's length, per demo, averaged over demos);
* [`segmental_f1`][trainers.core.metrics.segmental_f1]: F1 at segment IoU 0.10 / 0.25 / 0.50
  (``IOU_THRESHOLDS``): a predicted segment is a hit when its IoU with an
  unused true segment of the same label, the one it overlaps most, reaches the threshold (the action-segmentation
  protocol of e.g. MS-TCN).

Edit and segmental F1 are fractions here (the field prints them x 100).

Two protocols score a segmentation. **K-free** (ours): the labels come from the model alone and are matched to
the true ones (Hungarian). **K-given** (OMPN's and CompILE's on the dial): each demo's number of segments and their
order are given (the task sketch), the model only places the boundaries, and the segments take the given labels in
order; [`k_given_labels`][trainers.core.metrics.k_given_labels] does it for a model that scores every step's label
(the best piecewise-constant labelling with exactly K segments under its log-probabilities), and the per-step
accuracy of the result is OMPN's ``task_acc``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "FIELD_TOLERANCES",
    "IOU_THRESHOLDS",
    "action_mse",
    "edit_score",
    "field_scores",
    "levenshtein",
    "segment_runs",
    "segmental_f1",
    "boundaries",
    "boundary_f1",
    "confusion_matrix",
    "hungarian_accuracy",
    "hungarian_mapping",
    "k_given_labels",
    "k_given_labels_many",
    "k_segments",
    "k_segments_many",
    "label_accuracy",
    "step_shares",
]


def _cat(x: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    return np.concatenate([np.asarray(a) for a in x]) if isinstance(x, (list, tuple)) else np.asarray(x)


def action_mse(predicted: Sequence[np.ndarray] | np.ndarray, target: Sequence[np.ndarray] | np.ndarray) -> float:
    """Mean squared error over all steps and action dimensions (lists are concatenated over episodes)."""
    p, t = _cat(predicted).astype(np.float64), _cat(target).astype(np.float64)
    if p.shape != t.shape:
        raise ValueError(f"action_mse: shapes differ, {p.shape} vs {t.shape}")
    return float(np.mean((p - t) ** 2)) if p.size else float("nan")


def label_accuracy(predicted, true) -> float:
    """Fraction of steps whose predicted label equals the true one."""
    p, t = _cat(predicted), _cat(true)
    if p.shape != t.shape:
        raise ValueError(f"label_accuracy: shapes differ, {p.shape} vs {t.shape}")
    return float(np.mean(p == t)) if p.size else float("nan")


def step_shares(predicted, n: int) -> np.ndarray:
    """``(n,)`` fraction of all steps whose predicted label is ``k`` (all zeros for no steps)."""
    p = _cat(predicted).astype(np.int64)
    if p.size and (p.min() < 0 or p.max() >= n):
        raise ValueError(f"labels out of range: predicted in 0..{n - 1}")
    counts = np.bincount(p, minlength=n).astype(np.float64)
    return counts / p.size if p.size else counts


def confusion_matrix(predicted, true, n_pred: int, n_true: int) -> np.ndarray:
    """``(n_pred, n_true)`` int64 counts; ``C[p, g]`` = steps predicted ``p`` whose true label is ``g``."""
    p, t = _cat(predicted).astype(np.int64), _cat(true).astype(np.int64)
    if p.size and (p.min() < 0 or p.max() >= n_pred or t.min() < 0 or t.max() >= n_true):
        raise ValueError(f"labels out of range: predicted in 0..{n_pred - 1}, true in 0..{n_true - 1}")
    c = np.zeros((n_pred, n_true), np.int64)
    np.add.at(c, (p, t), 1)
    return c


def hungarian_mapping(confusion: np.ndarray, fixed: Mapping[int, int] | None = None) -> dict[int, int]:
    """Predicted -> true label map maximizing matched steps; ``fixed`` pairs are kept, the rest matched."""
    fixed = dict(fixed or {})
    rows = [r for r in range(confusion.shape[0]) if r not in fixed]
    cols = [c for c in range(confusion.shape[1]) if c not in set(fixed.values())]
    mapping = dict(fixed)
    if rows and cols:
        sub = confusion[np.ix_(rows, cols)]
        from scipy.optimize import linear_sum_assignment  # scipy (the train extra) only when a mapping is solved

        r, c = linear_sum_assignment(sub, maximize=True)
        mapping.update({rows[i]: cols[j] for i, j in zip(r, c)})
    return mapping


def hungarian_accuracy(
    predicted, true, n_pred: int, n_true: int, fixed: Mapping[int, int] | None = None
) -> tuple[float, dict[int, int]]:
    """Accuracy under the best one-to-one relabelling (unmatched predicted primitives are errors) and the mapping."""
    c = confusion_matrix(predicted, true, n_pred, n_true)
    mapping = hungarian_mapping(c, fixed)
    total = c.sum()
    hits = sum(c[p, g] for p, g in mapping.items())
    return (float(hits / total) if total else float("nan")), mapping


def boundaries(labels: np.ndarray) -> np.ndarray:
    """Indices ``t`` where ``labels[t] != labels[t-1]`` (the first step of each new segment)."""
    labels = np.asarray(labels)
    return np.flatnonzero(labels[1:] != labels[:-1]) + 1


#: boundary F1's default window (steps): a predicted boundary within this many steps of an unused true one is a hit
BOUNDARY_TOLERANCE = 5


def boundary_f1(
    predicted: Sequence[np.ndarray], true: Sequence[np.ndarray], tolerance: int = BOUNDARY_TOLERANCE
) -> dict[str, float]:
    """Boundary precision, recall and F1 summed over episodes (one-to-one matches within ``tolerance`` steps).

    Works on raw predicted labels: boundaries do not depend on label identities.
    """
    hits = n_pred = n_true = 0
    for p, t in zip(predicted, true):
        bp, bt = boundaries(p), boundaries(t)
        n_pred += bp.size
        n_true += bt.size
        if bp.size and bt.size:
            d = np.abs(bp[:, None] - bt[None, :])
            cost = np.where(d <= tolerance, d, 10**9)
            from scipy.optimize import linear_sum_assignment

            r, c = linear_sum_assignment(cost)
            hits += int(np.sum(cost[r, c] <= tolerance))
    precision = hits / n_pred if n_pred else float(n_true == 0)
    recall = hits / n_true if n_true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": float(precision), "recall": float(recall), "f1": float(f1)}


def switch_lags(
    predicted: Sequence[np.ndarray], true: Sequence[np.ndarray], window: int = 25
) -> dict[tuple[int, int], list[int | None]]:
    """Signed delay of each true switch ``a -> b`` in the predicted labels: ``{(a, b): [lag or None, ...]}``.

    ``predicted`` must use the true label ids (map gap primitives first).
    For a true switch at step ``t`` into ``b``, the lag is ``t' - t`` for the
    predicted switch into ``b`` nearest to ``t`` within ``window`` steps
    (positive = late), ``None`` when there is none. A metacontroller that keys
    on the trace of the expert's own command (the "copycat" cue) is late by
    the steps that trace takes to show.
    """
    out: dict[tuple[int, int], list[int | None]] = {}
    for p, t in zip(predicted, true):
        p, t = np.asarray(p), np.asarray(t)
        bp = boundaries(p)
        for b in boundaries(t):
            cand = bp[(p[bp] == t[b]) & (np.abs(bp - b) <= window)]
            lag = int(cand[np.argmin(np.abs(cand - b))] - b) if cand.size else None
            out.setdefault((int(t[b - 1]), int(t[b])), []).append(lag)
    return out


# ---------------------------------------------------------------- the segmentation field's metrics

#: boundary F1 tolerances (steps) that OMPN and CompILE report
FIELD_TOLERANCES = (0, 1, 2)
#: segment IoU thresholds of segmental F1 (action segmentation: F1@10, F1@25, F1@50)
IOU_THRESHOLDS = (0.10, 0.25, 0.50)


def segment_runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """``[(label, start, end)]``: the runs of equal labels (``end`` exclusive), in order."""
    labels = np.asarray(labels)
    if labels.size == 0:
        return []
    starts = np.concatenate([[0], boundaries(labels)])
    ends = np.concatenate([starts[1:], [labels.size]])
    return [(int(labels[a]), int(a), int(b)) for a, b in zip(starts, ends)]


def levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    """The edit distance between two sequences (insertions, deletions and substitutions cost 1)."""
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


def edit_score(predicted: Sequence[np.ndarray], true: Sequence[np.ndarray]) -> float:
    """The segmental edit score, mean over demos of ``1 - lev(p, t) / max(|p|, |t|)`` on the segment label
    sequences (1: the same order of segments; over-segmentation lowers it)."""
    scores = []
    for p, t in zip(predicted, true):
        sp, st = [r[0] for r in segment_runs(p)], [r[0] for r in segment_runs(t)]
        longest = max(len(sp), len(st))
        scores.append(1.0 - levenshtein(sp, st) / longest if longest else 1.0)
    return float(np.mean(scores)) if scores else float("nan")


def segmental_f1(predicted: Sequence[np.ndarray], true: Sequence[np.ndarray], iou: float) -> dict[str, float]:
    """Segment precision, recall and F1 at IoU ``iou``, summed over demos.

    Each predicted segment, in order, is matched to the true segment of its label it overlaps most (IoU); it is a
    hit when that IoU is at least ``iou`` and the true segment is not yet hit, else a false positive. True segments
    never hit are misses.
    """
    tp = fp = fn = 0
    for p, t in zip(predicted, true):
        truth = segment_runs(t)
        used = [False] * len(truth)
        for label, a, b in segment_runs(p):
            best, best_j = 0.0, -1
            for j, (tl, ta, tb) in enumerate(truth):
                if tl != label:
                    continue
                inter = max(0, min(b, tb) - max(a, ta))
                union = max(b, tb) - min(a, ta)
                if union and inter / union > best:
                    best, best_j = inter / union, j
            if best_j >= 0 and best >= iou and not used[best_j]:
                tp += 1
                used[best_j] = True
            else:
                fp += 1
        fn += used.count(False)
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": float(precision), "recall": float(recall), "f1": float(f1)}


def field_scores(predicted: Sequence[np.ndarray], true: Sequence[np.ndarray]) -> dict[str, Any]:
    """The field's metric set on labels mapped to the true ids: ``boundary_f1_at`` (F1 per tolerance in
    `FIELD_TOLERANCES`, keys ``"0"``, ``"1"``, ``"2"``), ``edit`` and ``f1_at_iou`` (keys ``"0.10"``, ...)."""
    return {
        "boundary_f1_at": {str(k): boundary_f1(predicted, true, tolerance=k)["f1"] for k in FIELD_TOLERANCES},
        "edit": edit_score(predicted, true),
        "f1_at_iou": {f"{v:.2f}": segmental_f1(predicted, true, v)["f1"] for v in IOU_THRESHOLDS},
    }


# ---------------------------------------------------------------- the K-given protocol


def k_segments(log_probs: np.ndarray, k: int) -> np.ndarray:
    """``(T,)`` labels maximizing ``sum_t log_probs[t, z_t]`` over labellings with exactly ``min(k, T)`` runs
    (adjacent runs differ): dynamic programming over (runs so far, current label), ``O(T k M)``."""
    return k_segments_many([log_probs], [k])[0]


def k_segments_many(log_probs: Sequence[np.ndarray], ks: Sequence[int]) -> list[np.ndarray]:
    """[`k_segments`][trainers.core.metrics.k_segments] of many demos at once (``log_probs[b] (T_b, M)``, ``ks[b]``
    runs): one pass over the steps of the longest demo for all of them, then a trace back per demo."""
    logps = [np.asarray(lp, dtype=np.float64) for lp in log_probs]
    if not logps:
        return []
    m = logps[0].shape[1]
    lengths = np.array([len(lp) for lp in logps])
    ks = [max(1, min(int(k), int(n))) for k, n in zip(ks, lengths)]
    if m == 1 and max(ks) > 1:
        raise ValueError("k_segments: more than one segment needs at least two labels")
    n, t_max, k_max = len(logps), int(lengths.max()), max(ks)
    logp = np.zeros((n, t_max, m))
    for b, lp in enumerate(logps):
        logp[b, : len(lp)] = lp
    score = np.full((n, k_max, m), -np.inf)
    score[:, 0] = logp[:, 0]
    back = np.zeros((t_max, n, k_max, m), dtype=np.int64)  # the previous step's label (the same one: the run went on)
    labels = np.arange(m)
    for t in range(1, t_max):
        prev = score[:, :-1]  # (n, k - 1, m): one run fewer, the switch comes from there
        top = np.argmax(prev, axis=-1)
        masked = prev.copy()
        np.put_along_axis(masked, top[..., None], -np.inf, axis=-1)
        second = np.argmax(masked, axis=-1) if m > 1 else top
        switch_from = np.where(labels == top[..., None], second[..., None], top[..., None])
        switch = np.take_along_axis(prev, switch_from, axis=-1)
        take = switch > score[:, 1:]
        choice = np.broadcast_to(labels, (n, k_max, m)).copy()
        choice[:, 1:] = np.where(take, switch_from, labels)
        best = score.copy()
        best[:, 1:] = np.where(take, switch, score[:, 1:])
        score = np.where((t < lengths)[:, None, None], best + logp[:, t][:, None, :], score)  # ended demos keep theirs
        back[t] = choice
    out = []
    for b, (t_len, k) in enumerate(zip(lengths, ks)):
        z = np.empty(t_len, dtype=np.int64)
        j, z[-1] = k - 1, int(np.argmax(score[b, k - 1]))
        for t in range(t_len - 1, 0, -1):
            prev_label = back[t, b, j, z[t]]
            if prev_label != z[t]:
                j -= 1
            z[t - 1] = prev_label
        out.append(z)
    return out


def k_given_labels(log_probs: np.ndarray, order: Sequence[int]) -> np.ndarray:
    """The K-given protocol for one demo: the best ``len(order)``-segment labelling of the model's per-step
    ``log_probs (T, M)`` ([`k_segments`][trainers.core.metrics.k_segments]), its i-th segment labelled ``order[i]``
    (the given sketch). A model with one primitive tells no boundary: its K segments are of equal length."""
    return k_given_labels_many([log_probs], [order])[0]


def k_given_labels_many(log_probs: Sequence[np.ndarray], orders: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """[`k_given_labels`][trainers.core.metrics.k_given_labels] of many demos (one pass: `k_segments_many`)."""
    log_probs = [np.asarray(lp) for lp in log_probs]
    if not log_probs:
        return []
    ks = [max(1, min(len(o), len(lp))) for lp, o in zip(log_probs, orders)]
    if log_probs[0].shape[1] < 2:  # one primitive: equal segments
        runs = [np.minimum(np.arange(len(lp)) * k // max(len(lp), 1), k - 1) for lp, k in zip(log_probs, ks)]
    else:
        zs = k_segments_many(log_probs, ks)
        runs = [np.concatenate([[0], np.cumsum(z[1:] != z[:-1])]) for z in zs]
    return [np.asarray(o, dtype=np.int64)[r] for o, r in zip(orders, runs)]

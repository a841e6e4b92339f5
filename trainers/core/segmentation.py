"""Segmentations without flicker: the most likely labeling of a demo under a cost per switch.

A model that labels steps (PICO, TACO, CTC) gives each step a distribution
``lambda_t`` over its primitives. Its *raw* labels are ``argmax_k lambda_t(k)``
step by step; near a boundary they can switch back and forth. The *decoded*
labels are the path ``z_1..z_T`` that maximizes

    sum_t log lambda_t(z_t)  -  switch_cost * #{t : z_t != z_{t-1}}

(Viterbi over a chain whose only transition cost is a constant per switch, in
nats). ``switch_cost = 0`` gives the raw labels back.

The cost is chosen without labels ([`choose_switch_cost`][trainers.core.segmentation.choose_switch_cost]), by minimum
description length on the validation demos. A switch must at least pay for
describing its segment (its label, ``ln K`` nats, and its start step, ``ln T``
nats): that is the smallest cost tried. Above it, the cost is the one whose
decoded segmentation gives the shortest code of the recorded actions given the
hard segmentation (each step's action from its decoded primitive's own policy,
Gaussian with one variance per action dimension fitted to the residuals) plus
the code of the segments. Labels only measure.

For a model whose ``lambda`` reads the states only (PICO), [`refine`][trainers.core.segmentation.refine] then keeps each decoded demo's
primitives in their order and moves the boundaries between them to where the recorded actions put them:
the best monotone path under ``log lambda_t(z_t)`` plus the Gaussian log-likelihood of the action ``a_t``
under primitive ``z_t``'s own action (one variance per action dimension, fitted to the decoded labels'
residuals). The metacontroller decides what happens and in which order, the actions decide when. TACO's
and CTC's ``lambda`` already read the actions, so they are not refined.

Segments are written by ``pico-train segment`` as JSON ([`segments`][trainers.core.segmentation.segments]).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from trainers.core.alignment import monotonic_viterbi

__all__ = [
    "SEGMENTS_FORMAT",
    "SWITCH_COSTS",
    "choose_switch_cost",
    "decode",
    "description_length",
    "refine",
    "segments",
    "switch_cost_floor",
    "viterbi",
]

#: the ``format`` field of a ``pico-train segment`` file. The file is JSON: ``checkpoint``, ``data``, ``data_sha256``,
#: ``split``, ``switch_cost`` (nats), ``primitive_names`` (the model's), and ``episodes``: per demo ``episode`` (its index
#: in the dataset), ``steps``, ``raw_switches`` (switches of the step-by-step argmax labels) and ``segments``
#: ([`segments`][trainers.core.segmentation.segments]: ``start``, ``end`` exclusive, ``primitive`` index, ``name``),
#: covering every step once, in order;
#: ``refined`` says whether the boundaries were placed by the actions ([`refine`][trainers.core.segmentation.refine]).
SEGMENTS_FORMAT = "pico_gym.segments/1"

#: the switch costs (nats) [`choose_switch_cost`][trainers.core.segmentation.choose_switch_cost] tries (those above its
#: floor, ``ln K + ln T``): 0 and 2^-2 .. 2^10
SWITCH_COSTS: tuple[float, ...] = (0.0,) + tuple(2.0**k for k in range(-2, 11))

_FLOOR = 1e-12  # lambda below this counts as this (log 0 would forbid a label outright)


def viterbi(
    lam: Sequence[np.ndarray], switch_cost: float | Sequence[float]
) -> list[np.ndarray] | list[list[np.ndarray]]:
    """The labeling of each episode that maximizes ``sum_t log lam_t(z_t) - switch_cost * switches``.

    Args:
        lam: per episode, ``(T, K)`` primitive probabilities (rows sum to 1; zeros are floored at 1e-12).
        switch_cost: nats per switch (>= 0), or a sequence of costs (all decoded in one pass).

    Returns:
        per episode an int64 ``(T,)`` label array; for a sequence of costs, one such list per cost.
    Ties keep the current label (a switch must gain strictly more than its cost).
    """
    costs = np.atleast_1d(np.asarray(switch_cost, dtype=np.float64))
    if costs.ndim != 1 or np.any(~np.isfinite(costs)) or np.any(costs < 0):
        raise ValueError(f"switch_cost must be finite and >= 0, got {switch_cost!r}")
    if not len(lam):
        return [[] for _ in costs] if np.ndim(switch_cost) else []
    k = int(np.asarray(lam[0]).shape[-1])
    lengths = np.array([len(x) for x in lam])
    if np.any(lengths == 0):
        raise ValueError("viterbi: an episode has no steps")
    n_ep, t_max, g = len(lam), int(lengths.max()), costs.size
    emit = np.zeros((t_max, n_ep, k))  # zero past an episode's end: staying costs nothing there
    for e, x in enumerate(lam):
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != k:
            raise ValueError(f"viterbi: episode {e} has lambda of shape {x.shape}, expected (T, {k})")
        emit[: len(x), e] = np.log(np.maximum(x, _FLOOR))
    score = np.broadcast_to(emit[0], (g, n_ep, k)).copy()
    back = np.empty((t_max, g, n_ep), dtype=np.int64)  # the best predecessor of a switch into any label
    stay = np.empty((t_max, g, n_ep, k), dtype=bool)  # whether label k at t came from k at t-1
    cost = costs[:, None]
    last = lengths - 1
    final = np.zeros((g, n_ep), dtype=np.int64)  # the best label at each episode's own last step
    final[:, last == 0] = score.argmax(-1)[:, last == 0]
    for t in range(1, t_max):
        best = score.argmax(-1)
        switch = np.take_along_axis(score, best[..., None], -1)[..., 0] - cost
        stay[t] = score >= switch[..., None]
        back[t] = best
        score = np.where(stay[t], score, switch[..., None]) + emit[t]
        ends = last == t
        if ends.any():
            final[:, ends] = score.argmax(-1)[:, ends]
    # backtrack every (cost, episode) at once from its own last step
    z = np.zeros((g, n_ep), dtype=np.int64)
    out = np.zeros((t_max, g, n_ep), dtype=np.int64)
    for t in range(t_max - 1, -1, -1):
        z = np.where(last[None, :] == t, final, z)
        out[t] = z
        if t:
            came_stay = np.take_along_axis(stay[t], z[..., None], -1)[..., 0]
            z = np.where(came_stay, z, back[t])
    paths = [[out[: lengths[e], c, e].copy() for e in range(n_ep)] for c in range(g)]
    return paths if np.ndim(switch_cost) else paths[0]


def description_length(
    labels: Sequence[np.ndarray], primitive_actions: Sequence[np.ndarray], actions: Sequence[np.ndarray], k: int
) -> dict[str, float]:
    """Code length (nats) of the demos' actions given a hard segmentation, plus that of the segmentation.

    ``actions``: per episode ``(T, A)``; ``primitive_actions``: ``(T, K, A)`` each primitive's own action
    (the same units: the normalized ones of training). Actions: a Gaussian per action dimension around the
    labeled primitive's action, its variance fitted to the residuals (maximum likelihood), so the term is
    ``sum_d (N / 2) ln(mse_d)`` up to a constant. Segmentation: per segment ``ln K + ln T`` (label, start).
    """
    resid = _own_residuals(labels, primitive_actions, actions)
    n = resid.shape[0]
    mse = np.maximum((resid**2).mean(0), 1e-12)
    action_nats = float(0.5 * n * np.log(mse).sum())
    n_seg = [1 + int(np.count_nonzero(np.diff(np.asarray(z)))) for z in labels]
    seg_nats = float(sum(s * (math.log(k) + math.log(len(z))) for s, z in zip(n_seg, labels)))
    return {
        "total": action_nats + seg_nats,
        "actions": action_nats,
        "segments": seg_nats,
        "n_segments": int(sum(n_seg)),
        "mse": float(mse.mean()),
    }


def switch_cost_floor(k: int, lengths: Sequence[int]) -> float:
    """``ln K + ln T``: the nats one more segment takes to describe (its primitive, its start), ``T`` the mean demo length."""
    return float(math.log(k) + math.log(float(np.mean(lengths))))


def choose_switch_cost(
    lam: Sequence[np.ndarray],
    primitive_actions: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    costs: Sequence[float] = SWITCH_COSTS,
) -> dict[str, Any]:
    """The switch cost for these (validation) demos, from their description length; no labels.

    The decoder's objective, ``sum_t log lambda_t(z_t) - cost * switches``, is minus the code length of
    the labels under the model plus one cost per switch; a switch must at least pay for describing its
    segment, so the cost is at least [`switch_cost_floor`][trainers.core.segmentation.switch_cost_floor] (``ln K + ln T``). Of that floor and the
    larger ``costs``, the one whose decoded segmentation gives the shortest [`description_length`][trainers.core.segmentation.description_length]
    of the demos (actions given the hard segmentation, plus the segments) is taken. Neighbouring costs
    often decode the same segmentation: then the middle one of that run of costs is taken, away from both
    edges of the plateau. Returns ``{"switch_cost", "rule": "mdl", "floor", "scores": [{cost, total,
    actions, segments, n_segments, mse}, ...]}``.
    """
    if not len(lam):
        raise ValueError("choose_switch_cost needs at least one demo")
    k = int(np.asarray(lam[0]).shape[-1])
    floor = switch_cost_floor(k, [len(x) for x in lam])
    costs = [floor] + sorted(float(c) for c in costs if c > floor)
    paths = viterbi(lam, costs)
    scores = [{"cost": c, **description_length(z, primitive_actions, actions, k)} for c, z in zip(costs, paths)]
    best = min(range(len(scores)), key=lambda i: scores[i]["total"])
    same = lambda i: all(np.array_equal(a, b) for a, b in zip(paths[i], paths[best]))  # noqa: E731
    lo, hi = best, best
    while lo > 0 and same(lo - 1):
        lo -= 1
    while hi < len(costs) - 1 and same(hi + 1):
        hi += 1
    return {"switch_cost": scores[(lo + hi) // 2]["cost"], "rule": "mdl", "floor": floor, "scores": scores}


def _own_residuals(
    labels: Sequence[np.ndarray], primitive_actions: Sequence[np.ndarray], actions: Sequence[np.ndarray]
) -> np.ndarray:
    """``(N, A)``: every step's action minus its labeled primitive's own action, all episodes stacked."""
    return np.concatenate(
        [
            np.take_along_axis(np.asarray(p, np.float64), np.asarray(z)[:, None, None], 1)[:, 0]
            - np.asarray(a, np.float64)
            for z, p, a in zip(labels, primitive_actions, actions)
        ]
    )


def refine(
    labels: Sequence[np.ndarray],
    lam: Sequence[np.ndarray],
    primitive_actions: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
) -> list[np.ndarray]:
    """Each episode's ``labels`` with the same primitives in the same order, the boundaries moved to fit the actions.

    Args:
        labels: per episode ``(T,)`` decoded labels ([`decode`][trainers.core.segmentation.decode]); their runs give the order of segments kept.
        lam: per episode ``(T, K)`` primitive probabilities, read from the states only (PICO's metacontroller).
        primitive_actions: per episode ``(T, K, A)`` each primitive's own action; ``actions``: ``(T, A)`` the
            recorded ones, in the same units (any per-dimension scale: the variances are fitted).

    The path maximizes ``sum_t log lambda_t(z_t) + log N(a_t; pi_{z_t}(s_t), diag(v))`` over monotone
    alignments of the episode to its segments (every segment keeps at least one step), ``v`` the mean
    squared residual of ``labels`` per action dimension over all the episodes given. No labels are read.
    """
    if not len(labels):
        return []
    var = np.maximum((_own_residuals(labels, primitive_actions, actions) ** 2).mean(0), 1e-12)
    sketches = [np.asarray(z)[np.r_[True, np.diff(z) != 0]] for z in labels]
    lengths = [len(z) for z in labels]
    B, T, L = len(labels), max(lengths), max(len(k) for k in sketches)
    emission = np.zeros((B, T, L))
    for b, (sk, w, p, a) in enumerate(zip(sketches, lam, primitive_actions, actions)):
        p, a = np.asarray(p, np.float64)[:, sk], np.asarray(a, np.float64)
        emission[b, : len(a), : len(sk)] = np.log(np.maximum(np.asarray(w, np.float64)[:, sk], _FLOOR)) - 0.5 * (
            ((p - a[:, None]) ** 2) / var
        ).sum(-1)
    paths = monotonic_viterbi(
        torch.from_numpy(emission), None, None, torch.tensor(lengths), torch.tensor([len(k) for k in sketches])
    )
    return [sk[pos] for sk, pos in zip(sketches, paths)]


def decode(
    lam: Sequence[np.ndarray],
    switch_cost: float,
    primitive_actions: Sequence[np.ndarray] | None = None,
    actions: Sequence[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """The decoded labels of each episode: [`viterbi`][trainers.core.segmentation.viterbi] at one cost, then, given the primitives' and the recorded
    actions, [`refine`][trainers.core.segmentation.refine] (for models whose ``lam`` reads the states only)."""
    labels = viterbi(lam, float(switch_cost))
    if primitive_actions is None or actions is None:
        return labels  # type: ignore[return-value]
    return refine(labels, lam, primitive_actions, actions)  # type: ignore[arg-type]


def segments(labels: np.ndarray, names: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """``[{"start", "end", "primitive", "name"}]``: each maximal run of one label, ``end`` exclusive (steps)."""
    labels = np.asarray(labels)
    if labels.size == 0:
        return []
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(labels)) + 1, [labels.size]])
    out = []
    for s, e in zip(cuts[:-1], cuts[1:]):
        j = int(labels[s])
        out.append(
            {"start": int(s), "end": int(e), "primitive": j, **({"name": names[j]} if names is not None else {})}
        )
    return out

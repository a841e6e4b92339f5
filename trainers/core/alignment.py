"""Monotone alignment of an episode to a sketch: log-likelihood, Viterbi path and posteriors.

A path ``z_0 .. z_{T_b - 1}`` (0-based steps) gives every real step of episode ``b`` a
sketch position. It starts at ``z_0 = 0``, ends at ``z_{T_b - 1} = S_b - 1`` and moves by
0 (stay) or +1 (advance) each step. Its score, in natural-log units, is::

    sum_t emission[b, t, z_t]
      + sum_{t >= 1} (advance[b, t, z_{t-1}] if z_t == z_{t-1} + 1 else stay[b, t, z_{t-1}])

so the transition into step ``t`` is scored at step ``t`` and the *previous* position.

Conventions shared by every function here:

* ``emission``, ``stay``, ``advance``: float ``(B, T, L)`` (batch, step, sketch position);
  ``stay`` / ``advance`` may be ``None`` (zero transition scores). ``stay[:, 0]`` and
  ``advance[:, 0]`` are never used.
* ``lengths`` (``T_b``) and ``sketch_lengths`` (``S_b``): integer ``(B,)`` with
  ``1 <= S_b <= T_b``, ``T_b <= T`` and ``S_b <= L``.
* Steps ``t >= T_b`` and positions ``l >= S_b`` are padding: they may hold any values
  (huge, infinite or NaN), never change a result and get exactly zero gradient.

TACO (trainers.methods.taco) and no-blank CTC (trainers.methods.ctc) are thin wrappers.

The log-likelihood's gradient is computed by forward-backward, not by autograd through the
recursion ([`_MonotoneLogZ`][trainers.core.alignment._MonotoneLogZ]): the forward pass runs without recording a graph, and the
backward pass returns the posteriors (the gradient of log Z with respect to each emission is its
posterior marginal; with respect to each stay / advance score, the posterior of that transition).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["monotonic_log_likelihood", "monotonic_posteriors", "monotonic_viterbi"]


def _neg(dtype: torch.dtype) -> float:
    # A finite stand-in for log(0): -inf would give NaN gradients through logaddexp, and
    # a quarter of the most negative float leaves room to add real scores without overflow.
    return torch.finfo(dtype).min / 4


def _as_lengths(x, name: str, batch: int, device: torch.device) -> torch.Tensor:
    x = torch.as_tensor(x, device=device)
    if x.shape != (batch,) or x.is_floating_point() or x.is_complex():
        raise ValueError(
            f"{name} must be an integer tensor of shape ({batch},), got {x.dtype} of shape {tuple(x.shape)}"
        )
    return x.long()


def _validate(emission, stay, advance, lengths, sketch_lengths):
    """Check shapes and bounds; return ``(lengths, sketch_lengths)`` as int64 on emission's device."""
    if not isinstance(emission, torch.Tensor) or emission.dim() != 3 or not emission.is_floating_point():
        shape = tuple(emission.shape) if isinstance(emission, torch.Tensor) else type(emission).__name__
        raise ValueError(f"emission must be a float tensor of shape (B, T, L), got {shape}")
    for name, x in (("stay", stay), ("advance", advance)):
        if x is not None and tuple(x.shape) != tuple(emission.shape):
            raise ValueError(f"{name} has shape {tuple(x.shape)}, expected emission's shape {tuple(emission.shape)}")
    B, T, L = emission.shape
    lengths = _as_lengths(lengths, "lengths", B, emission.device)
    sketch_lengths = _as_lengths(sketch_lengths, "sketch_lengths", B, emission.device)
    for name, x, hi in (("lengths", lengths, T), ("sketch_lengths", sketch_lengths, L)):
        bad = ((x < 1) | (x > hi)).nonzero().flatten()
        if bad.numel():
            b = int(bad[0])
            raise ValueError(f"{name}[{b}] = {int(x[b])} is outside 1..{hi}")
    bad = (sketch_lengths > lengths).nonzero().flatten()
    if bad.numel():
        b = int(bad[0])
        raise ValueError(
            f"batch element {b}: sketch length {int(sketch_lengths[b])} exceeds episode length "
            f"{int(lengths[b])}, so no monotone alignment exists"
        )
    return lengths, sketch_lengths


def _masked_scores(emission, stay, advance, lengths, sketch_lengths):
    """Zero every padded or unused score.

    Masking the inputs (not only the recursion's outputs) keeps inf / NaN padding out of
    logaddexp, whose backward would otherwise turn it into NaN gradients; ``torch.where``
    gives the masked entries exactly zero gradient.
    """
    B, T, L = emission.shape
    step = torch.arange(T, device=emission.device)[None, :, None]
    pos = torch.arange(L, device=emission.device)[None, None, :]
    real_step = step < lengths[:, None, None]
    real_pos = pos < sketch_lengths[:, None, None]
    transition_step = real_step & (step >= 1)
    emission = torch.where(real_step & real_pos, emission, 0.0)
    stay = torch.zeros_like(emission) if stay is None else torch.where(transition_step & real_pos, stay, 0.0)
    advance_ok = transition_step & (pos + 1 < sketch_lengths[:, None, None])
    advance = torch.zeros_like(emission) if advance is None else torch.where(advance_ok, advance, 0.0)
    return emission, stay, advance


def _forward(emission, stay, advance, lengths, sketch_lengths, viterbi: bool, keep: bool = False):
    """Forward recursion over masked ``(B, T, L)`` scores.

    Returns ``alpha`` ``(B, L)`` at each element's last real step (log-sum or max of path
    scores ending in each position) and, for Viterbi, the per-step choices: a list over
    ``t = 1 .. T-1`` of bool ``(B, L)``, True where the best way into ``(t, l)`` advanced;
    with ``keep`` (log-sum only), instead the messages after every step, ``(T, B, L)``.
    """
    B, T, L = emission.shape
    neg = _neg(emission.dtype)
    pos = torch.arange(L, device=emission.device)
    real_pos = pos[None, :] < sketch_lengths[:, None]
    alpha = torch.where(pos[None, :] == 0, emission[:, 0], neg)
    neg_column = emission.new_full((B, 1), neg)
    choices = [alpha] if keep else []
    for t in range(1, T):
        same = alpha + stay[:, t]
        moved = torch.cat([neg_column, (alpha + advance[:, t])[:, :-1]], dim=1)
        if viterbi:
            choices.append(moved > same)
            into = torch.maximum(same, moved)
        else:
            into = torch.logaddexp(same, moved)
        # Positions beyond step t or the sketch are unreachable: pin them to exactly `neg`.
        new = torch.where(real_pos & (pos[None, :] <= t), emission[:, t] + into, neg)
        alpha = torch.where((t < lengths)[:, None], new, alpha)
        if keep:
            choices.append(alpha)
    return alpha, (torch.stack(choices) if keep else choices)


def _backward_messages(alphas, emission, stay, advance, lengths, sketch_lengths, logz):
    """The gradients of ``logz`` (B,) with respect to the masked ``emission``, ``stay`` and ``advance`` (each ``(B, T, L)``).

    ``alphas``: ``(T, B, L)``, the forward messages after each step (frozen past an element's last step).
    Beta recursion from each element's last real step: ``beta_{t-1}[l] = logaddexp(stay[t, l] + e[t, l] + beta_t[l],
    advance[t, l] + e[t, l + 1] + beta_t[l + 1])``; posteriors ``exp(alpha + beta - logz)``. Unreachable states hold
    ``_neg`` (finite), so their posteriors are exactly 0; steps past an element's length are masked to 0.
    """
    B, T, L = emission.shape
    neg = _neg(emission.dtype)
    pos = torch.arange(L, device=emission.device)
    terminal = torch.where(
        pos[None, :] == (sketch_lengths - 1)[:, None], emission.new_zeros(()), emission.new_full((), neg)
    )
    neg_column = emission.new_full((B, 1), neg)
    step = torch.arange(T, device=emission.device)[:, None]
    real = (step < lengths[None, :])[:, :, None]  # (T, B, 1)
    at_end = (step >= (lengths - 1)[None, :])[
        :, :, None
    ]  # at or past an element's last real step: beta is the end condition
    em = emission.transpose(0, 1)  # (T, B, L), as the messages
    stay_em = stay.transpose(0, 1) + em  # staying into (t, l) and emitting there
    advance_em = advance.transpose(0, 1) + torch.cat(
        [em[:, :, 1:], em.new_full((T, B, 1), neg)], dim=2
    )  # advancing from l into l + 1
    betas = torch.empty_like(alphas)
    beta = terminal
    for t in range(T - 1, -1, -1):
        beta = torch.where(at_end[t], terminal, beta)
        betas[t] = beta
        if t:
            moved = torch.cat([beta[:, 1:], neg_column], dim=1)
            beta = torch.where(real[t], torch.logaddexp(stay_em[t] + beta, advance_em[t] + moved), beta)
    lz = logz[None, :, None]
    g_em = torch.where(real, torch.exp(alphas + betas - lz), 0.0)
    moved = torch.cat([betas[1:, :, 1:], betas.new_full((T - 1, B, 1), neg)], dim=2)
    g_stay, g_adv = torch.zeros_like(g_em), torch.zeros_like(g_em)
    g_stay[1:] = torch.where(real[1:], torch.exp(alphas[:-1] + stay_em[1:] + betas[1:] - lz), 0.0)
    g_adv[1:] = torch.where(real[1:], torch.exp(alphas[:-1] + advance_em[1:] + moved - lz), 0.0)
    return tuple(g.transpose(0, 1) for g in (g_em, g_stay, g_adv))


class _MonotoneLogZ(torch.autograd.Function):
    """log Z of masked scores: forward recursion without a graph, gradients by forward-backward
    ([`_backward_messages`][trainers.core.alignment._backward_messages]).

    Both passes run in float64 (the result is cast back to the input's dtype): a posterior ``exp(alpha + beta - log Z)``
    subtracts messages of the size of the whole episode's log-likelihood, whose float32 rounding (thousands of nats on
    a long Husky demo) would cost the gradient its leading digits; autograd through the recursion does not meet that
    because it multiplies local softmax weights, and in float64 the posteriors match it to float32 precision.
    """

    @staticmethod
    def forward(ctx, emission, stay, advance, lengths, sketch_lengths):
        work = [x.double() for x in (emission, stay, advance)]
        alpha, alphas = _forward(*work, lengths, sketch_lengths, viterbi=False, keep=True)
        logz = alpha.gather(1, (sketch_lengths - 1)[:, None]).squeeze(1)
        ctx.save_for_backward(*work, lengths, sketch_lengths, alphas, logz)
        ctx.dtypes = (emission.dtype, stay.dtype, advance.dtype)
        return logz.to(emission.dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_logz):
        emission, stay, advance, lengths, sketch_lengths, alphas, logz = ctx.saved_tensors
        grads = _backward_messages(alphas, emission, stay, advance, lengths, sketch_lengths, logz)
        scale = grad_logz.double()[:, None, None]
        return (*((g * scale).to(dt) for g, dt in zip(grads, ctx.dtypes)), None, None)


def monotonic_log_likelihood(
    emission: torch.Tensor,
    stay: torch.Tensor | None,
    advance: torch.Tensor | None,
    lengths: torch.Tensor,
    sketch_lengths: torch.Tensor,
) -> torch.Tensor:
    """Log of the summed ``exp(score)`` over all monotone paths, per batch element: ``(B,)``.

    Inputs ``(B, T, L)`` and ``(B,)`` as in the module docstring. Differentiable; the
    gradient with respect to ``emission`` is the posterior ([`monotonic_posteriors`][trainers.core.alignment.monotonic_posteriors]).
    Raises ``ValueError`` on a shape mismatch, lengths out of range, or a sketch longer
    than its episode (naming the batch element).
    """
    lengths, sketch_lengths = _validate(emission, stay, advance, lengths, sketch_lengths)
    scores = _masked_scores(emission, stay, advance, lengths, sketch_lengths)
    if not torch.is_grad_enabled() or not any(x.requires_grad for x in scores):
        alpha, _ = _forward(*scores, lengths, sketch_lengths, viterbi=False)
        return alpha.gather(1, (sketch_lengths - 1)[:, None]).squeeze(1)
    return _MonotoneLogZ.apply(*scores, lengths, sketch_lengths)


@torch.no_grad()
def monotonic_viterbi(
    emission: torch.Tensor,
    stay: torch.Tensor | None,
    advance: torch.Tensor | None,
    lengths: torch.Tensor,
    sketch_lengths: torch.Tensor,
) -> list[np.ndarray]:
    """Best-scoring monotone path per batch element (max-product forward, then backtracking).

    Returns a list of ``B`` int64 arrays; entry ``b`` has length ``lengths[b]`` and holds the
    sketch position of each real step (0 first, ``sketch_lengths[b] - 1`` last). Ties stay.
    """
    lengths, sketch_lengths = _validate(emission, stay, advance, lengths, sketch_lengths)
    scores = _masked_scores(emission, stay, advance, lengths, sketch_lengths)
    _, choices = _forward(*scores, lengths, sketch_lengths, viterbi=True)
    advanced = torch.stack(choices).cpu().numpy() if choices else None  # (T - 1, B, L); None when T == 1
    paths = []
    for b, (T_b, S_b) in enumerate(zip(lengths.tolist(), sketch_lengths.tolist())):
        path = np.empty(T_b, np.int64)
        z = S_b - 1
        for t in range(T_b - 1, 0, -1):
            path[t] = z
            z -= int(advanced[t - 1, b, z])
        path[0] = z
        paths.append(path)
    return paths


def _detached(x: torch.Tensor | None) -> torch.Tensor | None:
    return None if x is None else x.detach()


def monotonic_posteriors(
    emission: torch.Tensor,
    stay: torch.Tensor | None,
    advance: torch.Tensor | None,
    lengths: torch.Tensor,
    sketch_lengths: torch.Tensor,
    with_log_likelihood: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Posterior marginals ``p(z_t = l | scores)``: ``(B, T, L)``, detached.

    Each real step's row sums to 1; padded steps and positions are 0. Computed as the
    gradient of [`monotonic_log_likelihood`][trainers.core.alignment.monotonic_log_likelihood] with respect to ``emission`` (which is
    exactly forward-backward), on detached copies of the inputs. ``with_log_likelihood``:
    also return that log-likelihood ``(B,)`` (detached), which the forward pass computes anyway.
    """
    with torch.enable_grad():
        em = emission.detach().requires_grad_(True)
        ll = monotonic_log_likelihood(em, _detached(stay), _detached(advance), lengths, sketch_lengths)
        (posterior,) = torch.autograd.grad(ll.sum(), em)
    return (posterior, ll.detach()) if with_log_likelihood else posterior

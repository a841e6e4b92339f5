"""A one-layer GRU over whole sequences with a hand-written backward (CPU training).

``nn.GRU`` on the CPU steps through time in C++, but autograd records about
fifteen operations a step and replays them one by one in the backward pass;
for PICO's metacontroller (200-step windows of 8 sequences, hidden 128) that
backward is most of a training epoch. [`gru`][trainers.core.gru.gru] computes the same function
from an ``nn.GRU``'s own parameters (so checkpoints do not change) with

* the input projections of all steps in one matmul, left to autograd;
* a forward loop of six operations a step, without a graph, that keeps the
  gates;
* a backward that precomputes, for all steps at once, how each gate's
  gradient scales the incoming hidden-state gradient, so that the loop over
  time does four operations a step; the weight gradients are one matmul each
  after it.

The equations are torch's (gates ordered r, z, n)::

    r = sigmoid(W_ir x + b_ir + W_hr h + b_hr)
    z = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h

Values and gradients equal ``nn.GRU``'s to float rounding
(``tests/test_trainers_pico.py`` checks both against ``nn.GRU`` in float64 and float32), not
bit for bit. ``python benchmarks/gru.py`` times it against ``nn.GRU``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["MAX_FAST_ROWS", "fast_gru", "gru", "use_fast_gru"]


class _GRURecurrence(torch.autograd.Function):
    """The recurrence given the input projections: ``(gi (T, B, 3H), h0 (B, H), W_hh (3H, H), b_hh (3H,)) -> outputs (T, B, H)``."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, h0: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
        T, B, H3 = gi.shape
        H = H3 // 3
        out = gi.new_empty(T, B, H)
        rz = gi.new_empty(T, B, 2 * H)  # the r and z gates
        n = gi.new_empty(T, B, H)  # the candidate state
        gh = gi.new_empty(T, B, 3 * H)  # W_hh h + b_hh (its n part is what r scales)
        gi_rz, gi_n = gi[..., : 2 * H].unbind(0), gi[..., 2 * H :].unbind(0)  # per-step views, made once
        outs, rzs, ns, ghs = out.unbind(0), rz.unbind(0), n.unbind(0), gh.unbind(0)
        w_t = w_hh.t()
        h = h0
        for t in range(T):
            g = torch.addmm(b_hh, h, w_t, out=ghs[t])
            r_z = torch.sigmoid(torch.add(gi_rz[t], g[:, : 2 * H]), out=rzs[t])
            nt = torch.tanh(torch.addcmul(gi_n[t], r_z[:, :H], g[:, 2 * H :]), out=ns[t])
            h = torch.lerp(nt, h, r_z[:, H:], out=outs[t])  # n + z * (h - n)
        ctx.save_for_backward(h0, w_hh, out, rz, n, gh[..., 2 * H :])
        return out

    @staticmethod
    def backward(ctx, d_out: torch.Tensor):
        h0, w_hh, out, rz, n, ghn = ctx.saved_tensors
        T, B, H = out.shape
        h_prev = torch.cat([h0[None], out[:-1]])
        r, z = rz[..., :H], rz[..., H:]
        # gradient of the pre-activations of (r, z, n-hidden-part) per unit of dh, all steps at once
        dn = (1 - z) * (1 - n * n)  # d h' / d (pre-activation of n)
        scale = torch.stack([dn * ghn * r * (1 - r), (h_prev - n) * z * (1 - z), dn * r], 2)  # (T, B, 3, H)
        d_gh = torch.empty_like(scale)  # gradient of W_hh h + b_hh per step
        d_h = torch.empty_like(out)  # total gradient of each step's output state
        carry = torch.zeros_like(h0)
        d_outs, d_hs, d_ghs, scales, zs = (
            d_out.unbind(0),
            d_h.unbind(0),
            d_gh.view(T, B, 3 * H).unbind(0),
            scale.unbind(0),
            z.unbind(0),
        )
        for t in range(T - 1, -1, -1):
            dh = torch.add(d_outs[t], carry, out=d_hs[t])
            torch.mul(scales[t], dh.unsqueeze(1), out=d_ghs[t].view(B, 3, H))
            carry = torch.addmm(dh * zs[t], d_ghs[t], w_hh)
        d_gi = d_gh.clone()
        d_gi[:, :, 2] = d_h * dn  # the input part of n is not scaled by r
        flat = d_gh.view(T * B, 3 * H)
        d_w = flat.t() @ h_prev.reshape(T * B, H)
        return d_gi.view(T, B, 3 * H), carry, d_w, flat.sum(0)


#: most sequences in a batch for which [`gru`][trainers.core.gru.gru] is faster than ``nn.GRU`` on the CPU (``benchmarks/gru.py``, one thread:
#: 1.2-1.6x at 6-16 sequences, 1.1x at 32, slower from about 80, where the elementwise work outweighs the per-step overhead)
MAX_FAST_ROWS = 32


def use_fast_gru(rnn: nn.Module, x: torch.Tensor) -> bool:
    """Whether [`gru`][trainers.core.gru.gru] should run ``rnn`` on ``x``: a one-layer unidirectional ``nn.GRU`` training on the CPU, on at
    most [`MAX_FAST_ROWS`][trainers.core.gru.MAX_FAST_ROWS] sequences.

    On a GPU cuDNN's fused GRU is faster, without gradients ``nn.GRU``'s C++ loop is, and so it is on large batches.
    """
    return (
        isinstance(rnn, nn.GRU)
        and rnn.num_layers == 1
        and not rnn.bidirectional
        and rnn.bias
        and rnn.batch_first
        and x.device.type == "cpu"
        and torch.is_grad_enabled()
        and x.dim() == 3
        and x.shape[1] > 1
        and x.shape[0] <= MAX_FAST_ROWS
    )


def gru(rnn: nn.GRU, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``rnn(x, h0)`` for a batch-first one-layer ``nn.GRU``: ``x`` ``(B, T, I)``, ``h0`` ``(1, B, H)`` or None (zeros).

    Returns ``(outputs (B, T, H), final state (1, B, H))`` like ``nn.GRU``; runs [`_GRURecurrence`][trainers.core.gru._GRURecurrence]
    where [`use_fast_gru`][trainers.core.gru.use_fast_gru] says it pays, else ``rnn`` itself.
    """
    if not use_fast_gru(rnn, x):
        return rnn(x, h0)
    return fast_gru(rnn, x, h0)


def fast_gru(rnn: nn.GRU, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """[`gru`][trainers.core.gru.gru] through [`_GRURecurrence`][trainers.core.gru._GRURecurrence] whatever
    [`use_fast_gru`][trainers.core.gru.use_fast_gru] says (``benchmarks/gru.py`` times it everywhere)."""
    B, T = x.shape[:2]
    h = x.new_zeros(B, rnn.hidden_size) if h0 is None else h0[0]
    gi = torch.addmm(rnn.bias_ih_l0, x.transpose(0, 1).reshape(-1, x.shape[-1]), rnn.weight_ih_l0.t()).view(T, B, -1)
    out = _GRURecurrence.apply(gi, h, rnn.weight_hh_l0, rnn.bias_hh_l0)
    return out.transpose(0, 1), out[-1:]

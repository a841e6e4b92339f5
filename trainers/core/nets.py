"""Network building blocks: MLPs, K MLPs evaluated as one batched op, recurrent encoders."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from trainers.core.gru import gru

__all__ = [
    "MLP",
    "BidirectionalRNN",
    "RecurrentEncoder",
    "SlotRecurrentEncoder",
    "StackedMLP",
    "mlp",
    "reverse_within_lengths",
]


def mlp(in_size: int, hidden: Sequence[int], out_size: int | None = None) -> nn.Sequential:
    """FC(ReLU) layers of sizes ``hidden``, then an optional linear output layer."""
    layers: list[nn.Module] = []
    last = in_size
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    if out_size is not None:
        layers.append(nn.Linear(last, out_size))
    return nn.Sequential(*layers)


MLP = mlp


class StackedMLP(nn.Module):
    """``K`` independent MLPs (FC(ReLU) hidden layers, linear output) with stacked weights.

    ``forward(x)`` maps ``(..., in)`` to ``(..., K, out)``; every layer is one
    batched matmul over ``K`` (``torch.baddbmm``): no Python loop over the primitives. Each network is
    initialized like an ``nn.Linear`` stack. With ``inputs`` (one equal-length index list per
    network), network ``k`` reads only ``x[..., inputs[k]]`` (e.g. the dial's joint angles and
    digit k's key vector: ``PretrainConfig.primitive_inputs='slot'``).
    """

    def __init__(
        self,
        num: int,
        in_size: int,
        hidden: Sequence[int],
        out_size: int,
        inputs: Sequence[Sequence[int]] | None = None,
    ):
        super().__init__()
        self.num, self.in_size, self.hidden, self.out_size = (
            int(num),
            int(in_size),
            tuple(int(h) for h in hidden),
            int(out_size),
        )
        self.inputs = None if inputs is None else [[int(i) for i in row] for row in inputs]
        net_in = self.in_size
        if self.inputs is not None:
            widths = {len(row) for row in self.inputs}
            if (
                len(self.inputs) != self.num
                or len(widths) != 1
                or not all(0 <= i < self.in_size for row in self.inputs for i in row)
            ):
                raise ValueError(
                    f"inputs must give each of the {self.num} networks the same number of indices into the {self.in_size}-D input"
                )
            net_in = widths.pop()
            # not persistent: the indices live in the constructor arguments (checkpoint kwargs)
            self.register_buffer("_inputs", torch.tensor(self.inputs, dtype=torch.long).reshape(-1), persistent=False)
        sizes = [net_in, *self.hidden, self.out_size]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(self.num, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(self.num, fan_out).uniform_(-bound, bound)))

    def _layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(weight (K, in, out), bias (K, out))`` of each layer, in order.

        Read through ``parameters(recurse=False)``: indexing or iterating an ``nn.ParameterList`` costs
        several microseconds an item, a visible share of a closed-loop step (``benchmarks/train.py`` compares the two).
        """
        return list(zip(self.weights.parameters(recurse=False), self.biases.parameters(recurse=False)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        x = x.reshape(-1, self.in_size)
        n, K = x.shape[0], self.num
        if K == 0:
            return x.new_zeros(*lead, 0, self.out_size)
        if self.inputs is None:  # the shared input is broadcast (a view, no copy) to (K, N, in)
            xk = x.unsqueeze(0).expand(K, n, self.in_size)
        else:  # network k reads x[..., inputs[k]]
            xk = x.index_select(-1, self._inputs).reshape(n, K, -1).transpose(0, 1)
        # every layer is one batched matmul
        (W0, b0), *rest = self._layers()
        h = torch.baddbmm(b0[:, None, :], xk, W0)
        for W, b in rest:
            h = torch.baddbmm(b[:, None, :], torch.relu(h), W)
        return h.transpose(0, 1).reshape(*lead, K, self.out_size)

    def forward_selected(self, x: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
        """Only the networks ``which`` ``(B, L)`` of each sequence: ``x`` ``(B, T, in)`` -> ``(B, T, L, out)``.

        Entry ``[b, t, l]`` equals ``forward(x)[b, t, which[b, l]]``, at ``L / K`` of the cost (TACO evaluates
        only the sub-policies of each demo's sketch). Networks with per-network ``inputs`` are not supported.
        """
        if self.inputs is not None:
            raise ValueError("forward_selected needs networks that share their input (inputs=None)")
        B, T, _ = x.shape
        L = which.shape[1]
        idx = which.reshape(-1)
        h = x.unsqueeze(1).expand(B, L, T, self.in_size).reshape(B * L, T, self.in_size)
        (W0, b0), *rest = self._layers()
        h = torch.baddbmm(b0[idx][:, None, :], h, W0[idx])
        for W, b in rest:
            h = torch.baddbmm(b[idx][:, None, :], torch.relu(h), W[idx])
        return h.reshape(B, L, T, self.out_size).transpose(1, 2)

    def forward_own(self, x: torch.Tensor, which: torch.Tensor) -> torch.Tensor:
        """Row ``i`` of ``x`` ``(N, in)`` through network ``which[i]`` only: ``(N, out)``.

        Equals ``forward(x)[arange(N), which]`` (to float rounding) at about ``1 / K``
        of its cost: the rows are grouped by network and each network present runs once on its own rows
        (library pretraining, where every step trains only its own primitive).
        """
        n = x.shape[0]
        if which.shape != (n,):
            raise ValueError(f"which must give one network per row: shape ({n},), got {tuple(which.shape)}")
        if n == 0:
            return x.new_zeros(0, self.out_size)
        order = torch.argsort(which, stable=True)
        counts = torch.bincount(which, minlength=self.num).tolist()
        rows = x[order]
        layers = [
            (W.unbind(0), b.unbind(0)) for W, b in self._layers()
        ]  # unbind once: one gradient per parameter, not one per network
        cols = None if self.inputs is None else self._inputs.reshape(self.num, -1)
        outs, start = [], 0
        for k, c in enumerate(counts):
            if c == 0:
                continue
            h = rows[start : start + c]
            if cols is not None:
                h = h.index_select(1, cols[k])
            for layer, (W, b) in enumerate(layers):
                h = torch.addmm(b[k], torch.relu(h) if layer else h, W[k])
            outs.append(h)
            start += c
        return torch.cat(outs)[torch.argsort(order)]

    @classmethod
    def concat(cls, parts: Sequence[StackedMLP]) -> StackedMLP:
        """One StackedMLP holding copies of every network of ``parts``, in order (all share sizes and read the whole input)."""
        parts = [p for p in parts if p.num > 0] or list(parts[:1])
        first = parts[0]
        for p in parts:
            if (p.in_size, p.hidden, p.out_size) != (first.in_size, first.hidden, first.out_size):
                raise ValueError(
                    f"cannot stack networks of sizes {(p.in_size, p.hidden, p.out_size)} and {(first.in_size, first.hidden, first.out_size)}"
                )
            if p.inputs is not None:
                raise ValueError("cannot stack networks with per-network inputs (primitive_inputs='slot')")
        out = cls(sum(p.num for p in parts), first.in_size, first.hidden, first.out_size)
        with torch.no_grad():
            for i, dst in enumerate(list(out.weights) + list(out.biases)):
                dst.copy_(torch.cat([(list(p.weights) + list(p.biases))[i] for p in parts]))
        return out

    def select(self, keep: Sequence[int]) -> StackedMLP:
        """A new StackedMLP holding copies of networks ``keep`` (in that order)."""
        rows = None if self.inputs is None else [self.inputs[int(k)] for k in keep]
        out = StackedMLP(len(keep), self.in_size, self.hidden, self.out_size, rows)
        idx = torch.as_tensor(list(keep), dtype=torch.long)
        with torch.no_grad():
            for dst, src in zip(list(out.weights) + list(out.biases), list(self.weights) + list(self.biases)):
                dst.copy_(src[idx])
        return out


def reverse_within_lengths(x: torch.Tensor, lengths: torch.Tensor | None) -> torch.Tensor:
    """Reverse each ``(B, T, ..)`` sequence over its first ``lengths[b]`` steps; padding after them stays put.

    The index is an involution: applying the function twice gives ``x`` back. ``lengths=None`` flips all ``T``.
    """
    if lengths is None:
        return x.flip(1)
    t = torch.arange(x.shape[1], device=x.device)[None]
    L = lengths.to(x.device)[:, None]
    idx = torch.where(t < L, L - 1 - t, t)
    return x.gather(1, idx.view(*idx.shape, *([1] * (x.dim() - 2))).expand_as(x))


class BidirectionalRNN(nn.Module):
    """A bidirectional GRU/LSTM run as two unpacked unidirectional passes per layer.

    Same function and parameter count as ``nn.GRU(..., bidirectional=True)``
    on packed sequences: the backward direction reads each sequence reversed
    over its real steps only ([`reverse_within_lengths`][trainers.core.nets.reverse_within_lengths]), so padding
    never reaches a real step. Packing is avoided because on CPU it is an order
    of magnitude slower (forward + backward of 160 sequences of 150-300 steps,
    hidden 64, one thread: 13x in ``benchmarks/train.py``). Layer ``l + 1``
    reads both directions of layer ``l``, as in torch's bidirectional RNNs.

    ``forward(z, lengths, hx)``: ``z`` ``(B, T, F)``, ``hx`` ``(layers*2, B, H)``
    in torch's order (layer 0 forward, layer 0 backward, ..; LSTM: an ``(h, c)``
    tuple). Returns ``(B, T, 2H)`` and the final states in the same layout;
    each direction's final state is the one after all ``T`` steps (padding
    included): a bidirectional model runs on whole sequences and is never
    stepped, so nothing reads it as a carried state.
    """

    def __init__(self, cell: str, in_size: int, hidden: int, layers: int = 1):
        super().__init__()
        rnn = nn.GRU if cell == "gru" else nn.LSTM
        self.cell = cell
        sizes = [in_size] + [2 * hidden] * (layers - 1)
        self.fwd = nn.ModuleList(rnn(n, hidden, batch_first=True) for n in sizes)
        self.bwd = nn.ModuleList(rnn(n, hidden, batch_first=True) for n in sizes)

    def forward(self, z: torch.Tensor, lengths: torch.Tensor | None, hx):
        finals = []
        for layer, (f, b) in enumerate(zip(self.fwd, self.bwd)):
            if self.cell == "gru":
                hf, hb = hx[2 * layer : 2 * layer + 1], hx[2 * layer + 1 : 2 * layer + 2]
            else:
                hf = (hx[0][2 * layer : 2 * layer + 1], hx[1][2 * layer : 2 * layer + 1])
                hb = (hx[0][2 * layer + 1 : 2 * layer + 2], hx[1][2 * layer + 1 : 2 * layer + 2])
            run = gru if self.cell == "gru" else (lambda rnn, x, h: rnn(x, h))
            out_f, nf = run(f, z, hf)
            out_b, nb = run(b, reverse_within_lengths(z, lengths), hb)
            z = torch.cat([out_f, reverse_within_lengths(out_b, lengths)], -1)
            finals += [nf, nb]
        if self.cell == "gru":
            return z, torch.cat(finals)
        return z, (torch.cat([h for h, _ in finals]), torch.cat([c for _, c in finals]))


class RecurrentEncoder(nn.Module):
    """FC(ReLU) encoder followed by a GRU or LSTM (optionally bidirectional).

    ``forward(x, mask, state)`` maps ``(B, T, F)`` to ``(B, T, H)`` (``2H`` if
    bidirectional) and returns the final recurrent state. The causal encoder
    runs unpacked: padding sits after the real steps, so it cannot influence
    them. The bidirectional one ([`BidirectionalRNN`][trainers.core.nets.BidirectionalRNN]) reverses each
    sequence within its mask length, so padding never enters the backward
    direction either.
    """

    def __init__(
        self,
        in_size: int,
        encoder: Sequence[int],
        hidden: int,
        cell: str = "gru",
        layers: int = 1,
        bidirectional: bool = False,
    ):
        super().__init__()
        if cell not in ("gru", "lstm"):
            raise ValueError(f"recurrent cell must be 'gru' or 'lstm', got {cell!r}")
        self.cell, self.hidden, self.layers, self.bidirectional = cell, int(hidden), int(layers), bool(bidirectional)
        self.encoder = mlp(in_size, encoder)
        enc_out = encoder[-1] if len(encoder) else in_size
        if self.bidirectional:
            self.rnn = BidirectionalRNN(cell, enc_out, self.hidden, self.layers)
        else:
            rnn = nn.GRU if cell == "gru" else nn.LSTM
            self.rnn = rnn(enc_out, self.hidden, num_layers=self.layers, batch_first=True)
        self.out_size = self.hidden * (2 if self.bidirectional else 1)

    def initial_state(self, batch: int) -> torch.Tensor:
        """Zero recurrent state ``(layers*dirs, B, H)`` (GRU) or ``(2, layers*dirs, B, H)`` (LSTM: h and c stacked)."""
        d = self.layers * (2 if self.bidirectional else 1)
        shape = (d, batch, self.hidden) if self.cell == "gru" else (2, d, batch, self.hidden)
        return torch.zeros(shape, device=next(self.parameters()).device)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None, state: torch.Tensor | None = None):
        z = self.encoder(x)
        if state is None:
            state = self.initial_state(x.shape[0]).to(x)
        hx = state if self.cell == "gru" else (state[0].contiguous(), state[1].contiguous())
        if self.bidirectional:
            out, hn = self.rnn(z, None if mask is None else mask.sum(1).long(), hx)
        elif x.shape[1] == 1 and self.cell == "gru" and self.layers == 1 and not self.bidirectional:
            # single control step (policy): the fused cell skips nn.GRU's sequence machinery
            r = self.rnn
            h1 = torch.gru_cell(z[:, 0], hx[0], r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0)
            out, hn = h1[:, None], h1[None]
        elif self.cell == "gru":
            out, hn = gru(self.rnn, z, hx)  # nn.GRU's function, faster to train on the CPU (trainers.core.gru)
        else:
            out, hn = self.rnn(z, hx)
        if self.cell == "lstm":
            hn = torch.stack(hn)
        return out, hn


class SlotRecurrentEncoder(nn.Module):
    """One [`RecurrentEncoder`][trainers.core.nets.RecurrentEncoder] shared by ``num_slots`` slots: equivariant to permuting the slots.

    The feature vector ``(B, T, F)`` holds a per-slot field at ``slot_range``
    (``num_slots`` equal chunks, e.g. one fingertip-to-key vector per digit)
    and shared features around it (e.g. joint angles). Slot ``k`` is encoded
    from ``[shared, chunk_k]`` by the *same* encoder and recurrent cell, so
    ``forward`` returns ``(B, T, num_slots, H)``: permuting the chunks permutes
    the outputs and nothing else. Where the chunks are shuffled per demo (the
    dial's key layout), nothing about a particular chunk position can be
    memorized.

    The recurrent state is exposed as ``(layers*dirs, B, num_slots*H)`` (GRU;
    LSTM: ``(2, ..)`` stacked), so callers handle it like a flat encoder's
    (batch on axis -2).
    """

    def __init__(
        self,
        in_size: int,
        slot_range: Sequence[int],
        num_slots: int,
        encoder: Sequence[int],
        hidden: int,
        cell: str = "gru",
        layers: int = 1,
        bidirectional: bool = False,
        extra_size: int = 0,
    ):
        super().__init__()
        start, stop = (int(v) for v in slot_range)
        if not (0 <= start < stop <= in_size) or num_slots < 1 or (stop - start) % num_slots:
            raise ValueError(
                f"slot field {start}:{stop} of a {in_size}-D input cannot be split into {num_slots} equal slots"
            )
        self.start, self.stop, self.num_slots = start, stop, int(num_slots)
        self.slot_size = (stop - start) // self.num_slots
        self.extra_size = int(extra_size)
        self.inner = RecurrentEncoder(
            in_size - (stop - start) + self.slot_size + self.extra_size, encoder, hidden, cell, layers, bidirectional
        )
        self.cell, self.hidden, self.out_size = cell, self.inner.hidden, self.inner.out_size

    def split(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, T, F) -> (B * num_slots, T, shared + slot [+ extra])``, slot-major within each batch element.

        ``extra`` ``(B, T, num_slots, extra_size)`` are further per-slot inputs (slot ``k`` reads ``extra[..., k, :]``).
        """
        B, T, _ = x.shape
        K = self.num_slots
        shared = torch.cat([x[..., : self.start], x[..., self.stop :]], -1)
        slots = x[..., self.start : self.stop].reshape(B, T, K, self.slot_size)
        parts = [shared.unsqueeze(2).expand(B, T, K, shared.shape[-1]), slots]
        if (0 if extra is None else extra.shape[-1]) != self.extra_size:
            raise ValueError(
                f"this slot encoder takes {self.extra_size} extra inputs per slot, got {None if extra is None else tuple(extra.shape)}"
            )
        if extra is not None:
            parts.append(extra)
        z = torch.cat(parts, -1)
        return z.transpose(1, 2).reshape(B * K, T, -1)

    def _inner_state(self, state: torch.Tensor, batch: int) -> torch.Tensor:
        return state.reshape(*state.shape[:-2], batch * self.num_slots, self.hidden)

    def initial_state(self, batch: int) -> torch.Tensor:
        s = self.inner.initial_state(batch * self.num_slots)
        return s.reshape(*s.shape[:-2], batch, self.num_slots * self.hidden)

    def forward(
        self,
        x: torch.Tensor,
        mask: torch.Tensor | None = None,
        state: torch.Tensor | None = None,
        extra: torch.Tensor | None = None,
    ):
        B, T, _ = x.shape
        K = self.num_slots
        inner_mask = None if mask is None else mask.repeat_interleave(K, 0)
        inner_state = None if state is None else self._inner_state(state, B)
        out, hn = self.inner(self.split(x, extra), inner_mask, inner_state)
        out = out.reshape(B, K, T, self.out_size).transpose(1, 2)
        return out, hn.reshape(*hn.shape[:-2], B, K * self.hidden)

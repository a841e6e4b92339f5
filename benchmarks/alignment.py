"""The stay-or-advance recursion behind TACO and CTC: forward + backward time, autograd through the recursion against
the forward-backward gradients of ``trainers.core.alignment`` (``_MonotoneLogZ``), measured in the same run.

Shapes default to a Husky batch as TACO trains on it: 8 whole episodes of up to 2,000 steps, a 3-step sketch, float32,
one torch thread. Prints the median seconds of each over ``--repeats``, the ratio (old / new), and each one's largest
gradient error against autograd through the recursion in float64.

    python benchmarks/alignment.py
    python benchmarks/alignment.py --episodes 8 --steps 300 --sketch 4   # dial-like
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F

from trainers.core import alignment


def _inputs(episodes: int, steps: int, sketch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    lengths = torch.linspace(steps // 2, steps, episodes).long()
    lengths[-1] = steps
    sketch_lengths = torch.full((episodes,), sketch)
    emission = (-5 * torch.rand(episodes, steps, sketch, generator=g)).requires_grad_(True)
    stop_logits = (2 * torch.randn(episodes, steps, sketch, generator=g)).requires_grad_(True)
    return emission, stop_logits, lengths, sketch_lengths


def _autograd_through_recursion(emission, stay, advance, lengths, sketch_lengths):
    """What ``monotonic_log_likelihood`` computed before its custom backward: autograd records every step of the recursion."""
    scores = alignment._masked_scores(emission, stay, advance, lengths, sketch_lengths)
    alpha, _ = alignment._forward(*scores, lengths, sketch_lengths, viterbi=False)
    return alpha.gather(1, (sketch_lengths - 1)[:, None]).squeeze(1)


def _time(fn, inputs, repeats: int) -> tuple[float, tuple[torch.Tensor, ...]]:
    emission, stop_logits, lengths, sketch_lengths = inputs
    times, grads = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        ll = fn(emission, F.logsigmoid(-stop_logits), F.logsigmoid(stop_logits), lengths, sketch_lengths)
        grads = torch.autograd.grad(ll.sum(), (emission, stop_logits))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), grads


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--sketch", type=int, default=3)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    inputs = _inputs(args.episodes, args.steps, args.sketch)
    _time(alignment.monotonic_log_likelihood, inputs, 1)  # warm-up
    old, g_old = _time(_autograd_through_recursion, inputs, args.repeats)
    new, g_new = _time(alignment.monotonic_log_likelihood, inputs, args.repeats)
    emission, stop_logits, lengths, sketch_lengths = inputs
    exact = (
        emission.detach().double().requires_grad_(True),
        stop_logits.detach().double().requires_grad_(True),
        lengths,
        sketch_lengths,
    )
    _, g_exact = _time(_autograd_through_recursion, exact, 1)
    err_old, err_new = (max(float((a.double() - b).abs().max()) for a, b in zip(g, g_exact)) for g in (g_old, g_new))
    print(
        f"{args.episodes} episodes x {args.steps} steps x {args.sketch} sketch positions, float32, {args.threads} thread(s), "
        f"median of {args.repeats}"
    )
    print(f"autograd through the recursion (before): {old:.3f} s forward + backward")
    print(f"forward-backward gradients (now):        {new:.3f} s forward + backward")
    print(f"ratio before / now: {old / new:.2f}x")
    print(f"largest gradient error against float64: before {err_old:.2e}, now {err_new:.2e}")


if __name__ == "__main__":
    main()

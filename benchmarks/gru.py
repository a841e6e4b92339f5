"""One GRU layer's forward + backward over whole sequences: ``nn.GRU`` against ``trainers.core.gru.gru`` (hand-written
backward), in the same run, one torch thread, float32.

The default shapes are the recurrent training batches of the fits: PICO's metacontroller on the Husky (8 windows of
200 steps, hidden 128), TACO / CTC (RNN) on whole Husky demos (6 x 1,500, hidden 128), flat dial metacontrollers
(8 x 300, hidden 64), and batches above `trainers.core.gru.MAX_FAST_ROWS`, where ``gru`` falls back to
``nn.GRU`` in training (the dial's slot metacontroller: 32 demos x 10 slots). Prints the median milliseconds of each
over ``--repeats`` (the two alternate), their ratio, and the largest difference of the outputs and of the gradients.

    python benchmarks/gru.py
    python benchmarks/gru.py --shape 16 200 128 128   # rows, steps, input size, hidden size
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from trainers.core.gru import MAX_FAST_ROWS, fast_gru

SHAPES = [
    (8, 200, 128, 128),
    (16, 200, 128, 128),
    (32, 200, 128, 128),
    (6, 1500, 128, 128),
    (8, 300, 64, 64),
    (80, 300, 64, 64),
    (320, 300, 64, 64),
]


def _step(f, rnn: nn.GRU, x: torch.Tensor, w: torch.Tensor) -> tuple[float, list[torch.Tensor]]:
    for p in [x, *rnn.parameters()]:
        p.grad = None
    t = time.perf_counter()
    out = f()
    (out * w).sum().backward()
    return time.perf_counter() - t, [out.detach(), x.grad, *(p.grad for p in rnn.parameters())]


def bench(rows: int, steps: int, inputs: int, hidden: int, repeats: int) -> dict:
    torch.manual_seed(0)
    rnn = nn.GRU(inputs, hidden, batch_first=True)
    x = torch.randn(rows, steps, inputs, requires_grad=True)
    w = torch.randn(rows, steps, hidden)
    runs = {"nn.GRU": lambda: rnn(x)[0], "gru": lambda: fast_gru(rnn, x)[0]}
    times = {k: [] for k in runs}
    last = {}
    for i in range(repeats + 1):
        for name, f in runs.items():
            dt, last[name] = _step(f, rnn, x, w)
            if i:  # the first round warms up
                times[name].append(dt)
    ms = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    diff = max(float((a - b).abs().max()) for a, b in zip(last["nn.GRU"], last["gru"]))
    return {"shape": (rows, steps, inputs, hidden), **ms, "ratio": ms["nn.GRU"] / ms["gru"], "diff": diff}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--shape",
        type=int,
        nargs=4,
        action="append",
        metavar=("ROWS", "STEPS", "IN", "HIDDEN"),
        help="shapes (default: the fits')",
    )
    p.add_argument("--repeats", type=int, default=9)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(
        f"torch {torch.__version__}, 1 thread; gru() runs its own recurrence in training on at most {MAX_FAST_ROWS} rows\n"
    )
    print(
        "| rows x steps x in x hidden | nn.GRU ms | gru ms | nn.GRU / gru | largest difference (outputs, gradients) |"
    )
    print("|---|---|---|---|---|")
    for shape in a.shape or SHAPES:
        r = bench(*shape, a.repeats)
        used = "" if shape[0] <= MAX_FAST_ROWS else " (training uses nn.GRU here)"
        print(
            f"| {' x '.join(map(str, r['shape']))}{used} | {r['nn.GRU']:.1f} | {r['gru']:.1f} | {r['ratio']:.2f}x | {r['diff']:.1e} |",
            flush=True,
        )


if __name__ == "__main__":
    main()

"""Training throughput of PICO vs. a plain GRU BC model of the same size and vs. every registered method, and TrainedPolicy.predict latency.

Prints timesteps per second of one forward+backward+Adam step over truncated
BPTT windows (Husky-like shapes by default: 52 state features, 7-D actions,
3 primitives, 8 episodes x 200-step windows), the PICO/BC ratio (target <= 1.5),
the per-step latency of ``TrainedPolicy.predict`` for one env (target well under 1 ms), and the speed of the
bidirectional (offline) encoder, ``trainers.core.nets.BidirectionalRNN`` against torch's GRU on packed sequences, and
one library-pretraining step (each step through its own primitive, ``StackedMLP.forward_own``) against computing every
primitive on every step and keeping its own (the code before ``forward_own``), for the Husky's 3 and the dial's 10 primitives,
and one closed-loop step of stacked MLPs (``StackedMLP._layers``) against indexing their ``nn.ParameterList`` (the code before).
``--methods`` adds one forward+backward+Adam pass of each registered method's own loss with its
default sizes (TACO and CTC on whole episodes, as they train; PICO and BC in windows), in steps per
second and as a ratio to PICO's, measured in the same run.

    python benchmarks/train.py                     # synthetic Husky-shaped data
    python benchmarks/train.py --data data/husky.npz
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from trainers.core.data import Batch
from trainers.core.loop import masked_mse
from trainers.core.registry import METHODS
from trainers.methods.bc import GRUBCModel, _bc_loss
from trainers.methods.ctc import CTCModel, ctc_loss
from trainers.methods.pico import PicoModel, pico_loss
from trainers.methods.taco import TacoModel, taco_loss


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def bc_of_same_size(pico: PicoModel, F: int, A: int, encoder, hidden) -> GRUBCModel:
    """A GRU BC model whose head width is chosen so its parameter count matches ``pico``'s."""
    target = n_params(pico)
    best = None
    for w in range(16, 2049, 8):
        m = GRUBCModel(F, A, encoder, hidden, head=(w, w))
        if best is None or abs(n_params(m) - target) < abs(n_params(best) - target):
            best = m
    return best


def throughput(model, x, a, mask, window: int, repeats: int) -> float:
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    B, T = mask.shape

    def epoch():
        state = None
        for s in range(0, T, window):
            out = model(x[:, s : s + window], mask[:, s : s + window], state)
            loss = masked_mse(out.action, a[:, s : s + window], mask[:, s : s + window])
            opt.zero_grad()
            loss.backward()
            opt.step()
            state = out.state.detach()

    epoch()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        epoch()
    return repeats * int(mask.sum()) / (time.perf_counter() - t0)


def _segment_labels(B: int, T: int, K: int) -> torch.Tensor:
    """Each episode runs through primitives 0..K-1 in order, in K equal segments."""
    return (torch.arange(T)[None].expand(B, T) * K // T).long()


def method_batches(x, a, mask, K: int, window: int | None):
    """The minibatches one pass of a method sees: whole episodes, or ``window``-step chunks carrying the state."""
    B, T = mask.shape
    y = _segment_labels(B, T, K)
    sketch = torch.arange(K)[None].expand(B, K).contiguous()
    if window is None:
        return [Batch(x, a, y, mask, mask.sum(1), sketch=sketch, sketch_lengths=torch.full((B,), K))]
    return [
        Batch(
            x[:, s : s + window],
            a[:, s : s + window],
            y[:, s : s + window],
            mask[:, s : s + window],
            mask[:, s : s + window].sum(1),
            carry=s > 0,
            sketch=sketch,
            sketch_lengths=torch.full((B,), K),
        )
        for s in range(0, T, window)
    ]


def loss_throughput(model, loss_fn, batches, repeats: int) -> float:
    """Steps per second of forward + backward + Adam of ``loss_fn(model, batch, state)`` over ``batches``."""
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)

    def epoch():
        state = None
        for b in batches:
            loss, state = loss_fn(model, b, state if b.carry else None)
            opt.zero_grad()
            loss.backward()
            opt.step()
            state = None if state is None else state.detach()

    epoch()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        epoch()
    return repeats * sum(int(b.mask.sum()) for b in batches) / (time.perf_counter() - t0)


def registered_method_models(F: int, A: int, K: int, hidden: int, primitive_hidden, frozen: bool) -> dict[str, tuple]:
    """``{method: (model, loss, whole episodes?)}`` for every trainable method of the registry, at its default sizes."""
    names = [f"p{k}" for k in range(K)]
    return {
        "pico": (
            PicoModel(
                F, A, names, [], encoder=(128,), hidden=hidden, primitive_hidden=primitive_hidden, freeze_library=frozen
            ),
            pico_loss,
            False,
        ),
        "bc": (GRUBCModel(F, A), _bc_loss, False),
        "taco-mlp": (TacoModel(F, A, names, network="mlp"), taco_loss, True),
        "taco-rnn": (TacoModel(F, A, names, network="rnn"), taco_loss, True),
        "ctc-mlp": (CTCModel(F, A, names, network="mlp"), ctc_loss, True),
        "ctc-rnn": (CTCModel(F, A, names, network="rnn"), ctc_loss, True),
    }


def predict_latency(model: PicoModel, F: int, steps: int = 2000) -> float:
    from trainers.core.checkpoint import TrainedModel
    from trainers.core.data import Normalizer, ResolvedFeatures
    from trainers.core.policy import TrainedPolicy

    tm = TrainedModel(
        "pico",
        model,
        {},
        {},
        "bench",
        {},
        ["a"],
        model.primitive_names,
        ResolvedFeatures("bench", (("observation", 0, F, "observation"),)),
        Normalizer.identity(F),
        Normalizer.identity(model.library.out_size),
        [],
    )
    policy = TrainedPolicy(tm)
    obs = {"observation": np.random.default_rng(0).normal(size=(1, F))}
    state, start = None, np.ones(1, bool)
    for _ in range(50):
        _, state = policy.predict(obs, state, start)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, state = policy.predict(obs, state, np.zeros(1, bool))
    return (time.perf_counter() - t0) / steps


def bidirectional_speed(batch: int = 160, length: int = 300, size: int = 64, repeats: int = 2) -> tuple[float, float]:
    """Seconds per forward+backward of a bidirectional GRU over ragged sequences: ours (unpacked), torch packed."""
    from trainers.core.nets import BidirectionalRNN

    g = torch.Generator().manual_seed(0)
    x = torch.randn(batch, length, size, generator=g, requires_grad=True)
    lengths = torch.randint(length // 2, length + 1, (batch,), generator=g)
    ours = BidirectionalRNN("gru", size, size)
    ref = torch.nn.GRU(size, size, batch_first=True, bidirectional=True)
    h0 = torch.zeros(2, batch, size)

    def run_ours():
        ours(x, lengths, h0)[0].sum().backward()

    def run_packed():
        packed = torch.nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
        out, _ = torch.nn.utils.rnn.pad_packed_sequence(ref(packed, h0)[0], batch_first=True, total_length=length)
        out.sum().backward()

    times = []
    for fn in (run_ours, run_packed):
        fn()  # warm-up
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        times.append((time.perf_counter() - t0) / repeats)
    return times[0], times[1]


def library_step_speed(K: int, F: int, A: int, hidden, steps: int = 256, repeats: int = 20) -> tuple[float, float]:
    """Seconds per pretraining step (loss, backward, Adam) of ``K`` primitives on a ``steps``-step batch: own network only, all K then gather."""
    from trainers.core.nets import StackedMLP

    g = torch.Generator().manual_seed(0)
    net = StackedMLP(K, F, hidden, A)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x, a = torch.randn(steps, F, generator=g), torch.randn(steps, A, generator=g)
    y = torch.randint(0, K, (steps,), generator=g)
    rows = torch.arange(steps)
    variants = {"own": lambda: net.forward_own(x, y), "all": lambda: net(x)[rows, y]}
    best = {}
    for _ in range(3):  # interleaved rounds, best of each
        for name, fn in variants.items():
            t0 = time.perf_counter()
            for _ in range(repeats):
                loss = ((fn() - a) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
            best[name] = min(best.get(name, float("inf")), (time.perf_counter() - t0) / repeats)
    return best["own"], best["all"]


def stacked_step_latency(
    K: int = 3, F: int = 52, A: int = 7, hidden=(300, 200, 100), steps: int = 3000
) -> tuple[float, float]:
    """Seconds per closed-loop forward (one row, no grad) of ``K`` stacked MLPs (TACO's sub-policy sizes): ``StackedMLP.forward``
    against the same layers read by indexing the ``nn.ParameterList`` (the code before ``StackedMLP._layers``)."""
    from trainers.core.nets import StackedMLP

    net = StackedMLP(K, F, hidden, A).eval()
    x = torch.randn(1, F)

    def indexed():
        h = torch.baddbmm(net.biases[0][:, None, :], x.unsqueeze(0).expand(K, 1, F), net.weights[0])
        for W, b in zip(list(net.weights)[1:], list(net.biases)[1:]):
            h = torch.baddbmm(b[:, None, :], torch.relu(h), W)
        return h.transpose(0, 1)

    best = {}
    with torch.inference_mode():
        assert torch.equal(indexed().reshape(1, K, A), net(x)), "the two forwards differ"
        for _ in range(3):  # interleaved rounds, best of each
            for name, fn in (("ours", lambda: net(x)), ("indexed", indexed)):
                t0 = time.perf_counter()
                for _ in range(steps):
                    fn()
                best[name] = min(best.get(name, float("inf")), (time.perf_counter() - t0) / steps)
    return best["ours"], best["indexed"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=None, help="use this dataset's train split (default: random Husky-shaped tensors)")
    p.add_argument("--episodes", type=int, default=8, help="episodes per minibatch")
    p.add_argument("--length", type=int, default=1400, help="steps per episode (random data)")
    p.add_argument("--window", type=int, default=200, help="truncated-BPTT window")
    p.add_argument("--primitives", type=int, default=3, help="K (random data)")
    p.add_argument("--hidden", type=int, default=128, help="recurrent size")
    p.add_argument("--primitive-hidden", type=int, nargs="+", default=[256, 256], help="primitive hidden layers")
    p.add_argument("--repeats", type=int, default=2, help="timed passes over the minibatch per round")
    p.add_argument("--rounds", type=int, default=3, help="interleaved PICO/BC rounds (best of each is reported)")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--frozen", action="store_true", help="freeze the library (the paper's first experiment)")
    p.add_argument(
        "--methods", action="store_true", help="also every registered method's training throughput against PICO's"
    )
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.data:
        from pico_gym import datasets
        from trainers.core.data import Normalizer, default_feature_set, pad_batch, resolve_features, sequence_data

        ds = datasets.load(args.data)
        feats = resolve_features(ds, default_feature_set(ds.env_id))
        eps = ds.split("train")[: args.episodes]
        data = sequence_data(
            eps,
            feats,
            Normalizer.fit([feats.extract(e.observations) for e in eps]),
            Normalizer.fit([e.actions for e in eps]),
        )
        b = pad_batch(data, list(range(len(eps))))
        x, a, mask, K = b.states, b.actions, b.mask, len(ds.primitive_names)
    else:
        F, A, K = 52, 7, args.primitives
        x = torch.randn(args.episodes, args.length, F)
        a = torch.randn(args.episodes, args.length, 7)
        mask = torch.ones(args.episodes, args.length, dtype=torch.bool)
    F, A = x.shape[-1], a.shape[-1]
    pico = PicoModel(
        F,
        A,
        [f"p{k}" for k in range(K)],
        [],
        encoder=(128,),
        hidden=args.hidden,
        primitive_hidden=args.primitive_hidden,
        freeze_library=args.frozen,
    )
    bc = bc_of_same_size(pico, F, A, (128,), args.hidden)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s); batch {tuple(mask.shape)}, window {args.window}, K={K}, F={F}, A={A}"
    )
    print(
        f"parameters: PICO {n_params(pico):,} ({'frozen' if args.frozen else 'trainable'} library), "
        f"GRU BC {n_params(bc):,} (head {bc.head[0].out_features})"
    )
    # interleaved rounds, best of each: the machine is shared, so a single pass is noisy
    tp_pico = tp_bc = 0.0
    for _ in range(args.rounds):
        tp_pico = max(tp_pico, throughput(pico, x, a, mask, args.window, args.repeats))
        tp_bc = max(tp_bc, throughput(bc, x, a, mask, args.window, args.repeats))
    print(
        f"train throughput: PICO {tp_pico:,.0f} steps/s, GRU BC {tp_bc:,.0f} steps/s, ratio BC/PICO {tp_bc / tp_pico:.2f} (target <= 1.5)"
    )
    if args.methods:
        models = registered_method_models(F, A, K, args.hidden, args.primitive_hidden, args.frozen)
        missing = {n for n, spec in METHODS.items() if spec.command is None} - set(models)
        assert not missing, f"benchmark has no model for registered methods {sorted(missing)}"
        rates = {}
        for _ in range(args.rounds):  # interleaved rounds, best of each
            for name, (model, loss_fn, whole) in models.items():
                tp = loss_throughput(
                    model, loss_fn, method_batches(x, a, mask, K, None if whole else args.window), args.repeats
                )
                rates[name] = max(rates.get(name, 0.0), tp)
        print(
            "train throughput by method (own loss, default sizes; whole episodes for TACO/CTC): "
            + ", ".join(f"{n} {r:,.0f} steps/s ({r / rates['pico']:.2f}x PICO)" for n, r in rates.items())
        )
    lat = predict_latency(pico.eval(), F)
    print(f"TrainedPolicy.predict latency (1 env): {lat * 1e3:.3f} ms/step (target well under 1 ms)")
    ours, indexed = stacked_step_latency()
    print(
        f"closed-loop StackedMLP forward (3 MLPs 300-200-100, 1 row): {ours * 1e3:.3f} ms, "
        f"indexing the ParameterList {indexed * 1e3:.3f} ms, ratio {indexed / ours:.1f}x"
    )
    ours, packed = bidirectional_speed()
    print(
        f"bidirectional GRU, 160 ragged sequences x <= 300 steps, forward+backward: BidirectionalRNN {ours:.3f} s, "
        f"torch packed {packed:.3f} s, ratio packed/ours {packed / ours:.1f}"
    )
    for name, K, F, A in (("Husky", 3, 52, 7), ("dial", 10, 48, 9)):
        own, every = library_step_speed(K, F, A, args.primitive_hidden)
        print(
            f"library pretraining step, {name} ({K} primitives, 256 steps): own network {own * 1e3:.1f} ms, "
            f"all {K} then gather {every * 1e3:.1f} ms, ratio {every / own:.1f}x"
        )


if __name__ == "__main__":
    main()

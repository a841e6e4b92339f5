"""How well a pretrained primitive library tells the dial's keys apart, given the action (an upper bound for PICO).

    python research/dial_library_oracle.py DATA.npz RUN/library.pt

(``pico-train collect pico_gym/JacoDial-v0 --out DATA.npz``; ``pico-train pretrain DATA.npz --name NAME`` makes
``runs/NAME/library.pt``.)

On the library's test split, every primitive predicts the action of every step;
"oracle accuracy" is how often the step's own primitive (its ground-truth label)
has the lowest error. PICO's metacontroller sees only the states, so its label
accuracy is at most about this. Also printed: the own primitive's normalized
action MSE against the mean over the other primitives, by fifth of each key
press (start to end) and by DART noise level.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from pico_gym import datasets
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import make_splits, sequence_data


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("library")
    a = p.parse_args()
    torch.set_num_threads(1)
    ds = datasets.load(a.data)
    lib = TrainedModel.load(a.library)
    test = [ds.episodes[i] for i in make_splits(ds, lib.config.get("split_seed", 0))["test"]]
    d = sequence_data(test, lib.features, lib.state_norm, lib.action_norm)
    hit, own, other, where, level = [], [], [], [], []
    for e, s, act, y in zip(test, d.states, d.actions, d.labels):
        with torch.no_grad():
            pred = lib.model(torch.from_numpy(s)).numpy()  # (T, K, A)
        err = ((pred - act[:, None, :]) ** 2).mean(-1)  # (T, K)
        mine = err[np.arange(len(y)), y]
        hit.append(err.argmin(1) == y)
        own.append(mine)
        other.append((err.sum(1) - mine) / (err.shape[1] - 1))
        starts = np.r_[0, np.flatnonzero(np.diff(y)) + 1]
        ends = np.r_[starts[1:], len(y)]
        pos = np.zeros(len(y))
        for s0, e0 in zip(starts, ends):
            pos[s0:e0] = (np.arange(e0 - s0) + 0.5) / (e0 - s0)
        where.append(pos)
        level.append(np.full(len(y), e.noise_level))
    hit, own, other, where, level = map(np.concatenate, (hit, own, other, where, level))
    print(
        f"{len(test)} test demos: oracle accuracy {hit.mean():.3f}; own primitive MSE {own.mean():.3f}, others {other.mean():.3f}"
    )
    for lo in np.arange(0.0, 1.0, 0.2):
        m = (where >= lo) & (where < lo + 0.2)
        print(
            f"  press fifth {lo:.1f}-{lo + 0.2:.1f}: oracle accuracy {hit[m].mean():.3f}, own {own[m].mean():.3f}, others {other[m].mean():.3f}"
        )
    for lv in np.unique(level):
        m = level == lv
        print(
            f"  noise level {lv:g}: oracle accuracy {hit[m].mean():.3f}, own {own[m].mean():.3f}, others {other[m].mean():.3f}"
        )


if __name__ == "__main__":
    main()

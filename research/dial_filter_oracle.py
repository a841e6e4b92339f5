"""How much a causal filter can read from the dial's 39-D state history: an HMM over the digits.

    python research/dial_filter_oracle.py data/dial.npz [--library RUN] [--episodes 60]

(``pico-train collect pico_gym/JacoDial-v0 --out data/dial.npz`` makes the data; ``pico-train pretrain data/dial.npz
--name NAME`` a library ``runs/NAME``.)

At each test step ``t`` and for each digit ``k`` it computes the residual
``r_t[k] = dq_t / c - pi_k(s_{t-1})``: the joint motion just seen (``c`` = a per-joint
least-squares scale from executed action to joint-angle change) minus digit ``k``'s
action at the previous state. ``pi_k`` is the scripted expert (``JacoDialExpert.action_for``)
or, with ``--library``, a pretrained primitive library. Under held DART noise the true
digit's residual is the held noise, so the emission is a two-way mixture: the residual
unchanged since the previous step (std ``eps``) or a fresh noise draw (std 0.5, hazard 0.06).
The digit switches with probability 0.02 per step. The printed figure is the forward
filter's label accuracy (causal: it reads ``s_{<=t}`` only), by DART noise level and overall
(mean of the levels). Its figures were in earlier versions of docs/results.md (git history).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.special import logsumexp


def _gauss(x: np.ndarray, var: float) -> np.ndarray:
    d = x.shape[-1]
    return -0.5 * (x**2).sum(-1) / var - 0.5 * d * np.log(2 * np.pi * var)


def main() -> None:
    import gymnasium as gym

    import pico_gym  # noqa: F401  (registers the envs)
    from pico_gym import datasets
    from pico_gym.envs.jaco_dial_expert import JacoDialExpert
    from trainers.core.checkpoint import TrainedModel
    from trainers.core.data import make_splits

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data")
    p.add_argument("--library", help="primitive library run or library.pt (default: the scripted expert)")
    p.add_argument("--episodes", type=int, default=60, help="test demos to filter (random, seed 0)")
    p.add_argument("--split-seed", type=int, default=0)
    p.add_argument("--eps", type=float, nargs="+", default=[0.02, 0.05, 0.1], help="std of the held-residual change")
    a = p.parse_args()
    torch.set_num_threads(1)
    ds = datasets.load(a.data)
    splits = make_splits(ds, a.split_seed)
    rng = np.random.default_rng(0)
    test = [ds.episodes[i] for i in rng.choice(splits["test"], min(a.episodes, len(splits["test"])), replace=False)]
    train = [ds.episodes[i] for i in splits["train"][:20]]
    sq = ds.obs_slice("joint_pos")
    x = np.concatenate([e.executed_actions[:-1] for e in train])
    y = np.concatenate([np.diff(e.observations["observation"][:, sq], axis=0) for e in train])
    c = (x * y).sum(0) / (x * x).sum(0)
    lib = TrainedModel.load(a.library) if a.library else None
    expert = None if lib else JacoDialExpert(gym.make("pico_gym/JacoDial-v0").unwrapped)
    residuals = []
    for e in test:
        obs = e.observations["observation"]
        if lib is not None:
            s = torch.from_numpy(lib.state_norm.normalize(lib.features.extract(e.observations)))
            with torch.no_grad():
                acts = lib.model(s).numpy() * lib.action_norm.std + lib.action_norm.mean
        else:
            acts = np.stack([[expert.action_for(o, k) for k in range(10)] for o in obs])
        residuals.append(np.diff(obs[:, sq], axis=0)[:, None, :] / c - acts[:-1])
    sw = 0.02
    trans = np.full((10, 10), np.log(sw / 9))
    np.fill_diagonal(trans, np.log(1 - sw))
    for eps in a.eps:
        acc: dict[float, list[float]] = {}
        for e, r in zip(test, residuals):
            logb, out = np.full(10, -np.log(10)), []
            for t in range(1, len(r)):
                em = np.logaddexp(_gauss(r[t] - r[t - 1], eps**2) + np.log(0.94), _gauss(r[t], 0.25) + np.log(0.06))
                logb = logsumexp(logb[:, None] + trans, axis=0) + em
                logb -= logsumexp(logb)
                out.append(logb.argmax())
            acc.setdefault(float(e.noise_level), []).append(float((np.array(out) == e.primitives[2:]).mean()))
        levels = {k: float(np.mean(v)) for k, v in sorted(acc.items())}
        print(
            f"{'library ' + a.library if lib else 'expert'}, eps {eps}: "
            + ", ".join(f"noise {k:g}: {v:.3f}" for k, v in levels.items())
            + f"; mean {np.mean(list(levels.values())):.3f}"
        )


if __name__ == "__main__":
    main()

"""Where a PICO policy's failed episodes stall: its primitive against the one the shadowing expert needs.

    python research/closed_loop_traces.py RUN --episodes 40
    python research/closed_loop_traces.py RUN --episodes 40 --disturbance drop

RUN: a Husky or dial PICO run folder or checkpoint (``pico-train fit ... --name NAME`` makes ``runs/NAME``;
``pico-train experiment closed-loop`` makes ``results/runs/<fit job>/run``).

Each episode is `trainers.core.closed_loop.trace_episode` with env seed ``--seed + i`` (the closed-loop
table's seeds are 10000 + the training seed): at every step the policy's most likely primitive and the label
the scripted expert gives the same observation (what the task needs there). For each failed episode it prints
its length, the share of steps where the two agree, and over its last ``--window`` steps the agreement and the
most frequent (policy, expert) pairs: e.g. ``grasp/lift 80%`` is a policy still in grasp where lift is needed
(a switch it missed), ``lift/grasp`` one that left grasp too early.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import torch


def summarize(trace: dict, window: int) -> dict:
    """Agreement of the policy's primitive with the expert's, over the episode and over its last ``window`` steps."""
    names = trace["primitive_names"]
    chosen, needed = np.array(trace["policy"]), np.array(trace["expert"])
    tail = slice(max(0, len(chosen) - window), len(chosen))
    pairs = Counter(zip(chosen[tail].tolist(), needed[tail].tolist()))
    n = max(1, len(chosen[tail]))
    label = lambda k: names[k] if k >= 0 else "?"  # noqa: E731
    return {
        "seed": trace["seed"],
        "success": trace["success"],
        "length": len(chosen),
        "agree": float(np.mean(chosen == needed)),
        "tail_agree": float(np.mean(chosen[tail] == needed[tail])),
        "disturbed_at": trace["disturbed_at"],
        "tail_pairs": [(f"{label(a)}/{label(b)}", c / n) for (a, b), c in pairs.most_common(3)],
    }


def main() -> None:
    from pico_gym.envs.base import disturbance_setting
    from trainers.core.closed_loop import trace_episode
    from trainers.core.policy import TrainedPolicy

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a PICO run folder or checkpoint")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10000, help="env seed of the first episode")
    p.add_argument(
        "--disturbance", default=None, help="one of the env's disturbances, in every episode (default: none)"
    )
    p.add_argument("--window", type=int, default=500, help="steps at the end of a failed episode to summarize")
    p.add_argument("--all", action="store_true", help="print every episode, not only the failures")
    a = p.parse_args()
    if a.episodes < 1 or a.window < 1:
        p.error("--episodes and --window must be >= 1")
    torch.set_num_threads(1)
    policy = TrainedPolicy(a.run)
    rows = [
        summarize(trace_episode(policy, a.seed + i, disturbance_setting(a.disturbance)), a.window)
        for i in range(a.episodes)
    ]
    for r in rows:
        if a.all or not r["success"]:
            pairs = ", ".join(f"{k} {v:.0%}" for k, v in r["tail_pairs"])
            print(
                f"seed {r['seed']}: {'success' if r['success'] else 'failed '} {r['length']:5d} steps, policy = expert on {r['agree']:.0%}; "
                f"last {a.window} steps: {r['tail_agree']:.0%} (policy/expert: {pairs})"
                + ("" if r["disturbed_at"] is None else f"; disturbed at step {r['disturbed_at']}")
            )
    failed = [r for r in rows if not r["success"]]
    print(
        f"{len(rows) - len(failed)} / {len(rows)} succeeded (policy primitive vs the shadowing expert's label; policy mode {policy.mode})"
    )


if __name__ == "__main__":
    main()

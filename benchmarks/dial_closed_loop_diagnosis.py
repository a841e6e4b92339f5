"""Per-episode diagnosis of a dial policy's closed loop: who failed, the metacontroller or the primitive?

    python benchmarks/dial_closed_loop_diagnosis.py runs/cl_dial_novel/<stamp>__cl_pico__s2 --episodes 16

For each episode (env seeds 10000 + i, the rollout's seeds) it prints how the
episode ended, its length, the fraction of steps whose most likely primitive
is the task's current target key, and for a wrong press the key pressed and
whether the task had already pressed it. A failed episode whose labels are
the target on every step is the primitive's failure, not the
metacontroller's (docs/results.md, "Dial closed loop").
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def diagnose(run: str, episodes: int, mode: str = "argmax") -> list[dict]:
    from trainers.core.policy import PicoPolicy, episode_outcome, make_env

    torch.set_num_threads(1)
    policy = PicoPolicy(run, mode=mode)
    tm = policy.trained
    rows = []
    for ep in range(episodes):
        env = make_env(tm.env_id, tm.env_kwargs, True)
        obs, info = env.reset(seed=10000 + ep)
        u = env.unwrapped
        state, start, done, hits, steps = None, np.array([True]), False, 0, 0
        while not done:
            action, state = policy.predict({k: v[None] for k, v in obs.items()}, state, start, deterministic=True)
            start = np.array([False])
            target = u.task[len(u.pressed)] if len(u.pressed) < len(u.task) else -1
            hits += int(policy.last_lambda[0].argmax()) == target
            steps += 1
            obs, _, terminated, truncated, info = env.step(action[0])
            done = terminated or truncated
        env.close()
        row = {"episode": ep, "outcome": episode_outcome(info), "length": steps, "label_is_target": hits / steps, "task": u.task}
        if row["outcome"] == "wrong_press":
            row["pressed"] = int(info["key_pressed"])
            row["already_pressed"] = row["pressed"] in u.pressed
        rows.append(row)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a dial PICO run folder or checkpoint")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--mode", choices=["blend", "argmax"], default="argmax")
    a = p.parse_args()
    rows = diagnose(a.run, a.episodes, a.mode)
    for r in rows:
        extra = f", pressed {r['pressed']} (already pressed: {r['already_pressed']})" if "pressed" in r else ""
        print(f"episode {r['episode']:3d} task {r['task']}: {r['outcome']:11s} {r['length']:4d} steps, label = target on {r['label_is_target']:.0%} of steps{extra}")
    failed = [r for r in rows if r["outcome"] != "success"]
    print(f"{len(rows) - len(failed)} / {len(rows)} succeeded; failures with the target label on >= 99% of steps: "
          f"{sum(r['label_is_target'] >= 0.99 for r in failed)} / {len(failed)}")


if __name__ == "__main__":
    main()

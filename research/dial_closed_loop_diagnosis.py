"""Per-episode diagnosis of a dial policy's closed loop: who failed, the metacontroller or the primitive?

    python research/dial_closed_loop_diagnosis.py RUN --episodes 16

RUN: a dial PICO run folder or checkpoint (``pico-train fit data/dial.npz --preset dial-closed-loop ... --name NAME``
makes ``runs/NAME``; ``pico-train experiment closed-loop`` makes ``results/runs/<dial fit job>/run``).

For each episode (env seeds 10000 + i, the rollout's seeds) it prints how the
episode ended, its length, the fraction of steps whose most likely primitive
is the task's current target key, and for a wrong press the key pressed and
whether the task had already pressed it. A failed episode whose labels are
the target on every step is the primitive's failure, not the
metacontroller's (earlier versions of docs/results.md, in git history).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def diagnose(run: str, episodes: int, mode: str = "argmax", window: int = 200) -> list[dict]:
    """One row per episode; failures also say what the metacontroller chose and what the expert would have done.

    Shadow expert: at every step, ``JacoDialExpert.action_for(state, target)`` (the demos' labeller) on the policy's
    own state; ``shadow_cos`` is the mean cosine between its action and the policy's over the episode's last
    ``window`` steps (1 = the policy did what the expert would have done).
    """
    from pico_gym.envs.jaco_dial_expert import JacoDialExpert
    from trainers.core.closed_loop import episode_outcome, make_env
    from trainers.core.policy import TrainedPolicy

    torch.set_num_threads(1)
    policy = TrainedPolicy(run, mode=mode)
    tm = policy.trained
    rows = []
    for ep in range(episodes):
        env = make_env(tm.env_id, tm.env_kwargs, True)
        obs, info = env.reset(seed=10000 + ep)
        u = env.unwrapped
        expert = JacoDialExpert(u)
        state, start, done = None, np.array([True]), False
        labels, targets, cos, rel, last_good = [], [], [], [], 0
        while not done:
            action, state = policy.predict({k: v[None] for k, v in obs.items()}, state, start, deterministic=True)
            start = np.array([False])
            target = u.task[len(u.pressed)] if len(u.pressed) < len(u.task) else u.task[-1]
            labels.append(int(policy.last_lambda[0].argmax()))
            targets.append(target)
            want = expert.action_for(obs["observation"], target)
            cos.append(float(want @ action[0] / (np.linalg.norm(want) * np.linalg.norm(action[0]) + 1e-9)))
            rel.append(
                -obs["observation"][expert._sl_keys][3 * target : 3 * target + 3]
            )  # fingertip - target key top (m)
            n_before = len(u.pressed)
            obs, _, terminated, truncated, info = env.step(action[0])
            if len(u.pressed) > n_before:
                last_good = len(labels)
            done = terminated or truncated
        env.close()
        labels, targets = np.array(labels), np.array(targets)
        steps = len(labels)
        outcome = episode_outcome(info)
        outcome = (
            "time_limit" if outcome == "other" and truncated else outcome
        )  # gymnasium's TimeLimit sets no info key
        row = {
            "episode": ep,
            "outcome": outcome,
            "length": steps,
            "label_is_target": float(np.mean(labels == targets)),
            "task": u.task,
            "presses": len(u.pressed),
        }
        tail = slice(max(0, steps - window), steps)
        row["shadow_cos"] = float(np.mean(cos[tail]))
        if row["outcome"] == "wrong_press":
            row["pressed"] = int(info["key_pressed"])
            row["already_pressed"] = row["pressed"] in u.pressed
            row["label_at_press"] = int(labels[-1])
            row["since_good_press"] = steps - last_good
            row["previous_key"] = int(u.pressed[-1]) if u.pressed else -1
        if row["outcome"] == "time_limit":
            r = np.array(rel[tail])
            row["tail_label_is_target"] = float(np.mean(labels[tail] == targets[tail]))
            row["tail_labels"] = sorted({int(x) for x in labels[tail]})
            row["final_distance_mm"] = float(1000 * np.hypot(*r[-1, :2]))
            row["final_height_mm"] = float(1000 * r[-1, 2])
            row["tail_moved_mm"] = float(1000 * np.linalg.norm(r.max(0) - r.min(0)))
        rows.append(row)
    return rows


def _describe(r: dict) -> str:
    text = (
        f"episode {r['episode']:3d} task {r['task']}: {r['outcome']:11s} {r['length']:4d} steps, {r['presses']} presses, "
        f"label = target on {r['label_is_target']:.0%} of steps, shadow cos {r['shadow_cos']:+.2f}"
    )
    if "pressed" in r:
        text += (
            f"; pressed {r['pressed']} (already pressed: {r['already_pressed']}; previous key {r['previous_key']}) "
            f"{r['since_good_press']} steps after the last good press, label then {r['label_at_press']}"
        )
    if "tail_labels" in r:
        text += (
            f"; last steps: label = target {r['tail_label_is_target']:.0%} (labels {r['tail_labels']}), fingertip "
            f"{r['final_distance_mm']:.0f} mm from the key centre, {r['final_height_mm']:.0f} mm above its top, moved {r['tail_moved_mm']:.0f} mm"
        )
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a dial PICO run folder or checkpoint")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--mode", choices=["blend", "argmax"], default="argmax")
    p.add_argument("--all", action="store_true", help="print every episode, not only the failures")
    a = p.parse_args()
    rows = diagnose(a.run, a.episodes, a.mode)
    for r in rows:
        if r["outcome"] != "success" or a.all:
            print(_describe(r))
    failed = [r for r in rows if r["outcome"] != "success"]
    print(
        f"{len(rows) - len(failed)} / {len(rows)} succeeded; failures with the target label on >= 99% of steps: "
        f"{sum(r['label_is_target'] >= 0.99 for r in failed)} / {len(failed)}"
    )


if __name__ == "__main__":
    main()

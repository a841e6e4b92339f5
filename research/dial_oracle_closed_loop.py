"""Closed loop on the dial with a perfect metacontroller: do the library's primitives finish the task?

    python research/dial_oracle_closed_loop.py RUN/library.pt --episodes 100

(``pico-train pretrain data/dial.npz --preset dial-closed-loop --name NAME`` makes ``runs/NAME/library.pt``.)

Each step the primitive of the task's current target digit acts (read from the env's own
progress: the oracle switch PICO's metacontroller should learn), on the same env seeds as
the closed-loop table (10000 + i). A failure here is the primitives' (or the demos'), not
the metacontroller's: it bounds what any metacontroller over this library can reach. For
every wrong press it prints the key pressed, whether the task had pressed it already,
and how many steps after the last registered press it came.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np
import torch

from trainers.core.closed_loop import episode_outcome, make_env
from trainers.methods.library import load_library


def run(library: str, episodes: int, seed: int = 10_000) -> dict:
    torch.set_num_threads(1)
    lib = load_library(library)
    net = lib.model.eval()
    outcomes: collections.Counter = collections.Counter()
    wrong = []
    for i in range(episodes):
        env = make_env(lib.env_id, lib.env_kwargs, True)
        obs, info = env.reset(seed=seed + i)
        u = env.unwrapped
        done, t, last_press = False, 0, 0
        while not done:
            target = u.task[min(len(u.pressed), len(u.task) - 1)]
            s = lib.state_norm.normalize(lib.features.extract({k: np.asarray(v)[None] for k, v in obs.items()}))
            with torch.no_grad():
                a = net(torch.from_numpy(s).float())[0, target].numpy()
            done_before = list(u.pressed)
            obs, _, terminated, truncated, info = env.step(lib.action_norm.denormalize(a))
            t += 1
            if info.get("key_pressed", -1) >= 0 and not info.get("wrong_press"):
                last_press = t
            if info.get("wrong_press"):
                k = int(info["key_pressed"])
                wrong.append(
                    {
                        "episode": i,
                        "key": k,
                        "already_pressed": k in done_before,
                        "just_pressed": bool(done_before) and k == done_before[-1],
                        "steps_after_last_press": t - last_press,
                        "progress": len(done_before),
                    }
                )
            done = terminated or truncated
        outcomes["time_limit" if truncated and not terminated else episode_outcome(info)] += 1
        env.close()
    return {
        "episodes": episodes,
        "outcomes": dict(outcomes),
        "success_rate": outcomes["success"] / episodes,
        "wrong_presses": wrong,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("library", help="a dial library (pico-train pretrain), e.g. with --preset dial-closed-loop")
    p.add_argument("--episodes", type=int, default=100)
    a = p.parse_args()
    r = run(a.library, a.episodes)
    print(
        f"oracle switch, {a.episodes} episodes (env seeds 10000+): success {r['success_rate']:.1%}; outcomes {r['outcomes']}"
    )
    w = r["wrong_presses"]
    if w:
        print(
            f"wrong presses: {len(w)}; of a key already pressed {sum(x['already_pressed'] for x in w)}, of the key just pressed "
            f"{sum(x['just_pressed'] for x in w)}; steps after the last good press: median {np.median([x['steps_after_last_press'] for x in w]):.0f}"
        )
        for x in w:
            print(
                f"  episode {x['episode']}: key {x['key']} after {x['progress']} good presses, {x['steps_after_last_press']} steps after the last "
                f"({'the key just pressed' if x['just_pressed'] else 'already pressed' if x['already_pressed'] else 'a key not pressed yet'})"
            )


if __name__ == "__main__":
    main()

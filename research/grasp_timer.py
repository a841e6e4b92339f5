"""The Husky expert's grasp timer in its demos: how long each grasp lasts, and how much of it nothing visible changes.

    python research/grasp_timer.py data/husky.npz data/husky_drop_p0.5.npz

(``pico-train collect pico_gym/HuskyUR5ReachGraspLift-v0 --out data/husky.npz``, and with ``--disturbance drop
--disturbance-probability 0.5 --out data/husky_drop_p0.5.npz``.)

The scripted expert (`pico_gym.envs.husky_ur5_expert.HuskyUR5Expert`) closes the gripper on the cube and
lifts after ``min_grasp_steps`` (0.6 s of closing) once the fingers hold it. The fingers stop on the cube well
before that, so for the rest of the grasp a metacontroller that does not see the gripper's command traces (the
``control`` feature set) sees a nearly still state and has to count the steps itself. The one observed quantity
that keeps changing is ``gripper_target``, the filtered close command (the ``control-grip`` feature set shows it to
the metacontroller). Per dataset this prints, over the grasp segments of the demos (``primitives == grasp``): their
length; the step at which the fingers hold the cube (the expert's own ``held`` test: opening within 4 mm of the
cube's width and the fingers' speed under 1 cm/s); the steps from then to the lift, the *still wait*; how much the
gripper opening (which both metacontrollers see) and ``gripper_target`` change over that wait; and ``gripper_target``
at the switch. (The arm moves during the wait in the DART demos, whose executed actions are noisy; the expert's
command there only holds the grasp point.)
"""

from __future__ import annotations

import argparse

import numpy as np


def grasp_segments(primitives: np.ndarray, grasp: int) -> list[slice]:
    """Maximal runs of ``primitives == grasp`` that end with a switch to another primitive (the ones that end the episode are left out)."""
    out, start = [], None
    for t, p in enumerate(primitives):
        if p == grasp and start is None:
            start = t
        elif p != grasp and start is not None:
            out.append(slice(start, t))
            start = None
    return out


def main() -> None:
    from pico_gym import datasets
    from pico_gym.envs.husky_ur5 import HuskyUR5ReachGraspLiftEnv

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", nargs="+", help="Husky demo datasets (.npz)")
    args = p.parse_args()
    obs_layout = HuskyUR5ReachGraspLiftEnv.obs_layout
    layout = {f.name: obs_layout[f.name] for f in obs_layout.fields}
    width = 2.0 * HuskyUR5ReachGraspLiftEnv.cube_half_size
    target, opening = layout["gripper_target"], layout["gripper_opening"]
    for path in args.data:
        ds = datasets.load(path)
        grasp = list(ds.primitive_names).index("grasp")
        lengths, held_at, waits, opening_change, target_change, target_at_switch = [], [], [], [], [], []
        for ep in ds.episodes:
            obs = ep.observations["observation"]
            for seg in grasp_segments(np.asarray(ep.primitives), grasp):
                o = obs[seg]
                held = (o[:, opening][:, 0] < width + 0.004) & (
                    np.abs(o[:, layout["gripper_opening_vel"]][:, 0]) < 0.01
                )
                first = int(np.argmax(held)) if held.any() else len(o)
                lengths.append(len(o))
                held_at.append(first)
                waits.append(len(o) - first)
                target_at_switch.append(float(o[-1, target][0]))
                if len(o) - first >= 2:
                    wait = o[first:]
                    opening_change.append(float(np.ptp(wait[:, opening])))
                    target_change.append(float(np.ptp(wait[:, target])))
        q = lambda v: " / ".join(f"{x:.4g}" for x in np.percentile(v, [10, 50, 90]))  # noqa: E731
        print(f"{path}: {len(lengths)} grasp segments that end in a switch (10th / 50th / 90th percentile)")
        print(f"  grasp length (steps of 10 ms):             {q(lengths)}")
        print(f"  fingers hold the cube after (steps):       {q(held_at)}")
        print(f"  still wait, hold to lift (steps):          {q(waits)}")
        print(f"  gripper_opening's range over the wait (m): {q(opening_change)}")
        print(f"  gripper_target's range over the wait (m):  {q(target_change)}")
        print(f"  gripper_target at the switch to lift (m):  {q(target_at_switch)}")


if __name__ == "__main__":
    main()

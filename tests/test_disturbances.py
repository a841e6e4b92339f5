"""The envs' ``disturbance`` option: each setting happens as documented, the experts recover, the default is unchanged."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import pico_gym
from pico_gym.envs.husky_ur5 import HuskyUR5ReachGraspLiftEnv as Husky
from pico_gym.envs.jaco_dial import IMPULSE_SPEED, N_KEYS

HUSKY, DIAL = "pico_gym/HuskyUR5ReachGraspLift-v0", "pico_gym/JacoDial-v0"
REACH, GRASP, LIFT = 0, 1, 2
CUBE_REST_Z = Husky.table_top_z + Husky.cube_half_size


def _lockstep(env_id: str, disturbance: str, seed: int):
    """Run the expert on the disturbed env and the same actions on the undisturbed one up to the disturbance.

    Returns ``(env, undisturbed env, obs before the disturbed step, disturbed obs, undisturbed obs, labels,
    info)`` at the step the disturbance happened on; the two envs' observations were equal until then.
    """
    env, ref = gym.make(env_id, disturbance=disturbance), gym.make(env_id)
    expert = pico_gym.make_expert(env)
    obs, info = env.reset(seed=seed)
    ref_obs, ref_info = ref.reset(seed=seed)
    assert info == {**ref_info, "disturbed": False}
    labels = []
    for _ in range(env.spec.max_episode_steps):
        for k in obs:
            np.testing.assert_array_equal(obs[k], ref_obs[k])  # the same episode until the disturbance
        action, label = expert.act(obs)
        labels.append(label)
        before = obs
        obs, _, terminated, truncated, info = env.step(action)
        ref_obs, *_ = ref.step(action)
        if info["disturbed"]:
            return env, ref, before, obs, ref_obs, labels, info
        assert not (terminated or truncated or info["is_success"]), "the episode ended undisturbed"
    raise AssertionError("no disturbance")


def _run_to_the_end(env_id: str, disturbance: str, seed: int) -> tuple[bool, list[int], list[bool]]:
    """One expert episode on the disturbed env: (success, labels, info["disturbed"] per step)."""
    env = gym.make(env_id, disturbance=disturbance)
    expert = pico_gym.make_expert(env)
    obs, info = env.reset(seed=seed)
    labels, flags = [], [info["disturbed"]]
    while True:
        action, label = expert.act(obs)
        labels.append(label)
        obs, _, terminated, truncated, info = env.step(action)
        flags.append(info["disturbed"])
        if info["is_success"] or terminated or truncated:
            env.close()
            return bool(info["is_success"]), labels, flags


def _assert_flag_flips_once(flags):
    assert not flags[0] and flags[-1]
    assert sum(a != b for a, b in zip(flags, flags[1:])) == 1  # False ... False, True ... True


# ---- Husky ----


def test_cube_shift_moves_the_cube_in_the_table_plane_during_the_reach():
    env, ref, before, obs, ref_obs, labels, _ = _lockstep(HUSKY, "cube_shift", seed=0)
    L = Husky.obs_layout
    o, r, b = obs["observation"], ref_obs["observation"], before["observation"]
    assert labels[-1] == REACH
    assert o[L["grip_pos"]][2] - b[L["cube_pos"]][2] >= Husky.shift_min_height  # the pads were above the cube
    jump = o[L["cube_pos"]] - r[L["cube_pos"]]
    lo, hi = Husky.shift_distance_range
    assert lo - 1e-3 <= np.hypot(*jump[:2]) <= hi + 1e-3
    assert o[L["cube_pos"]][2] == pytest.approx(CUBE_REST_Z) and abs(jump[2]) < 1e-3  # still on the table
    np.testing.assert_array_equal(obs["achieved_goal"], o[L["cube_pos"]])
    np.testing.assert_array_equal(o[L["arm_qpos"]], r[L["arm_qpos"]])  # only the cube moved


def test_drop_puts_the_held_cube_back_on_the_table_out_of_the_gripper():
    env, ref, before, obs, ref_obs, labels, _ = _lockstep(HUSKY, "drop", seed=1)
    L = Husky.obs_layout
    b, o = before["observation"], obs["observation"]
    assert labels[-1] == LIFT
    assert b[L["cube_pos"]][2] - CUBE_REST_Z > Husky.drop_lift_range[0] - 0.002  # it was lifted...
    assert np.linalg.norm(b[L["cube_rel_pos"]]) < 0.02  # ...in the gripper
    assert o[L["cube_pos"]][2] == pytest.approx(CUBE_REST_Z)  # back on the table
    assert np.hypot(*o[L["cube_rel_pos"]][:2]) > Husky.drop_offset_range[0] - 0.005  # beside the fingers
    assert np.abs(o[L["cube_velp"]]).max() == 0.0


@pytest.mark.parametrize("disturbance,seeds", [("cube_shift", [2, 3]), ("drop", [4, 5])])
def test_husky_expert_recovers(disturbance, seeds):
    for seed in seeds:
        success, labels, flags = _run_to_the_end(HUSKY, disturbance, seed)
        assert success, (disturbance, seed)
        _assert_flag_flips_once(flags)
        phases = [k for k, _ in itertools.groupby(labels)]
        # a shifted cube is re-targeted within the reach; a dropped one is reached, grasped and lifted again
        assert phases == ([REACH, GRASP, LIFT] if disturbance == "cube_shift" else [REACH, GRASP, LIFT] * 2), phases


# ---- dial ----


def test_impulse_kicks_the_arm_joint_velocities():
    env, ref, before, obs, ref_obs, labels, _ = _lockstep(DIAL, "impulse", seed=0)
    L = env.unwrapped.obs_layout
    o, r = obs["observation"], ref_obs["observation"]
    kick = (o - r)[L["joint_vel"]]
    assert np.all(np.abs(kick[:6]) <= IMPULSE_SPEED) and np.abs(kick[:6]).max() > 0.3 * IMPULSE_SPEED
    np.testing.assert_array_equal(kick[6:], 0.0)  # fingers untouched
    np.testing.assert_array_equal(o[L["joint_pos"]], r[L["joint_pos"]])  # a velocity jump, not a jump in pose
    assert 10 <= len(labels) <= 100  # IMPULSE_STEPS


def test_reshuffle_moves_the_digits_and_keeps_the_progress():
    env, ref, before, obs, ref_obs, labels, info = _lockstep(DIAL, "reshuffle", seed=3)
    u, L = env.unwrapped, env.unwrapped.obs_layout
    assert info["progress"] >= 1 and u.pressed == ref.unwrapped.pressed  # progress kept
    np.testing.assert_array_equal(obs["achieved_goal"], ref_obs["achieved_goal"])
    assert not np.array_equal(u.key_slots, ref.unwrapped.key_slots)
    np.testing.assert_array_equal(u.slot_digits[u.key_slots], np.arange(N_KEYS))
    keys, ref_keys = (x["observation"][L["key_vectors"]].reshape(N_KEYS, 3) for x in (obs, ref_obs))
    # the observation shows the new layout at once: the same 10 key tops, dealt to other digits
    np.testing.assert_array_equal(keys, ref_keys[ref.unwrapped.slot_digits[u.key_slots]])
    assert not np.allclose(keys, ref_keys)
    for d in range(N_KEYS):
        np.testing.assert_allclose(u.key_top_pos(d) - u.fingertip_pos(), keys[d], atol=1e-12)
    assert np.all(u.key_depression() < 0.003)  # no key held down across the change


@pytest.mark.parametrize("disturbance", ["impulse", "reshuffle"])
def test_dial_expert_recovers(disturbance):
    for seed in (0, 1, 2):
        success, labels, flags = _run_to_the_end(DIAL, disturbance, seed)
        assert success, (disturbance, seed)
        _assert_flag_flips_once(flags)


def test_disturbances_are_deterministic_given_the_seed():
    for disturbance in ("impulse", "reshuffle"):
        runs = [_run_to_the_end(DIAL, disturbance, 7) for _ in range(2)]
        assert runs[0] == runs[1]


# ---- the default and bad values ----


@pytest.mark.parametrize("env_id", [HUSKY, DIAL])
def test_default_is_no_disturbance_and_unchanged(env_id):
    a, b = gym.make(env_id), gym.make(env_id, disturbance=None)
    assert a.unwrapped.disturbance is None and b.unwrapped.disturbance is None
    expert = pico_gym.make_expert(a)
    (obs_a, info_a), (obs_b, info_b) = a.reset(seed=5), b.reset(seed=5)
    for _ in range(60):
        for k in obs_a:
            np.testing.assert_array_equal(obs_a[k], obs_b[k])
        assert info_a == info_b and "disturbed" not in info_a  # no extra info key without a disturbance
        action, _ = expert.act(obs_a)
        obs_a, _, _, _, info_a = a.step(action)
        obs_b, _, _, _, info_b = b.step(action)


@pytest.mark.parametrize(
    "env_id,bad,valid",
    [
        (HUSKY, "nope", ["cube_shift", "drop"]),
        (HUSKY, "impulse", ["cube_shift", "drop"]),
        (DIAL, "cube_shift", ["impulse", "reshuffle"]),
        (DIAL, "", ["impulse", "reshuffle"]),
    ],
)
def test_bad_disturbance_values_raise(env_id, bad, valid):
    with pytest.raises(ValueError, match="disturbance") as err:
        gym.make(env_id, disturbance=bad)
    assert all(repr(v) in str(err.value) for v in valid), str(err.value)


# ---- disturbance_probability ----


def _disturbed_episodes(p: float | None, n: int = 40) -> list[bool]:
    """Which of ``n`` dial episodes (seeds 0..n-1, zero actions) get the impulse (due at a step in 10-100)."""
    env = gym.make(DIAL, disturbance="impulse", **({} if p is None else {"disturbance_probability": p}))
    out = []
    for seed in range(n):
        env.reset(seed=seed)
        for _ in range(101):
            *_, info = env.step(np.zeros(env.action_space.shape))
        out.append(info["disturbed"])
    return out


def test_disturbance_probability_disturbs_that_share_of_the_episodes():
    assert all(_disturbed_episodes(None)) and _disturbed_episodes(1.0) == _disturbed_episodes(None)
    assert not any(_disturbed_episodes(0.0))
    half = _disturbed_episodes(0.5)
    assert 10 <= sum(half) <= 30, sum(half)  # binomial(40, 0.5): 20 +- 3.2
    assert half == _disturbed_episodes(0.5)  # the coin is drawn from the env's seeded RNG


def test_probability_one_draws_the_same_episode_as_without_it():
    a, b = gym.make(HUSKY, disturbance="drop"), gym.make(HUSKY, disturbance="drop", disturbance_probability=1.0)
    a.reset(seed=4), b.reset(seed=4)
    assert (
        a.unwrapped._disturb_trigger == b.unwrapped._disturb_trigger
        and a.unwrapped._disturb_offset == b.unwrapped._disturb_offset
    )


@pytest.mark.parametrize("bad", [-0.1, 1.5, "half", True, float("nan")])
def test_bad_disturbance_probability_raises(bad):
    with pytest.raises(ValueError, match=r"disturbance_probability must be a number in \[0, 1\]"):
        gym.make(DIAL, disturbance="impulse", disturbance_probability=bad)

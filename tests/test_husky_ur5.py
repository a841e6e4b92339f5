"""Husky+UR5 reach-grasp-lift: task-specific behaviour (the suite-wide checks are in test_envs.py)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import pico_gym
from pico_gym.envs.husky_ur5 import HuskyUR5ReachGraspLiftEnv
from pico_gym.envs.husky_ur5_expert import HuskyUR5Expert

ENV_ID = "pico_gym/HuskyUR5ReachGraspLift-v0"
REACH, GRASP, LIFT = 0, 1, 2


@pytest.fixture
def env():
    e = gym.make(ENV_ID)
    yield e
    e.close()


def _expert_episode(env, seed, noise_std=0.0, perturb=None, max_steps=3000):
    """Roll the expert out until success; return (success, labels)."""
    expert = pico_gym.make_expert(env)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    labels = []
    for t in range(max_steps):
        action, primitive = expert.act(obs)
        assert action.shape == (7,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        labels.append(primitive)
        if noise_std > 0:
            action = np.clip(action + rng.normal(0.0, noise_std, 7), -1.0, 1.0)
        if perturb is not None:
            perturb(env.unwrapped, expert, t)
        obs, _, _, _, info = env.step(action)
        if info["is_success"]:
            return True, np.array(labels)
    return False, np.array(labels)


def _assert_reach_grasp_lift_order(labels):
    assert set(np.unique(labels)) == {REACH, GRASP, LIFT}
    assert np.all(np.diff(labels) >= 0), "labels must go reach..., grasp..., lift... in that order"
    assert labels[0] == REACH and labels[-1] == LIFT


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_expert_succeeds_in_order(env, seed):
    success, labels = _expert_episode(env, seed)
    assert success
    _assert_reach_grasp_lift_order(labels)
    assert 800 <= len(labels) <= 2000  # the paper's demos are 1000-1800 steps


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_expert_succeeds_with_dart_noise(env, seed):
    # i.i.d. Gaussian noise of std 0.2 x the action range on every executed action
    success, labels = _expert_episode(env, seed, noise_std=0.4)
    assert success
    _assert_reach_grasp_lift_order(labels)


def test_expert_recovers_when_the_cube_is_taken_away(env):
    """Teleporting the grasped cube back to the table sends the expert back to reach, then it succeeds."""
    state = {"moved": False}

    def perturb(u, expert, t):
        if not state["moved"] and expert.phase == LIFT and u.data.qpos[u._cube_pos][2] > u.table_top_z + 0.06:
            u.data.qpos[u._cube_pos] = (0.70, 0.05, u.table_top_z + u.cube_half_size)
            u.data.qvel[u._cube_qvel] = 0.0
            mujoco.mj_forward(u.model, u.data)
            state["moved"] = True

    success, labels = _expert_episode(env, 11, perturb=perturb, max_steps=4000)
    assert state["moved"]
    first_lift = int(np.argmax(labels == LIFT))
    assert np.any(labels[first_lift:] == REACH), "expert did not go back to reach"
    assert success


def test_a_fresh_expert_shadowing_mid_task_finds_the_phase_from_the_observation(env):
    """An expert that did not drive the arm (DAgger, traces) labels a grasp in progress grasp and a lifted cube lift."""
    driver = pico_gym.make_expert(env)
    obs, _ = env.reset(seed=3)
    grasping = lifting = None
    for _ in range(3000):
        action, phase = driver.act(obs)
        if phase == GRASP and driver.grasp_steps == 30:
            grasping = obs
        cube_z = obs["observation"][driver.layout["cube_pos"]][2]
        if phase == LIFT and cube_z > env.unwrapped.table_top_z + env.unwrapped.cube_half_size + 0.03:
            lifting = obs
            break
        obs, *_ = env.step(action)
    assert grasping is not None and lifting is not None
    for state, labels in ((grasping, [GRASP, GRASP]), (lifting, [GRASP, LIFT])):
        shadow = pico_gym.make_expert(env)  # starts in reach, as when it shadows another controller
        assert [shadow.act(state)[1] for _ in labels] == labels
    opened = {k: v.copy() for k, v in grasping.items()}  # the same state with the fingers wide open: still reach
    opened["observation"][driver.layout["gripper_opening"]] = 0.085
    assert pico_gym.make_expert(env).act(opened)[1] == REACH


def test_expert_acts_from_its_own_kinematics(env):
    expert = pico_gym.make_expert(env)
    assert isinstance(expert, HuskyUR5Expert)
    assert expert.data is not env.unwrapped.data
    obs, _ = env.reset(seed=0)
    before = env.unwrapped.data.qpos.copy()
    expert.act(obs)
    np.testing.assert_array_equal(env.unwrapped.data.qpos, before)


def test_compute_reward_batches_sparse_and_dense():
    sparse = gym.make(ENV_ID).unwrapped
    dense = gym.make("pico_gym/HuskyUR5ReachGraspLiftDense-v0").unwrapped
    goal = np.zeros((4, 3))
    achieved = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.0, 0.06], [0.3, 0.4, 0.0]])
    r = sparse.compute_reward(achieved, goal, [{}] * 4)
    assert r.shape == (4,)
    np.testing.assert_array_equal(r, [0.0, 0.0, -1.0, -1.0])
    r = dense.compute_reward(achieved, goal, [{}] * 4)
    np.testing.assert_allclose(r, [0.0, -0.03, -0.06, -0.5])
    assert float(sparse.compute_reward(achieved[2], goal[2], {})) == -1.0
    with pytest.raises(ValueError):
        HuskyUR5ReachGraspLiftEnv(reward_type="shaped")


@pytest.mark.parametrize("env_id", [ENV_ID, "pico_gym/HuskyUR5ReachGraspLiftDense-v0"])
def test_compute_reward_on_a_rollout_batch_equals_the_step_rewards_exactly(env_id):
    """stable-baselines3's goal-env check (HER) compares the batched ``compute_reward`` with the single call with ``==``.

    The rollout must move the cube to and past the goal (so the distances take many values; a reach-only stretch keeps
    the cube still): two expert episodes with some random actions, each to its success and on with random actions.
    """
    env = gym.make(env_id)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    env.action_space.seed(0)
    achieved, desired, rewards, successes, infos = [], [], [], [], []
    for seed in (3, 4):
        obs, _ = env.reset(seed=seed)
        expert = pico_gym.make_expert(env)
        after_success = 0
        while after_success < 150:
            action, _ = expert.act(obs)
            if after_success or rng.random() < 0.1:
                action = env.action_space.sample()
            obs, reward, terminated, truncated, info = env.step(action)
            assert not truncated
            achieved.append(obs["achieved_goal"])
            desired.append(obs["desired_goal"])
            rewards.append(reward)
            successes.append(bool(info["is_success"]))
            infos.append(info)
            # the single call on the observation gives the step's reward, as a float
            single = u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert type(single) is float and single == reward
            after_success += bool(after_success or info["is_success"])
    achieved, desired, rewards = np.array(achieved), np.array(desired), np.array(rewards)
    n = len(rewards)
    if u.reward_type == "sparse":  # both rewards occur
        assert set(np.unique(rewards)) == {-1.0, 0.0}
    else:  # the distances take many values
        assert len(np.unique(rewards)) > n // 2
    # the forms of info a batch comes with: SB3's HER (an array of dicts), a list of dicts, a dict, none
    for batch_info in (np.array(infos), infos, {"is_success": np.array(successes, dtype=np.float64)}, {}):
        batch = u.compute_reward(achieved, desired, batch_info)
        assert isinstance(batch, np.ndarray) and batch.shape == (n,) and batch.dtype == np.float64
        assert np.array_equal(batch, rewards), (
            f"{np.sum(batch != rewards)} of {n} batched rewards differ from the step's"
        )
    # more leading axes, and one row of a batch, give the same values too
    m = n - n % 4
    assert np.array_equal(
        u.compute_reward(achieved[:m].reshape(-1, 4, 3), desired[:m].reshape(-1, 4, 3), {}), rewards[:m].reshape(-1, 4)
    )
    assert np.array_equal(u.compute_reward(achieved[:1], desired[:1], infos[:1]), rewards[:1])
    if u.reward_type == "sparse":
        np.testing.assert_array_equal(rewards == 0.0, successes)
    env.close()


def test_reward_and_success_match_the_cube_distance(env):
    obs, info = env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(7, np.float32))
    assert reward == -1.0 and info["is_success"] == 0.0 and not terminated
    u = env.unwrapped
    u.data.qpos[u._cube_pos] = u.goal + np.array([0.0, 0.0, 0.01])
    mujoco.mj_forward(u.model, u.data)
    assert u._get_info()["is_success"] == 1.0


def test_docstring_documents_every_observation_field():
    doc = HuskyUR5ReachGraspLiftEnv.__doc__
    layout = HuskyUR5ReachGraspLiftEnv.obs_layout
    for line in layout.markdown_table().splitlines():
        assert line in doc, f"docstring table out of date, missing: {line}"
    for name in layout.names:
        assert f"`{name}`" in doc
    assert f"vector of {layout.size} values" in doc
    for section in (
        "## Description",
        "## Action Space",
        "## Observation Space",
        "## Rewards",
        "## Starting State",
        "## Episode End",
        "## Arguments",
        "## Version History",
    ):
        assert section in doc


def test_observation_slices_mean_what_they_say(env):
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    L = u.obs_layout
    o = obs["observation"]
    assert o.shape == (L.size,)
    np.testing.assert_array_equal(o[L["cube_pos"]], obs["achieved_goal"])
    np.testing.assert_allclose(o[L["cube_rel_pos"]], o[L["cube_pos"]] - o[L["grip_pos"]])
    np.testing.assert_allclose(o[L["grip_pos"]], u.site_pos("grasp_site"))
    np.testing.assert_allclose(o[L["gripper_opening"]], 2 * u.finger_travel)  # starts open: 85 mm
    np.testing.assert_allclose(o[L["arm_qpos_target"]], o[L["arm_qpos"]])
    rot = u.data.site("grasp_site").xmat.reshape(3, 3)
    np.testing.assert_allclose(o[L["grip_rot6d"]], np.concatenate((rot[:, 0], rot[:, 1])))
    assert np.dot(rot[:, 2], [0, 0, -1]) > 0.95  # starts pointing down
    assert o[L["cube_quat"]][0] >= 0.0


def test_face_yaw_is_the_fingers_alignment_with_the_cube_faces(env):
    """``face_yaw`` = (sin, cos) of 4 (gripper yaw - cube yaw): a quarter turn of the cube leaves it unchanged,
    and it is the quantity the expert's yaw command is a function of."""
    u = env.unwrapped
    L = u.obs_layout
    expert = HuskyUR5Expert(env)
    obs, _ = env.reset(seed=5)
    quat = u.data.qpos[u._cube_pos.stop : u._cube_pos.stop + 4].copy()
    cube_yaw = 2.0 * np.arctan2(quat[3], quat[0])  # the cube lies flat: a pure rotation about z
    _, rot, _ = expert._kinematics(obs["observation"][L["arm_qpos"]])
    d = np.arctan2(rot[1, 0], rot[0, 0]) - cube_yaw
    np.testing.assert_allclose(obs["observation"][L["face_yaw"]], [np.sin(4 * d), np.cos(4 * d)], atol=1e-9)
    for quarter_turns in (1, 2, 3):
        turn = np.empty(4)
        mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), quarter_turns * np.pi / 2)
        turned = np.empty(4)
        mujoco.mju_mulQuat(turned, turn, quat)
        u.data.qpos[u._cube_pos.stop : u._cube_pos.stop + 4] = turned
        mujoco.mj_forward(u.model, u.data)
        np.testing.assert_allclose(
            u._get_obs()["observation"][L["face_yaw"]], obs["observation"][L["face_yaw"]], atol=1e-9
        )
    # aligned with a face: cos(4 d) = 1
    u.data.qpos[u._cube_pos.stop : u._cube_pos.stop + 4] = [
        np.cos(cube_yaw / 2 + d / 2),
        0.0,
        0.0,
        np.sin(cube_yaw / 2 + d / 2),
    ]
    mujoco.mj_forward(u.model, u.data)
    np.testing.assert_allclose(u._get_obs()["observation"][L["face_yaw"]], [0.0, 1.0], atol=1e-9)


def test_reset_respects_the_documented_region(env):
    u = env.unwrapped
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        cube, goal = obs["achieved_goal"], obs["desired_goal"]
        assert u.cube_x_range[0] <= cube[0] <= u.cube_x_range[1]
        assert u.cube_y_range[0] <= cube[1] <= u.cube_y_range[1]
        assert cube[2] == pytest.approx(u.table_top_z + u.cube_half_size)
        assert np.all(np.abs(goal[:2] - cube[:2]) <= u.goal_xy_offset)
        assert u.goal_height_range[0] <= goal[2] - cube[2] <= u.goal_height_range[1]
        q = obs["observation"][u.obs_layout["arm_qpos"]]
        assert np.all(np.abs(q - u.arm_start_qpos) <= u.arm_start_noise)
    a, _ = env.reset(seed=123)
    b, _ = env.reset(seed=123)
    np.testing.assert_array_equal(a["observation"], b["observation"])


def test_actions_are_scaled_joint_speeds_and_gripper_opening(env):
    u = env.unwrapped
    assert u.dt == pytest.approx(0.01)
    env.reset(seed=0)
    q0 = u.data.qpos[u._arm_qpos].copy()
    action = np.zeros(7, np.float32)
    action[5] = 0.5  # wrist_3 at pi/2 rad/s for 0.5 s
    action[6] = 1.0
    for _ in range(50):
        obs, *_ = env.step(action)
    moved = u.data.qpos[u._arm_qpos] - q0
    assert moved[5] == pytest.approx(0.5 * np.pi * 0.5, rel=0.1)
    assert np.all(np.abs(moved[:5]) < 0.02)
    assert obs["observation"][u.obs_layout["gripper_opening"]][0] < 0.005  # closed on nothing
    action[:] = 0.0
    action[6] = -1.0
    for _ in range(60):
        obs, *_ = env.step(action)
    assert obs["observation"][u.obs_layout["gripper_opening"]][0] > 0.08


def test_random_actions_do_not_diverge(env):
    u = env.unwrapped
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(7)
    for _ in range(2000):
        obs, reward, _, _, _ = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
        assert np.isfinite(reward)
    for k, v in obs.items():
        assert np.all(np.isfinite(v)), k
    assert np.abs(obs["observation"]).max() < 100.0
    assert obs["achieved_goal"][2] > 0.0  # the cube never falls through the floor
    q = obs["observation"][u.obs_layout["arm_qpos"]]
    assert np.all(np.abs(q) <= 2 * np.pi + 1e-3)


def test_servo_error_field_is_target_minus_joints(env):
    """``arm_servo_error`` (the expert's deadbeat term, given to learners directly) is target - qpos every step."""
    obs, _ = env.reset(seed=5)
    L = env.unwrapped.obs_layout
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, *_ = env.step(rng.uniform(-1, 1, size=7).astype(np.float32))
        o = obs["observation"]
        np.testing.assert_allclose(o[L["arm_servo_error"]], o[L["arm_qpos_target"]] - o[L["arm_qpos"]], atol=1e-12)
    assert np.abs(o[L["arm_servo_error"]]).max() > 1e-4

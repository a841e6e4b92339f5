"""Behaviour of the Jaco dial env and its scripted expert (env-specific; the registry-wide checks live elsewhere)."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import pico_gym
from pico_gym.envs.jaco_dial import N_KEYS, PRESS_DEPTH, SEQUENCE_LENGTH, JacoDialEnv

ENV_ID = "pico_gym/JacoDial-v0"


@pytest.fixture
def env():
    e = gym.make(ENV_ID)
    yield e
    e.close()


def rollout_expert(env, seed: int, noise: float = 0.0):
    """Run the expert for one episode; return (labels, final info, number of steps)."""
    expert = pico_gym.make_expert(env)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    labels = []
    while True:
        action, label = expert.act(obs)
        assert action.shape == (9,) and action.dtype == np.float32
        labels.append(label)
        if noise:
            action = np.clip(action + rng.normal(0.0, noise, action.shape), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return labels, info, reward, len(labels)


def push_key(env, digit: int, force: float = 20.0) -> None:
    """Push digit's key down with an external force (N) on its body (0 releases it)."""
    u = env.unwrapped
    body = u.model.body(f"key_{u.key_slots[digit]}").id
    u.data.xfrc_applied[body, 2] = -force


def step_idle(env, n: int = 1):
    """n steps with zero action (all joint speed targets 0); return the last (obs, reward, terminated, truncated, info)."""
    for _ in range(n):
        out = env.step(np.zeros(9, dtype=np.float32))
    return out


@pytest.mark.parametrize("seed,noise", [(0, 0.0), (1, 0.0), (2, 0.4), (3, 0.4)])
def test_expert_succeeds_with_contiguous_labels(env, seed, noise):
    labels, info, reward, steps = rollout_expert(env, seed, noise)
    task = env.unwrapped.task
    assert info["is_success"] and not info["wrong_press"], (seed, noise, info)
    assert reward == 0.0
    assert 60 < steps < 450
    segments = [k for k, _ in itertools.groupby(labels)]
    assert tuple(segments) == tuple(task), (segments, task)
    lengths = [len(list(g)) for _, g in itertools.groupby(labels)]
    assert min(lengths) >= 10  # every press takes a while: labels are not flickering


def test_expert_recovers_from_a_shove(env):
    """Closed loop: kick the arm (joint velocity impulses) mid-episode; the expert still completes the task."""
    import mujoco

    expert = pico_gym.make_expert(env)
    u = env.unwrapped
    obs, _ = env.reset(seed=21)
    rng = np.random.default_rng(0)
    for t in range(450):
        if t in (40, 120):
            u.data.qvel[:6] += rng.uniform(-1.0, 1.0, 6)  # rad/s: throws the fingertip several cm off
            mujoco.mj_forward(u.model, u.data)
            obs = u._get_obs()
        action, _ = expert.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"] and not info["wrong_press"], info


def test_task_and_key_permutation_are_sampled_per_episode(env):
    tasks, slots = set(), set()
    for seed in range(8):
        env.reset(seed=seed)
        u = env.unwrapped
        task = u.task
        assert len(task) == SEQUENCE_LENGTH and all(0 <= d < N_KEYS for d in task)
        assert all(a != b for a, b in zip(task, task[1:])), task
        assert sorted(u.key_slots) == list(range(N_KEYS))
        tasks.add(tuple(task))
        slots.add(tuple(u.key_slots))
    assert len(tasks) > 4 and len(slots) == 8
    # same seed, same episode
    env.reset(seed=5)
    a = (env.unwrapped.task, tuple(env.unwrapped.key_slots))
    env.reset(seed=5)
    assert a == (env.unwrapped.task, tuple(env.unwrapped.key_slots))


def test_key_vectors_are_in_digit_order(env):
    u = env.unwrapped
    layout = u.obs_layout
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        keys = obs["observation"][layout["key_vectors"]].reshape(N_KEYS, 3)
        tip = u.fingertip_pos()
        for digit in range(N_KEYS):
            slot = u.key_slots[digit]
            top = u.data.body(f"key_{slot}").xpos + np.array([0.0, 0.0, 0.01])  # key caps are 0.02 m high
            np.testing.assert_allclose(tip + keys[digit], top, atol=1e-9)
        # slot order would differ: the permutation is not the identity
        assert not np.array_equal(u.key_slots, np.arange(N_KEYS))
    assert layout["joint_pos"] == slice(0, 9) and layout["key_vectors"] == slice(9, 39)
    assert layout["joint_vel"] == slice(39, 48) and layout.size == 48


def test_start_pose_is_jittered_home(env):
    from pico_gym.envs.jaco_dial import HOME_QPOS

    qs = np.array([env.reset(seed=s)[0]["observation"][:9] for s in range(6)])
    assert np.all(np.abs(qs - HOME_QPOS) <= 0.1 + 1e-9)
    assert qs.std(axis=0).min() > 0.01


def test_pushed_key_registers_once_and_rearms(env):
    obs, info = env.reset(seed=7)
    u = env.unwrapped
    task = u.task
    assert info["key_pressed"] == -1 and info["progress"] == 0
    push_key(env, task[0])
    obs, reward, terminated, _, info = step_idle(env)
    assert u.key_depression()[task[0]] > PRESS_DEPTH
    assert info["key_pressed"] == task[0] and info["progress"] == 1
    assert not terminated and not info["wrong_press"] and reward == -1.0
    np.testing.assert_array_equal(obs["achieved_goal"], JacoDialEnv.encode_sequence(task[:1]))
    # held down: no second press
    for _ in range(5):
        obs, reward, terminated, _, info = step_idle(env)
        assert info["key_pressed"] == -1 and not terminated
    # release: the key springs back up and re-arms
    push_key(env, task[0], 0.0)
    step_idle(env, 5)
    assert u.key_depression()[task[0]] < 1e-3
    # pressing it again is a wrong press (the task never repeats a digit in a row): failure
    push_key(env, task[0])
    obs, reward, terminated, _, info = step_idle(env)
    assert info["key_pressed"] == task[0] and info["wrong_press"] and terminated
    assert not info["is_success"] and info["progress"] == 1 and reward == -1.0


def test_wrong_key_terminates_as_failure(env):
    env.reset(seed=3)
    task = env.unwrapped.task
    wrong = (task[0] + 1) % N_KEYS
    push_key(env, wrong)
    obs, reward, terminated, _, info = step_idle(env)
    assert info["key_pressed"] == wrong and info["wrong_press"] and terminated
    assert info["progress"] == 0 and not obs["achieved_goal"].any()


def test_pushing_the_sequence_succeeds(env):
    obs, _ = env.reset(seed=11)
    task = env.unwrapped.task
    for i, digit in enumerate(task):
        push_key(env, digit)
        obs, reward, terminated, _, info = step_idle(env)
        assert info["key_pressed"] == digit and info["progress"] == i + 1
        push_key(env, digit, 0.0)
        if i < len(task) - 1:
            assert not terminated and reward == -1.0
            step_idle(env, 5)
    assert terminated and info["is_success"] and reward == 0.0
    np.testing.assert_array_equal(obs["achieved_goal"], obs["desired_goal"])


def test_goal_encoding_and_batched_reward(env):
    obs, _ = env.reset(seed=2)
    u = env.unwrapped
    desired = obs["desired_goal"]
    assert desired.shape == (40,)
    blocks = desired.reshape(SEQUENCE_LENGTH, N_KEYS)
    assert np.all(blocks.sum(axis=1) == 1) and tuple(blocks.argmax(axis=1)) == u.task
    assert not obs["achieved_goal"].any()

    partial = JacoDialEnv.encode_sequence(u.task[:2])
    wrong = JacoDialEnv.encode_sequence([(d + 1) % N_KEYS for d in u.task])
    achieved = np.stack([desired, partial, np.zeros(40), wrong, desired])
    rewards = u.compute_reward(achieved, np.tile(desired, (5, 1)), {})
    assert rewards.shape == (5,)
    np.testing.assert_array_equal(rewards, [0.0, -1.0, -1.0, -1.0, 0.0])
    assert u.compute_reward(desired, desired, {}) == 0.0
    assert u.compute_reward(partial, desired, {}) == -1.0


def test_random_actions_do_not_diverge(env):
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    assert env.observation_space.contains(obs)
    for i in range(600):
        action = rng.uniform(-1, 1, 9).astype(np.float32) if i % 100 < 50 else np.sign(rng.uniform(-1, 1, 9))
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        assert np.all(np.isfinite(obs["observation"]))
        assert np.abs(obs["observation"][env.unwrapped.obs_layout["joint_vel"]]).max() < 50.0
        if terminated or truncated:
            obs, _ = env.reset()


def test_spaces_and_constants():
    import mujoco

    env = JacoDialEnv()
    assert env.action_space.shape == (9,) and env.action_space.dtype == np.float32
    assert env.primitive_names == tuple(f"press_{k}" for k in range(10))
    assert env.dt == pytest.approx(0.04) and env.n_substeps == 20
    assert env.model.opt.timestep == pytest.approx(0.002)
    assert env.model.nu == 9
    # velocity servos (gain kv, bias -kv qvel), symmetric ctrlrange = max joint speed in rad/s
    m = env.model
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], -m.actuator_gainprm[:, 0])
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 0], -m.actuator_ctrlrange[:, 1])
    np.testing.assert_allclose(env.max_joint_speed, m.actuator_ctrlrange[:, 1])
    np.testing.assert_allclose(env.max_joint_speed, 0.5)
    env.close()


def test_action_is_a_joint_speed_target(env):
    """A constant action a turns each joint at about a x max_joint_speed; zero action holds the arm still."""
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    layout = u.obs_layout
    q0 = obs["observation"][layout["joint_pos"]].copy()
    obs, *_ = step_idle(env, 25)  # 1 s
    assert np.abs(obs["observation"][layout["joint_pos"]] - q0).max() < 2e-3
    assert np.abs(obs["observation"][layout["joint_vel"]]).max() < 1e-3
    a = np.array([0.6, -0.4, 0.3, 0.8, -0.6, 0.5, 0.5, -0.5, 0.4], dtype=np.float32)
    q1 = obs["observation"][layout["joint_pos"]].copy()
    for _ in range(10):
        obs, *_ = env.step(a)
    dq = obs["observation"][layout["joint_vel"]]
    np.testing.assert_allclose(dq, a * u.max_joint_speed, rtol=0.05, atol=0.01)
    moved = obs["observation"][layout["joint_pos"]] - q1
    np.testing.assert_allclose(moved, a * u.max_joint_speed * 10 * u.dt, rtol=0.1, atol=0.01)


def test_expert_action_is_a_function_of_the_observation(env):
    """Same observation (and goal) -> same action, from fresh experts, whatever the joint-velocity slice."""
    from pico_gym.envs.jaco_dial_expert import JacoDialExpert

    running = pico_gym.make_expert(env)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=8)
    u = env.unwrapped
    dq = u.obs_layout["joint_vel"]
    checked = 0
    for t in range(200):
        action, label = running.act(obs)
        if t % 20 == 0:
            fresh_a, fresh_b = JacoDialExpert(env), JacoDialExpert(env)
            a1, l1 = fresh_a.act(obs)
            other = {k: v.copy() for k, v in obs.items()}
            other["observation"][dq] = rng.normal(0.0, 1.0, 9)
            a2, l2 = fresh_b.act(other)
            np.testing.assert_array_equal(a1, action)
            np.testing.assert_array_equal(a2, action)
            assert l1 == l2 == label
            # the pure function: paper state + digit only
            np.testing.assert_array_equal(
                np.clip(fresh_a.action_for(obs["observation"][:39], label), -1, 1).astype(np.float32), action
            )
            checked += 1
        noisy = np.clip(action + rng.normal(0.0, 0.4, 9), -1.0, 1.0).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(noisy)
        if terminated or truncated:
            break
    assert checked >= 5

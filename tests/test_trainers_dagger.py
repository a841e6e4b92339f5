"""DAgger: on-policy episodes labeled by the shadowing expert, the takeover, and aggregation as training-only data."""

import numpy as np
import pytest
import torch

import pico_gym
from pico_gym import datasets
from trainers.dagger import aggregate, base_episode_count, run_dagger_episode
from trainers.core.data import make_splits
from trainers.methods.pico import PicoConfig, fit_pico
from trainers.core.policy import PicoPolicy, make_env
from trainers.synthetic import two_primitive_dataset

torch.set_num_threads(1)
HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"


def test_aggregated_episodes_are_training_data_only():
    ds = two_primitive_dataset(20, seed=1)
    extra = [ds.episodes[0], ds.episodes[1], ds.episodes[2]]
    agg = aggregate(ds, extra, {"source": "test"})
    assert len(agg) == 23 and base_episode_count(agg) == 20 and base_episode_count(ds) == 20
    for seed in (0, 1, 7):
        before, after = make_splits(ds, seed), make_splits(agg, seed)
        np.testing.assert_array_equal(after["test"], before["test"])  # the held-out demos do not move
        np.testing.assert_array_equal(after["train"], np.concatenate([before["train"], [20, 21, 22]]))
    stored = make_splits(agg, None)
    assert set(stored["train"]) >= {20, 21, 22} and not set(stored["test"]) & {20, 21, 22}
    twice = aggregate(agg, extra[:1], {"source": "round 2"})
    assert base_episode_count(twice) == 20 and len(twice.metadata["aggregation"]["rounds"]) == 2
    assert "aggregation" not in ds.metadata  # the input dataset is not modified
    with pytest.raises(ValueError, match="no episodes"):
        aggregate(ds, [], {})


def test_aggregated_dataset_round_trips_through_a_file(tmp_path):
    ds = two_primitive_dataset(6, seed=2)
    agg = aggregate(ds, [ds.episodes[0]], {"source": "test"})
    datasets.save(agg, tmp_path / "agg.npz")
    back = datasets.load(tmp_path / "agg.npz")
    assert base_episode_count(back) == 6 and len(back) == 7
    assert "aggregated:     1 on-policy episodes" in datasets.summarize(back)


@pytest.fixture(scope="module")
def husky_policy():
    ds = datasets.collect(HUSKY, episodes=2, seed=0, progress=False)
    ds.splits = {"train": np.array([0, 1]), "test": np.array([1])}
    cfg = PicoConfig(epochs=1, batch_size=8, run_dir="", progress=False, hidden=16, encoder=(16,), primitive_hidden=(32,), window=100)
    tm, _ = fit_pico(cfg, ds)
    return tm


def test_dagger_episode_records_the_experts_labels_and_hands_over(husky_policy):
    """A barely trained policy soon acts far from the expert: the expert takes over and finishes the task."""
    policy = PicoPolicy(husky_policy)
    env = make_env(HUSKY, stop_on_success=False)
    expert = pico_gym.make_expert(env)
    ep, info = run_dagger_episode(policy, env, expert, ep_seed=123, takeover_steps=10)
    t = info["takeover_step"]
    assert t is not None and t >= 9  # far at steps t-9 .. t: the expert acts from step t on
    assert ep.success and np.isnan(ep.noise_level)
    # before the takeover the learner acted (its actions differ from the recorded expert ones), after it the expert
    assert np.abs(ep.executed_actions[t - 9 : t] - ep.actions[t - 9 : t]).max(1).min() > 0.5
    np.testing.assert_array_equal(ep.executed_actions[t:], ep.actions[t:])
    # the recorded targets are the expert's: replaying the executed actions, a fresh expert gives the same labels
    fresh = pico_gym.make_expert(env)
    obs, _ = env.reset(seed=123)
    for i in range(ep.length):
        a, k = fresh.act(obs)
        assert k == ep.primitives[i]
        np.testing.assert_allclose(a, ep.actions[i], atol=1e-6)
        obs, *_ = env.step(ep.executed_actions[i])
    env.close()
    with pytest.raises(ValueError, match="beta"):
        run_dagger_episode(policy, make_env(HUSKY), expert, ep_seed=1, beta=2.0)

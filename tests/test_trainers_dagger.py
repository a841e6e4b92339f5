"""DAgger: on-policy episodes labeled by the shadowing expert, the takeover, and aggregation as training-only data."""

import json

import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

import pico_gym
from pico_gym import datasets
from trainers.core.closed_loop import make_env
from trainers.core.data import make_splits
from trainers.core.loop import split_train_val
from trainers.core.policy import TrainedPolicy
from trainers.methods.pico import PicoConfig, fit_pico
from trainers.rounds.dagger import aggregate, base_episode_count, run_dagger_episode

torch.set_num_threads(1)
HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"
DIAL = "pico_gym/JacoDial-v0"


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
    cfg = PicoConfig(
        epochs=1, batch_size=8, run_dir="", progress=False, hidden=16, encoder=(16,), primitive_hidden=(32,), window=100
    )
    tm, _ = fit_pico(cfg, ds)
    return tm


def test_dagger_episode_records_the_experts_labels_and_hands_over(husky_policy):
    """A barely trained policy soon acts far from the expert: the expert takes over and finishes the task."""
    policy = TrainedPolicy(husky_policy)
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


def test_weighted_aggregation_repeats_the_new_episodes_in_train_and_never_splits_a_demo():
    ds = two_primitive_dataset(20, seed=1)
    agg = aggregate(ds, ds.episodes[:3], {"source": "test"}, weight=3)
    agg = aggregate(agg, ds.episodes[:1], {"source": "round 2"})  # weight 1
    for seed in (0, 5):
        train = make_splits(agg, seed)["train"]
        assert [int((train == i).sum()) for i in (20, 21, 22, 23)] == [3, 3, 3, 1]
        np.testing.assert_array_equal(make_splits(agg, seed)["test"], make_splits(ds, seed)["test"])
        tr, va = split_train_val(train, 0.25, seed)
        assert not set(tr) & set(va) and len(va) == round(0.25 * len(set(train)))
        assert sorted(set(tr) | set(va)) == sorted(set(train)) and len(tr) + len(va) + 2 * sum(
            i in va for i in (20, 21, 22)
        ) == len(train)
    stored = make_splits(agg, None)["train"]
    assert int((stored == 21).sum()) == 3 and int((stored == 23).sum()) == 1
    plain = np.arange(30)[::-1].copy()  # without repeats the carve-out is what it always was
    tr, va = split_train_val(plain, 0.1, 3)
    perm = np.random.default_rng([3, 0x7A1]).permutation(30)
    np.testing.assert_array_equal(va, np.sort(plain[perm[:3]]))
    with pytest.raises(ValueError, match="weight"):
        aggregate(ds, ds.episodes[:1], {}, weight=0)


def test_dagger_rounds_collect_retrain_and_report_round_by_round(tmp_path, capsys):
    from trainers.cli import main

    data = tmp_path / "dial.npz"
    datasets.save(datasets.collect(DIAL, episodes=5, seed=0, progress=False), data)
    tiny = ["--epochs", "1", "--no-progress", "--run-dir", str(tmp_path / "runs")]
    assert main(["pretrain", str(data), "--name", "lib", "--primitive-hidden", "16", *tiny]) == 0
    assert (
        main(
            [
                "fit",
                str(data),
                "--library",
                str(tmp_path / "runs" / "lib"),
                "--name",
                "pico",
                "--hidden",
                "8",
                "--encoder",
                "8",
                *tiny,
            ]
        )
        == 0
    )
    out = tmp_path / "rounds"
    assert (
        main(
            [
                "dagger-rounds",
                str(tmp_path / "runs" / "pico"),
                "--out",
                str(out),
                "--max-rounds",
                "2",
                "--episodes",
                "2",
                "--eval-episodes",
                "2",
                "--weight",
                "2",
                "--patience",
                "2",
                "--takeover-steps",
                "10",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "best: round" in printed and "expert labels" in printed
    r = json.loads((out / "rounds.json").read_text())
    assert [x["round"] for x in r["rounds"]] == [0, 1, 2] and r["settings"]["weight"] == 2
    labels = [x["expert_labels"] for x in r["rounds"]]
    assert labels[0] == 0 < labels[1] < labels[2] and [x["dagger_episodes"] for x in r["rounds"]] == [0, 2, 4]
    second = datasets.load(out / "round2" / "data.npz")
    assert base_episode_count(second) == 5 and len(second) == 9
    assert [x["weight"] for x in second.metadata["aggregation"]["rounds"]] == [2, 2]
    assert labels[2] == sum(e.length for e in second.episodes[5:])
    for k in (1, 2):  # each round retrained the library and PICO on its aggregated data
        assert (out / f"round{k}" / "library" / "library.pt").is_file() and (
            out / f"round{k}" / "fit" / "best.pt"
        ).is_file()
    assert main(["dagger-rounds", str(tmp_path / "runs" / "pico"), "--out", str(out)]) == 2  # never into a used folder
    assert "not empty" in capsys.readouterr().err
    assert main(["dagger-rounds", str(tmp_path / "runs" / "lib"), "--out", str(tmp_path / "x")]) == 2
    assert "a primitive library (library) checkpoint is not a policy" in capsys.readouterr().err

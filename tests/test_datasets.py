"""Dataset collection (DART), the on-disk format, and Minari export."""

from __future__ import annotations

import hashlib
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import pico_gym
from pico_gym import datasets
from pico_gym.datasets import DartNoise, DatasetError

DIAL = "pico_gym/JacoDial-v0"
HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"


def _sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


@pytest.fixture(scope="module")
def dial_ds():
    return datasets.collect(
        DIAL, episodes=4, seed=3, noise=DartNoise(levels=(0.0, 0.2), hold_steps=(5, 10)), progress=False
    )


@pytest.fixture(scope="module")
def dial_file(dial_ds, tmp_path_factory):
    return datasets.save(dial_ds, tmp_path_factory.mktemp("ds") / "dial.npz")


def test_round_trip_every_field(dial_ds, dial_file):
    loaded = datasets.load(dial_file)
    assert loaded.metadata["env_id"] == DIAL
    assert loaded.metadata["format_version"] == datasets.FORMAT_VERSION
    assert loaded.primitive_names == list(gym.make(DIAL).unwrapped.primitive_names)
    assert len(loaded) == len(dial_ds) == 4
    for a, b in zip(dial_ds.episodes, loaded.episodes):
        for k in ("observation", "achieved_goal", "desired_goal"):
            np.testing.assert_array_equal(a.observations[k], b.observations[k])
            np.testing.assert_array_equal(a.final_observation[k], b.final_observation[k])
        for field in ("actions", "executed_actions", "primitives", "rewards"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            assert getattr(a, field).shape[0] == a.length
        assert (a.success, a.seed, a.noise_level) == (b.success, b.seed, b.noise_level)
    for name in dial_ds.splits:
        np.testing.assert_array_equal(dial_ds.splits[name], loaded.splits[name])
    # loadable with numpy alone, no pickle
    with np.load(dial_file, allow_pickle=False) as z:
        assert json.loads(str(z["metadata"][()]))["env_id"] == DIAL


def test_default_split_is_seeded_80_20():
    s1 = datasets.split_indices(100, {"train": 0.8, "test": 0.2}, seed=0)
    s2 = datasets.split_indices(100, {"train": 0.8, "test": 0.2}, seed=0)
    s3 = datasets.split_indices(100, {"train": 0.8, "test": 0.2}, seed=1)
    assert len(s1["train"]) == 80 and len(s1["test"]) == 20
    assert set(s1["train"]) | set(s1["test"]) == set(range(100))
    np.testing.assert_array_equal(s1["test"], s2["test"])
    assert not np.array_equal(s1["test"], s3["test"])
    dial = datasets.split_indices(1480, datasets.defaults_for(DIAL)["splits"], seed=0)
    assert (len(dial["train"]), len(dial["test"])) == (1200, 280)
    with pytest.raises(ValueError, match="sum to 1"):
        datasets.split_indices(10, {"train": 0.5}, seed=0)


def test_same_seed_same_bytes_whatever_the_worker_count(tmp_path):
    kw = dict(episodes=3, seed=5, noise=DartNoise(levels=(0.2,), hold_steps=(5, 30)), progress=False)
    p1 = datasets.save(datasets.collect(DIAL, workers=1, **kw), tmp_path / "a.npz")
    p2 = datasets.save(datasets.collect(DIAL, workers=1, **kw), tmp_path / "b.npz")
    p3 = datasets.save(datasets.collect(DIAL, workers=2, **kw), tmp_path / "c.npz")
    assert _sha(p1) == _sha(p2) == _sha(p3)
    p4 = datasets.save(datasets.collect(DIAL, workers=1, **{**kw, "seed": 6}), tmp_path / "d.npz")
    assert _sha(p4) != _sha(p1)


def test_recorded_actions_are_the_clean_expert_actions(dial_ds):
    """Replaying the executed actions, a fresh expert gives exactly the recorded labels."""
    ep = next(e for e in dial_ds.episodes if e.noise_level > 0)
    env = gym.make(DIAL)
    obs, _ = env.reset(seed=ep.seed)
    expert = pico_gym.make_expert(env)
    for t in range(ep.length):
        np.testing.assert_array_equal(obs["observation"], ep.observations["observation"][t])
        clean, prim = expert.act(obs)
        np.testing.assert_array_equal(clean, ep.actions[t])
        assert prim == ep.primitives[t]
        obs, *_ = env.step(ep.executed_actions[t])
    assert not np.allclose(ep.actions, ep.executed_actions)


def test_noise_statistics_and_hold():
    env = gym.make(DIAL)
    level = 0.2
    ep = datasets.run_episode(env, 123, DartNoise(levels=(level,), hold_steps=(1, 1)))
    unclipped = np.abs(ep.executed_actions) < 0.999
    noise = (ep.executed_actions - ep.actions)[unclipped]
    assert ep.noise_level == level
    assert abs(noise.mean()) < 0.05
    assert 0.8 * 2 * level < noise.std() < 1.2 * 2 * level  # std = level x action range (2)
    held = datasets.run_episode(env, 123, DartNoise(levels=(level,), hold_steps=(7, 7)))
    d = held.executed_actions - held.actions
    ok = (np.abs(held.executed_actions) < 0.999).all(axis=1)
    for start in range(0, held.length - 7, 7):
        block = slice(start, start + 7)
        if ok[block].all():
            np.testing.assert_allclose(d[block], np.broadcast_to(d[start], d[block].shape), atol=1e-6)
    none = datasets.run_episode(env, 123, DartNoise(levels=(0.0,)))
    np.testing.assert_array_equal(none.actions, none.executed_actions)


def test_covariance_noise_mode():
    env = gym.make(DIAL)
    cov = np.diag(np.r_[np.full(6, 0.09), np.zeros(3)])
    ep = datasets.run_episode(env, 7, DartNoise(covariance=tuple(map(tuple, cov))))
    d = ep.executed_actions - ep.actions
    np.testing.assert_array_equal(d[:, 6:], 0.0)  # zero variance dims get no noise
    assert np.abs(d[:, :6]).max() > 0.05
    with pytest.raises(ValueError, match="positive semi-definite"):
        DartNoise(covariance=((1.0, 2.0), (0.0, 1.0)))


def test_dial_labels_are_four_segments_matching_the_task(dial_ds):
    for ep in dial_ds.episodes:
        assert ep.success
        change = np.flatnonzero(np.diff(ep.primitives)) + 1
        segments = np.split(ep.primitives, change)
        task = ep.observations["desired_goal"][0].reshape(4, 10).argmax(axis=1)
        assert [int(s[0]) for s in segments] == task.tolist()


def test_husky_labels_reach_grasp_lift_in_order():
    ds = datasets.collect(HUSKY, episodes=1, seed=0, noise=DartNoise(levels=(0.1,), hold_steps=(5, 10)), progress=False)
    ep = ds.episodes[0]
    assert ep.success
    change = np.flatnonzero(np.diff(ep.primitives)) + 1
    assert [int(s[0]) for s in np.split(ep.primitives, change)] == [0, 1, 2]


def test_replay_reproduces_an_episode(dial_ds):
    again = datasets.replay_episode(dial_ds, 1)
    np.testing.assert_array_equal(again.actions, dial_ds.episodes[1].actions)
    np.testing.assert_array_equal(again.observations["observation"], dial_ds.episodes[1].observations["observation"])


def test_failures_are_counted_and_limited():
    with pytest.raises(datasets.CollectionError, match="successful demos"):
        # a 5-step time limit makes every attempt fail
        datasets.collect(DIAL, episodes=2, seed=0, env_kwargs={"max_episode_steps": 5}, max_attempts=3, progress=False)
    ds = datasets.collect(
        DIAL, episodes=2, seed=0, env_kwargs={"max_episode_steps": 5}, only_success=False, progress=False
    )
    assert ds.metadata["collection"]["failures"] == 2 and not any(e.success for e in ds.episodes)


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown env id"):
        datasets.collect("pico_gym/Nope-v0", episodes=1, progress=False)
    with pytest.raises(ValueError, match="levels"):
        DartNoise(levels=(-0.1,))
    with pytest.raises(ValueError, match="hold_steps"):
        DartNoise(hold_steps=(3, 1))


# ---------------------------------------------------------------- errors on bad files


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        datasets.load(tmp_path / "nope.npz")


def test_truncated_file(dial_file, tmp_path):
    bad = tmp_path / "truncated.npz"
    data = open(dial_file, "rb").read()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="truncated.npz.*(truncated|corrupted)"):
        datasets.load(bad)


def test_corrupted_file(dial_file, tmp_path):
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not a zip file at all" * 100)
    with pytest.raises(DatasetError, match="garbage.npz"):
        datasets.load(bad)


def test_not_a_dataset(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(DatasetError, match="not a pico_gym dataset"):
        datasets.load(other)


def _rewrite_metadata(src, dst, **changes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "metadata.npy":
                import io

                meta = json.loads(str(np.load(io.BytesIO(data))[()]))
                meta.update(changes)
                buf = io.BytesIO()
                np.save(buf, np.array(json.dumps(meta)))
                data = buf.getvalue()
            zout.writestr(item, data)


def test_wrong_format_version(dial_file, tmp_path):
    bad = tmp_path / "future.npz"
    _rewrite_metadata(dial_file, bad, format_version=99)
    with pytest.raises(DatasetError, match="future.npz.*version 99"):
        datasets.load(bad)


def test_interrupted_write_leaves_no_file(dial_ds, dial_file, tmp_path, monkeypatch):
    target = tmp_path / "atomic.npz"
    datasets.save(dial_ds, target)
    before = _sha(target)
    calls = {"n": 0}
    real = np.lib.format.write_array

    def dying_write(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", dying_write)
    with pytest.raises(KeyboardInterrupt):
        datasets.save(dial_ds, target)
    calls["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        datasets.save(dial_ds, tmp_path / "fresh.npz")
    monkeypatch.undo()
    assert _sha(target) == before  # the old file is intact
    assert not (tmp_path / "fresh.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic.npz"]  # no temp files left


def test_summary_mentions_the_essentials(dial_ds):
    text = datasets.summarize(dial_ds)
    for word in ("episodes:", "steps:", "mean", "press_", "train: 3", "noise"):
        assert word in text


# ---------------------------------------------------------------- Minari


def test_minari_export_opens_with_minari(dial_ds, tmp_path):
    import minari  # the test extra installs it

    from pico_gym.datasets.minari_export import export_minari

    export_minari(dial_ds, "pico_gym/dial/test-v0", root=tmp_path)
    import os

    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path)
    try:
        md = minari.load_dataset("pico_gym/dial/test-v0")
        assert md.total_episodes == len(dial_ds)
        assert md.total_steps == dial_ds.num_steps
        ep = next(iter(md.iterate_episodes([0])))
        src = dial_ds.episodes[0]
        np.testing.assert_allclose(ep.actions, src.actions)
        np.testing.assert_array_equal(ep.infos["primitive"][1:], src.primitives)
        np.testing.assert_allclose(ep.observations["observation"][:-1], src.observations["observation"])
    finally:
        os.environ.pop("MINARI_DATASETS_PATH", None)


def test_cli_collect_minari_and_dataset_info(tmp_path, capsys):
    import minari

    from trainers.cli import main

    assert (
        main(
            [
                "collect",
                DIAL,
                "--episodes",
                "2",
                "--format",
                "minari",
                "--out",
                "pico_gym/dial/cli-v0",
                "--minari-root",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert "saved Minari dataset" in capsys.readouterr().out
    import os

    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path)
    try:
        assert minari.load_dataset("pico_gym/dial/cli-v0").total_episodes == 2
    finally:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    out = tmp_path / "d.npz"
    assert (
        main(["collect", DIAL, "--episodes", "2", "--out", str(out), "--noise-levels", "0.1", "--hold-steps", "2", "4"])
        == 0
    )
    capsys.readouterr()
    assert main(["dataset-info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "episodes:       2" in text and "'levels': [0.1]" in text and "'hold_steps': [2, 4]" in text


def test_collect_into_a_log_file_writes_a_few_bar_frames_not_one_per_demo(tmp_path):
    """A progress bar written to a file (not a terminal) redraws at most once a minute."""
    import io

    from pico_gym.progress import progress_bar

    log = io.StringIO()  # not a tty
    bar = progress_bar(total=200, file=log, desc="collect")
    for i in range(200):
        bar.set_postfix(done=i, refresh=False)
        bar.update(1)
    bar.close()
    frames = [f for f in log.getvalue().replace("\r", "\n").splitlines() if f.strip()]
    assert 1 <= len(frames) <= 4, frames
    assert "200/200" in frames[-1]


def test_cli_collect_under_a_disturbance_and_with_the_envs_default_episode_count(tmp_path, capsys, monkeypatch):
    """``collect --disturbance`` records demos under the env option (kept in the metadata, so replays use it);
    without ``--episodes`` the env's default count is collected (it used to crash the free-space check)."""
    from pico_gym import datasets
    from trainers.cli import main

    out = tmp_path / "imp.npz"
    assert main(["collect", DIAL, "--episodes", "2", "--disturbance", "impulse", "--out", str(out)]) == 0
    ds = datasets.load(out)
    assert ds.metadata["env_kwargs"] == {"disturbance": "impulse"} and len(ds) == 2
    capsys.readouterr()
    assert main(["collect", DIAL, "--episodes", "2", "--disturbance", "drop", "--out", str(tmp_path / "bad.npz")]) == 2
    assert (
        "--disturbance: pico_gym/JacoDial-v0 offers ['none', 'impulse', 'reshuffle'], got 'drop'"
        in capsys.readouterr().err
    )
    assert not (tmp_path / "bad.npz").exists()
    assert (
        main(
            ["collect", DIAL, "--episodes", "2", "--disturbance-probability", "0.5", "--out", str(tmp_path / "bad.npz")]
        )
        == 2
    )
    assert "--disturbance-probability needs --disturbance" in capsys.readouterr().err
    assert (
        main(
            [
                "collect",
                DIAL,
                "--episodes",
                "2",
                "--disturbance",
                "impulse",
                "--disturbance-probability",
                "0.5",
                "--out",
                str(tmp_path / "half.npz"),
            ]
        )
        == 0
    )
    assert datasets.load(tmp_path / "half.npz").metadata["env_kwargs"] == {
        "disturbance": "impulse",
        "disturbance_probability": 0.5,
    }

    real = datasets.defaults_for
    monkeypatch.setattr(datasets, "defaults_for", lambda env_id: {**real(env_id), "episodes": 2})
    assert main(["collect", DIAL, "--out", str(tmp_path / "default.npz")]) == 0
    assert len(datasets.load(tmp_path / "default.npz")) == 2


def test_collection_workers_and_sweep_jobs_default_to_the_cores_this_process_may_use(monkeypatch, tmp_path):
    """available_cores reads the affinity mask; `pico-train collect` without --workers collects with that many workers."""
    import os

    from pico_gym.datasets import available_cores
    from trainers import cli

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 2, 5}, raising=False)
    assert available_cores() == 3
    seen = {}

    def fake_collect(env_id, **kw):
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr(datasets, "collect", fake_collect)
    with pytest.raises(SystemExit):
        cli.main(["collect", "pico_gym/JacoDial-v0", "--episodes", "2", "--out", str(tmp_path / "d.npz")])
    assert seen["workers"] == 3
    with pytest.raises(SystemExit):
        cli.main(
            ["collect", "pico_gym/JacoDial-v0", "--episodes", "2", "--out", str(tmp_path / "d.npz"), "--workers", "1"]
        )
    assert seen["workers"] == 1

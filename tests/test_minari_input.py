"""Minari datasets as trainer input: our exporter's round trip, unlabeled runs, foreign datasets, bad input."""

import json

import gymnasium as gym
import numpy as np
import pytest
from synthetic import two_primitive_dataset

from pico_gym import datasets
from pico_gym.datasets import DatasetError
from pico_gym.datasets.minari_export import export_minari, minari_dataset_path
from pico_gym.datasets.minari_import import load_minari
from trainers.cli import main

minari = pytest.importorskip("minari")
h5py = pytest.importorskip("h5py")

SYN = "pico_gym/syn/test-v0"
#: tiny networks, one epoch: each CLI fit takes about a second
TINY = ["--epochs", "1", "--no-progress", "--hidden", "8", "--encoder", "8", "--primitive-hidden", "8"]


def _no_nan(text: str):
    """Parse JSON refusing NaN / Infinity (they are not JSON numbers)."""

    def refuse(c):
        raise AssertionError(f"{c} written as a number")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def exported(tmp_path):
    """A 6-demo synthetic dataset saved as .npz and exported to a Minari root in tmp_path: (npz path, root)."""
    npz = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), npz)
    root = tmp_path / "minari"
    export_minari(datasets.load(npz), SYN, root=root)
    return npz, root


def _hdf5(root, dataset_id):
    return minari_dataset_path(dataset_id, root) / "data" / "main_data.hdf5"


def _strip(root, dataset_id, what: str):
    """Remove ``what`` (an episode entry, e.g. "infos/primitive" or "actions") from every episode of a stored dataset."""
    with h5py.File(_hdf5(root, dataset_id), "a") as f:
        for g in [k for k in f if k.startswith("episode_")]:
            del f[g][what]


def _assert_same(a: datasets.DemoDataset, b: datasets.DemoDataset) -> None:
    assert a.metadata == b.metadata
    assert sorted(a.splits) == sorted(b.splits) and all(np.array_equal(a.splits[k], b.splits[k]) for k in a.splits)
    for x, y in zip(a.episodes, b.episodes, strict=True):
        for f in ("actions", "executed_actions", "primitives", "rewards"):
            u, v = getattr(x, f), getattr(y, f)
            assert u.dtype == v.dtype and np.array_equal(u, v), f
        for k in x.observations:
            assert x.observations[k].dtype == y.observations[k].dtype and np.array_equal(
                x.observations[k], y.observations[k]
            )
            assert np.array_equal(x.final_observation[k], y.final_observation[k])
        assert (x.success, x.seed, x.noise_level) == (y.success, y.seed, y.noise_level)


def test_exporter_round_trip_fit_and_eval_through_the_cli(exported, tmp_path, capsys):
    npz, root = exported
    back = datasets.load_any(f"minari:{SYN}", minari_root=root)
    _assert_same(datasets.load(npz), back)
    assert back.labeled and back.primitive_names == ["to_first", "to_second"] and back.source == f"minari:{SYN}"
    assert back.sha256 == load_minari(SYN, root).sha256  # the digest is deterministic
    runs = tmp_path / "runs"
    assert main(["fit", f"minari:{SYN}", "--minari-root", str(root), "--run-dir", str(runs), "--name", "m", *TINY]) == 0
    out = capsys.readouterr().out
    assert "label accuracy" in out and "primitive step share: new_0" in out
    summary = _no_nan((runs / "m" / "eval.json").read_text())
    assert (
        summary["dataset_sha256"] == back.sha256
        and abs(sum(summary["test"]["primitive_step_share"].values()) - 1) < 1e-9
    )
    assert main(["eval", str(runs / "m")]) == 0  # the run recorded minari:<id> and its root
    assert "hungarian accuracy" in capsys.readouterr().out
    export_minari(two_primitive_dataset(6, seed=1), SYN, root=root, overwrite=True)  # other content, same id
    assert main(["eval", str(runs / "m")]) == 2
    assert "changed since" in capsys.readouterr().err


def test_labels_stripped_from_infos_train_unsupervised(exported, tmp_path, capsys):
    npz, root = exported
    _strip(root, SYN, "infos/primitive")
    ds = load_minari(SYN, root)
    assert (
        not ds.labeled
        and ds.primitive_names == []
        and all((e.primitives == datasets.UNLABELED).all() for e in ds.episodes)
    )
    src = datasets.load(npz)
    assert np.array_equal(ds.episodes[0].executed_actions, src.episodes[0].executed_actions)  # the rest is still there
    runs, spec = tmp_path / "runs", f"minari:{SYN}"
    common = ["--minari-root", str(root), "--run-dir", str(runs), *TINY]
    assert main(["fit", spec, "--method", "pico", "--gap-primitives", "3", "--name", "u", *common]) == 0
    out = capsys.readouterr().out
    assert "action MSE" in out and "primitive step share: new_0" in out and "new_2" in out
    assert "not reported:" in out and "need ground-truth primitive labels" in out and "label accuracy:" not in out
    test = _no_nan((runs / "u" / "eval.json").read_text())["test"]
    assert "label_accuracy" not in test and "boundary_f1" not in test and "label_accuracy" in test["needs_labels"]
    assert len(test["primitive_step_share"]) == 3 and abs(sum(test["primitive_step_share"].values()) - 1) < 1e-9
    assert main(["eval", str(runs / "u"), "--json", str(tmp_path / "m.json")]) == 0
    assert "not reported:" in capsys.readouterr().out and "needs_labels" in _no_nan((tmp_path / "m.json").read_text())
    # the labeled .npz evaluates the unsupervised model with every label metric (Hungarian-matched)
    assert main(["eval", str(runs / "u"), "--data", str(npz), "--split-seed", "0"]) == 0
    assert "hungarian accuracy" in capsys.readouterr().out
    # what needs labels says so, naming the dataset
    assert main(["fit", spec, "--name", "k", *common]) == 2
    assert "--gap-primitives" in capsys.readouterr().err
    for command in (["pretrain"], ["fit", "--method", "taco-mlp"], ["fit", "--method", "ctc-mlp"]):
        assert (
            main(
                [
                    command[0],
                    spec,
                    *command[1:],
                    "--name",
                    "x",
                    "--minari-root",
                    str(root),
                    "--run-dir",
                    str(runs),
                    "--epochs",
                    "1",
                    "--no-progress",
                ]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert f"minari:{SYN} has no ground-truth primitive labels" in err, err
    assert main(["dataset-info", spec, "--minari-root", str(root)]) == 0
    assert "none (no ground-truth primitive labels)" in capsys.readouterr().out
    # discovery without labels or a library: the count comes from reconstruction alone, the report says what needs labels
    assert main(["discover", spec, "--max-new", "2", "--name", "d", *common]) == 0
    out = capsys.readouterr().out
    assert "chosen: " in out and "gap primitive(s)" in out
    found = _no_nan((runs / "d" / "discovery.json").read_text())
    assert (
        [c["new"] for c in found["candidates"]][:1] == [1]
        and "label_accuracy" not in found["test"]
        and "needs_labels" in found["test"]
    )


def test_a_dataset_recorded_by_minaris_data_collector(tmp_path, monkeypatch, capsys):
    pytest.importorskip("jax", reason='minari.DataCollector needs jax: pip install "minari[create]"')
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = minari.DataCollector(gym.make("Pendulum-v1", max_episode_steps=15))
    env.action_space.seed(0)
    for i in range(5):
        env.reset(seed=i)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            done = term or trunc
    env.create_dataset(
        "test/pendulum/random-v0",
        eval_env="Pendulum-v1",
        algorithm_name="random",
        author="pico_gym tests",
        author_email="-",
        code_permalink="-",
        description="random actions",
    )
    raw = minari.load_dataset("test/pendulum/random-v0")
    monkeypatch.delenv("MINARI_DATASETS_PATH")  # from here on only --minari-root / root say where it is
    ds = load_minari("test/pendulum/random-v0", tmp_path)
    assert ds.env_id == "Pendulum-v1" and len(ds) == 5 and ds.num_steps == 75 and not ds.labeled
    assert ds.obs_fields[0]["name"] == "observation" and ds.obs_fields[0]["size"] == 3
    src = next(iter(raw.iterate_episodes([2])))
    ep = ds.episodes[2]
    np.testing.assert_array_equal(ep.observations["observation"], src.observations[:-1])
    np.testing.assert_array_equal(ep.final_observation["observation"], src.observations[-1])
    np.testing.assert_array_equal(ep.actions, src.actions.astype(np.float32))
    assert np.array_equal(ep.executed_actions, ep.actions) and ep.noise_level == 0.0 and ep.seed == 2
    assert ep.observations["desired_goal"].shape == (15, 0) and sorted(ds.splits) == ["test", "train"]
    runs = tmp_path / "runs"
    assert (
        main(
            [
                "fit",
                "minari:test/pendulum/random-v0",
                "--minari-root",
                str(tmp_path),
                "--gap-primitives",
                "3",
                "--run-dir",
                str(runs),
                "--name",
                "p",
                *TINY,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "action MSE" in out and "primitive step share: new_0" in out and "not reported:" in out
    assert main(["eval", str(runs / "p")]) == 0
    assert "primitive step share" in capsys.readouterr().out


def _buffers(obs_fn, actions_fn, T=6, n=3, infos_fn=None):
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        out.append(
            EpisodeBuffer(
                id=i,
                seed=i,
                observations=obs_fn(rng, T + 1),
                actions=actions_fn(rng, T),
                rewards=np.zeros(T),
                terminations=np.eye(T, dtype=bool)[-1],
                truncations=np.zeros(T, bool),
                infos=infos_fn(T) if infos_fn else None,
            )
        )
    return out


def _create(tmp_path, monkeypatch, dataset_id, obs_space, action_space, buffers):
    import warnings

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's advice on missing author / permalink / env spec
        minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=obs_space, action_space=action_space)
    monkeypatch.delenv("MINARI_DATASETS_PATH")


def test_dict_observations_are_flattened_in_the_documented_order(tmp_path, monkeypatch):
    S = gym.spaces
    box = lambda *shape: S.Box(-10, 10, shape=shape, dtype=np.float64)  # noqa: E731
    space = S.Dict(
        {"z": box(2), "observation": box(1), "desired_goal": box(1), "nested": S.Dict({"b": box(1), "a": box(2, 2)})}
    )

    def obs(rng, n):
        return {
            "z": rng.normal(size=(n, 2)),
            "observation": rng.normal(size=(n, 1)),
            "desired_goal": rng.normal(size=(n, 1)),
            "nested": {"b": rng.normal(size=(n, 1)), "a": rng.normal(size=(n, 2, 2))},
        }

    labels = lambda T: {"primitive": np.r_[0, np.arange(T) % 2]}  # noqa: E731
    bufs = _buffers(obs, lambda rng, T: rng.uniform(-1, 1, (T, 2)).astype(np.float32), infos_fn=labels)
    _create(tmp_path, monkeypatch, "test/dict-v0", space, S.Box(-1, 1, (2,), np.float32), bufs)
    ds = load_minari("test/dict-v0", tmp_path)
    assert [(f["name"], f["size"]) for f in ds.obs_fields] == [
        ("observation", 1),
        ("desired_goal", 1),
        ("nested/a", 4),
        ("nested/b", 1),
        ("z", 2),
    ]
    o = bufs[1].observations
    want = np.concatenate(
        [o["observation"], o["desired_goal"], o["nested"]["a"].reshape(-1, 4), o["nested"]["b"], o["z"]], axis=1
    )
    np.testing.assert_array_equal(ds.episodes[1].observations["observation"], want[:-1])
    np.testing.assert_array_equal(
        ds.episodes[1].observations["observation"][:, ds.obs_slice("nested/b")], o["nested"]["b"][:-1]
    )
    # labels in a foreign dataset's infos are read (one per step, after the reset entry) under generic names
    assert (
        ds.labeled
        and ds.primitive_names == ["primitive_0", "primitive_1"]
        and ds.episodes[0].primitives.tolist() == [0, 1, 0, 1, 0, 1]
    )
    from trainers.core.data import default_feature_set, resolve_features

    assert (
        resolve_features(ds, default_feature_set(ds.env_id)).size == 9
    )  # the generic set: the whole flattened observation


def test_bad_minari_input_is_a_clear_error(tmp_path, monkeypatch, exported, capsys):
    npz, root = exported
    S = gym.spaces
    obs = lambda rng, n: rng.normal(size=(n, 3))  # noqa: E731
    _create(
        tmp_path / "m2",
        monkeypatch,
        "test/empty-v0",
        S.Box(-9, 9, (3,)),
        S.Box(-1, 1, (0,), np.float32),
        _buffers(obs, lambda rng, T: np.zeros((T, 0), np.float32)),
    )
    with pytest.raises(DatasetError, match=r"Minari dataset 'test/empty-v0': actions are empty"):
        load_minari("test/empty-v0", tmp_path / "m2")
    _strip(root, SYN, "actions")
    with pytest.raises(DatasetError, match=rf"Minari dataset '{SYN}': episode_0 stores no 'actions'"):
        load_minari(SYN, root)
    with pytest.raises(
        FileNotFoundError,
        match=rf"Minari dataset 'nope/x-v0' not found in the Minari root .*local datasets there: \['{SYN}'\]",
    ):
        load_minari("nope/x-v0", root)
    with pytest.raises(FileNotFoundError, match=r"Minari dataset 'nope/x-v0': the Minari root .* does not exist"):
        load_minari("nope/x-v0", tmp_path / "absent")
    assert not (tmp_path / "absent").exists()  # a missing root is reported, never created
    assert (
        main(["fit", f"minari:{SYN}", "--minari-root", str(root), "--run-dir", str(tmp_path / "runs"), "--epochs", "1"])
        == 2
    )
    assert f"Minari dataset '{SYN}': episode_0 stores no 'actions'" in capsys.readouterr().err
    assert main(["dataset-info", "minari:", "--minari-root", str(root)]) == 2
    assert "names no Minari dataset" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_an_export_older_than_the_pico_gym_key_reads_with_the_envs_facts(tmp_path):
    """Exports written before the `pico_gym` metadata key: the env declares the layout and primitive names."""
    ds = datasets.collect("pico_gym/JacoDial-v0", episodes=2, seed=0, progress=False)
    export_minari(ds, "pico_gym/dial/old-v0", root=tmp_path)
    meta_file = minari_dataset_path("pico_gym/dial/old-v0", tmp_path) / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    del meta["pico_gym"]
    meta_file.write_text(json.dumps(meta))
    back = load_minari("pico_gym/dial/old-v0", tmp_path)
    assert back.env_id == ds.env_id and back.primitive_names == ds.primitive_names and back.obs_fields == ds.obs_fields
    for a, b in zip(ds.episodes, back.episodes, strict=True):
        assert np.array_equal(a.primitives, b.primitives) and np.array_equal(a.executed_actions, b.executed_actions)
        assert np.array_equal(a.observations["desired_goal"], b.observations["desired_goal"]) and a.success == b.success

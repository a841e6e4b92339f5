"""trainers.experiments: the multi-seed tables, and running seeds in parallel processes changes nothing."""

from pico_gym import datasets
from trainers.experiments import run_library_experiment
from trainers.synthetic import two_primitive_dataset


def test_gap_experiment_table_is_the_same_with_two_workers(tmp_path):
    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(10), data)
    overrides = {"epochs": 2, "hidden": 16, "encoder": [16], "loss": "nll"}
    tables = [
        run_library_experiment(str(data), [0, 1], gap=True, run_dir=str(tmp_path / f"runs{w}"), overrides=overrides, progress=False, workers=w)
        for w in (1, 2)
    ]
    assert tables[0]["table"] == tables[1]["table"]
    res = tables[0]["results"]
    assert set(res) == {"frozen", *(f"missing {n}" for n in datasets.load(data).primitive_names)}
    assert all(len(runs) == 2 and 0.0 <= r["label_accuracy"] <= 1.0 for runs in res.values() for r in runs)
    assert "missing" in tables[0]["table"] and "+-" in tables[0]["table"]


def test_closed_loop_experiment_runs_in_argmax_mode(tmp_path, capsys):
    from trainers.experiments import main

    data = tmp_path / "dial.npz"
    datasets.save(datasets.collect("pico_gym/JacoDial-v0", episodes=3, seed=0, progress=False), data)
    main(["closed-loop", str(data), "--seeds", "0", "--episodes", "1", "--features", "control", "--mode", "argmax",
          "--set", "epochs=1", "hidden=16", "--run-dir", str(tmp_path / "runs"), "--no-progress"])
    out = capsys.readouterr().out
    assert "closed loop pico_gym/JacoDial-v0 (argmax), 1 episodes x 1 seeds: success" in out


def test_baselines_experiment_runs_every_method_on_each_seeds_split(tmp_path):
    from trainers.experiments import run_baselines_experiment

    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(10), data)
    res = run_baselines_experiment(str(data), ["taco-mlp", "ctc-mlp"], [0, 1], str(tmp_path / "runs"), {"epochs": 1}, progress=False, workers=2)
    assert [(r["method"], r["seed"]) for r in res["rows"]] == [("taco-mlp", 0), ("taco-mlp", 1), ("ctc-mlp", 0), ("ctc-mlp", 1)]
    assert all(0.0 <= r["label_accuracy"] <= 1.0 and r["action_mse"] >= 0.0 for r in res["rows"])
    assert "taco-mlp" in res["table"] and "ctc-mlp" in res["table"] and "+-" in res["table"]
    # each seed is its own split: the two seeds' runs record split_seed = seed
    import json
    from pathlib import Path

    for r in res["rows"]:
        assert json.loads((Path(r["run"]) / "config.json").read_text())["split_seed"] == r["seed"]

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


def _children(pid: int) -> list[int]:
    """Live pool workers whose parent is ``pid`` (Linux /proc; multiprocessing's resource tracker is not one)."""
    import os

    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
                cmd = open(f"/proc/{entry}/cmdline", "rb").read()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z" and b"spawn_main" in cmd:
                out.append(int(entry))
    return out


def test_sigterm_to_an_experiment_ends_its_worker_processes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(10), data)
    proc = subprocess.Popen(
        [sys.executable, "-m", "trainers.experiments", "baselines", str(data), "--methods", "taco-mlp", "--seeds", "0", "1",
         "--workers", "2", "--set", "epochs=500", "patience=500", "--run-dir", str(tmp_path / "runs"), "--no-progress"],
        cwd=str(tmp_path), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    try:
        deadline = time.monotonic() + 120
        while len(_children(proc.pid)) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        workers = _children(proc.pid)
        assert len(workers) >= 2, "the pool's workers did not start"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) != 0
        deadline = time.monotonic() + 30
        while any(os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0] != "Z" for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        alive = [w for w in workers if os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"]
        assert not alive, "workers outlived the experiment"
    finally:
        if proc.poll() is None:
            proc.kill()

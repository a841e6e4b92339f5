"""The runner's parts without a sweep: content-addressed jobs and their locks, bad input, presets, a SIGTERM that ends the
pool's workers, the main job, devices. (The quick profile end to end is tests/test_trainers_experiments.py.)"""

import json
import os
import platform
import signal
import time
from pathlib import Path

import procs
import pytest
import torch
from synthetic import two_primitive_dataset

from pico_gym import datasets
from trainers.cli import main as cli_main
from trainers.experiments import store as jobs_mod
from trainers.experiments.catalog.closed_loop import POLICY_NAMES, RECOVERY_DEMOS, _recovery_label
from trainers.experiments.runner import run_experiments
from trainers.experiments.store import Job, job_result, run_job

PNG = b"\x89PNG\r\n\x1a\n"


def _fit_job(data: Path, **config) -> Job:
    return Job.make(
        "fit", "syn__taco", {"data": str(data), "data_sha256": "x", "seed": 0, "method": "taco-mlp", "config": config}
    )


def test_job_ids_are_content_addresses():
    a = Job.make("fit", "x", {"config": {"encoder": (64,)}, "seed": 0})
    assert (
        a.id == Job.make("fit", "x", {"seed": 0, "config": {"encoder": [64]}}).id
    )  # key order and tuple/list do not matter
    assert a.id != Job.make("fit", "x", {"config": {"encoder": [32]}, "seed": 0}).id
    assert a.id.startswith("x__")
    lib0, lib1 = (Job.make("pretrain", "lib", {"seed": s}) for s in (0, 1))
    assert (
        Job.make("fit", "x", {}, library=lib0).id != Job.make("fit", "x", {}, library=lib1).id
    )  # an input's settings are part of the id


def test_run_job_saves_its_result_once_and_reruns_an_interrupted_folder(tmp_path, monkeypatch):
    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), data)
    job = _fit_job(data, epochs=1)
    r = run_job(job, tmp_path / "store")
    assert job_result(tmp_path / "store", job) == r
    assert 0.0 <= r["test"]["label_accuracy"] <= 1.0 and r["wall_s"] >= 0.0 and Path(r["run"]).is_dir()
    assert (
        r["code"] == jobs_mod.code_version() and r["code"]["tree"]
    )  # the code it measured (git trees, or the version)
    calls = []
    monkeypatch.setitem(jobs_mod._KINDS, "fit", lambda *a: calls.append(a) or {"test": {}})
    assert run_job(job, tmp_path / "store") == r and not calls  # complete: not run again
    (tmp_path / "store" / job.id / "result.json").unlink()  # as a killed run leaves it: a folder without a result
    (tmp_path / "store" / job.id / "stale").write_text("x")
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        monkeypatch.setitem(jobs_mod._KINDS, "fit", lambda *a: calls.append(torch.get_num_threads()) or {"test": {}})
        run_job(job, tmp_path / "store")
    finally:
        torch.set_num_threads(threads)
    assert calls == [1] and not (tmp_path / "store" / job.id / "stale").exists()  # rerun, on 1 torch thread


def test_a_job_another_process_is_running_is_refused_and_its_folder_kept(tmp_path):
    from pico_gym.files import OutputError, OutputLock

    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), data)
    job = _fit_job(data, epochs=1)
    (tmp_path / "store" / job.id).mkdir(parents=True)
    (tmp_path / "store" / job.id / "partial").write_text("the other process's work")
    with OutputLock(tmp_path / "store" / job.id):  # as a second sweep on the same store holds it
        with pytest.raises(OutputError, match=rf"being written by another process \(pid {os.getpid()}"):
            run_job(job, tmp_path / "store")
        assert (tmp_path / "store" / job.id / "partial").read_text() == "the other process's work"
    r = run_job(job, tmp_path / "store")  # released: it runs
    assert r["machine"].startswith(platform.machine()) and "CPU cores" in r["machine"]
    assert sorted(p.name for p in (tmp_path / "store").iterdir()) == [job.id]  # no lock file left beside it


def test_a_job_whose_input_has_not_run_is_refused(tmp_path):
    lib = Job.make("pretrain", "lib", {"data": "d", "seed": 0, "config": {}})
    with pytest.raises(jobs_mod.JobError, match="has not run"):
        run_job(Job.make("fit", "x", {}, library=lib), tmp_path)


def test_a_fit_result_without_val_gets_its_kept_epochs_validation_from_its_run_folder(tmp_path):
    """Results written before fits recorded `val`: read from the run's metrics.jsonl at the lowest monitored value."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "eval.json").write_text(json.dumps({"monitor": "val_loss"}))
    epochs = [
        {"epoch": 1, "val_loss": 3.0, "val_label_acc": 0.5},
        {"epoch": 2, "val_loss": 2.0, "val_label_acc": 0.7},
        {"epoch": 3, "val_loss": 2.5, "val_label_acc": 0.9, "train_loss": 1.0},
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(e) + "\n" for e in epochs))
    job = Job.make("fit", "old", {"x": 1})
    (tmp_path / "store" / job.id).mkdir(parents=True)
    old = {"job": job.id, "kind": "fit", "run": str(run), "env_id": "x", "test": {}, "wall_s": 1.0}
    (tmp_path / "store" / job.id / "result.json").write_text(json.dumps(old))
    assert job_result(tmp_path / "store", job)["val"] == {
        "epoch": 2,
        "monitor": "val_loss",
        "val_loss": 2.0,
        "val_label_acc": 0.7,
    }
    (run / "metrics.jsonl").unlink()  # the run folder is gone (a fresh clone): the result stays as it was written
    assert "val" not in job_result(tmp_path / "store", job)


def test_unknown_experiment_and_bad_jobs_are_errors(tmp_path, capsys):
    with pytest.raises(KeyError, match="unknown experiment 'husky'"):
        run_experiments(["husky"], profile="quick", out=tmp_path)
    with pytest.raises(ValueError, match="--jobs must be >= 1"):
        run_experiments(["latent"], profile="quick", out=tmp_path, jobs=0)
    assert cli_main(["experiment", "nope", "--quick", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing collected or run before the check


def test_fit_preset_sits_under_the_options_and_is_checked_against_the_method(tmp_path, capsys):
    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), data)
    assert (
        cli_main(
            [
                "fit",
                str(data),
                "--preset",
                "husky-frozen",
                "--epochs",
                "1",
                "--run-dir",
                str(tmp_path),
                "--name",
                "p",
                "--no-progress",
            ]
        )
        == 0
    )
    cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert cfg["loss"] == "nll" and cfg["epochs"] == 1  # from the preset; the option wins over it
    assert (
        cli_main(["fit", str(data), "--method", "taco-mlp", "--preset", "husky-frozen", "--run-dir", str(tmp_path)])
        == 2
    )
    assert "--preset husky-frozen is for --method pico, not taco-mlp" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    """Live pool workers whose parent is ``pid`` (Linux /proc; multiprocessing's resource tracker is not one)."""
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


def test_sigterm_to_a_sweep_ends_its_worker_processes(tmp_path):
    """SIGTERM to a --jobs 2 sweep whose two jobs run (held by the probe's gate): it exits non-zero and its workers end with it."""
    with open(tmp_path / "sweep.out", "w") as out, open(tmp_path / "sweep.err", "w") as err:
        proc = procs.start(
            str(procs.SWEEP_PROBE),
            str(tmp_path),
            "2",
            "2",
            cwd=tmp_path,
            stdout=out,
            stderr=err,
            start_new_session=True,
        )
    started = [tmp_path / f"started_{i}" for i in range(2)]
    procs.wait_for(lambda: all(f.exists() and f.read_text() for f in started), proc, "both jobs started")
    workers = [int(f.read_text()) for f in started]
    assert sorted(workers) == sorted(_children(proc.pid))
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) != 0
    deadline = time.monotonic() + 60  # bounds a hang
    while any(
        os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
        for w in workers
    ):
        assert time.monotonic() < deadline, "pool workers outlived the sweep"
        time.sleep(0.2)


def test_the_main_job_prints_pico_taco_and_ctc_side_by_side_with_closed_loop(tmp_path, capsys):
    assert (
        cli_main(
            ["demo", "--episodes", "4", "--epochs", "1", "--rollouts", "1", "--out", str(tmp_path), "--no-progress"]
        )
        == 0
    )
    out = capsys.readouterr().out
    report = out.split("==== pico_gym demo report ====", 1)[1]
    for row in ("| PICO (husky-closed-loop) | 96% |", "| TACO (MLP) | 74% |", "| CTC (MLP) | 25% |"):
        assert row in report
    assert "- (not a policy)" in report and "closed-loop success" in report
    assert (
        f"figure: {tmp_path}/demo/label_traces.png" in report
        and (tmp_path / "demo" / "label_traces.png").read_bytes()[:8] == PNG
    )
    assert (tmp_path / "data" / "husky_demo.npz").is_file()


def test_a_dataset_collected_under_other_env_options_is_refused(tmp_path):
    """The file of a data key with a disturbance must hold demos collected under it (and the plain one, undisturbed demos)."""
    from trainers.experiments.catalog import DIAL, PROFILES, data_key
    from trainers.experiments.runner import ensure_datasets

    datasets.save(datasets.collect(DIAL, episodes=1, seed=0), tmp_path / "dial_impulse_quick.npz")
    with pytest.raises(
        ValueError,
        match=r"dial_impulse_quick.npz: demos of 'pico_gym/JacoDial-v0' \{\}, the experiment needs .* \{'disturbance': 'impulse'\}",
    ):
        ensure_datasets(PROFILES["quick"], [data_key(DIAL, "impulse")], tmp_path, 1, False)
    (tmp_path / "dial_impulse_quick.npz").rename(tmp_path / "dial_quick.npz")
    assert ensure_datasets(PROFILES["quick"], [DIAL], tmp_path, 1, False)[DIAL].demos == 1


def test_the_closed_loop_figures_bar_labels_tell_every_policy_apart():
    labels = [label for _, _, label in POLICY_NAMES] + [
        _recovery_label(*x) for under in RECOVERY_DEMOS.values() for x in under
    ]
    assert len(set(labels)) == len(labels) == 8 and "PICO grip, drop demos 50%" in labels


def test_a_sweeps_device_reaches_its_training_jobs_and_is_recorded_not_hashed(tmp_path):
    """run_job(device=...) trains there (the run's config says it; the result records the resolved device); the job id is the
    same whatever the device, so a store filled on one device is complete on another."""
    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), data)
    job = _fit_job(data, epochs=1)
    assert job.id == _fit_job(data, epochs=1).id
    r = run_job(job, tmp_path / "store", device="auto")  # the CPU here: torch sees no GPU
    assert r["device"] == "cpu"
    config = json.loads((tmp_path / "store" / job.id / "run" / "config.json").read_text())
    assert config["device"] == "auto"


def test_device_names_resolve_or_fail_before_any_work(monkeypatch):
    import torch

    from trainers.core.devices import resolve_device
    from trainers.core.loop import RESUME_MAY_CHANGE
    from trainers.core.options import ConfigError

    assert resolve_device("cpu") == torch.device("cpu") and "device" in RESUME_MAY_CHANGE
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ConfigError, match="torch sees 0 CUDA GPU"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == torch.device("cuda") and resolve_device("cuda:1") == torch.device("cuda:1")
    with pytest.raises(ConfigError, match="--device cuda:2: torch sees 2 CUDA GPU"):
        resolve_device("cuda:2")
    for bad in ("mps", "gpu", "cuda:x", 0):
        with pytest.raises(ConfigError, match="--device must be one of auto, cpu, cuda or cuda:N"):
            resolve_device(bad)


def test_a_report_marks_rows_measured_on_another_data_file_or_by_other_code(tmp_path, monkeypatch):
    """A block never silently mixes rows: one from another data file, one by other code, and a rollout of the former."""
    from pico_gym.files import sha256_file
    from trainers.experiments import catalog
    from trainers.experiments.catalog import PROFILES, Context, DataRef
    from trainers.experiments.runner import rows_apart, write_report

    first, second = tmp_path / "a.npz", tmp_path / "b.npz"
    datasets.save(two_primitive_dataset(4, seed=0), first)
    datasets.save(two_primitive_dataset(4, seed=1), second)
    sha1, sha2 = sha256_file(first), sha256_file(second)
    assert sha1 != sha2
    ctx = Context(PROFILES["quick"], {"syn": DataRef("syn-env", str(first), sha1, 4, 100)})
    named = {
        f"fit/s{s}": Job.make("value", f"syn__fit__s{s}", {"data": str(first), "data_sha256": sha1, "seed": s})
        for s in range(4)
    }
    named["rollout/s2"] = Job.make("value", "syn__fit__rollout__s2", {"episodes": 2}, fit=named["fit/s2"])
    store = tmp_path / "runs"
    ours, other = {"commit": "aaaaaaaaaaaa", "tree": "111111111111"}, {"commit": "bbbbbbbbbbbb", "tree": "222222222222"}

    def put(name, code=ours, **params):
        job = named[name]
        (store / job.id).mkdir(parents=True)
        (store / job.id / "result.json").write_text(
            json.dumps(
                {
                    "job": job.id,
                    "kind": job.kind,
                    "params": {**job.p, **params},
                    "inputs": {k: d.id for k, d in job.deps},
                    "value": len(name),
                    "wall_s": 1.0,
                    "machine": "m",
                    "code": code,
                }
            )
        )

    put("fit/s0")
    put("fit/s1", code=other)
    put("fit/s2", data_sha256=sha2)  # a row written from the other file (copied in from another store)
    put("fit/s3")
    put("rollout/s2")
    results = {k: job_result(store, j) for k, j in named.items()}
    words, apart = rows_apart(ctx, named, results, store, {})
    assert set(apart) == {"fit/s1", "fit/s2", "rollout/s2"}
    assert "code 222222222222 (commit bbbbbbbbbbbb)" in apart["fit/s1"]
    assert f"sha256 {sha2[:12]}, not {sha1[:12]}" in apart["fit/s2"] and f"sha256 {sha2[:12]}" in apart["rollout/s2"]
    assert words == "code 111111111111 (commit aaaaaaaaaaaa) (2 of 5 rows)"

    def report(c, res, folder):
        return [
            catalog.Table(
                "values", ["run", "value"], [{"run": k, "value": r["value"]} for k, r in sorted(res.items()) if r]
            )
        ], []

    monkeypatch.setitem(
        catalog.EXPERIMENTS,
        "values",
        catalog.Experiment("values", "values (tests only)", lambda c: named, report, envs=()),
    )
    text = write_report("values", ctx, named, store, tmp_path / "out", "pico-train experiment values")
    assert "Measured by code 111111111111 (commit aaaaaaaaaaaa) (2 of 5 rows)." in text
    marked = text.split("**Rows measured apart from the rest of this block**", 1)[1].split("\n", 1)[0]
    assert "`fit/s1`" in marked and "`fit/s2`" in marked and "`rollout/s2`" in marked and "`fit/s0`" not in marked
    for name in ("fit/s1", "fit/s2", "rollout/s2"):  # rewritten by one code, the rows agree again
        put_again = store / named[name].id / "result.json"
        r = json.loads(put_again.read_text())
        r.update(code=ours, params=named[name].p)
        put_again.write_text(json.dumps(r))
    clean = write_report("values", ctx, named, store, tmp_path / "out", "pico-train experiment values")
    assert "apart" not in clean and "Measured by code 111111111111 (commit aaaaaaaaaaaa)." in clean

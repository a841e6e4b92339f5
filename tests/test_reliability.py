"""Reliability: every bad input is a clear error before anything is written; no fault loses work or leaves garbage.

Two tables, each row one parametrized case (so ``len(BAD_INPUTS)`` bad inputs and ``len(FAULTS)``
faults are tested; docs/cli.md states the figures):

* `BAD_INPUTS`: what is tried, the error type and a part of its message, what must be left on
  disk. A ``pico-train`` row is run twice: its command function must raise that error (type and
  message), and ``main`` must turn it into exit code 2 and one line ``pico-train CMD: error: ...`` on
  stderr, no traceback. No row may start the work (collecting, training, evaluating, rolling out:
  those functions are replaced by ones that fail the test) nor change anything on disk.
* `FAULTS`: a failing write, killed processes (subprocess + SIGKILL), resumes with changed
  settings, a dataset overwritten under a run, concurrent writers; each with what must be left on disk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import procs
import pytest
import torch
from synthetic import two_primitive_dataset

import pico_gym  # noqa: F401  (registers the envs for gym.make)
from pico_gym import datasets
from pico_gym.datasets import DatasetError
from pico_gym.envs.base import NoDisplayError
from pico_gym.files import STALE_AFTER_S, OutputError, atomic_write
from trainers.cli import build_parser, main, run
from trainers.core.checkpoint import CheckpointError, TrainedModel, load_checkpoint, save_checkpoint
from trainers.core.options import ConfigError

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
DIAL = "pico_gym/JacoDial-v0"
HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"
SYN_ENV = "synthetic/TwoPrimitive-v0"
TINY = ["--epochs", "1", "--no-progress", "--hidden", "8", "--encoder", "8"]
TINY_PICO = [*TINY, "--primitive-hidden", "16", "--features", "observation"]


_python = (
    procs.start
)  # python ARGS as a terminal starts it (SIGINT at its default), killed at the test's end if left running


def _snapshot(*roots: Path) -> dict[str, str]:
    """Every file under ``roots`` with its content hash."""
    out = {}
    for root in roots:
        for p in sorted(root.rglob("*")):
            if p.is_file():
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _temporaries(folder: Path) -> list[Path]:
    return sorted(folder.rglob(".*.tmp"))


# ---------------------------------------------------------------- shared small data and runs


@dataclasses.dataclass
class Ctx:
    """Small datasets and runs every row can point at (made once per module)."""

    root: Path
    syn: Path  # synthetic/TwoPrimitive-v0, 8 demos
    dial: Path  # 3 dial demos
    syn_run: Path  # PICO, 1 epoch on syn
    syn_no_best: Path  # the same run without best.pt
    dial_lib: Path  # a primitive library on dial
    dial_bc: Path  # a recurrent BC policy on dial
    nan_obs: Path
    nan_act: Path
    wrong_width: Path
    minari_root: (
        Path  # holds an existing Minari id "pico_gym/dial/taken-v0" and the crafted datasets of _crafted_minari
    )
    evil_pt: Path  # a checkpoint holding a pickled object
    recorded_bad: Path  # a results folder whose husky-table/runs.json has a metric that is not a number


@pytest.fixture(scope="module")
def ctx(tmp_path_factory) -> Ctx:
    root = tmp_path_factory.mktemp("reliability")
    runs = root / "runs"
    syn = datasets.save(two_primitive_dataset(8), root / "syn.npz")
    dial_ds = datasets.collect(DIAL, episodes=3, seed=0, progress=False)
    dial = datasets.save(dial_ds, root / "dial.npz")
    assert main(["fit", str(syn), "--run-dir", str(runs), "--name", "syn", *TINY_PICO]) == 0
    assert (
        main(
            [
                "pretrain",
                str(dial),
                "--run-dir",
                str(runs),
                "--name",
                "dial_lib",
                "--epochs",
                "1",
                "--no-progress",
                "--primitive-hidden",
                "16",
            ]
        )
        == 0
    )
    assert (
        main(["fit", str(dial), "--method", "bc", "--run-dir", str(runs), "--name", "dial_bc", *TINY, "--head", "16"])
        == 0
    )
    no_best = shutil.copytree(runs / "syn", runs / "syn_no_best")
    (no_best / "best.pt").unlink()

    bad = two_primitive_dataset(8)
    bad.episodes[2].observations["observation"][3, 4] = np.nan
    nan_obs = datasets.save(bad, root / "nan_obs.npz")
    bad = two_primitive_dataset(8)
    bad.episodes[0].actions[5, 1] = np.inf
    nan_act = datasets.save(bad, root / "nan_act.npz")
    narrow = datasets.load(dial)  # 3 of the dial's 9 action dims, with metadata that agrees: only the env disagrees
    narrow.episodes[:] = [
        dataclasses.replace(e, actions=e.actions[:, :3].copy(), executed_actions=e.executed_actions[:, :3].copy())
        for e in narrow.episodes
    ]
    narrow.metadata["action_size"] = 3
    wrong_width = datasets.save(narrow, root / "wrong_width.npz")
    (root / "folder.npz").mkdir()
    minari_root = root / "minari"
    (minari_root / "pico_gym" / "dial" / "taken-v0").mkdir(parents=True)
    _crafted_minari(dial_ds, minari_root, root)
    evil_pt = root / "evil.pt"
    torch.save({"format": "pico_gym.trainers.core.checkpoint", "version": 1, "object": _Pickled()}, evil_pt)
    recorded_bad = root / "recorded"
    (recorded_bad / "husky-table").mkdir(parents=True)
    job = "husky__pico__s0__0123456789"
    row = {
        "name": "pico/s0",
        "job": job,
        "config": None,
        "result": {
            "job": job,
            "kind": "fit",
            "wall_s": 1.0,
            "run": None,
            "env_id": HUSKY,
            "test": {"label_accuracy": "high"},
        },
    }
    (recorded_bad / "husky-table" / "runs.json").write_text(json.dumps([row]))
    yield Ctx(
        root,
        syn,
        dial,
        runs / "syn",
        no_best,
        runs / "dial_lib",
        runs / "dial_bc",
        nan_obs,
        nan_act,
        wrong_width,
        minari_root,
        evil_pt,
        recorded_bad,
    )
    sys.path.remove(str(root / "probe"))


class _Pickled:
    """An object torch can only store by pickling it (a safe loader refuses it)."""


#: a module a crafted Minari env spec names: importing it leaves a file, so a test sees that it was imported
PROBE_MODULE = "pico_probe_module"


def _crafted_minari(dial_ds, minari_root: Path, root: Path) -> None:
    """Minari datasets crafted to run code when Minari rebuilds a missing space from their env spec (evil/...),
    one whose spec names a module but which records both spaces (evil/spec-v0), and one whose metadata.json is a folder."""
    from gymnasium.envs.registration import EnvSpec

    from pico_gym.datasets.minari_export import export_minari, minari_dataset_path

    probe = root / "probe"
    probe.mkdir()
    (probe / f"{PROBE_MODULE}.py").write_text(
        f"open({str(root / 'probe_imported')!r}, 'w').write('imported')\nmake = None\n"
    )
    sys.path.insert(0, str(probe))  # the module is importable: only reading it would import it
    export_minari(dial_ds, "pico_gym/dial/ok-v0", root=minari_root)
    source = minari_dataset_path("pico_gym/dial/ok-v0", minari_root)
    specs = {
        "shell": ("subprocess:getoutput", {"cmd": "touch pwned"}, "observation_space", None),
        "module": (f"{PROBE_MODULE}:make", {}, "observation_space", None),
        "space": ("pico_gym.envs.jaco_dial:JacoDialEnv", {}, None, '{"type": "Evil"}'),
        "spec": (f"{PROBE_MODULE}:make", {}, None, None),
    }
    for name, (entry_point, kwargs, drop, observation_space) in specs.items():
        folder = minari_dataset_path(f"evil/{name}-v0", minari_root)
        shutil.copytree(source, folder)
        meta = json.loads((folder / "data" / "metadata.json").read_text())
        meta.pop(drop or "", None)
        meta.pop("pico_gym")  # a foreign dataset
        if observation_space is not None:
            meta["observation_space"] = observation_space
        meta["dataset_id"] = f"evil/{name}-v0"
        meta["env_spec"] = EnvSpec(id="Evil-v0", entry_point=entry_point, kwargs=kwargs).to_json()
        (folder / "data" / "metadata.json").write_text(json.dumps(meta))
    (minari_dataset_path("evil/folder-v0", minari_root) / "data" / "metadata.json").mkdir(parents=True)


def _forbid_work(monkeypatch) -> None:
    """Collecting, training, evaluating and rolling out fail the test: a bad input must be refused before them."""
    import trainers.core.closed_loop
    import trainers.core.evaluation
    import trainers.core.fit
    import trainers.methods.library
    import trainers.rounds.dagger

    def started(*a, **k):
        raise AssertionError("the work started before the bad input was refused")

    for module, name in (
        (datasets, "collect"),
        (trainers.core.fit, "train_loop"),
        (trainers.methods.library, "train_loop"),
        (trainers.core.evaluation, "evaluate"),
        (trainers.core.closed_loop, "evaluate_closed_loop"),
        (trainers.rounds.dagger, "collect_dagger"),
    ):
        monkeypatch.setattr(module, name, started)


# ---------------------------------------------------------------- bad inputs


@dataclasses.dataclass(frozen=True)
class Bad:
    """One bad input: ``argv(ctx)`` for ``pico-train`` or ``call(ctx, monkeypatch)`` for the library API."""

    id: str
    tried: str
    error: type[BaseException] | None  # None: not an error but a stated fallback (``message`` on stderr, exit 0)
    message: str
    argv: Callable[[Ctx], list[str]] | None = None
    call: Callable[[Ctx, Any], Any] | None = None
    left: str = "nothing new or changed on disk"
    work: bool = False  # the row's command may run its work (a stated fallback that then succeeds)


def _reset_with_unknown_option(ctx, mp):
    env = gym.make(DIAL)
    try:
        env.reset(seed=0, options={"difficulty": 3})
    finally:
        env.close()


def _human_render_without_display(ctx, mp):
    mp.delenv("DISPLAY", raising=False)
    mp.delenv("WAYLAND_DISPLAY", raising=False)
    gym.make(DIAL, render_mode="human")


BAD_INPUTS: list[Bad] = [
    # rollout
    Bad(
        "rollout-episodes-0",
        "rollout --episodes 0",
        ValueError,
        "--episodes must be an integer >= 1, got 0",
        lambda c: ["rollout", str(c.dial_bc), "--episodes", "0"],
    ),
    Bad(
        "rollout-n-envs-0",
        "rollout --n-envs 0",
        ValueError,
        "--n-envs must be an integer >= 1, got 0",
        lambda c: ["rollout", str(c.dial_bc), "--n-envs", "0"],
    ),
    Bad(
        "rollout-seed-negative",
        "rollout --seed -1",
        ValueError,
        "--seed must be an integer >= 0, got -1",
        lambda c: ["rollout", str(c.dial_bc), "--seed", "-1"],
    ),
    Bad(
        "rollout-video-extension",
        "rollout --video v.txt (checked before the episodes)",
        OutputError,
        "a video file must end in .mp4 or .gif",
        lambda c: ["rollout", str(c.dial_bc), "--episodes", "1", "--video", "v.txt"],
        left="no v.txt",
    ),
    Bad(
        "rollout-video-folder-is-a-file",
        "rollout --video FILE/v.gif (its folder is a file)",
        OutputError,
        "is not a folder",
        lambda c: ["rollout", str(c.dial_bc), "--episodes", "1", "--video", str(c.syn / "v.gif")],
    ),
    Bad(
        "rollout-library",
        "rollout of a primitive library",
        ValueError,
        "rollout needs a policy; a primitive library (library) checkpoint is not a policy",
        lambda c: ["rollout", str(c.dial_lib), "--episodes", "1"],
    ),
    Bad(
        "rollout-synthetic-env",
        "rollout of a model of the env-free synthetic dataset",
        ValueError,
        f"was trained on '{SYN_ENV}', not a pico_gym env: rollout runs the policy in its env",
        lambda c: ["rollout", str(c.syn_run), "--episodes", "1"],
    ),
    Bad(
        "rollout-disturbance-of-the-other-env",
        "rollout --disturbance drop on the dial (a Husky disturbance)",
        ValueError,
        "--disturbance: pico_gym/JacoDial-v0 offers ['none', 'impulse', 'reshuffle'], got 'drop'",
        lambda c: ["rollout", str(c.dial_bc), "--episodes", "1", "--disturbance", "drop"],
    ),
    Bad(
        "rollout-json-folder-is-a-file",
        "rollout --json FILE/r.json",
        OutputError,
        "is not a folder",
        lambda c: ["rollout", str(c.dial_bc), "--json", str(c.syn / "r.json")],
    ),
    # training configs (TrainConfig.__post_init__, and each method's own)
    Bad(
        "fit-epochs-0",
        "fit --epochs 0",
        ConfigError,
        "--epochs must be an integer >= 1, got 0",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", "--name", "r", *TINY_PICO, "--epochs", "0"],
        left="no run folder",
    ),
    Bad(
        "fit-val-fraction-1.5",
        "fit --val-fraction 1.5",
        ConfigError,
        "--val-fraction must be in [0, 1)",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--val-fraction", "1.5"],
        left="no run folder",
    ),
    Bad(
        "fit-val-fraction-1",
        "fit --val-fraction 1 (nothing left to train on)",
        ConfigError,
        "--val-fraction must be in [0, 1)",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--val-fraction", "1"],
        left="no run folder",
    ),
    Bad(
        "fit-threads-0",
        "fit --threads 0",
        ConfigError,
        "--threads must be an integer >= 1, got 0",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--threads", "0"],
        left="no run folder",
    ),
    Bad(
        "fit-device-cuda-without-gpu",
        "fit --device cuda on a machine whose torch sees no GPU",
        ConfigError,
        "--device cuda: torch sees 0 CUDA GPU(s)",
        lambda c: ["fit", str(c.syn), "--device", "cuda"],
    ),
    Bad(
        "fit-device-unknown",
        "fit --device gpu",
        ConfigError,
        "--device must be one of auto, cpu, cuda or cuda:N, got 'gpu'",
        lambda c: ["fit", str(c.syn), "--device", "gpu"],
    ),
    Bad(
        "rollout-device-cuda-without-gpu",
        "rollout --device cuda:1 on a machine whose torch sees no GPU",
        ConfigError,
        "--device cuda:1: torch sees 0 CUDA GPU(s)",
        lambda c: ["rollout", str(c.dial_bc), "--episodes", "1", "--device", "cuda:1"],
    ),
    Bad(
        "fit-lr-nan",
        "fit --lr nan",
        ConfigError,
        "--lr must be a finite number > 0, got nan",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", "--name", "r", *TINY_PICO, "--lr", "nan"],
        left="no run folder",
    ),
    Bad(
        "fit-lr-negative",
        "fit --lr -0.1",
        ConfigError,
        "--lr must be a finite number > 0",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--lr", "-0.1"],
        left="no run folder",
    ),
    Bad(
        "fit-seed-negative",
        "fit --seed -1",
        ConfigError,
        "--seed must be an integer >= 0, got -1",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--seed", "-1"],
        left="no run folder",
    ),
    Bad(
        "fit-seeds-negative",
        "fit --seeds 0 -1",
        ConfigError,
        "--seeds must be an integer >= 0 each, got -1",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--seeds", "0", "-1"],
        left="no run folder",
    ),
    Bad(
        "fit-batch-size-0",
        "fit --batch-size 0",
        ConfigError,
        "--batch-size must be an integer >= 1",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--batch-size", "0"],
        left="no run folder",
    ),
    Bad(
        "fit-patience-0",
        "fit --patience 0 (would stop before the first epoch)",
        ConfigError,
        "--patience must be an integer >= 1",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--patience", "0"],
        left="no run folder",
    ),
    Bad(
        "fit-grad-clip-inf",
        "fit --grad-clip inf",
        ConfigError,
        "--grad-clip must be a finite number >= 0",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--grad-clip", "inf"],
        left="no run folder",
    ),
    Bad(
        "fit-sigma-0",
        "fit --loss nll --sigma 0",
        ValueError,
        "--sigma must be a finite number > 0",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--loss", "nll", "--sigma", "0"],
        left="no run folder",
    ),
    Bad(
        "fit-resume-without-name",
        "fit --resume without --name",
        ConfigError,
        "--resume needs the --name",
        lambda c: ["fit", str(c.syn), "--run-dir", "runs", *TINY_PICO, "--resume"],
        left="no run folder",
    ),
    Bad(
        "pretrain-epochs-0",
        "pretrain --epochs 0 (PretrainConfig calls the shared checks)",
        ConfigError,
        "--epochs must be an integer >= 1",
        lambda c: ["pretrain", str(c.dial), "--run-dir", "runs", "--epochs", "0"],
        left="no run folder",
    ),
    Bad(
        "taco-epochs-0",
        "fit --method taco-mlp --epochs 0 (TacoConfig calls the shared checks)",
        ConfigError,
        "--epochs must be an integer >= 1",
        lambda c: ["fit", str(c.dial), "--method", "taco-mlp", "--run-dir", "runs", "--epochs", "0"],
        left="no run folder",
    ),
    Bad(
        "ctc-threads-0",
        "fit --method ctc-mlp --threads 0 (CTCConfig calls the shared checks)",
        ConfigError,
        "--threads must be an integer >= 1",
        lambda c: ["fit", str(c.dial), "--method", "ctc-mlp", "--run-dir", "runs", "--threads", "0"],
        left="no run folder",
    ),
    Bad(
        "bc-val-fraction-negative",
        "fit --method bc --val-fraction -0.1",
        ConfigError,
        "--val-fraction must be in [0, 1)",
        lambda c: ["fit", str(c.dial), "--method", "bc", "--run-dir", "runs", "--val-fraction", "-0.1"],
        left="no run folder",
    ),
    # datasets
    Bad(
        "dataset-nan-observation",
        "dataset-info on a dataset with a NaN observation",
        DatasetError,
        "non-finite value nan in observations['observation'] field 'second_target' [0] at episode 2, step 3",
        lambda c: ["dataset-info", str(c.nan_obs)],
    ),
    Bad(
        "dataset-inf-action",
        "dataset-info on a dataset with an infinite action",
        DatasetError,
        "non-finite value inf in actions[1] at episode 0, step 5",
        lambda c: ["dataset-info", str(c.nan_act)],
    ),
    Bad(
        "fit-on-nan-dataset",
        "fit on a dataset with a NaN observation",
        DatasetError,
        "non-finite value nan",
        lambda c: ["fit", str(c.nan_obs), "--run-dir", "runs", "--name", "r", *TINY_PICO],
        left="no run folder",
    ),
    Bad(
        "dataset-wrong-action-width",
        "a dial dataset with 3-dim actions",
        DatasetError,
        "actions have 3 dims, but pico_gym/JacoDial-v0's action space has 9",
        lambda c: ["dataset-info", str(c.wrong_width)],
    ),
    # eval / dart / dagger
    Bad(
        "eval-data-of-another-env",
        "eval a synthetic-env run on dial data",
        ValueError,
        f"the dataset is for {DIAL}, the model for {SYN_ENV}",
        lambda c: ["eval", str(c.syn_run), "--data", str(c.dial)],
    ),
    Bad(
        "eval-library",
        "eval of a primitive library",
        ValueError,
        "is a primitive library (library): it does not label demonstrations",
        lambda c: ["eval", str(c.dial_lib)],
    ),
    Bad(
        "eval-unknown-split",
        "eval --split nope",
        ValueError,
        "dataset has no split 'nope'",
        lambda c: ["eval", str(c.syn_run), "--split", "nope"],
    ),
    Bad(
        "eval-missing-best",
        "eval of a run whose best.pt is gone",
        None,
        "has no best.pt; using last.pt (the last epoch's weights",
        lambda c: ["eval", str(c.syn_no_best)],
        work=True,
    ),
    Bad(
        "eval-empty-folder",
        "eval of a folder without checkpoints",
        CheckpointError,
        "no checkpoint in run folder",
        lambda c: ["eval", str(c.root)],
    ),
    Bad(
        "dart-library",
        "dart on a library run",
        ValueError,
        "dart needs a policy; a primitive library (library) checkpoint is not a policy: its network does not act",
        lambda c: ["dart", str(c.dial_lib), "--episodes", "1", "--out", "d.npz"],
        left="no d.npz",
    ),
    Bad(
        "dart-synthetic-env",
        "dart on a model of the env-free synthetic dataset",
        ValueError,
        "not a pico_gym env: dart runs the policy in its env",
        lambda c: ["dart", str(c.syn_run), "--episodes", "1", "--out", "d.npz"],
    ),
    Bad(
        "dart-out-extension",
        "dart --out d.txt",
        OutputError,
        "a dataset file must end in .npz",
        lambda c: ["dart", str(c.dial_bc), "--episodes", "1", "--out", "d.txt"],
    ),
    Bad(
        "dagger-library",
        "dagger on a library run",
        ValueError,
        "dagger needs a policy; a primitive library (library) checkpoint is not a policy: its network does not act",
        lambda c: ["dagger", str(c.dial_lib), "--episodes", "1", "--out", "d.npz"],
    ),
    Bad(
        "dagger-beta-2",
        "dagger --beta 2",
        ValueError,
        "--beta must be in [0, 1], got 2.0",
        lambda c: ["dagger", str(c.dial_bc), "--episodes", "1", "--beta", "2", "--out", "d.npz"],
    ),
    Bad(
        "dagger-seed-negative",
        "dagger --seed -1",
        ValueError,
        "--seed must be an integer >= 0, got -1",
        lambda c: ["dagger", str(c.dial_bc), "--episodes", "1", "--seed", "-1", "--out", "d.npz"],
    ),
    # collect
    Bad(
        "collect-cartpole",
        "collect CartPole-v1",
        ValueError,
        "'CartPole-v1' is not a pico_gym env; pico_gym envs are ['pico_gym/HuskyUR5ReachGraspLift-v0'",
        lambda c: ["collect", "CartPole-v1", "--episodes", "1", "--out", "c.npz"],
    ),
    Bad(
        "collect-unknown-env",
        "collect NoSuchEnv-v0",
        ValueError,
        "'NoSuchEnv-v0' is an unknown env id; pico_gym envs are",
        lambda c: ["collect", "NoSuchEnv-v0", "--out", "c.npz"],
    ),
    Bad(
        "collect-seed-negative",
        "collect --seed -1",
        ValueError,
        "--seed must be an integer >= 0, got -1",
        lambda c: ["collect", DIAL, "--episodes", "1", "--seed", "-1", "--out", "c.npz"],
    ),
    Bad(
        "collect-episodes-0",
        "collect --episodes 0",
        ValueError,
        "--episodes must be an integer >= 1 (or none), got 0",
        lambda c: ["collect", DIAL, "--episodes", "0", "--out", "c.npz"],
    ),
    Bad(
        "collect-workers-0",
        "collect --workers 0",
        ValueError,
        "--workers must be an integer >= 1 (or none), got 0",
        lambda c: ["collect", DIAL, "--episodes", "1", "--workers", "0", "--out", "c.npz"],
    ),
    Bad(
        "collect-noise-negative",
        "collect --noise-levels -0.1",
        ValueError,
        "DART noise levels must be finite and >= 0",
        lambda c: ["collect", DIAL, "--episodes", "1", "--noise-levels", "-0.1", "--out", "c.npz"],
    ),
    Bad(
        "collect-out-no-extension",
        "collect --out data/husky (no extension)",
        OutputError,
        "a dataset file must end in .npz",
        lambda c: ["collect", DIAL, "--episodes", "1", "--out", "data/husky"],
        left="no data/ folder",
    ),
    Bad(
        "collect-out-exists",
        "collect --out EXISTING.npz without --overwrite",
        OutputError,
        "exists; pass --overwrite to replace it",
        lambda c: ["collect", DIAL, "--episodes", "1", "--out", str(c.dial)],
        left="the existing file unchanged",
    ),
    Bad(
        "collect-out-is-a-folder",
        "collect --out FOLDER.npz",
        OutputError,
        "is a folder",
        lambda c: ["collect", DIAL, "--episodes", "1", "--out", str(c.root / "folder.npz")],
    ),
    Bad(
        "collect-minari-bad-id",
        "collect --format minari --out x.npz",
        OutputError,
        "is not a Minari dataset id",
        lambda c: [
            "collect",
            DIAL,
            "--episodes",
            "1",
            "--format",
            "minari",
            "--out",
            "x.npz",
            "--minari-root",
            str(c.minari_root),
        ],
    ),
    Bad(
        "collect-minari-exists",
        "collect --format minari to an existing id without --overwrite",
        OutputError,
        "Minari dataset 'pico_gym/dial/taken-v0' exists",
        lambda c: [
            "collect",
            DIAL,
            "--episodes",
            "1",
            "--format",
            "minari",
            "--out",
            "pico_gym/dial/taken-v0",
            "--minari-root",
            str(c.minari_root),
        ],
    ),
    # Minari datasets: reading one never runs what its files name
    Bad(
        "minari-missing-space-runs-no-command",
        "dataset-info of a Minari dataset without observation_space whose env spec's entry point is "
        "subprocess:getoutput('touch pwned')",
        DatasetError,
        "records no observation_space",
        lambda c: ["dataset-info", "minari:evil/shell-v0", "--minari-root", str(c.minari_root)],
        left="no pwned file (the command never ran)",
    ),
    Bad(
        "minari-missing-space-imports-nothing",
        "dataset-info of a Minari dataset without observation_space whose env spec names a module",
        DatasetError,
        "Minari would rebuild a missing one by making the recorded env",
        lambda c: ["dataset-info", "minari:evil/module-v0", "--minari-root", str(c.minari_root)],
        left="no probe_imported file (the module was never imported)",
    ),
    Bad(
        "minari-unknown-space",
        "a Minari dataset whose observation_space is of an unknown type",
        DatasetError,
        "observation_space is not a space pico_gym reads: unknown space type 'Evil'",
        lambda c: ["dataset-info", "minari:evil/space-v0", "--minari-root", str(c.minari_root)],
    ),
    Bad(
        "minari-id-without-version",
        "dataset-info minari:nope (no -vN)",
        DatasetError,
        "'nope': not a Minari dataset id",
        lambda c: ["dataset-info", "minari:nope", "--minari-root", str(c.minari_root)],
    ),
    Bad(
        "minari-metadata-is-a-folder",
        "a Minari dataset whose data/metadata.json is a folder",
        DatasetError,
        "metadata.json' is not a file (a folder?)",
        lambda c: ["dataset-info", "minari:evil/folder-v0", "--minari-root", str(c.minari_root)],
    ),
    # checkpoints and libraries
    Bad(
        "checkpoint-with-pickled-object",
        "eval of a .pt file holding a pickled object",
        CheckpointError,
        "refused: it holds pickled Python objects (test_reliability._Pickled), and loading them could run code",
        lambda c: ["eval", str(c.evil_pt)],
    ),
    Bad(
        "library-rename-to-empty",
        "library rename press_0 ''",
        ValueError,
        "a primitive's new name must be a non-empty name",
        lambda c: ["library", "rename", str(c.dial_lib / "library.pt"), "press_0", ""],
        left="no new library version",
    ),
    # the experiment runner
    Bad(
        "experiment-ray-unreachable",
        "experiment --backend ray --address 127.0.0.1:1 (nothing listens)",
        RuntimeError,
        "--address 127.0.0.1:1: no Ray cluster answers there",
        lambda c: ["experiment", "husky-table", "--backend", "ray", "--address", "127.0.0.1:1", "--out", "res"],
        left="no res/ or data/ folder",
    ),
    Bad(
        "experiment-recorded-non-numeric-metric",
        "experiment --recorded with a runs.json row whose label_accuracy is 'high'",
        ValueError,
        "husky-table/runs.json: not a runs.json the runner wrote (row 'pico/s0': its test metrics ['label_accuracy'] are not numbers)",
        lambda c: ["experiment", "husky-table", "--recorded", "--report-only", "--out", str(c.recorded_bad)],
    ),
    # the env API
    Bad(
        "reset-unknown-option",
        "env.reset(options={'difficulty': 3})",
        ValueError,
        "unknown option(s) ['difficulty']; this env takes no reset options",
        call=_reset_with_unknown_option,
    ),
    Bad(
        "human-render-without-display",
        "gym.make(render_mode='human') without DISPLAY / WAYLAND_DISPLAY",
        NoDisplayError,
        "render offscreen instead with render_mode='rgb_array' (headless: MUJOCO_GL=egl",
        call=_human_render_without_display,
    ),
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[b.id for b in BAD_INPUTS])
def test_bad_input(case: Bad, ctx, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    if not case.work:
        _forbid_work(monkeypatch)
    before = _snapshot(ctx.root, tmp_path)
    if case.call is not None:
        with pytest.raises(case.error, match=re.escape(case.message)):
            case.call(ctx, monkeypatch)
    else:
        argv = case.argv(ctx)
        if case.error is not None:
            args = build_parser(argv).parse_args(argv)
            with pytest.raises(case.error, match=re.escape(case.message)):
                run(args)
        capsys.readouterr()
        rc = main(argv)
        err = capsys.readouterr().err
        if case.error is None:
            assert rc == 0 and case.message in err, err
        else:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert rc == 2 and len(lines) == 1, err
            assert lines[0].startswith(f"pico-train {argv[0]}: error: ") and case.message in lines[0], lines[0]
        assert "Traceback" not in err
    assert _snapshot(ctx.root, tmp_path) == before, f"{case.tried}: must leave {case.left}"


# ---------------------------------------------------------------- faults


def fault_read_only_folder(ctx, tmp_path, monkeypatch, capsys):
    """A read-only --out folder is refused before collecting (as root every folder is writable: skipped)."""
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders; the simulated failing write below runs instead")
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    _forbid_work(monkeypatch)
    try:
        assert main(["collect", DIAL, "--episodes", "1", "--out", str(folder / "x.npz")]) == 2
        assert "does not accept new files" in capsys.readouterr().err
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


def fault_final_write_fails(ctx, tmp_path, monkeypatch, capsys):
    """The final rename of the dataset fails (a read-only or full disk, simulated): the data is kept in a named file."""
    target = tmp_path / "x.npz"
    real = os.replace

    def failing(src, dst):
        if Path(dst) == target:
            raise OSError(30, "Read-only file system", str(dst))
        return real(src, dst)

    real_link = os.link

    def failing_link(src, dst):  # the no-clobber rename (no --overwrite)
        if Path(dst) == target:
            raise OSError(30, "Read-only file system", str(dst))
        return real_link(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    monkeypatch.setattr(os, "link", failing_link)
    assert main(["collect", DIAL, "--episodes", "2", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]  # after the progress bar
    assert last.startswith("pico-train collect: error: ") and "Traceback" not in err
    m = re.search(
        r"could not write .*Read-only file system.*; the 2 episodes are kept in (\S+) \(move it into place with: mv ",
        last,
    )
    assert m, last
    kept = Path(m.group(1))
    try:
        assert kept.is_file() and kept.parent == Path(tempfile.gettempdir())
        again = datasets.load(kept)
        direct = datasets.collect(DIAL, episodes=2, seed=0, progress=False)
        assert len(again) == 2 and all(
            np.array_equal(a.actions, b.actions) for a, b in zip(again.episodes, direct.episodes)
        )
        assert sorted(p.name for p in tmp_path.iterdir()) == []  # no target, no temporary, no lock
    finally:
        kept.unlink(missing_ok=True)


def fault_killed_collection(ctx, tmp_path, monkeypatch, capsys):
    """SIGKILL during a collection: no dataset, no temporary; the rerun removes the lock and writes the same bytes."""
    target, gate = tmp_path / "x.npz", tmp_path.parent / f"{tmp_path.name}-gate"
    p = procs.gated(
        gate,
        "collect",
        DIAL,
        "--episodes",
        "3",
        "--workers",
        "1",
        "--out",
        str(target),
        cwd=tmp_path,
        allow={"attempt": 1},
    )
    procs.wait_for(lambda: procs.held(gate, "attempt") == 2, p, "the second attempt")  # one episode done, the lock held
    assert (tmp_path / ".x.npz.lock").exists()
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=300)  # bounds a hang
    assert not target.exists() and _temporaries(tmp_path) == []
    assert main(["collect", DIAL, "--episodes", "2", "--out", str(target)]) == 0
    assert sorted(x.name for x in tmp_path.iterdir()) == ["x.npz"]
    reference = datasets.save(datasets.collect(DIAL, episodes=2, seed=0, progress=False), tmp_path / "ref" / "x.npz")
    assert target.read_bytes() == reference.read_bytes()


def fault_killed_during_final_write(ctx, tmp_path, monkeypatch, capsys):
    """SIGKILL inside the final rename (dataset and checkpoint writers) leaves a temporary; the next write removes it."""
    script = (
        "import os, signal, sys\n"
        "os.replace = lambda a, b: os.kill(os.getpid(), signal.SIGKILL)\n"
        "if sys.argv[1] == 'dataset':\n"
        "    from pico_gym import datasets\n"
        f"    sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "    from synthetic import two_primitive_dataset\n"
        "    datasets.save(two_primitive_dataset(8), 'x.npz')\n"
        "else:\n"
        "    import torch\n"
        "    from trainers.core.checkpoint import save_checkpoint\n"
        "    save_checkpoint('m.pt', {'state_dict': {'w': torch.ones(3)}})\n"
    )
    procs = [_python("-c", script, which, cwd=tmp_path) for which in ("dataset", "checkpoint")]
    for p in procs:
        p.communicate(timeout=300)  # bounds a hang
        assert p.returncode == -signal.SIGKILL
    left = {t.name.split(".")[1] for t in _temporaries(tmp_path)}
    assert left == {"x", "m"} and not (tmp_path / "x.npz").exists() and not (tmp_path / "m.pt").exists()
    datasets.save(two_primitive_dataset(8), tmp_path / "x.npz")
    save_checkpoint(tmp_path / "m.pt", {"state_dict": {"w": torch.ones(3)}})
    assert _temporaries(tmp_path) == [] and sorted(x.name for x in tmp_path.iterdir()) == ["m.pt", "x.npz"]


def fault_stale_temporaries(ctx, tmp_path, monkeypatch, capsys):
    """Which leftovers a write removes: dead writers' and old ones; a live writer's (pid 1) and others' targets stay."""
    target = tmp_path / "x.npz"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(timeout=300)
    files = {
        "dead": tmp_path / f".x.npz.{dead.pid}-0123abcd.tmp",
        "old_format_old": tmp_path / ".x.npz.k3j_x9a1.tmp",
        "old_format_fresh": tmp_path / ".x.npz.q8w2e7r1.tmp",
        "live": tmp_path / ".x.npz.1-0123abcd.tmp",
        "other_target": tmp_path / f".y.npz.{dead.pid}-0123abcd.tmp",
    }
    for f in files.values():
        f.write_bytes(b"partial")
    old = time.time() - STALE_AFTER_S - 60
    os.utime(files["old_format_old"], (old, old))
    atomic_write(target, lambda fh: fh.write(b"data"))
    assert {k for k, f in files.items() if f.exists()} == {"old_format_fresh", "live", "other_target"}
    assert target.read_bytes() == b"data"


def fault_concurrent_collections(ctx, tmp_path, monkeypatch, capsys):
    """Two collections write the same file at once: exactly one reports saved, the other a clear error."""
    target = tmp_path / "x.npz"
    procs = [
        _python("-m", "trainers.cli", "collect", DIAL, "--episodes", "2", "--out", str(target), cwd=tmp_path)
        for _ in range(2)
    ]
    results = [(p.wait(timeout=300), *p.communicate(timeout=300)) for p in procs]  # bounds a hang (each takes seconds)
    saved = [r for r in results if r[0] == 0 and f"saved {target}" in r[1]]
    refused = [r for r in results if r[0] == 2]
    assert len(saved) == 1 and len(refused) == 1, results
    msg = refused[0][2].strip().splitlines()[-1]
    assert msg.startswith("pico-train collect: error: ") and (
        "is being written by another process" in msg or "exists; pass --overwrite" in msg
    ), msg
    assert len(datasets.load(target)) == 2 and sorted(x.name for x in tmp_path.iterdir()) == ["x.npz"]


def fault_file_appears_during_collection(ctx, tmp_path, monkeypatch, capsys):
    """Another (unlocked) writer creates --out while this collection runs: it is not clobbered, the data is kept aside."""
    target = tmp_path / "x.npz"
    real = datasets.collect

    def collect_while_someone_writes(*a, **k):
        ds = real(*a, **k)
        target.write_bytes(b"someone else's file")
        return ds

    monkeypatch.setattr(datasets, "collect", collect_while_someone_writes)
    assert main(["collect", DIAL, "--episodes", "1", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "it appeared during the work (another writer?) and --overwrite was not given" in err and "kept in" in err
    kept = Path(re.search(r"kept in (\S+) ", err).group(1))
    try:
        assert target.read_bytes() == b"someone else's file" and len(datasets.load(kept)) == 1
    finally:
        kept.unlink(missing_ok=True)


def fault_overwrite_needs_flag(ctx, tmp_path, monkeypatch, capsys):
    """collect --overwrite replaces an existing dataset (only with the flag; without it see the bad inputs)."""
    target = datasets.save(two_primitive_dataset(8), tmp_path / "x.npz")
    assert main(["collect", DIAL, "--episodes", "1", "--out", str(target), "--overwrite"]) == 0
    assert datasets.load(target).env_id == DIAL and sorted(x.name for x in tmp_path.iterdir()) == ["x.npz"]


def _fit_syn(data: Path, runs: Path, name: str, *extra: str) -> int:
    return main(["fit", str(data), "--run-dir", str(runs), "--name", name, *TINY_PICO, *extra])


def fault_overwritten_dataset(ctx, tmp_path, monkeypatch, capsys):
    """The dataset is overwritten after training: eval (and resume) name both hashes; --data is an explicit choice."""
    data = datasets.save(two_primitive_dataset(8), tmp_path / "d.npz")
    assert _fit_syn(data, tmp_path / "runs", "r") == 0
    old = datasets.load(data).sha256
    datasets.save(two_primitive_dataset(8, seed=5), data)
    new = datasets.load(data).sha256
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "runs" / "r")]) == 2
    err = capsys.readouterr().err
    assert "changed since" in err and old in err and new in err and f"pass --data {data}" in err
    assert main(["eval", str(tmp_path / "runs" / "r"), "--data", str(data)]) == 0
    assert _fit_syn(data, tmp_path / "runs", "r", "--resume", "--epochs", "2") == 2
    assert f"dataset content sha256 {old} -> {new}" in capsys.readouterr().err


def fault_changed_dataset_for_dart_and_dagger(ctx, tmp_path, monkeypatch, capsys):
    """dart and dagger check the training dataset's hash too (before any collection)."""
    data = tmp_path / "dial.npz"
    shutil.copy(ctx.dial, data)
    runs = tmp_path / "runs"
    assert (
        main(["fit", str(data), "--method", "bc", "--run-dir", str(runs), "--name", "bc", *TINY, "--head", "16"]) == 0
    )
    datasets.save(datasets.collect(DIAL, episodes=3, seed=1, progress=False), data)
    _forbid_work(monkeypatch)
    capsys.readouterr()
    for cmd in ("dart", "dagger"):
        assert main([cmd, str(runs / "bc"), "--episodes", "1", "--out", str(tmp_path / f"{cmd}.npz")]) == 2
        assert "changed since" in capsys.readouterr().err
    assert not (tmp_path / "dart.npz").exists() and not (tmp_path / "dagger.npz").exists()


def fault_killed_training(ctx, tmp_path, monkeypatch, capsys):
    """SIGKILL during fit: last.pt stays loadable, --resume finishes it as if it had never stopped."""
    runs = tmp_path / "runs"
    long = ["--patience", "100000", "--threads", "1"]
    gate = tmp_path / "gate"
    p = procs.gated(
        gate,
        "fit",
        str(ctx.syn),
        "--run-dir",
        str(runs),
        "--name",
        "k",
        *TINY_PICO,
        "--epochs",
        "6",
        *long,
        cwd=tmp_path,
        allow={"epoch": 2},
    )
    metrics = runs / "k" / "metrics.jsonl"
    procs.wait_for(
        lambda: procs.held(gate, "epoch") == 3, p, "the third epoch's save"
    )  # two epochs saved, the third trained
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=300)  # bounds a hang
    ran = int(load_checkpoint(runs / "k" / "last.pt")["train_state"]["epoch"])
    assert ran == 2
    TrainedModel.load(runs / "k" / "last.pt")
    assert _fit_syn(ctx.syn, runs, "k", "--resume", "--epochs", str(ran + 1), *long) == 0
    assert _fit_syn(ctx.syn, runs, "full", "--epochs", str(ran + 1), *long) == 0
    a, b = (
        load_checkpoint(runs / "k" / "best.pt")["state_dict"],
        load_checkpoint(runs / "full" / "best.pt")["state_dict"],
    )
    assert all(torch.equal(a[k], b[k]) for k in a)
    lines = [json.loads(ln)["epoch"] for ln in metrics.read_text().splitlines()]
    assert lines == list(range(1, ran + 2)) and _temporaries(runs) == []
    assert json.loads((runs / "k" / "config.json").read_text())["epochs"] == ran + 1  # what the run now trains to


def fault_resume_changed_settings(ctx, tmp_path, monkeypatch, capsys):
    """Resuming with other flags is refused, naming each change, and writes nothing (config.json keeps the truth)."""
    runs = tmp_path / "runs"
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "2") == 0
    before = _snapshot(runs)
    capsys.readouterr()
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "3", "--resume", "--lr", "0.5", "--batch-size", "4") == 2
    err = capsys.readouterr().err
    assert (
        "batch_size 16 -> 4; lr 0.001 -> 0.5" in err
        and "Only --epochs (raised), --threads and --progress may change" in err
    )
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "1", "--resume") == 2  # fewer epochs than already ran
    assert "it has already run 2 epochs (give --epochs 2 or more)" in capsys.readouterr().err
    assert _snapshot(runs) == before


def fault_resume_finished_run(ctx, tmp_path, monkeypatch, capsys):
    """A finished run resumed says so and writes nothing; with new settings it is refused (never '0 epochs')."""
    runs = tmp_path / "runs"
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "2") == 0
    before = _snapshot(runs)
    capsys.readouterr()
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "2", "--resume") == 0
    out = capsys.readouterr().out
    assert (
        "had already finished (2 epochs, --epochs 2 reached" in out
        and "nothing was trained or written" in out
        and "0 epochs" not in out
    )
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "1", "--lr", "0.5", "--resume") == 2
    assert "lr 0.001 -> 0.5" in capsys.readouterr().err
    assert _snapshot(runs) == before


def fault_resume_corrupt_checkpoint(ctx, tmp_path, monkeypatch, capsys):
    """A resume whose last.pt cannot be loaded fails before anything is written."""
    runs = tmp_path / "runs"
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "1") == 0
    last = runs / "r" / "last.pt"
    last.write_bytes(last.read_bytes()[:100])
    before = _snapshot(runs)
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "3", "--resume") == 2
    assert "truncated or corrupted checkpoint" in capsys.readouterr().err
    assert _snapshot(runs) == before


def fault_nonfinite_training_loss(ctx, tmp_path, monkeypatch, capsys):
    """The loss turns NaN in epoch 2: training stops with a clear error; every checkpoint on disk is finite (epoch 1's)."""
    import trainers.methods.pico as pico

    calls = {"n": 0}
    real = pico.pico_loss
    batches_per_epoch = 1  # 8 demos -> 5 train + 1 val after the 80/20 split: one batch of 16

    def loss_turning_nan(*a, **k):
        loss, state = real(*a, **k)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] > batches_per_epoch else loss), state

    monkeypatch.setattr(pico, "pico_loss", loss_turning_nan)
    runs = tmp_path / "runs"
    assert _fit_syn(ctx.syn, runs, "r", "--epochs", "5") == 2
    err = capsys.readouterr().err
    assert (
        "epoch 2: batch 1: the training loss is nan (before its optimizer step) (diverged)" in err
        and "keeps epoch 1's checkpoints" in err
    )
    for name in ("best.pt", "last.pt"):
        sd = load_checkpoint(runs / "r" / name)["state_dict"]
        assert all(bool(torch.isfinite(v).all()) for v in sd.values() if v.is_floating_point())
    assert load_checkpoint(runs / "r" / "last.pt")["train_state"]["epoch"] == 1
    assert not (runs / "r" / "eval.json").exists()


def fault_nonfinite_first_epoch(ctx, tmp_path, monkeypatch, capsys):
    """A dataset built in memory with a NaN (no loader to refuse it): the first loss stops training, no run folder is left."""
    from trainers.methods.pico import PicoConfig, fit_pico

    ds = two_primitive_dataset(8)
    for e in ds.episodes:
        e.observations["observation"][0, 0] = np.nan
    cfg = PicoConfig(
        epochs=2,
        run_dir=str(tmp_path / "runs"),
        name="r",
        progress=False,
        hidden=8,
        encoder=(8,),
        primitive_hidden=(16,),
        features="observation",
    )
    with pytest.raises(FloatingPointError, match="the training loss is nan .*no checkpoint was written"):
        fit_pico(cfg, ds)
    assert not (tmp_path / "runs").exists()


def fault_nonfinite_model_never_saved(ctx, tmp_path, monkeypatch, capsys):
    """save_checkpoint refuses a model with a NaN weight and writes nothing."""
    tm = TrainedModel.load(ctx.syn_run)
    with torch.no_grad():
        next(tm.model.parameters()).view(-1)[0] = float("nan")
    with pytest.raises(FloatingPointError, match="non-finite weights"):
        tm.save(tmp_path / "m.pt")
    assert list(tmp_path.iterdir()) == []


def fault_minari_spec_is_never_made(ctx, tmp_path, monkeypatch, capsys):
    """A Minari dataset with both spaces whose env spec names a module reads without importing it (the spec is text)."""
    assert main(["dataset-info", "minari:evil/spec-v0", "--minari-root", str(ctx.minari_root)]) == 0
    assert "Evil-v0" in capsys.readouterr().out
    assert PROBE_MODULE not in sys.modules and not (ctx.root / "probe_imported").exists()


def _probe_sweep(folder: Path, jobs: int, n: int = 2, **env: str) -> subprocess.Popen:
    """``pico-train experiment waits`` (tests/sweep_probe.py) in its own process group, as a terminal runs it. Its output goes to
    ``folder/sweep.out`` / ``sweep.err`` (files, not pipes: a worker that outlived its sweep would hold a pipe open)."""
    folder.mkdir(exist_ok=True)
    with open(folder / "sweep.out", "w") as out, open(folder / "sweep.err", "w") as err:
        return procs.start(
            str(procs.SWEEP_PROBE),
            str(folder),
            str(jobs),
            str(n),
            cwd=folder,
            env=procs.subprocess_env(**env),
            stdout=out,
            stderr=err,
            start_new_session=True,
        )


def _sweep_err(folder: Path) -> str:
    return (folder / "sweep.err").read_text()


def _started(folder: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> list[int]:
    """Wait until the probe's ``n`` jobs have started (or ``proc`` ended); their pids."""
    deadline = time.monotonic() + timeout
    files = [folder / f"started_{i}" for i in range(n)]
    while not all(f.exists() and f.read_text() for f in files) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(f.exists() for f in files), _sweep_err(folder)
    return [int(f.read_text()) for f in files]


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


def _probe_table(folder: Path) -> str:
    return (folder / "out" / "waits" / "table.csv").read_text()


def fault_killed_sweep_workers(ctx, tmp_path, monkeypatch, capsys):
    """kill -9 of a --jobs 2 sweep: its workers die with it, and a rerun started at once runs both jobs (no lock is left held)."""
    first = _probe_sweep(tmp_path, 2)
    workers = _started(tmp_path, 2, first)
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=30)
    for f in tmp_path.glob("started_*"):
        f.unlink()
    again = _probe_sweep(tmp_path, 2)  # at once: the old workers may still be dying
    try:
        deadline = time.monotonic() + 60  # bounds a hang: the kernel ends them at once
        while not all(_gone(w) for w in workers):
            assert time.monotonic() < deadline, "the killed sweep's workers outlived it"
            time.sleep(0.05)
        _started(tmp_path, 2, again)  # the rerun's own jobs run (an orphan's lock would fail them)
    finally:
        (tmp_path / "gate").touch()  # also lets any orphan finish, so nothing is left running
    assert again.wait(timeout=120) == 0, _sweep_err(tmp_path)
    assert (
        "FAILED" not in _sweep_err(tmp_path) and _probe_table(tmp_path) == "table,run,value\nwaits,w0,0\nwaits,w1,10\n"
    )


INTERRUPTED = "pico-train experiment: interrupted; the runs that finished are kept in the store: run the same command again to go on"


def _interrupt(folder: Path, proc: subprocess.Popen, workers: list[int]) -> None:
    """Ctrl-C (SIGINT to the process group): exit 130 with one line on stderr, no traceback (the sweep's nor a worker's),
    and no worker left."""
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=120)  # bounds a hang: it takes about a second
    err = _sweep_err(folder)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 130 and "Traceback" not in err and lines[-1] == INTERRUPTED, err
    deadline = time.monotonic() + 60
    while not all(_gone(w) for w in workers):
        assert time.monotonic() < deadline, "a worker outlived the interrupted sweep"
        time.sleep(0.05)


def _rerun_completes(folder: Path, to_run: int) -> None:
    """The same command again runs the ``to_run`` runs that did not finish and writes the undisturbed table."""
    (folder / "gate").touch()
    again = _probe_sweep(folder, 2)
    assert again.wait(timeout=300) == 0 and _probe_table(folder) == "table,run,value\nwaits,w0,0\nwaits,w1,10\n", (
        _sweep_err(folder)
    )
    assert f"; {to_run} to run;" in (folder / "sweep.out").read_text()


def fault_interrupted_sweep(ctx, tmp_path, monkeypatch, capsys):
    """Ctrl-C (SIGINT to the process group) of a --jobs 2 sweep while both jobs run: one line and exit 130; the rerun completes it."""
    proc = _probe_sweep(tmp_path, 2)
    _interrupt(tmp_path, proc, _started(tmp_path, 2, proc))
    _rerun_completes(tmp_path, 2)


def fault_interrupted_sweep_while_workers_start(ctx, tmp_path, monkeypatch, capsys):
    """Ctrl-C while the pool's workers import (held there by the probe): the same one line, and no traceback from a worker."""
    proc = _probe_sweep(tmp_path, 2, SWEEP_PROBE_HOLD_IMPORT=str(tmp_path))
    procs.wait_for(
        lambda: len([f for f in tmp_path.glob("importing_*") if f.read_text()]) == 2, proc, "both workers importing"
    )
    _interrupt(tmp_path, proc, [int(f.read_text()) for f in tmp_path.glob("importing_*")])
    assert not list(tmp_path.glob("started_*"))  # no job had started
    _rerun_completes(tmp_path, 2)


def fault_interrupted_sweep_while_one_finished(ctx, tmp_path, monkeypatch, capsys):
    """Ctrl-C once one job has finished (its worker idle, the other job running): the finished run is kept, the rerun runs one."""
    proc = _probe_sweep(tmp_path, 2)
    workers = _started(tmp_path, 2, proc)
    (tmp_path / "gate_0").touch()
    procs.wait_for(lambda: any((tmp_path / "out" / "runs").glob("w0__*/result.json")), proc, "w0's result in the store")
    _interrupt(tmp_path, proc, workers)
    _rerun_completes(tmp_path, 1)


def fault_interrupted_sweep_started_with_sigint_ignored(ctx, tmp_path, monkeypatch, capsys):
    """The suite itself started with SIGINT ignored (``bash scripts/test.sh &`` in a script: a non-interactive shell starts its
    background jobs so, and every child inherits it): the probe still gets the Ctrl-C, as from a terminal (tests/procs.py)."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc = _probe_sweep(tmp_path, 2)
    finally:
        signal.signal(signal.SIGINT, previous)
    _interrupt(tmp_path, proc, _started(tmp_path, 2, proc))
    _rerun_completes(tmp_path, 2)


def _in_process_sweep(folder: Path, monkeypatch, **kw) -> dict:
    """The probe's sweep in this process (its jobs finish at once: the gate is there)."""
    import sweep_probe

    from trainers.experiments.runner import run_experiments

    sweep_probe.register(folder, 2, monkeypatch.setitem)
    (folder / "gate").touch()
    return run_experiments(["waits"], profile="quick", out=folder / "out", jobs=1, progress=False, **kw)


def fault_truncated_runs_json(ctx, tmp_path, monkeypatch, capsys):
    """A truncated OUT/<name>/runs.json: the sweep's reports name it, keep it aside and write it again; the sweep finishes."""
    import trainers.experiments.runner as runner

    _in_process_sweep(tmp_path, monkeypatch)
    before = _probe_table(tmp_path)
    runs = tmp_path / "out" / "waits" / "runs.json"
    broken = runs.read_text()[:40]
    runs.write_text(broken)
    jobs = sorted(p.name for p in (tmp_path / "out" / "runs").iterdir() if p.name.startswith("w1__"))
    (tmp_path / "out" / "runs" / jobs[0] / "result.json").unlink()  # one job runs again, so a report runs mid-sweep
    monkeypatch.setattr(runner, "REPORT_INTERVAL_S", -1.0)
    capsys.readouterr()
    r = _in_process_sweep(tmp_path, monkeypatch)
    err = capsys.readouterr().err
    assert not r["failed"] and f"warning: {runs} is broken" in err and "written again from the store" in err
    kept = list(runs.parent.glob("runs.json.broken-*"))
    assert len(kept) == 1 and kept[0].read_text() == broken
    assert _probe_table(tmp_path) == before and [x["name"] for x in json.loads(runs.read_text())] == ["w0", "w1"]


def fault_broken_store_records(ctx, tmp_path, monkeypatch, capsys):
    """A truncated result.json and a {} one: neither counts as complete (named, set aside); the rerun runs exactly those two."""
    _in_process_sweep(tmp_path, monkeypatch)
    before = _probe_table(tmp_path)
    store = tmp_path / "out" / "runs"
    w0, w1 = (next(store.glob(f"w{i}__*")) / "result.json" for i in range(2))
    w0.write_text(w0.read_text()[:25])
    w1.write_text("{}")
    capsys.readouterr()
    plan = _in_process_sweep(tmp_path, monkeypatch, plan_only=True)["plan"]
    err = capsys.readouterr().err
    assert "| waits | 2 | 0 | 0.0 | 2 |" in plan
    assert (
        f"the store record {w0} is broken: it does not parse" in err
        and f"the store record {w1} is broken: its 'job' is None" in err
    )
    assert sorted(p.name.split(".")[0] for p in (store / ".set-aside").iterdir()) == [w0.parent.name, w1.parent.name]
    r = _in_process_sweep(tmp_path, monkeypatch)
    printed = capsys.readouterr().out
    assert not r["failed"] and "0 already complete; 2 to run" in printed and printed.count("done ") == 2
    assert _probe_table(tmp_path) == before


def fault_interrupted_rollout(ctx, tmp_path, monkeypatch, capsys):
    """Ctrl-C during rollout: the finished episodes are reported and written (--json), with their count; exit 130."""
    import trainers.core.closed_loop as policy

    real, calls = policy.episode_outcome, []

    def interrupted_in_the_third(info):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(info)

    monkeypatch.setattr(policy, "episode_outcome", interrupted_in_the_third)
    capsys.readouterr()
    try:
        rc = main(["rollout", str(ctx.dial_bc), "--episodes", "5", "--json", str(tmp_path / "r.json")])
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped `pico-train rollout` (a traceback, nothing reported)")
    assert rc == 130
    out, err = capsys.readouterr()
    saved = json.loads((tmp_path / "r.json").read_text())
    assert saved["episodes"] == 2 and saved["requested_episodes"] == 5 and saved["interrupted"] is True
    assert sum(saved["outcomes"].values()) == 2 and "pico_gym/JacoDial-v0: 2 episodes" in out
    assert (
        err.strip()
        == "pico-train rollout: interrupted after 2 of 5 episodes; the figures above are those of the finished episodes "
        f"(written to {tmp_path / 'r.json'})"
    )


def _syn_library(tmp_path: Path, ctx) -> Path:
    assert (
        main(
            [
                "pretrain",
                str(ctx.syn),
                "--run-dir",
                str(tmp_path / "runs"),
                "--name",
                "lib",
                "--epochs",
                "1",
                "--no-progress",
                "--primitive-hidden",
                "8",
            ]
        )
        == 0
    )
    return tmp_path / "runs" / "lib" / "library.pt"


#: a tiny discovery: one candidate epoch each, at most one gap primitive
TINY_ADD = [
    "--epochs",
    "1",
    "--max-new",
    "1",
    "--no-progress",
    "--hidden",
    "8",
    "--encoder",
    "8",
    "--primitive-hidden",
    "8",
    "--threads",
    "1",
]


def fault_concurrent_library_adds(ctx, tmp_path, monkeypatch, capsys):
    """A second `library add` (or `discover`) while a first one trains with the same settings is refused at once, and the first
    trains its folder alone, on after the refusal: two adds to the same next version, then an add to another --out beside a
    discover (the first is then stopped with Ctrl-C). And a version file that appears while a library is being saved is
    never replaced."""
    from trainers.methods import library

    lib = _syn_library(tmp_path, ctx)
    long = [
        *TINY_ADD,
        "--epochs",
        "1000",
        "--patience",
        "1000",
    ]  # never reached: the first is held (tests/gated_cli.py), then stopped
    pairs = (
        (["library", "add", str(lib), str(ctx.syn)], ["library", "add", str(lib), str(ctx.syn)]),
        (
            ["library", "add", str(lib), str(ctx.syn), "--out", str(tmp_path / "other.pt")],
            ["discover", str(ctx.syn), "--library", str(lib)],
        ),
    )
    for i, (first, second) in enumerate(pairs):
        runs, gate = tmp_path / f"runs{i}", tmp_path / f"gate{i}"

        def lines(runs: Path = runs) -> int:
            return sum(len(m.read_text().splitlines()) for m in runs.rglob("metrics.jsonl"))

        a = procs.gated(gate, *first, "--run-dir", str(runs), *long, cwd=tmp_path, allow={"epoch": 1})
        procs.wait_for(
            lambda gate=gate: procs.held(gate, "epoch") == 2, a, "the first add's second epoch"
        )  # one epoch written, the next held
        b = _python("-m", "trainers.cli", *second, "--run-dir", str(runs), *long, cwd=tmp_path)
        out_b, err_b = b.communicate(timeout=300)
        msg = err_b.strip().splitlines()[-1]
        assert (
            b.returncode == 2
            and msg.startswith(f"pico-train {second[0]}: error: ")
            and "is being written by another process" in msg
        ), err_b
        seen = lines()
        procs.allow(gate, "epoch", 2)  # the first trains on after the refusal: one more epoch, then held again
        procs.wait_for(lambda gate=gate: procs.held(gate, "epoch") == 3, a, "the first add's third epoch")
        assert a.poll() is None and lines() == seen + 1
        a.send_signal(signal.SIGINT)
        out_a, err_a = a.communicate(timeout=120)
        assert a.returncode == 130 and "interrupted" in err_a, err_a
        searches = [p for p in runs.iterdir() if "__discover__" in p.name]
        assert len(searches) == 1, searches
        for m in searches[0].rglob("metrics.jsonl"):  # trained once: each epoch one line
            epochs = [json.loads(ln)["epoch"] for ln in m.read_text().splitlines()]
            assert epochs == list(range(1, len(epochs) + 1)), m
    other = tmp_path / "lib.v9.pt"
    real = library.library_record

    def another_writer_meanwhile(
        trained, path=None
    ):  # save_library checks the version it writes: after its own exists() check
        if path is not None and Path(path) == other:
            other.write_bytes(b"another process's version")
        return real(trained, path)

    model = library.load_library(lib)
    monkeypatch.setattr(library, "library_record", another_writer_meanwhile)
    with pytest.raises(
        OutputError, match="was written by another process meanwhile: a library version is never overwritten"
    ):
        library.save_library(model, other)
    assert other.read_bytes() == b"another process's version"


def fault_sequential_adds_with_other_settings(ctx, tmp_path, monkeypatch, capsys):
    """Two `library add` runs one after the other with different settings get their own default run folders."""
    lib = _syn_library(tmp_path, ctx)
    runs = ["--run-dir", str(tmp_path / "runs")]
    for margin, out in (("0.3", "a.pt"), ("0.2", "b.pt")):
        assert (
            main(
                [
                    "library",
                    "add",
                    str(lib),
                    str(ctx.syn),
                    "--margin",
                    margin,
                    "--out",
                    str(tmp_path / out),
                    *runs,
                    *TINY_ADD,
                ]
            )
            == 0
        )
    searches = sorted(p.name for p in (tmp_path / "runs").iterdir() if "__discover__" in p.name)
    assert len(searches) == 2 and all(re.fullmatch(r"syn__discover__s0__[0-9a-f]{8}", n) for n in searches), searches


@dataclasses.dataclass(frozen=True)
class Fault:
    id: str
    tried: str
    error: str  # the error type and a part of its message (or "none")
    left: str  # what must be left on disk
    check: Callable


FAULTS: list[Fault] = [
    Fault(
        "read-only-folder",
        "collect --out into a read-only folder",
        "OutputError: does not accept new files",
        "nothing; nothing collected",
        fault_read_only_folder,
    ),
    Fault(
        "final-write-fails",
        "the final rename of collect's dataset fails (EROFS, simulated)",
        "OutputError: could not write ... kept in TMP/x.*.npz",
        "no target, no temporary; the data in the named fallback file",
        fault_final_write_fails,
    ),
    Fault(
        "killed-collection",
        "SIGKILL during collect",
        "none",
        "no dataset, no temporary; the rerun writes identical bytes",
        fault_killed_collection,
    ),
    Fault(
        "killed-final-write",
        "SIGKILL inside the final rename (dataset, checkpoint)",
        "none",
        "a temporary, removed by the next write",
        fault_killed_during_final_write,
    ),
    Fault(
        "stale-temporaries",
        "leftover temporaries of dead, old, live and other writers",
        "none",
        "only the live writer's, fresh old-style and other targets' files",
        fault_stale_temporaries,
    ),
    Fault(
        "concurrent-collections",
        "two collect processes to the same --out",
        "OutputError: being written by another process / exists",
        "one dataset (one 'saved')",
        fault_concurrent_collections,
    ),
    Fault(
        "file-appears",
        "another writer creates --out during the collection",
        "OutputError: it appeared during the work ... kept in",
        "the other file untouched; the data in the fallback file",
        fault_file_appears_during_collection,
    ),
    Fault(
        "overwrite-flag",
        "collect --overwrite onto an existing dataset",
        "none",
        "the new dataset",
        fault_overwrite_needs_flag,
    ),
    Fault(
        "overwritten-dataset",
        "the training dataset is overwritten, then eval / resume",
        "ValueError: changed since ... both sha256",
        "nothing new",
        fault_overwritten_dataset,
    ),
    Fault(
        "overwritten-dataset-dart-dagger",
        "the training dataset is overwritten, then dart / dagger",
        "ValueError: changed since",
        "no new dataset",
        fault_changed_dataset_for_dart_and_dagger,
    ),
    Fault(
        "killed-training",
        "SIGKILL during fit, then --resume",
        "none",
        "a loadable last.pt; the resumed run equals an uninterrupted one",
        fault_killed_training,
    ),
    Fault(
        "resume-changed-settings",
        "fit --resume with other --lr / --batch-size, or fewer --epochs",
        "ConfigError: batch_size 16 -> 4; lr 0.001 -> 0.5",
        "the run folder unchanged",
        fault_resume_changed_settings,
    ),
    Fault(
        "resume-finished",
        "fit --resume of a finished run (same, then new settings)",
        "none, then ConfigError: lr 0.001 -> 0.5",
        "the run folder unchanged",
        fault_resume_finished_run,
    ),
    Fault(
        "resume-corrupt-last",
        "fit --resume with a truncated last.pt",
        "CheckpointError: truncated or corrupted",
        "the run folder unchanged",
        fault_resume_corrupt_checkpoint,
    ),
    Fault(
        "nan-loss",
        "the training loss turns NaN in epoch 2",
        "FloatingPointError: the training loss is nan",
        "epoch 1's finite best.pt / last.pt, no eval.json",
        fault_nonfinite_training_loss,
    ),
    Fault(
        "nan-first-epoch",
        "a NaN in an in-memory dataset",
        "FloatingPointError: the training loss is nan",
        "no run folder",
        fault_nonfinite_first_epoch,
    ),
    Fault(
        "nan-model-save",
        "saving a model with a NaN weight",
        "FloatingPointError: non-finite weights",
        "nothing",
        fault_nonfinite_model_never_saved,
    ),
    Fault(
        "minari-spec-never-made",
        "a Minari dataset with both spaces whose env spec names a module",
        "none",
        "the module never imported",
        fault_minari_spec_is_never_made,
    ),
    Fault(
        "killed-sweep-workers",
        "kill -9 of a --jobs 2 sweep, then a rerun at once",
        "none",
        "no worker left; the rerun runs both jobs",
        fault_killed_sweep_workers,
    ),
    Fault(
        "interrupted-sweep",
        "Ctrl-C (SIGINT to the group) of a --jobs 2 sweep",
        "one line: interrupted ... run the same command again",
        "the store; the rerun's table equals an undisturbed one",
        fault_interrupted_sweep,
    ),
    Fault(
        "interrupted-sweep-workers-starting",
        "Ctrl-C while the pool's workers import",
        "the same one line; no worker traceback",
        "no worker; the rerun runs both jobs",
        fault_interrupted_sweep_while_workers_start,
    ),
    Fault(
        "interrupted-sweep-one-finished",
        "Ctrl-C once one job finished (its worker idle)",
        "the same one line",
        "the finished run in the store; the rerun runs the other",
        fault_interrupted_sweep_while_one_finished,
    ),
    Fault(
        "interrupted-sweep-sigint-ignored",
        "Ctrl-C of a sweep started by a suite that ignores SIGINT (a background job)",
        "the same one line",
        "the store; the rerun's table equals an undisturbed one",
        fault_interrupted_sweep_started_with_sigint_ignored,
    ),
    Fault(
        "truncated-runs-json",
        "a truncated runs.json, then a sweep that reports mid-way",
        "none (a warning naming the file)",
        "runs.json.broken-<time> kept; runs.json written again; the same table",
        fault_truncated_runs_json,
    ),
    Fault(
        "broken-store-records",
        "a truncated and a {} result.json",
        "none (a warning naming each)",
        "both in .set-aside/; rerun; the same table",
        fault_broken_store_records,
    ),
    Fault(
        "interrupted-rollout",
        "Ctrl-C in the third episode of rollout --json",
        "exit 130: interrupted after 2 of 5 episodes",
        "r.json with the 2 finished episodes",
        fault_interrupted_rollout,
    ),
    Fault(
        "concurrent-library-adds",
        "library add while another runs (same version; or discover with the same settings); a version file "
        "appearing during a save",
        "OutputError: being written by another process / written by another process meanwhile",
        "one search folder trained once; the other file kept",
        fault_concurrent_library_adds,
    ),
    Fault(
        "sequential-adds-other-settings",
        "library add twice with different --margin",
        "none",
        "two default run folders (settings hash)",
        fault_sequential_adds_with_other_settings,
    ),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f.id for f in FAULTS])
def test_fault(fault: Fault, ctx, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    fault.check(ctx, tmp_path, monkeypatch, capsys)


def test_synthetic_datasets_still_load(ctx):
    """The env-free synthetic dataset (no registered env to compare widths with) loads, hash and all."""
    ds = datasets.load(ctx.syn)
    assert ds.env_id == SYN_ENV and len(ds.sha256) == 64 and ds.episodes[0].actions.shape[1] == 2


def test_tables_are_what_the_docs_state():
    """docs/cli.md and the README state the figures; keep them in step with the tables."""
    for doc in ("docs/cli.md", "README.md"):
        text = " ".join((REPO / doc).read_text().split())  # the README wraps the sentence
        assert f"{len(BAD_INPUTS)} bad inputs and {len(FAULTS)} faults" in text, doc


def test_collect_refuses_before_the_work_when_the_disk_cannot_hold_the_dataset(ctx, tmp_path, monkeypatch, capsys):
    """Free space is checked against an upper bound of the dataset's size before any episode runs."""
    import shutil

    from pico_gym.datasets.format import estimate_dataset_bytes

    need = estimate_dataset_bytes("pico_gym/JacoDial-v0", 2)
    assert need > 2 * 800 * 8 * 100  # 2 demos of up to 800 steps, over a hundred float64 values a step
    _forbid_work(monkeypatch)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**12, 10**12 - need + 1, need - 1))
    out = tmp_path / "d.npz"
    assert main(["collect", "pico_gym/JacoDial-v0", "--episodes", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "MB free" in err and "fewer episodes" in err and not out.exists()

"""``pico-train``: collect demos, pretrain primitives, fit PICO and the baselines (TACO, CTC, BC), evaluate, roll out, iterate DART.

Examples::

    pico-train collect pico_gym/HuskyUR5ReachGraspLift-v0 --episodes 100 --out data/husky.npz --workers 2
    pico-train dataset-info data/husky.npz
    pico-train pretrain data/husky.npz --name husky_lib
    pico-train fit data/husky.npz --library runs/husky_lib --name husky_pico
    pico-train fit data/husky.npz --library runs/husky_lib --missing grasp --seeds 0 1 2 3 4
    pico-train fit data/husky.npz --method taco-mlp --name husky_taco
    pico-train fit data/husky.npz --method ctc-rnn --name husky_ctc
    pico-train eval runs/husky_pico
    pico-train rollout runs/husky_pico --episodes 100 --video husky.mp4
    pico-train dart runs/husky_pico --episodes 100 --out data/husky_dart1.npz
    pico-train dagger runs/husky_pico --episodes 50 --out data/husky_dagger1.npz
    pico-train dagger-rounds runs/dial_pico --out runs/dial_dagger --max-rounds 4 --episodes 100
    pico-train discover data/husky.npz --library runs/husky_lib --preset husky-gap   # how many primitives are missing?
    pico-train library add runs/husky_lib/library.pt data/new_demos.npz --preset husky-gap
    pico-train library show runs/husky_lib/library.v2.pt
    pico-train demo
    pico-train experiment husky-table --jobs 2          # Table I, 5 seeds: results/husky-table/

Wherever a command takes a dataset file it also takes a Minari dataset, as
``minari:<dataset id>`` (read from ``--minari-root``, else ``$MINARI_DATASETS_PATH``,
else ``~/.minari/datasets``; docs/cli.md, "Minari datasets").

Every training option can also come from ``--config FILE.json`` (keys = option
names with underscores; unknown keys are an error); options given on the
command line win over the file, the file over the per-env defaults. Every
method of ``trainers.core.registry.METHODS`` is a ``fit --method``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import pico_gym
from trainers.core.model import acts
from trainers.core.registry import METHODS, get_method
from trainers.experiments.presets import PRESETS, get_preset

__all__ = ["main", "build_parser"]


# ---------------------------------------------------------------- collect / dataset-info


def _at_least(args: argparse.Namespace, minimum: int, *names: str) -> None:
    """Refuse ``--name`` values below ``minimum`` (unset options are skipped), before any work."""
    for name in names:
        v = getattr(args, name, None)
        if v is not None and v < minimum:
            raise ValueError(f"--{name.replace('_', '-')} must be >= {minimum}, got {v}")


@contextlib.contextmanager
def _dataset_output(args: argparse.Namespace, env_id: str, extra_bytes: int = 0):
    """Check ``--out`` before the work (extension, writable folder, ``--overwrite``, free space for ``--episodes``
    demos of ``env_id`` plus ``extra_bytes``) and hold it for this command.

    npz: the file is locked ([`pico_gym.files.OutputLock`][pico_gym.files.OutputLock]: a second command writing it fails at once),
    and an existing file needs ``--overwrite`` (checked again under the lock). Minari: the id, the extra
    and the datasets folder are checked.
    """
    from pico_gym.datasets.format import estimate_dataset_bytes
    from pico_gym.files import OutputLock, check_free_space, check_output_path

    needed = estimate_dataset_bytes(env_id, args.episodes) + int(extra_bytes)
    if args.format == "minari":
        from pico_gym.datasets.minari_export import check_minari_output

        check_minari_output(args.out, args.minari_root, args.overwrite)
        check_free_space(
            args.minari_root or os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets",
            needed,
            "the Minari dataset",
        )
        yield
        return
    path = check_output_path(args.out, (".npz",), overwrite=True, what="dataset")
    check_free_space(path.parent, needed, f"dataset {str(path)!r}")
    with OutputLock(path):
        check_output_path(path, (".npz",), overwrite=args.overwrite, what="dataset")
        yield


def _disturbance_kwargs(env_id: str, name: str | None, probability: float = 1.0) -> dict:
    """The env keyword arguments of ``--disturbance``: none given: ``{}``; ``none``: ``{"disturbance": None}``
    (undisturbed, also for a model trained on disturbed demos); else one of the env's ``disturbances``, in
    ``probability`` of the episodes (1: every one, said explicitly, so a model's demos' lower share is overridden)."""
    from pico_gym.envs.base import disturbance_setting

    offered = pico_gym.env_class(env_id).disturbances  # a clear error listing the pico_gym envs
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"--disturbance-probability must be in [0, 1], got {probability}")
    if name is None:
        if probability != 1.0:
            raise ValueError("--disturbance-probability needs --disturbance")
        return {}
    if name != "none" and name not in offered:
        raise ValueError(f"--disturbance: {env_id} offers {['none', *offered]}, got {name!r}")
    return (
        disturbance_setting(None)
        if name == "none"
        else {**disturbance_setting(name), "disturbance_probability": probability}
    )


def cmd_collect(args: argparse.Namespace) -> int:
    from pico_gym import datasets

    _at_least(args, 1, "episodes", "workers")
    _at_least(args, 0, "seed")
    env_kwargs = _disturbance_kwargs(args.env_id, args.disturbance, args.disturbance_probability)
    env_kwargs = {
        k: v for k, v in env_kwargs.items() if v is not None and (k, v) != ("disturbance_probability", 1.0)
    }  # the defaults
    d = datasets.defaults_for(args.env_id)
    if (
        args.episodes is None
    ):  # the env's paper default, resolved here so the free-space check before the work counts it
        args.episodes = d["episodes"]
    base = d["noise"]
    noise = datasets.DartNoise(
        levels=tuple(args.noise_levels) if args.noise_levels is not None else base.levels,
        hold_steps=tuple(args.hold_steps) if args.hold_steps is not None else base.hold_steps,
    )
    with _dataset_output(args, args.env_id):
        ds = datasets.collect(
            args.env_id,
            episodes=args.episodes,
            seed=args.seed,
            noise=noise,
            workers=_cores(args.workers),
            only_success=not args.keep_failures,
            progress=True,
            env_kwargs=env_kwargs,
        )
        return _write_dataset(ds, args)


def _write_dataset(ds, args: argparse.Namespace) -> int:
    """Save a collected dataset as ``--format`` says (npz file or Minari dataset) and print its summary.

    If the write fails (disk full, the folder became read-only, the file appeared meanwhile), the data is
    kept in a fallback .npz in the system temp folder and the error names it: the work is never lost.
    """
    from pico_gym import datasets
    from pico_gym.files import OutputError, fallback_path

    print(datasets.summarize(ds))
    try:
        if args.format == "minari":
            from pico_gym.datasets.minari_export import export_minari

            export_minari(ds, args.out, root=args.minari_root, overwrite=args.overwrite)
            print(f"saved Minari dataset {args.out!r} (open it with minari.load_dataset)")
        else:
            datasets.save(ds, args.out, overwrite=args.overwrite)
            print(f"saved {args.out}")
        return 0
    except FileExistsError:  # checked absent under the lock before the work: someone else wrote it since
        failure = (
            f"could not write {args.out}: it appeared during the work (another writer?) and --overwrite was not given"
        )
    except (OSError, ValueError, RuntimeError) as exc:
        failure = f"could not write {args.out} ({type(exc).__name__}: {exc})"
    keep = fallback_path(
        Path(args.out).with_suffix(".npz") if args.format == "npz" else Path(args.out.replace("/", "_") + ".npz")
    )
    try:
        datasets.save(ds, keep)
    except OSError as exc:
        raise OutputError(
            f"{failure}; keeping the data in {keep} failed too ({exc}): the {len(ds)} episodes are lost"
        ) from None
    move = (
        f"move it into place with: mv {keep} {args.out}"
        if args.format == "npz"
        else "export it with pico_gym.datasets.minari_export.export_minari"
    )
    raise OutputError(f"{failure}; the {len(ds)} episodes are kept in {keep} ({move})")


def _cores(n: int | None) -> int:
    """``--jobs`` / ``--workers``: the number given, or by default one per CPU core
    ([`pico_gym.datasets.available_cores`][pico_gym.datasets.collect.available_cores])."""
    from pico_gym.datasets import available_cores

    return available_cores() if n is None else n


def _one_thread() -> None:
    """Step-by-step policy inference on tiny networks: one torch thread is fastest (with 2 threads on 2 busy
    cores, ``predict`` measured 3.5 ms per step against 0.42 ms with one)."""
    import torch

    torch.set_num_threads(1)


def _add_output_options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--out", required=True, help="output dataset file (.npz), or the Minari dataset id with --format minari"
    )
    c.add_argument(
        "--format",
        choices=("npz", "minari"),
        default="npz",
        help="npz: pico_gym's file (docs/dataset.md); minari: a Minari dataset (extra pico_gym[minari])",
    )
    c.add_argument(
        "--minari-root",
        default=None,
        help="Minari's datasets folder: where --format minari writes, and where a minari:<id> dataset is read "
        "(default $MINARI_DATASETS_PATH or ~/.minari/datasets)",
    )
    c.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --out (otherwise an existing file or Minari id is an error, before the work)",
    )


def cmd_dataset_info(args: argparse.Namespace) -> int:
    from pico_gym import datasets

    print(datasets.summarize(datasets.load_any(args.file, args.minari_root)))
    return 0


# ---------------------------------------------------------------- training commands


def _spec(args: argparse.Namespace):
    """The registered method a training command runs: ``fit --method NAME``, or the method owning the command (``pretrain``)."""

    if args.command == "fit":
        return get_method(args.method)
    return next(m for m in METHODS.values() if m.command == args.command)


def _summary_row(seed: int, s: dict[str, Any]) -> dict[str, float]:
    t = s.get("test", {})
    row = {"seed": seed}
    for k in ("label_accuracy", "hungarian_accuracy", "action_mse"):
        if k in t:
            row[k] = t[k]
    if "boundary_f1" in t:
        row["boundary_f1"] = t["boundary_f1"]["f1"]
    for name, v in t.get("primitive_mse", {}).items():
        row[f"mse[{name}]"] = v
    row["epochs"] = s.get("epochs_run", 0)
    return row


def format_seed_table(rows: list[dict[str, float]]) -> str:
    """Per-seed rows plus a mean +- std line (what `fit --seeds` prints)."""
    if not rows:
        return ""
    keys = [k for k in rows[0] if k != "seed"]
    head = "seed  " + "  ".join(f"{k:>14s}" for k in keys)
    lines = [head]
    for r in rows:
        lines.append(f"{r['seed']:<4d}  " + "  ".join(f"{r.get(k, float('nan')):14.5g}" for k in keys))
    mean = "  ".join(
        f"{np.mean([r.get(k, np.nan) for r in rows]):7.4g}+-{np.std([r.get(k, np.nan) for r in rows]):<6.2g}"
        for k in keys
    )
    lines.append("mean  " + mean)
    return "\n".join(lines)


def _preset_overrides(spec, name: str | None) -> dict[str, Any]:
    """The settings ``--preset NAME`` gives this command: the preset's pretrain settings for ``pretrain``, its fit settings for ``fit``."""
    if name is None:
        return {}
    preset = get_preset(name)
    if spec.command == "pretrain":
        return dict(preset.pretrain)
    if spec.name != preset.method:
        raise ValueError(f"--preset {name} is for --method {preset.method}, not {spec.name}")
    return dict(preset.fit)


def _layered(cls: type, spec, args: argparse.Namespace, data: str, **given: Any):
    """``(config, dataset)`` of a training command from its three layers: the defaults (the dataset's env's, under
    the dataclass's), ``--preset`` or ``--config``, the options given (and ``given``). The dataset is loaded in
    between: its env picks the defaults, and where it is (``--minari-root``) may come from the upper layers."""
    from pico_gym import datasets
    from trainers.core.options import flat_value, given_options, layered_config, read_config_file

    settings = (
        _preset_overrides(spec, args.preset)
        if args.preset
        else read_config_file(cls, args.config)
        if args.config
        else {}
    )
    options = {**given_options(cls, args), "data": data, **given}
    fixed = dict(spec.fixed)
    early = layered_config(cls, {}, settings, options, fixed)  # a bad value fails here, before the data is read
    dataset = datasets.load_any(data, flat_value(early, "minari_root"))
    defaults = {k: v for k, v in spec.defaults_for(dataset.env_id).items() if k not in fixed}
    return layered_config(cls, defaults, settings, options, fixed), dataset


def cmd_train(args: argparse.Namespace) -> int:
    from trainers.core.evaluation import format_report

    spec = _spec(args)
    fit = spec.fit_function
    base, dataset = _layered(spec.config_class, spec, args, args.data)
    seeds = getattr(args, "seeds", None)
    configs = []  # every seed's config is checked before the first one trains
    for seed in seeds if seeds else [base.seed]:
        cfg = dataclasses.replace(base, seed=seed)
        if seeds and base.name:
            cfg = dataclasses.replace(cfg, name=f"{base.name}__s{seed}")
        if getattr(cfg, "library", None) and "{seed}" in cfg.library:
            cfg = dataclasses.replace(cfg, library=cfg.library.format(seed=seed))
        configs.append(cfg)
    rows = []
    for cfg in configs:
        seed = cfg.seed
        trained, summary = fit(cfg, dataset)
        if summary.get("already_finished"):
            print(
                f"run: {summary['run']} had already finished ({summary['already_finished']}, best {summary['monitor']} "
                f"{summary['best_val']:.5g}): nothing was trained or written; its saved results follow (raise --epochs to train on)"
            )
        else:
            print(
                f"run: {summary['run']}  ({summary['epochs_run']} epochs, best {summary['monitor']} {summary['best_val']:.5g}, "
                f"{summary['train_steps_per_s']:.0f} train steps/s)"
            )
        if spec.command == "pretrain":
            print("test MSE of each primitive on its own steps: " + json.dumps(summary["test"]["primitive_mse"]))
            if summary.get("library"):
                print(f"library: {summary['library']}")
        elif summary["test"]:
            print(format_report(summary["test"]))
        rows.append(_summary_row(seed, summary))
    if len(rows) > 1:
        print(format_seed_table(rows))
    return 0


def _load_trained(args: argparse.Namespace):
    """The checkpoint of ``args.checkpoint``; a run folder without best.pt falls back to last.pt, and says so."""
    from trainers.core.checkpoint import TrainedModel, checkpoint_file

    path = checkpoint_file(args.checkpoint)
    if Path(args.checkpoint).is_dir() and path.name == "last.pt":
        print(
            f"pico-train {args.command}: note: {args.checkpoint} has no best.pt; using last.pt "
            "(the last epoch's weights, not the best validation epoch's)",
            file=sys.stderr,
        )
    tm = TrainedModel.load(path)
    tm.source = str(args.checkpoint)
    return tm


def _require_policy(tm, args: argparse.Namespace) -> None:
    """A command that runs a policy in its env refuses a checkpoint that cannot act (a library, CTC, a bidirectional
    model) or whose env is not a pico_gym env (the synthetic dataset's)."""
    from trainers.core.policy import not_a_policy

    if not acts(tm.model):
        raise ValueError(f"{args.checkpoint}: {args.command} needs a policy; {not_a_policy(tm)}")
    if not pico_gym.is_pico_env(tm.env_id):
        raise ValueError(
            f"{args.checkpoint} was trained on {tm.env_id!r}, not a pico_gym env: {args.command} runs the policy in its env; "
            f"pico_gym envs are {pico_gym.env_ids()} and any registered env built on pico_gym.envs.PicoMujocoGoalEnv"
        )


def _minari_root(tm, args: argparse.Namespace) -> str | None:
    """Where a ``minari:<id>`` dataset of a command on a checkpoint is read: ``--minari-root``, else the training run's."""
    return args.minari_root if args.minari_root is not None else tm.config.get("minari_root")


def _check_json_output(args: argparse.Namespace) -> None:
    if getattr(args, "json", None):
        from pico_gym.files import check_output_path

        check_output_path(args.json, overwrite=True, what="JSON", option="--json")


def _write_json(path: str, data: Any) -> None:
    from pico_gym.files import atomic_write_json

    atomic_write_json(path, data)


def _scoring_options(args: argparse.Namespace) -> dict[str, Any]:
    """eval's and segment's options for [`trainers.core.offline`][trainers.core.offline] (which holds their rules)."""
    return {
        "data": args.data,
        "split": args.split,
        "split_seed": args.split_seed,
        "switch_cost": args.switch_cost,
        "minari_root": args.minari_root,
    }


def _load_scored(args: argparse.Namespace):
    """The checkpoint of eval / segment on ``--device``, its options checked before it is loaded."""
    from trainers.core.devices import resolve_device
    from trainers.core.offline import switch_cost_value

    _at_least(args, 0, "split_seed", "tolerance")
    switch_cost_value(args.switch_cost)
    device = resolve_device(args.device)
    tm = _load_trained(args)
    tm.model.to(device)
    return tm


def _auto_cost_note(args: argparse.Namespace, cost: float | None) -> None:
    if args.switch_cost == "auto" and cost is not None:
        print(f"switch cost chosen again on {args.checkpoint}'s validation demos: {cost:g} nats")


def cmd_eval(args: argparse.Namespace) -> int:
    from trainers.core.evaluation import format_report
    from trainers.core.offline import evaluate_checkpoint

    _check_json_output(args)
    tm = _load_scored(args)
    m, demos = evaluate_checkpoint(tm, tolerance=args.tolerance, **_scoring_options(args))
    _auto_cost_note(args, m.get("decoded", {}).get("switch_cost"))
    print(
        f"checkpoint: {args.checkpoint} ({tm.method}, {'causal' if tm.model.causal else 'offline'}), "
        f"data: {demos.path} [{args.split}]"
    )
    print(format_report(m))
    if args.json:
        _write_json(args.json, m)
    return 0


def cmd_segment(args: argparse.Namespace) -> int:
    from pico_gym.files import atomic_write_json, check_output_path
    from trainers.core.offline import segment_checkpoint

    check_output_path(args.out, (".json",), overwrite=True, what="segments file", option="--out")
    tm = _load_scored(args)
    doc = segment_checkpoint(tm, **_scoring_options(args))
    _auto_cost_note(args, doc["switch_cost"])
    atomic_write_json(args.out, doc)
    episodes = doc["episodes"]
    n_seg = sum(len(e["segments"]) for e in episodes)
    raw = sum(e["raw_switches"] for e in episodes)
    print(
        f"{len(episodes)} demos of {doc['data']} [{args.split}]: {n_seg} segments "
        f"({n_seg - len(episodes)} switches; the raw labels switch {raw} times), "
        f"switch cost {doc['switch_cost']:g} nats -> {args.out}"
    )
    return 0


def _check_video_output(path: str) -> None:
    """``--video`` is checked before any episode: extension, writable folder, imageio (and ffmpeg for .mp4)."""
    import importlib.util

    from pico_gym.files import check_output_path

    check_output_path(path, (".mp4", ".gif"), overwrite=True, what="video", option="--video")
    if importlib.util.find_spec("imageio") is None:
        raise RuntimeError("--video needs imageio: pip install 'pico_gym[video]' (imageio and imageio-ffmpeg)")
    if Path(path).suffix.lower() == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise RuntimeError("--video .mp4 needs imageio-ffmpeg: pip install imageio-ffmpeg, or give a .gif path")


def _video_size(text: str | None) -> tuple[int, int] | None:
    """``--video-size WxH`` -> ``(W, H)`` (16 to 2048 pixels each)."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--video-size must be WIDTHxHEIGHT in pixels, e.g. 320x240, got {text!r}") from None
    if not (16 <= w <= 2048 and 16 <= h <= 2048):
        raise ValueError(f"--video-size must be 16 to 2048 pixels each way, got {text!r}")
    return w, h


def cmd_rollout(args: argparse.Namespace) -> int:
    from trainers.core.closed_loop import RolloutInterrupted, evaluate_closed_loop
    from trainers.core.policy import TrainedPolicy
    from trainers.core.video import record_video

    _at_least(args, 1, "episodes", "n_envs", "video_steps", "video_every")
    _at_least(args, 0, "seed")
    size = _video_size(args.video_size)
    if args.video:
        _check_video_output(args.video)
    _check_json_output(args)
    _one_thread()
    tm = _load_trained(args)
    _require_policy(tm, args)
    env_kwargs = _disturbance_kwargs(tm.env_id, args.disturbance)
    policy = TrainedPolicy(tm, mode=args.mode, device=args.device)
    try:
        r = evaluate_closed_loop(
            policy,
            episodes=args.episodes,
            n_envs=args.n_envs,
            seed=args.seed,
            stop_on_success=args.stop_on_success,
            env_kwargs=env_kwargs,
        )
    except RolloutInterrupted as stop:  # Ctrl-C: what finished is reported (and written with --json), then exit 130
        _rollout_report(policy, tm, env_kwargs, {**stop.partial, "interrupted": True}, args)
        print(
            f"pico-train rollout: interrupted after {stop.partial['episodes']} of {args.episodes} episodes; the figures above are "
            "those of the finished episodes" + (f" (written to {args.json})" if args.json else ""),
            file=sys.stderr,
        )
        return 130
    _rollout_report(policy, tm, env_kwargs, r, args)
    if args.video:
        path = record_video(
            policy, args.video, seed=args.seed, max_steps=args.video_steps, every=args.video_every, size=size
        )
        print(f"video: {path}")
    return 0


def _rollout_report(policy, tm, env_kwargs: dict, r: dict[str, Any], args: argparse.Namespace) -> None:
    """Print a rollout's figures (and write them with ``--json``)."""
    setting = {**(tm.env_kwargs or {}), **env_kwargs}
    print(
        f"{policy.trained.env_id}: {r['episodes']} episodes ({policy.mode}" + (f", {setting}" if setting else "") + ")"
    )
    print(f"mean return:    {r['mean_return']:.3f} +- {r['std_return']:.3f}")
    print(f"success rate:   {r['success_rate']:.1%}")
    print(f"episode length: {r['mean_length']:.1f}")
    print("outcomes:       " + ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()))
    if args.json:
        _write_json(args.json, r)


def cmd_dart(args: argparse.Namespace) -> int:
    from pico_gym import datasets
    from trainers.core.offline import training_dataset
    from trainers.rounds.dart import estimate_covariance

    _at_least(args, 1, "episodes", "workers")
    _at_least(args, 0, "seed")
    tm = _load_trained(args)
    _require_policy(tm, args)
    data_path, dataset = training_dataset(tm, args.data, args.minari_root)
    hold = (
        tuple(args.hold_steps)
        if args.hold_steps
        else tuple(dataset.metadata.get("collection", {}).get("noise", {}).get("hold_steps", (1, 1)))
    )
    with _dataset_output(args, dataset.env_id):
        cov = estimate_covariance(tm, dataset, split=args.split, isotropic=args.isotropic)
        print(
            f"DART covariance from {args.checkpoint} on {data_path} [{args.split}]: trace {np.trace(cov):.5g}, "
            f"per-dim std {np.sqrt(np.diag(cov)).round(4).tolist()}"
        )
        noise = datasets.DartNoise(hold_steps=hold, covariance=tuple(tuple(float(v) for v in row) for row in cov))
        ds = datasets.collect(
            dataset.env_id,
            episodes=args.episodes,
            seed=args.seed,
            noise=noise,
            workers=_cores(args.workers),
            env_kwargs=dataset.metadata.get("env_kwargs"),
            progress=True,
        )
        return _write_dataset(ds, args)


def cmd_dagger(args: argparse.Namespace) -> int:
    from pico_gym.datasets.sources import source_bytes
    from trainers.core.offline import training_dataset
    from trainers.rounds.dagger import aggregate, check_takeover, collect_dagger

    if args.format != "npz":
        raise ValueError(
            "an aggregated DAgger dataset is saved as npz only (its train-only episodes have no Minari equivalent)"
        )
    _at_least(args, 1, "episodes")
    _at_least(args, 0, "seed")
    check_takeover(args.beta, args.takeover_steps, args.takeover_threshold)
    _one_thread()
    tm = _load_trained(args)
    _require_policy(tm, args)
    data_path, dataset = training_dataset(tm, args.data, args.minari_root)
    with _dataset_output(
        args, dataset.env_id, extra_bytes=source_bytes(data_path, _minari_root(tm, args))
    ):  # the aggregate holds the base dataset too
        episodes, info = collect_dagger(
            tm,
            args.episodes,
            seed=args.seed,
            mode=args.mode,
            beta=args.beta,
            takeover_steps=args.takeover_steps,
            takeover_threshold=args.takeover_threshold,
        )
        print(
            f"DAgger with {args.checkpoint}: the learner succeeded alone in {info['learner_successes']} of {args.episodes} "
            f"episodes, the expert took over in {info['takeovers']}; {info['steps']} labeled steps"
        )
        ds = aggregate(dataset, episodes, dict(info, checkpoint=str(args.checkpoint), data=str(data_path)))
        return _write_dataset(ds, args)


def _discover_config(args: argparse.Namespace, data: str, library: str | None):
    """``(DiscoverConfig, dataset)`` of ``discover`` / ``library add``: the same three layers as ``fit --method pico``."""
    from trainers.rounds.discovery import DiscoverConfig, base_method

    return _layered(DiscoverConfig, base_method(), args, data, **({} if library is None else {"library": library}))


def cmd_discover(args: argparse.Namespace) -> int:
    from trainers.rounds.discovery import discover, format_discovery

    cfg, dataset = _discover_config(args, args.data, getattr(args, "library", None))
    r = discover(cfg, dataset)
    print(format_discovery(r))
    print(f"figures: {r['run']}/discovery.json")
    return 0


def cmd_library(args: argparse.Namespace) -> int:
    from pico_gym.files import OutputLock
    from trainers.methods.library import (
        library_record,
        load_library,
        next_library_path,
        remove_primitives,
        rename_primitive,
        save_library,
    )
    from trainers.rounds.discovery import discover, format_discovery, library_lines

    lib = load_library(args.lib)
    if args.library_command == "show":
        print("\n".join(library_lines(lib, args.lib)))
        return 0
    out = Path(args.out) if args.out else next_library_path(args.lib, library_record(lib, args.lib)["version"] + 1)
    with OutputLock(
        out, advice="wait for it to finish (another change of this library writes that version), or give another --out"
    ):
        if out.exists():  # checked before any work, under the lock: a version is written once
            raise OSError(f"{str(out)!r} exists: a library version is never overwritten; give another --out")
        if args.library_command == "rename":
            new = rename_primitive(lib, args.old, args.new, args.lib)
        elif args.library_command == "remove":
            new = remove_primitives(lib, args.names, args.lib)
        else:  # add
            cfg, dataset = _discover_config(args, args.data, args.lib)
            r = discover(cfg, dataset)
            print(format_discovery(r))
            if not r["library"]:
                print(f"nothing added: {args.data} needs no primitive beyond {args.lib}; no new version written")
                return 0
            new = load_library(r["library"])
        save_library(new, out)
    print("\n".join(library_lines(new, out)))
    return 0


def cmd_dagger_rounds(args: argparse.Namespace) -> int:
    from trainers.rounds.dagger import DaggerRounds, dagger_rounds, format_rounds

    settings = DaggerRounds(
        **{f.name: getattr(args, f.name) for f in dataclasses.fields(DaggerRounds) if hasattr(args, f.name)}
    )
    _one_thread()
    r = dagger_rounds(args.checkpoint, args.out, settings)
    print(format_rounds(r))
    print(f"rounds: {Path(args.out) / 'rounds.json'}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from trainers.demo import run_demo

    r = run_demo(
        episodes=args.episodes,
        epochs=args.epochs,
        rollouts=args.rollouts,
        jobs=_cores(args.jobs),
        out=args.out,
        seed=args.seed,
        progress=not args.no_progress,
    )
    return 1 if r["failed"] else 0


# ---------------------------------------------------------------- parser


def _method_in(argv: Sequence[str] | None) -> str:
    """The ``--method`` named in ``argv`` (default ``pico``): the fit parser's options depend on it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(argv):
        if a == "--method" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--method="):
            return a.split("=", 1)[1]
    return "pico"


def _settings_options(c: argparse.ArgumentParser, presets: list[str]) -> None:
    """``--preset`` or ``--config``: the middle layer of a config (one of them), between the defaults and the options."""
    g = c.add_mutually_exclusive_group()
    g.add_argument(
        "--preset",
        choices=presets,
        default=None,
        metavar="NAME",
        help=f"named settings behind a docs/results.md number: {', '.join(presets)} (trainers/experiments/presets.py)",
    )
    g.add_argument(
        "--config",
        default=None,
        metavar="FILE.json",
        help="JSON file of settings (keys: the option names with underscores)",
    )


def _add_training_parser(sub, name: str, spec, helptext: str, method_choices: list[str] | None = None) -> None:
    """One training command: the dataset, --config, --seeds and one option per field of the method's config."""
    from trainers.core.options import add_dataclass_arguments

    cls = spec.config_class
    desc = (cls.__doc__ or "").strip()
    per_env = {env: spec.defaults_for(env) for env in pico_gym.env_ids()}
    if any(per_env.values()):
        desc += (
            "\n\nSettings come in three layers, each overriding the one before: the defaults (the env's, from its task spec, "
            "over the method's), then --preset or --config, then the options given here. Per-env defaults: "
            + "; ".join(
                f"{env}: " + (" ".join(f"{k}={v}" for k, v in d.items()) or "none") for env, d in per_env.items()
            )
            + ". Pass 'none' to unset an optional value."
        )
    c = sub.add_parser(name, help=helptext, description=desc, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument(
        "data",
        help="dataset file (.npz) written by `pico-train collect`, or minari:<dataset id> (a Minari dataset, see --minari-root)",
    )
    if method_choices is not None:
        c.add_argument(
            "--method",
            choices=method_choices,
            default="pico",
            help="training method (options below are this method's; see `--method NAME --help`)",
        )
    _settings_options(c, sorted(PRESETS))
    if spec.command is None:
        c.add_argument(
            "--seeds",
            type=int,
            nargs="+",
            default=None,
            help="train one run per seed and print a mean/std table; '{seed}' in --library is replaced",
        )
    add_dataclass_arguments(c, cls, skip=("data", *dict(spec.fixed)))
    c.set_defaults(func=cmd_train)


_FMT = argparse.ArgumentDefaultsHelpFormatter


def _collect_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("env_id", help="a pico_gym env id, e.g. pico_gym/HuskyUR5ReachGraspLift-v0")
    c.add_argument("--episodes", type=int, default=None, help="successful demos to keep (default: the env's)")
    _add_output_options(c)
    c.add_argument("--seed", type=int, default=0, help="collection seed (episode seeds and the train/test split)")
    c.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: the CPU cores; does not change the data)"
    )
    c.add_argument(
        "--noise-levels",
        type=float,
        nargs="+",
        default=None,
        help="per-episode DART noise std levels, fraction of the action range (default: the env's)",
    )
    c.add_argument(
        "--hold-steps",
        type=int,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="hold each noise sample for LO..HI steps (default: the env's)",
    )
    c.add_argument("--keep-failures", action="store_true", help="keep unsuccessful demos too")
    c.add_argument(
        "--disturbance",
        default=None,
        help="demos under one of the env's disturbances (env option `disturbance`; default: none)",
    )
    c.add_argument(
        "--disturbance-probability", type=float, default=1.0, help="with --disturbance: the share of episodes disturbed"
    )
    c.set_defaults(func=cmd_collect)


def _dataset_info_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("file", help="dataset file (.npz), or minari:<dataset id>")
    c.add_argument(
        "--minari-root",
        default=None,
        help="Minari's datasets folder for a minari:<id> dataset (default $MINARI_DATASETS_PATH or ~/.minari/datasets)",
    )
    c.set_defaults(func=cmd_dataset_info)


def _discovery_options(c: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    from trainers.core.options import add_dataclass_arguments
    from trainers.rounds.discovery import DiscoverConfig

    _settings_options(c, sorted(n for n, v in PRESETS.items() if v.method == "pico"))
    add_dataclass_arguments(c, DiscoverConfig, skip=("data", "new_primitives", *skip))


def _discover_parser(c: argparse.ArgumentParser) -> None:
    from trainers.rounds import discovery

    c.description, c.formatter_class = discovery.__doc__, argparse.RawDescriptionHelpFormatter
    c.add_argument("data", help="dataset: a .npz file, or minari:<dataset id> (see --minari-root)")
    _discovery_options(c)
    c.set_defaults(func=cmd_discover)


def _library_parser(c: argparse.ArgumentParser) -> None:
    c.description = "Every change writes the library's next version (lib.pt -> lib.v2.pt -> lib.v3.pt, or --out); no version is ever overwritten."
    lsub = c.add_subparsers(dest="library_command", required=True, metavar="ACTION")
    out_help = "the new version's file (default: next to LIB, lib.v<N+1>.pt)"
    lc = lsub.add_parser("show", help="the version and each primitive's provenance")
    lc.add_argument("lib", help="library file (library.pt, lib.vN.pt) or pretrain run folder")
    lc = lsub.add_parser(
        "add",
        help="run discovery on new demos; write the next version with the primitives they need (none: nothing written)",
        formatter_class=_FMT,
    )
    lc.add_argument("lib", help="library file or pretrain run folder")
    lc.add_argument("data", help="dataset with the new demos: a .npz file, or minari:<dataset id>")
    lc.add_argument("--out", default=None, help=out_help)
    _discovery_options(lc, skip=("library",))
    lc = lsub.add_parser("rename", help="write the next version with a primitive renamed", formatter_class=_FMT)
    lc.add_argument("lib")
    lc.add_argument("old", help="current name")
    lc.add_argument("new", help="new name")
    lc.add_argument("--out", default=None, help=out_help)
    lc = lsub.add_parser("remove", help="write the next version without some primitives", formatter_class=_FMT)
    lc.add_argument("lib")
    lc.add_argument("names", nargs="+", help="primitives to remove")
    lc.add_argument("--out", default=None, help=out_help)
    c.set_defaults(func=cmd_library)


def _eval_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("checkpoint", help="checkpoint file or run folder (uses best.pt)")
    c.add_argument(
        "--data", default=None, help="dataset file or minari:<id> (default: the one the model was trained on)"
    )
    c.add_argument(
        "--minari-root",
        default=None,
        help="Minari's datasets folder for a minari:<id> dataset (default: the training run's, else $MINARI_DATASETS_PATH or ~/.minari/datasets)",
    )
    c.add_argument("--split", default="test", help="dataset split to evaluate")
    c.add_argument(
        "--split-seed",
        type=int,
        default=None,
        help="with --data: re-split with this seed (default: the run's own split when the file is its training data, else the file's stored split)",
    )
    from trainers.core.metrics import BOUNDARY_TOLERANCE

    c.add_argument("--tolerance", type=int, default=BOUNDARY_TOLERANCE, help="boundary F1 tolerance in steps (>= 0)")
    _decoding_options(c)
    c.add_argument("--json", default=None, help="also write the metrics to this JSON file")
    c.set_defaults(func=cmd_eval)


def _decoding_options(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--switch-cost",
        default=None,
        help="the decoder's cost per switch, nats, or auto: chosen again on the run's validation demos "
        "(default: the one chosen at fit time)",
    )
    c.add_argument(
        "--device",
        default="auto",
        help="where the model runs over the demos: auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N",
    )


def _segment_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("checkpoint", help="checkpoint file or run folder (uses best.pt)")
    c.add_argument("--out", required=True, help="the segments file to write (.json)")
    c.add_argument(
        "--data", default=None, help="dataset file or minari:<id> (default: the one the model was trained on)"
    )
    c.add_argument(
        "--minari-root",
        default=None,
        help="Minari's datasets folder for a minari:<id> dataset (default: the training run's)",
    )
    c.add_argument("--split", default="all", help="the demos to segment: a dataset split, or all")
    c.add_argument(
        "--split-seed",
        type=int,
        default=None,
        help="with --data: re-split with this seed (default: the run's own split when the file is its training data, else the file's stored split)",
    )
    _decoding_options(c)
    c.set_defaults(func=cmd_segment)


def _rollout_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("checkpoint", help="checkpoint file or run folder (uses best.pt)")
    c.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    c.add_argument(
        "--device", default="cpu", help="where the policy runs: cpu (fastest for a few envs), auto, cuda or cuda:N"
    )
    c.add_argument(
        "--n-envs",
        type=int,
        default=20,
        help="envs stepped together (at most --episodes), one batched policy forward per step; "
        "the episodes do not depend on it",
    )
    c.add_argument(
        "--mode",
        default=None,
        help="the policy mode, e.g. PICO's blend or argmax (default: the env's, its task spec's policy_mode)",
    )
    c.add_argument("--seed", type=int, default=0, help="seed of the env resets")
    c.add_argument(
        "--stop-on-success",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="end an episode at its first success (as the demos were recorded)",
    )
    c.add_argument(
        "--video",
        default=None,
        help="also render one episode to this file (.mp4/.gif; the video extra), with the primitives drawn beside it",
    )
    c.add_argument("--video-steps", type=int, default=1000, help="at most this many steps in the video")
    c.add_argument("--video-every", type=int, default=1, help="keep one control step in this many (smaller GIFs)")
    c.add_argument(
        "--video-size",
        default=None,
        help="the robot's image in the video, WIDTHxHEIGHT pixels (default: the env's, 480x360)",
    )
    c.add_argument("--json", default=None, help="also write the results to this JSON file")
    c.add_argument(
        "--disturbance",
        default=None,
        help="one of the env's disturbances, or `none` for the undisturbed env (default: the env settings of the model's demos)",
    )
    c.set_defaults(func=cmd_rollout)


def _dart_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("checkpoint", help="a trained policy checkpoint (`fit`, a method that acts)")
    c.add_argument(
        "--data", default=None, help="dataset whose held-out demos measure the error (default: the training dataset)"
    )
    c.add_argument("--split", default="test", help="held-out split used to estimate the covariance")
    c.add_argument("--episodes", type=int, required=True, help="demos to collect")
    _add_output_options(c)
    c.add_argument("--seed", type=int, default=1, help="collection seed (use a new one per DART round)")
    c.add_argument(
        "--workers",
        type=int,
        default=None,
        help="collection worker processes (default: the CPU cores; does not change the data)",
    )
    c.add_argument("--isotropic", action="store_true", help="use tr(Sigma)/d * I instead of the full covariance")
    c.add_argument(
        "--hold-steps",
        type=int,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="noise hold steps (default: the dataset's)",
    )
    c.set_defaults(func=cmd_dart)


def _dagger_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("checkpoint", help="a trained causal policy checkpoint (`fit`, a method that acts)")
    c.add_argument(
        "--data", default=None, help="dataset to aggregate into (default: the checkpoint's training dataset)"
    )
    c.add_argument("--episodes", type=int, required=True, help="on-policy episodes to collect")
    _add_output_options(c)
    c.add_argument("--seed", type=int, default=1, help="seed of the env resets (use a new one per round)")
    c.add_argument("--mode", default=None, help="policy mode (default: the model's for the env, as in rollout)")
    c.add_argument(
        "--beta", type=float, default=0.0, help="per-step probability that the expert's action is executed instead"
    )
    c.add_argument(
        "--takeover-steps",
        type=int,
        default=25,
        help="the expert takes over after this many steps in a row far from its action",
    )
    c.add_argument(
        "--takeover-threshold",
        type=float,
        default=0.5,
        help="'far': max |learner - expert| over action dims above this",
    )
    c.set_defaults(func=cmd_dagger)


def _dagger_rounds_parser(c: argparse.ArgumentParser) -> None:
    from trainers.core.options import add_dataclass_arguments
    from trainers.rounds.dagger import DaggerRounds

    c.description = (
        (DaggerRounds.__doc__ or "")
        + " Round 0 is the checkpoint itself; every round is evaluated on the same env seeds "
        "(10000 + the run's seed), never used for a demo or a DAgger episode. The report lists each round's success, "
        "failures, and the expert labels used so far."
    )
    c.add_argument("checkpoint", help="a trained causal policy (`fit` run of pico, bc or taco)")
    c.add_argument("--out", required=True, help="new folder for the rounds' datasets, runs and rounds.json")
    add_dataclass_arguments(c, DaggerRounds)
    c.set_defaults(func=cmd_dagger_rounds)


def _demo_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="Husky demos to collect (default: the demo profile's, trainers/experiments/catalog/)",
    )
    c.add_argument(
        "--epochs", type=int, default=None, help="epochs of every training run (default: the demo profile's)"
    )
    c.add_argument(
        "--rollouts", type=int, default=None, help="closed-loop episodes of PICO and TACO (default: the demo profile's)"
    )
    c.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="runs at once, one core each (also the collection workers; default: the CPU cores)",
    )
    c.add_argument("--out", default=None, help="folder for the dataset, runs and report (default runs/demo)")
    c.add_argument("--seed", type=int, default=0, help="seed (and train/test split)")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    c.set_defaults(func=cmd_demo)


def _plot_parser(c: argparse.ArgumentParser) -> None:
    c.add_argument("runs", nargs="+", help="run folders (each with its metrics.jsonl)")
    c.add_argument("--out", required=True, help="the figure (.png)")
    c.add_argument(
        "--metrics",
        nargs="+",
        default=None,
        help="the curves to draw (default: train_loss and every val_* figure; the timings *_s not)",
    )
    c.set_defaults(func=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from pico_gym.files import check_output_path
    from trainers.experiments.figures import learning_curves

    out = check_output_path(args.out, (".png",), overwrite=True, what="figure", option="--out")
    runs = {}
    for folder in args.runs:
        metrics = Path(folder) / "metrics.jsonl"
        if not metrics.is_file():
            raise FileNotFoundError(f"{folder}: no metrics.jsonl (a run folder of pico-train fit or pretrain)")
        runs[Path(folder).name] = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    known = {k for recs in runs.values() for r in recs for k in r}
    unknown = sorted(set(args.metrics or ()) - known)
    if unknown:
        raise ValueError(f"--metrics: {unknown} are in no run's metrics.jsonl; they hold {sorted(known)}")
    if learning_curves(runs, out, args.metrics) is None:
        raise ValueError(f"the runs {args.runs} have no epochs recorded yet")
    print(f"wrote {out} ({len(runs)} run(s))")
    return 0


def _experiment_parser(c: argparse.ArgumentParser) -> None:
    from trainers.experiments import runner

    c.description, c.formatter_class = runner.__doc__, argparse.RawDescriptionHelpFormatter
    runner.add_arguments(c)
    c.set_defaults(func=runner.cmd_experiment)


#: every command: name -> (its one-line help, the function that adds its options). Only the command being run
#: has its options built (a training command's come from its method's config, which imports torch), so
#: ``collect`` and ``dataset-info`` run on the core install.
COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None]]] = {
    "collect": ("collect expert demos with DART noise into a .npz dataset", _collect_parser),
    "dataset-info": ("print a dataset summary", _dataset_info_parser),
    "fit": (
        "train a method on the demos: "
        + ", ".join(m.name for m in METHODS.values() if m.command is None)
        + " (--method, default pico)",
        None,
    ),
    **{m.command: (m.help, None) for m in METHODS.values() if m.command is not None},  # pretrain
    "discover": (
        "find how many primitives the demos need beyond a library (none: all of them), and grow it",
        _discover_parser,
    ),
    "library": (
        "a primitive library's versions: show it, add what new demos need, rename or remove primitives",
        _library_parser,
    ),
    "eval": ("test-split metrics of a checkpoint (label accuracy, MSE, confusion, boundary F1)", _eval_parser),
    "segment": (
        "cut demos into primitive segments (the decoded labels) and write them to a JSON file",
        _segment_parser,
    ),
    "rollout": ("closed-loop evaluate_policy on the checkpoint's env", _rollout_parser),
    "dart": ("iterative DART: estimate the noise covariance from a policy's errors, collect again", _dart_parser),
    "dagger": (
        "DAgger: the policy acts, the expert labels its states; aggregate them as training data",
        _dagger_parser,
    ),
    "dagger-rounds": (
        "DAgger rounds (collect, aggregate, retrain, evaluate) until closed-loop success stops rising",
        _dagger_rounds_parser,
    ),
    "demo": (
        "the README's main job: PICO, TACO and CTC side by side on a small Husky dataset, then closed loop",
        _demo_parser,
    ),
    "plot": ("the learning curves of one or more runs (their metrics.jsonl) to a PNG", _plot_parser),
    "experiment": (
        "the paper's tables and figures (and ours beyond it) from one command: results/<name>/",
        _experiment_parser,
    ),
}
_PLAIN_FORMAT = ("discover", "library", "dagger-rounds", "experiment")  # their descriptions are paragraphs


def _command_in(argv: Sequence[str] | None) -> str | None:
    """The command named in ``argv`` (its first word that is not an option), if any."""
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    return words[0] if words and words[0] in COMMANDS else None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``pico-train`` parser. Only the command in ``argv`` gets its options (``fit``'s are those of the
    ``--method`` in ``argv``, default pico); the others are listed with their help."""
    p = argparse.ArgumentParser(
        prog="pico-train",
        description=__doc__.split("\n\n")[0],
        epilog="Run `pico-train COMMAND --help` for the options of a command.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _command_in(argv)
    for name, (helptext, build) in COMMANDS.items():
        if name != chosen:
            sub.add_parser(name, help=helptext)
        elif build is None:
            _training_parser(sub, name, helptext, argv)
        else:
            build(sub.add_parser(name, help=helptext, **({} if name in _PLAIN_FORMAT else {"formatter_class": _FMT})))
    return p


def _training_parser(sub, name: str, helptext: str, argv: Sequence[str] | None) -> None:
    """``fit`` (the ``--method`` in ``argv``) or a method's own command (``pretrain``)."""
    if name == "fit":
        fit_methods = [m.name for m in METHODS.values() if m.command is None]
        chosen = _method_in(argv)
        spec = get_method(chosen) if chosen in fit_methods else METHODS["pico"]  # argparse reports a bad choice
        _add_training_parser(sub, "fit", spec, helptext, fit_methods)
    else:
        _add_training_parser(sub, name, next(m for m in METHODS.values() if m.command == name), helptext)


#: what Ctrl-C leaves behind, per command (collect and the writers keep no partial file: the atomic writes)
INTERRUPTED = {
    "experiment": "; the runs that finished are kept in the store: run the same command again to go on",
    "fit": "; last.pt keeps the last finished epoch: rerun with --name and --resume to go on",
    "pretrain": "; last.pt keeps the last finished epoch: rerun with --name and --resume to go on",
    "collect": "; nothing was written",
    "dart": "; nothing was written",
    "dagger": "; nothing was written",
}


#: the extra that installs each package a command may miss on the core install
_EXTRA_OF = {
    "torch": "train",
    "stable_baselines3": "train",
    "scipy": "train",
    "matplotlib": "experiments",
    "ray": "experiments",
    "imageio": "video",
    "imageio_ffmpeg": "video",
    "minari": "minari",
    "h5py": "minari",
}


def _missing_extra(exc: ModuleNotFoundError) -> str | None:
    """The message for a package of an extra that is not installed (None for any other missing module)."""
    top = (exc.name or "").partition(".")[0]
    if top not in _EXTRA_OF:
        return None
    return f"this command needs {top}, which the core install leaves out: pip install 'pico_gym[{_EXTRA_OF[top]}]'"


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser(argv)
    except ModuleNotFoundError as exc:
        if (msg := _missing_extra(exc)) is None:
            raise
        print(f"pico-train {_command_in(argv)}: error: {msg}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"pico-train {args.command}: interrupted{INTERRUPTED.get(args.command, '')}", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        if (msg := _missing_extra(exc)) is None:
            raise
        print(f"pico-train {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except (OSError, KeyError, ValueError, RuntimeError, FloatingPointError) as exc:
        # DatasetError and ConfigError are ValueErrors; CheckpointError, NoDisplayError and the video errors RuntimeErrors;
        # OutputError (an output that cannot be written), FileNotFoundError and FileExistsError OSErrors
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"pico-train {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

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
from trainers.commands import (
    CollectOptions,
    DaggerOptions,
    DaggerRoundsOptions,
    DartOptions,
    DatasetInfoOptions,
    DemoOptions,
    DiscoverOptions,
    EvalOptions,
    FitOptions,
    LibraryAddOptions,
    LibraryChangeOptions,
    LibraryRemoveOptions,
    LibraryRenameOptions,
    LibraryShowOptions,
    PlotOptions,
    RolloutOptions,
    SegmentOptions,
    TrainingOptions,
)
from trainers.core.model import acts
from trainers.core.registry import METHODS, get_method
from trainers.experiments.presets import get_preset

__all__ = ["main", "build_parser", "run"]


# ---------------------------------------------------------------- collect / dataset-info


@contextlib.contextmanager
def _dataset_output(o, env_id: str, extra_bytes: int = 0):
    """Check ``--out`` before the work (extension, writable folder, ``--overwrite``, free space for ``--episodes``
    demos of ``env_id`` plus ``extra_bytes``) and hold it for this command.

    npz: the file is locked ([`pico_gym.files.OutputLock`][pico_gym.files.OutputLock]: a second command writing it fails at once),
    and an existing file needs ``--overwrite`` (checked again under the lock). Minari: the id, the extra
    and the datasets folder are checked.
    """
    from pico_gym.datasets.format import estimate_dataset_bytes
    from pico_gym.files import OutputLock, check_free_space, check_output_path

    needed = estimate_dataset_bytes(env_id, o.episodes) + int(extra_bytes)
    if o.format == "minari":
        from pico_gym.datasets.minari_export import check_minari_output

        check_minari_output(o.out, o.minari_root, o.overwrite)
        check_free_space(
            o.minari_root or os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets",
            needed,
            "the Minari dataset",
        )
        yield
        return
    path = check_output_path(o.out, (".npz",), overwrite=True, what="dataset")
    check_free_space(path.parent, needed, f"dataset {str(path)!r}")
    with OutputLock(path):
        check_output_path(path, (".npz",), overwrite=o.overwrite, what="dataset")
        yield


def _disturbance_kwargs(env_id: str, name: str | None, probability: float = 1.0) -> dict:
    """The env keyword arguments of ``--disturbance``: none given: ``{}``; ``none``: ``{"disturbance": None}``
    (undisturbed, also for a model trained on disturbed demos); else one of the env's ``disturbances``, in
    ``probability`` of the episodes (1: every one, said explicitly, so a model's demos' lower share is overridden)."""
    from pico_gym.envs.base import disturbance_setting

    offered = pico_gym.env_class(env_id).disturbances  # a clear error listing the pico_gym envs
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


def cmd_collect(o: CollectOptions) -> int:
    from pico_gym import datasets

    env_kwargs = _disturbance_kwargs(o.env_id, o.disturbance, o.disturbance_probability)
    env_kwargs = {
        k: v for k, v in env_kwargs.items() if v is not None and (k, v) != ("disturbance_probability", 1.0)
    }  # the defaults
    d = datasets.defaults_for(o.env_id)
    if o.episodes is None:  # the env's paper default, resolved here so the free-space check before the work counts it
        o = dataclasses.replace(o, episodes=d["episodes"])
    base = d["noise"]
    noise = datasets.DartNoise(
        levels=o.noise_levels if o.noise_levels is not None else base.levels,
        hold_steps=o.hold_steps if o.hold_steps is not None else base.hold_steps,
    )
    with _dataset_output(o, o.env_id):
        ds = datasets.collect(
            o.env_id,
            episodes=o.episodes,
            seed=o.seed,
            noise=noise,
            workers=_cores(o.workers),
            only_success=not o.keep_failures,
            progress=True,
            env_kwargs=env_kwargs,
        )
        return _write_dataset(ds, o)


def _write_dataset(ds, o) -> int:
    """Save a collected dataset as ``--format`` says (npz file or Minari dataset) and print its summary.

    If the write fails (disk full, the folder became read-only, the file appeared meanwhile), the data is
    kept in a fallback .npz in the system temp folder and the error names it: the work is never lost.
    """
    from pico_gym import datasets
    from pico_gym.files import OutputError, fallback_path

    print(datasets.summarize(ds))
    try:
        if o.format == "minari":
            from pico_gym.datasets.minari_export import export_minari

            export_minari(ds, o.out, root=o.minari_root, overwrite=o.overwrite)
            print(f"saved Minari dataset {o.out!r} (open it with minari.load_dataset)")
        else:
            datasets.save(ds, o.out, overwrite=o.overwrite)
            print(f"saved {o.out}")
        return 0
    except FileExistsError:  # checked absent under the lock before the work: someone else wrote it since
        failure = (
            f"could not write {o.out}: it appeared during the work (another writer?) and --overwrite was not given"
        )
    except (OSError, ValueError, RuntimeError) as exc:
        failure = f"could not write {o.out} ({type(exc).__name__}: {exc})"
    keep = fallback_path(
        Path(o.out).with_suffix(".npz") if o.format == "npz" else Path(o.out.replace("/", "_") + ".npz")
    )
    try:
        datasets.save(ds, keep)
    except OSError as exc:
        raise OutputError(
            f"{failure}; keeping the data in {keep} failed too ({exc}): the {len(ds)} episodes are lost"
        ) from None
    move = (
        f"move it into place with: mv {keep} {o.out}"
        if o.format == "npz"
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


def cmd_dataset_info(o: DatasetInfoOptions) -> int:
    from pico_gym import datasets

    print(datasets.summarize(datasets.load_any(o.file, o.minari_root)))
    return 0


# ---------------------------------------------------------------- training commands


def _spec(o: TrainingOptions):
    """The registered method a training command runs: ``fit --method NAME``, or the method owning the command (``pretrain``)."""
    if isinstance(o, FitOptions):
        return get_method(o.method)
    return next(m for m in METHODS.values() if m.command == o.command)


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


def _layered(cls: type, spec, o: TrainingOptions, **given: Any):
    """``(config, dataset)`` of a training command from its three layers: the defaults (the dataset's env's, under
    the dataclass's), ``--preset`` or ``--config``, the options given (and ``given``). The dataset is loaded in
    between: its env picks the defaults, and where it is (``--minari-root``) may come from the upper layers."""
    from pico_gym import datasets
    from trainers.core.options import flat_value, layered_config, read_config_file

    settings = _preset_overrides(spec, o.preset) if o.preset else read_config_file(cls, o.config) if o.config else {}
    options = {**o.given, "data": o.data, **given}
    fixed = dict(spec.fixed)
    early = layered_config(cls, {}, settings, options, fixed)  # a bad value fails here, before the data is read
    dataset = datasets.load_any(o.data, flat_value(early, "minari_root"))
    defaults = {k: v for k, v in spec.defaults_for(dataset.env_id).items() if k not in fixed}
    return layered_config(cls, defaults, settings, options, fixed), dataset


def cmd_train(o: TrainingOptions) -> int:
    from trainers.core.evaluation import format_report

    spec = _spec(o)
    fit = spec.fit_function
    base, dataset = _layered(spec.config_class, spec, o)
    seeds = o.seeds if isinstance(o, FitOptions) else None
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


def _load_trained(o):
    """The checkpoint of ``o.checkpoint``; a run folder without best.pt falls back to last.pt, and says so."""
    from trainers.core.checkpoint import TrainedModel, checkpoint_file

    path = checkpoint_file(o.checkpoint)
    if Path(o.checkpoint).is_dir() and path.name == "last.pt":
        print(
            f"pico-train {o.command}: note: {o.checkpoint} has no best.pt; using last.pt "
            "(the last epoch's weights, not the best validation epoch's)",
            file=sys.stderr,
        )
    tm = TrainedModel.load(path)
    tm.source = str(o.checkpoint)
    return tm


def _require_policy(tm, o) -> None:
    """A command that runs a policy in its env refuses a checkpoint that cannot act (a library, CTC, a bidirectional
    model) or whose env is not a pico_gym env (the synthetic dataset's)."""
    from trainers.core.policy import not_a_policy

    if not acts(tm.model):
        raise ValueError(f"{o.checkpoint}: {o.command} needs a policy; {not_a_policy(tm)}")
    if not pico_gym.is_pico_env(tm.env_id):
        raise ValueError(
            f"{o.checkpoint} was trained on {tm.env_id!r}, not a pico_gym env: {o.command} runs the policy in its env; "
            f"pico_gym envs are {pico_gym.env_ids()} and any registered env built on pico_gym.envs.PicoMujocoGoalEnv"
        )


def _minari_root(tm, o) -> str | None:
    """Where a ``minari:<id>`` dataset of a command on a checkpoint is read: ``--minari-root``, else the training run's."""
    return o.minari_root if o.minari_root is not None else tm.config.get("minari_root")


def _check_json_output(path: str | None) -> None:
    if path:
        from pico_gym.files import check_output_path

        check_output_path(path, overwrite=True, what="JSON", option="--json")


def _write_json(path: str, data: Any) -> None:
    from pico_gym.files import atomic_write_json

    atomic_write_json(path, data)


def _load_scored(o: EvalOptions | SegmentOptions):
    """The checkpoint of eval / segment on ``--device`` (its options were checked when parsed)."""
    from trainers.core.devices import resolve_device

    device = resolve_device(o.device)
    tm = _load_trained(o)
    tm.model.to(device)
    return tm


def _auto_cost_note(o, scoring, cost: float | None) -> None:
    if scoring.switch_cost == "auto" and cost is not None:
        print(f"switch cost chosen again on {o.checkpoint}'s validation demos: {cost:g} nats")


def cmd_eval(o: EvalOptions, scoring) -> int:
    """``scoring``: [`trainers.core.offline.Evaluation`][trainers.core.offline.Evaluation], which holds eval's rules."""
    from trainers.core.evaluation import format_report
    from trainers.core.offline import evaluate_checkpoint

    _check_json_output(o.json)
    tm = _load_scored(o)
    m, demos = evaluate_checkpoint(tm, **dataclasses.asdict(scoring))
    _auto_cost_note(o, scoring, m.get("decoded", {}).get("switch_cost"))
    print(
        f"checkpoint: {o.checkpoint} ({tm.method}, {'causal' if tm.model.causal else 'offline'}), "
        f"data: {demos.path} [{scoring.split}]"
    )
    print(format_report(m))
    if o.json:
        _write_json(o.json, m)
    return 0


def cmd_segment(o: SegmentOptions, scoring) -> int:
    """``scoring``: [`trainers.core.offline.Segmenting`][trainers.core.offline.Segmenting], which holds segment's rules."""
    from pico_gym.files import atomic_write_json, check_output_path
    from trainers.core.offline import segment_checkpoint

    check_output_path(o.out, (".json",), overwrite=True, what="segments file", option="--out")
    tm = _load_scored(o)
    doc = segment_checkpoint(tm, **dataclasses.asdict(scoring))
    _auto_cost_note(o, scoring, doc["switch_cost"])
    atomic_write_json(o.out, doc)
    episodes = doc["episodes"]
    n_seg = sum(len(e["segments"]) for e in episodes)
    raw = sum(e["raw_switches"] for e in episodes)
    print(
        f"{len(episodes)} demos of {doc['data']} [{scoring.split}]: {n_seg} segments "
        f"({n_seg - len(episodes)} switches; the raw labels switch {raw} times), "
        + (f"switch cost {doc['switch_cost']:g} nats" if doc["switch_cost"] is not None else "the model's own segments")
        + f" -> {o.out}"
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


def cmd_rollout(o: RolloutOptions) -> int:
    from trainers.core.closed_loop import RolloutInterrupted, evaluate_closed_loop
    from trainers.core.policy import TrainedPolicy
    from trainers.core.video import record_video

    size = _video_size(o.video_size)
    if o.video:
        _check_video_output(o.video)
    _check_json_output(o.json)
    _one_thread()
    tm = _load_trained(o)
    _require_policy(tm, o)
    env_kwargs = _disturbance_kwargs(tm.env_id, o.disturbance)
    policy = TrainedPolicy(tm, mode=o.mode, device=o.device)
    try:
        r = evaluate_closed_loop(
            policy,
            episodes=o.episodes,
            n_envs=o.n_envs,
            seed=o.seed,
            stop_on_success=o.stop_on_success,
            env_kwargs=env_kwargs,
        )
    except RolloutInterrupted as stop:  # Ctrl-C: what finished is reported (and written with --json), then exit 130
        _rollout_report(policy, tm, env_kwargs, {**stop.partial, "interrupted": True}, o)
        print(
            f"pico-train rollout: interrupted after {stop.partial['episodes']} of {o.episodes} episodes; the figures above are "
            "those of the finished episodes" + (f" (written to {o.json})" if o.json else ""),
            file=sys.stderr,
        )
        return 130
    _rollout_report(policy, tm, env_kwargs, r, o)
    if o.video:
        path = record_video(policy, o.video, seed=o.seed, max_steps=o.video_steps, every=o.video_every, size=size)
        print(f"video: {path}")
    return 0


def _rollout_report(policy, tm, env_kwargs: dict, r: dict[str, Any], o: RolloutOptions) -> None:
    """Print a rollout's figures (and write them with ``--json``)."""
    setting = {**(tm.env_kwargs or {}), **env_kwargs}
    print(
        f"{policy.trained.env_id}: {r['episodes']} episodes ({policy.mode}" + (f", {setting}" if setting else "") + ")"
    )
    print(f"mean return:    {r['mean_return']:.3f} +- {r['std_return']:.3f}")
    print(f"success rate:   {r['success_rate']:.1%}")
    print(f"episode length: {r['mean_length']:.1f}")
    print("outcomes:       " + ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()))
    if o.json:
        _write_json(o.json, r)


def cmd_dart(o: DartOptions) -> int:
    from pico_gym import datasets
    from trainers.core.offline import training_dataset
    from trainers.rounds.dart import estimate_covariance

    tm = _load_trained(o)
    _require_policy(tm, o)
    data_path, dataset = training_dataset(tm, o.data, o.minari_root)
    hold = (
        o.hold_steps
        if o.hold_steps
        else tuple(dataset.metadata.get("collection", {}).get("noise", {}).get("hold_steps", (1, 1)))
    )
    with _dataset_output(o, dataset.env_id):
        cov = estimate_covariance(tm, dataset, split=o.split, isotropic=o.isotropic)
        print(
            f"DART covariance from {o.checkpoint} on {data_path} [{o.split}]: trace {np.trace(cov):.5g}, "
            f"per-dim std {np.sqrt(np.diag(cov)).round(4).tolist()}"
        )
        noise = datasets.DartNoise(hold_steps=hold, covariance=tuple(tuple(float(v) for v in row) for row in cov))
        ds = datasets.collect(
            dataset.env_id,
            episodes=o.episodes,
            seed=o.seed,
            noise=noise,
            workers=_cores(o.workers),
            env_kwargs=dataset.metadata.get("env_kwargs"),
            progress=True,
        )
        return _write_dataset(ds, o)


def cmd_dagger(o: DaggerOptions, takeover) -> int:
    """``takeover``: ``trainers.rounds.dagger.Takeover``, which holds its rules."""
    from pico_gym.datasets.sources import source_bytes
    from trainers.core.offline import training_dataset
    from trainers.rounds.dagger import aggregate, collect_dagger

    _one_thread()
    tm = _load_trained(o)
    _require_policy(tm, o)
    data_path, dataset = training_dataset(tm, o.data, o.minari_root)
    with _dataset_output(
        o, dataset.env_id, extra_bytes=source_bytes(data_path, _minari_root(tm, o))
    ):  # the aggregate holds the base dataset too
        episodes, info = collect_dagger(tm, o.episodes, seed=o.seed, mode=o.mode, **dataclasses.asdict(takeover))
        print(
            f"DAgger with {o.checkpoint}: the learner succeeded alone in {info['learner_successes']} of {o.episodes} "
            f"episodes, the expert took over in {info['takeovers']}; {info['steps']} labeled steps"
        )
        ds = aggregate(dataset, episodes, dict(info, checkpoint=str(o.checkpoint), data=str(data_path)))
        return _write_dataset(ds, o)


def _discover_config(o: DiscoverOptions, library: str | None):
    """``(DiscoverConfig, dataset)`` of ``discover`` / ``library add``: the same three layers as ``fit --method pico``."""
    from trainers.rounds.discovery import DiscoverConfig, base_method

    return _layered(DiscoverConfig, base_method(), o, **({} if library is None else {"library": library}))


def cmd_discover(o: DiscoverOptions) -> int:
    from trainers.rounds.discovery import discover, format_discovery

    cfg, dataset = _discover_config(o, None)
    r = discover(cfg, dataset)
    print(format_discovery(r))
    print(f"figures: {r['run']}/discovery.json")
    return 0


def cmd_library(o: LibraryShowOptions) -> int:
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

    lib = load_library(o.lib)
    if not isinstance(o, LibraryChangeOptions):  # show
        print("\n".join(library_lines(lib, o.lib)))
        return 0
    out = Path(o.out) if o.out else next_library_path(o.lib, library_record(lib, o.lib)["version"] + 1)
    with OutputLock(
        out, advice="wait for it to finish (another change of this library writes that version), or give another --out"
    ):
        if out.exists():  # checked before any work, under the lock: a version is written once
            raise OSError(f"{str(out)!r} exists: a library version is never overwritten; give another --out")
        if isinstance(o, LibraryRenameOptions):
            new = rename_primitive(lib, o.old, o.new, o.lib)
        elif isinstance(o, LibraryRemoveOptions):
            new = remove_primitives(lib, list(o.names), o.lib)
        else:  # add
            cfg, dataset = _discover_config(o, o.lib)
            r = discover(cfg, dataset)
            print(format_discovery(r))
            if not r["library"]:
                print(f"nothing added: {o.data} needs no primitive beyond {o.lib}; no new version written")
                return 0
            new = load_library(r["library"])
        save_library(new, out)
    print("\n".join(library_lines(new, out)))
    return 0


def cmd_dagger_rounds(o: DaggerRoundsOptions, settings) -> int:
    """``settings``: ``trainers.rounds.dagger.DaggerRounds``."""
    from trainers.rounds.dagger import dagger_rounds, format_rounds

    _one_thread()
    r = dagger_rounds(o.checkpoint, o.out, settings)
    print(format_rounds(r))
    print(f"rounds: {Path(o.out) / 'rounds.json'}")
    return 0


def cmd_demo(o: DemoOptions) -> int:
    from trainers.demo import run_demo

    r = run_demo(
        episodes=o.episodes,
        epochs=o.epochs,
        rollouts=o.rollouts,
        jobs=_cores(o.jobs),
        out=o.out,
        seed=o.seed,
        progress=o.progress,
    )
    return 1 if r["failed"] else 0


def cmd_plot(o: PlotOptions) -> int:
    from pico_gym.files import check_output_path
    from trainers.experiments.figures import learning_curves

    out = check_output_path(o.out, (".png",), overwrite=True, what="figure", option="--out")
    runs = {}
    for folder in o.runs:
        metrics = Path(folder) / "metrics.jsonl"
        if not metrics.is_file():
            raise FileNotFoundError(f"{folder}: no metrics.jsonl (a run folder of pico-train fit or pretrain)")
        runs[Path(folder).name] = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    known = {k for recs in runs.values() for r in recs for k in r}
    unknown = sorted(set(o.metrics or ()) - known)
    if unknown:
        raise ValueError(f"--metrics: {unknown} are in no run's metrics.jsonl; they hold {sorted(known)}")
    if learning_curves(runs, out, list(o.metrics) if o.metrics else None) is None:
        raise ValueError(f"the runs {list(o.runs)} have no epochs recorded yet")
    print(f"wrote {out} ({len(runs)} run(s))")
    return 0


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


def _command(
    c: argparse.ArgumentParser,
    func: Callable[..., int],
    options: type,
    *parts: type,
    config: type | None = None,
    skip: tuple[str, ...] = (),
) -> None:
    """A command's options: the fields of its ``options`` dataclass, then those of ``parts`` (library dataclasses
    the command passes on, e.g. DAgger's ``Takeover``); ``func(options, *parts)`` runs it. ``config``: a method config
    (but its fields in ``skip``) whose given fields are the command's ``given`` (its third layer)."""
    from trainers.core.options import add_dataclass_arguments

    add_dataclass_arguments(c, options)
    for part in parts:
        add_dataclass_arguments(c, part)
    if config is not None:
        add_dataclass_arguments(c, config, skip=skip)
    c.set_defaults(func=func, options=options, parts=parts, config_class=config)


def _add_training_parser(sub, name: str, spec, helptext: str) -> None:
    """One training command: the dataset, --preset / --config (and fit's --method, --seeds), then one option per
    field of the method's config."""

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
    _command(
        c,
        cmd_train,
        FitOptions if spec.command is None else TrainingOptions,
        config=cls,
        skip=("data", *dict(spec.fixed)),
    )


def _collect_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_collect, CollectOptions)


def _dataset_info_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_dataset_info, DatasetInfoOptions)


def _discover_parser(c: argparse.ArgumentParser) -> None:
    from trainers.rounds import discovery

    c.description, c.formatter_class = discovery.__doc__, argparse.RawDescriptionHelpFormatter
    _discovery_command(c, DiscoverOptions, cmd_discover)


def _discovery_command(c: argparse.ArgumentParser, options: type, func: Callable[..., int]) -> None:
    from trainers.rounds.discovery import DiscoverConfig

    skip = ("data", "gap_primitives", *(("library",) if options is LibraryAddOptions else ()))
    _command(c, func, options, config=DiscoverConfig, skip=skip)


def _library_parser(c: argparse.ArgumentParser) -> None:
    c.description = "Every change writes the library's next version (lib.pt -> lib.v2.pt -> lib.v3.pt, or --out); no version is ever overwritten."
    lsub = c.add_subparsers(dest="library_command", required=True, metavar="ACTION")
    _command(
        lsub.add_parser("show", help="the version and each primitive's provenance"), cmd_library, LibraryShowOptions
    )
    add = lsub.add_parser(
        "add",
        help="run discovery on new demos; write the next version with the primitives they need (none: nothing written)",
    )
    _discovery_command(add, LibraryAddOptions, cmd_library)
    rename = lsub.add_parser("rename", help="write the next version with a primitive renamed")
    _command(rename, cmd_library, LibraryRenameOptions)
    remove = lsub.add_parser("remove", help="write the next version without some primitives")
    _command(remove, cmd_library, LibraryRemoveOptions)


def _eval_parser(c: argparse.ArgumentParser) -> None:
    from trainers.core.offline import Evaluation

    _command(c, cmd_eval, EvalOptions, Evaluation)


def _segment_parser(c: argparse.ArgumentParser) -> None:
    from trainers.core.offline import Segmenting

    _command(c, cmd_segment, SegmentOptions, Segmenting)


def _rollout_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_rollout, RolloutOptions)


def _dart_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_dart, DartOptions)


def _dagger_parser(c: argparse.ArgumentParser) -> None:
    from trainers.rounds.dagger import Takeover

    _command(c, cmd_dagger, DaggerOptions, Takeover)


def _dagger_rounds_parser(c: argparse.ArgumentParser) -> None:
    from trainers.rounds.dagger import DaggerRounds

    c.description = (
        (DaggerRounds.__doc__ or "")
        + " Round 0 is the checkpoint itself; every round is evaluated on the same env seeds "
        "(10000 + the run's seed), never used for a demo or a DAgger episode. The report lists each round's success, "
        "failures, and the expert labels used so far."
    )
    _command(c, cmd_dagger_rounds, DaggerRoundsOptions, DaggerRounds)


def _demo_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_demo, DemoOptions)


def _plot_parser(c: argparse.ArgumentParser) -> None:
    _command(c, cmd_plot, PlotOptions)


def _experiment_parser(c: argparse.ArgumentParser) -> None:
    from trainers.experiments import runner

    c.description, c.formatter_class = runner.__doc__, argparse.RawDescriptionHelpFormatter
    _command(c, runner.cmd_experiment, runner.ExperimentOptions)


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
            build(sub.add_parser(name, help=helptext))
    return p


def _training_parser(sub, name: str, helptext: str, argv: Sequence[str] | None) -> None:
    """``fit`` (the ``--method`` in ``argv``) or a method's own command (``pretrain``)."""
    if name == "fit":
        chosen = _method_in(argv)
        fit_methods = [m.name for m in METHODS.values() if m.command is None]
        spec = get_method(chosen) if chosen in fit_methods else METHODS["pico"]  # FitOptions refuses a bad --method
        _add_training_parser(sub, "fit", spec, helptext)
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


def run(args: argparse.Namespace) -> int:
    """Run a parsed command line: its options dataclass and parts are made from ``args`` and checked (a bad value is
    a ``ConfigError`` naming the option, before any work), then the command runs on them. Errors propagate."""
    from trainers.core.options import given_options, parse_options

    given = {"given": given_options(args.config_class, args)} if args.config_class is not None else {}
    options = [parse_options(args.options, args, **given), *(parse_options(part, args) for part in args.parts)]
    return int(args.func(*options) or 0)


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
        return run(args)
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

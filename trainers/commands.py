"""The options of every ``pico-train`` command, one dataclass each (the training commands' come from their method's
config as well).

Each field is one option: its type (and ``Literal`` values) and its rules ([`option`][trainers.core.options.option]:
a range, a positional argument, the allowed names of a registry) are declared here once, its ``--help`` is the
string after it. [`trainers.core.options.parse_options`][trainers.core.options.parse_options] turns a parsed command
line into the dataclass and checks it (a bad value is a one-line error before any work); ``trainers/cli.py`` runs
the command on it. Options the library already declares (DAgger's
``trainers.rounds.dagger.Takeover``, the scoring rules of
[`trainers.core.offline`][trainers.core.offline], ``dagger-rounds``' settings) are added from the library's own
dataclass, not written again here.

This module imports no torch: ``collect`` and ``dataset-info`` run on the core install.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Literal

from trainers.core.options import check_config, option

__all__ = [
    "CollectOptions",
    "DaggerOptions",
    "DaggerRoundsOptions",
    "DartOptions",
    "DatasetInfoOptions",
    "DemoOptions",
    "DiscoverOptions",
    "EvalOptions",
    "FitOptions",
    "LibraryAddOptions",
    "LibraryChangeOptions",
    "LibraryRemoveOptions",
    "LibraryRenameOptions",
    "LibraryShowOptions",
    "PlotOptions",
    "RolloutOptions",
    "SegmentOptions",
    "TrainingOptions",
]


def _fit_methods() -> list[str]:
    from trainers.core.registry import METHODS

    return [m.name for m in METHODS.values() if m.command is None]


def _presets() -> list[str]:
    from trainers.experiments.presets import PRESETS

    return sorted(PRESETS)


def _pico_presets() -> list[str]:
    from trainers.experiments.presets import PRESETS

    return sorted(n for n, p in PRESETS.items() if p.method == "pico")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Options:
    """A command's options: checked when made (types, choices, ranges)."""

    #: the command these options are of (messages name it)
    command: ClassVar[str] = ""

    def __post_init__(self):
        check_config(self)


# ---------------------------------------------------------------- datasets


@dataclasses.dataclass(frozen=True, kw_only=True)
class _DatasetOutput(_Options):
    """Where a collected dataset goes (``collect``, ``dart``, ``dagger``)."""

    out: str
    """output dataset file (.npz), or the Minari dataset id with --format minari"""
    format: Literal["npz", "minari"] = "npz"
    """npz: pico_gym's file (docs/dataset.md); minari: a Minari dataset (extra pico_gym[minari])"""
    minari_root: str | None = None
    """Minari's datasets folder: where --format minari writes and a minari:<id> dataset is read (default: Minari's)"""
    overwrite: bool = False
    """replace an existing --out (otherwise an existing file or Minari id is an error, before the work)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"output": ("out", "format", "minari_root", "overwrite")}


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Episodes(_Options):
    """How many episodes and their seed: each command that runs episodes changes the defaults and the help, and keeps
    these rules."""

    episodes: int | None = option(None, minimum=1)
    """episodes to run"""
    seed: int = option(0, minimum=0)
    """seed of the episodes"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Collection(_DatasetOutput, _Episodes):
    """What the collecting commands share: a dataset out, episodes, worker processes."""

    seed: int = 0
    """collection seed (episode seeds and the train/test split)"""
    workers: int | None = option(None, minimum=1)
    """worker processes (default: the CPU cores; does not change the data)"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class CollectOptions(_Collection):
    """``pico-train collect``: expert demos with DART noise."""

    command: ClassVar[str] = "collect"
    env_id: str = option(positional=True)
    """a pico_gym env id, e.g. pico_gym/HuskyUR5ReachGraspLift-v0"""
    episodes: int | None = None
    """successful demos to keep (default: the env's)"""
    noise_levels: tuple[float, ...] | None = None
    """per-episode DART noise std levels, fraction of the action range (default: the env's)"""
    hold_steps: tuple[int, int] | None = option(None, metavar=("LO", "HI"))
    """hold each noise sample for LO..HI steps (default: the env's)"""
    keep_failures: bool = False
    """keep unsuccessful demos too"""
    disturbance: str | None = None
    """demos under one of the env's disturbances (env option `disturbance`; default: none)"""
    disturbance_probability: float = option(1.0, minimum=0.0, maximum=1.0)
    """with --disturbance: the share of episodes disturbed"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "collection": ("episodes", "seed", "workers", "noise_levels", "hold_steps", "keep_failures"),
        "disturbance": ("disturbance", "disturbance_probability"),
    }


@dataclasses.dataclass(frozen=True, kw_only=True)
class DatasetInfoOptions(_Options):
    """``pico-train dataset-info``."""

    command: ClassVar[str] = "dataset-info"
    file: str = option(positional=True)
    """dataset file (.npz), or minari:<dataset id>"""
    minari_root: str | None = None
    """Minari's datasets folder for a minari:<id> dataset (default $MINARI_DATASETS_PATH or ~/.minari/datasets)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("minari_root",)}


# ---------------------------------------------------------------- training


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainingOptions(_Options):
    """A training command's own options (``pretrain``); the rest are its method's config fields. ``given``: the
    config fields given on the command line (the config's third layer)."""

    command: ClassVar[str] = "pretrain"
    data: str = option(positional=True)
    """dataset file (.npz) written by `pico-train collect`, or minari:<dataset id> (see --minari-root)"""
    preset: str | None = option(None, choices=_presets, metavar="NAME", exclusive="settings")
    """named settings behind a docs/results.md number (trainers/experiments/presets.py; list: docs/methods.md)"""
    config: str | None = option(None, metavar="FILE.json", exclusive="settings")
    """JSON file of settings (keys: the option names with underscores)"""
    given: dict = option(default_factory=dict, cli=False)
    """the config fields given on the command line"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("preset", "config")}


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitOptions(TrainingOptions):
    """``pico-train fit``: the method and the seeds."""

    command: ClassVar[str] = "fit"
    method: str = option("pico", choices=_fit_methods)
    """training method (the options below are this method's; see `--method NAME --help`)"""
    seeds: tuple[int, ...] | None = option(None, minimum=0)
    """train one run per seed and print a mean/std table; '{seed}' in --library is replaced"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("method", "preset", "config", "seeds")}


@dataclasses.dataclass(frozen=True, kw_only=True)
class DiscoverOptions(TrainingOptions):
    """``pico-train discover``: PICO's presets only."""

    command: ClassVar[str] = "discover"
    data: str = option(positional=True)
    """dataset: a .npz file, or minari:<dataset id> (see --minari-root)"""
    preset: str | None = option(None, choices=_pico_presets, metavar="NAME", exclusive="settings")
    """named PICO settings behind a docs/results.md number (trainers/experiments/presets.py)"""


# ---------------------------------------------------------------- library versions


@dataclasses.dataclass(frozen=True, kw_only=True)
class LibraryShowOptions(_Options):
    """``pico-train library show``."""

    command: ClassVar[str] = "library"
    lib: str = option(positional=True)
    """library file (library.pt, lib.vN.pt) or pretrain run folder"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LibraryChangeOptions(LibraryShowOptions):
    """What every change of a library takes: where its next version goes."""

    out: str | None = None
    """the new version's file (default: next to LIB, lib.v<N+1>.pt)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("out",)}


@dataclasses.dataclass(frozen=True, kw_only=True)
class LibraryAddOptions(DiscoverOptions, LibraryChangeOptions):
    """``pico-train library add``: discovery on new demos (PICO's options as ``discover``)."""

    command: ClassVar[str] = "library"
    data: str = option(positional=True)
    """dataset with the new demos: a .npz file, or minari:<dataset id>"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LibraryRenameOptions(LibraryChangeOptions):
    """``pico-train library rename``."""

    old: str = option(positional=True)
    """current name"""
    new: str = option(positional=True)
    """new name"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LibraryRemoveOptions(LibraryChangeOptions):
    """``pico-train library remove``."""

    names: tuple[str, ...] = option(positional=True)
    """primitives to remove"""


# ---------------------------------------------------------------- a checkpoint on demos or in its env


@dataclasses.dataclass(frozen=True, kw_only=True)
class _OnCheckpoint(_Options):
    checkpoint: str = option(positional=True)
    """checkpoint file or run folder (uses best.pt)"""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EvalOptions(_OnCheckpoint):
    """``pico-train eval``'s own options; which demos and how they are scored: ``trainers.core.offline.Evaluation``."""

    command: ClassVar[str] = "eval"
    device: str = "auto"
    """where the model runs over the demos: auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N"""
    json: str | None = None
    """also write the metrics to this JSON file"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("device", "json")}


@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentOptions(_OnCheckpoint):
    """``pico-train segment``'s own options; which demos and how they are decoded: ``trainers.core.offline.Segmenting``."""

    command: ClassVar[str] = "segment"
    out: str
    """the segments file to write (.json)"""
    device: str = "auto"
    """where the model runs over the demos: auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("out", "device")}


@dataclasses.dataclass(frozen=True, kw_only=True)
class RolloutOptions(_Episodes, _OnCheckpoint):
    """``pico-train rollout``: closed-loop episodes in the checkpoint's env."""

    command: ClassVar[str] = "rollout"
    episodes: int = 100
    """evaluation episodes"""
    device: str = "cpu"
    """where the policy runs: cpu (fastest for a few envs), auto, cuda or cuda:N"""
    n_envs: int = option(20, minimum=1)
    """envs stepped together (at most --episodes), one batched policy forward per step; the episodes do not depend on it"""
    mode: str | None = None
    """the policy mode, e.g. PICO's blend or argmax (default: the env's, its task spec's policy_mode)"""
    seed: int = 0
    """seed of the env resets"""
    stop_on_success: bool = True
    """end an episode at its first success (as the demos were recorded)"""
    disturbance: str | None = None
    """one of the env's disturbances, or `none` for the undisturbed env (default: the env settings of the model's demos)"""
    json: str | None = None
    """also write the results to this JSON file"""
    video: str | None = None
    """also render one episode to this file (.mp4/.gif; the video extra), with the primitives drawn beside it"""
    video_steps: int = option(1000, minimum=1)
    """at most this many steps in the video"""
    video_every: int = option(1, minimum=1)
    """keep one control step in this many (smaller GIFs)"""
    video_size: str | None = option(None, metavar="WxH")
    """the robot's image in the video, WIDTHxHEIGHT pixels, 16 to 2048 each (default: the env's, 480x360)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "episodes": ("episodes", "seed", "n_envs", "mode", "device", "stop_on_success", "disturbance", "json"),
        "video": ("video", "video_steps", "video_every", "video_size"),
    }


@dataclasses.dataclass(frozen=True, kw_only=True)
class DartOptions(_Collection, _OnCheckpoint):
    """``pico-train dart``: a policy's errors on held-out demos set the noise of a new collection."""

    command: ClassVar[str] = "dart"
    checkpoint: str = option(positional=True)
    """a trained policy checkpoint (`fit`, a method that acts)"""
    data: str | None = None
    """dataset whose held-out demos measure the error (default: the training dataset)"""
    split: str = "test"
    """held-out split used to estimate the covariance"""
    episodes: int = option()  # required here (the base's default would be inherited otherwise)
    """demos to collect"""
    seed: int = 1
    """collection seed (use a new one per DART round)"""
    isotropic: bool = False
    """use tr(Sigma)/d * I instead of the full covariance"""
    hold_steps: tuple[int, int] | None = option(None, metavar=("LO", "HI"))
    """noise hold steps (default: the dataset's)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "collection": ("data", "split", "episodes", "seed", "workers", "isotropic", "hold_steps"),
    }


@dataclasses.dataclass(frozen=True, kw_only=True)
class DaggerOptions(_DatasetOutput, _Episodes, _OnCheckpoint):
    """``pico-train dagger``'s own options; how the expert takes over: ``trainers.rounds.dagger.Takeover``."""

    command: ClassVar[str] = "dagger"
    checkpoint: str = option(positional=True)
    """a trained causal policy checkpoint (`fit`, a method that acts)"""
    data: str | None = None
    """dataset to aggregate into (default: the checkpoint's training dataset)"""
    episodes: int = option()  # required here (the base's default would be inherited otherwise)
    """on-policy episodes to collect"""
    seed: int = 1
    """seed of the env resets (use a new one per round)"""
    mode: str | None = None
    """policy mode (default: the model's for the env, as in rollout)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"collection": ("data", "episodes", "seed", "mode")}

    def __post_init__(self):
        super().__post_init__()
        if self.format != "npz":
            raise ValueError(
                "--format: an aggregated DAgger dataset is saved as npz only (its train-only episodes have no Minari "
                "equivalent)"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class DaggerRoundsOptions(_OnCheckpoint):
    """``pico-train dagger-rounds``' own options; the rounds' settings: ``trainers.rounds.dagger.DaggerRounds``."""

    command: ClassVar[str] = "dagger-rounds"
    checkpoint: str = option(positional=True)
    """a trained causal policy (a `fit` run of a method that acts)"""
    out: str
    """new folder for the rounds' datasets, runs and rounds.json"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("out",)}


# ---------------------------------------------------------------- the demo, figures


@dataclasses.dataclass(frozen=True, kw_only=True)
class DemoOptions(_Episodes):
    """``pico-train demo``: the README's main job."""

    command: ClassVar[str] = "demo"
    episodes: int | None = None
    """Husky demos to collect (default: the demo profile's, trainers/experiments/catalog/)"""
    epochs: int | None = option(None, minimum=1)
    """epochs of every training run (default: the demo profile's)"""
    rollouts: int | None = option(None, minimum=1)
    """closed-loop episodes of PICO and TACO (default: the demo profile's)"""
    jobs: int | None = option(None, minimum=1)
    """runs at once, one core each (also the collection workers; default: the CPU cores)"""
    out: str | None = None
    """folder for the dataset, runs and report (default runs/demo)"""
    seed: int = 0
    """seed (and train/test split)"""
    progress: bool = True
    """progress bars"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "options": ("episodes", "epochs", "rollouts", "jobs", "out", "seed", "progress")
    }


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlotOptions(_Options):
    """``pico-train plot``: learning curves."""

    command: ClassVar[str] = "plot"
    runs: tuple[str, ...] = option(positional=True)
    """run folders (each with its metrics.jsonl)"""
    out: str
    """the figure (.png)"""
    metrics: tuple[str, ...] | None = None
    """the curves to draw (default: train_loss and every val_* figure; the timings *_s not)"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {"options": ("out", "metrics")}

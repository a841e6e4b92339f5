"""What every experiment is made of: the profiles, the datasets, the
[`Context`][trainers.experiments.catalog.base.Context] that makes jobs, tables, statistics.

An [`Experiment`][trainers.experiments.catalog.base.Experiment] turns a
[`Context`][trainers.experiments.catalog.base.Context] (the profile: datasets, seeds,
episodes, scale) into [`Job`][trainers.experiments.store.Job] s and the finished
results into a [`Table`][trainers.experiments.catalog.base.Table] and figures. Jobs that two experiments share (the
Husky frozen-library PICO of Table I is Figure 4's full library and Figure 5's
model) have the same id and run once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pico_gym.envs.base import disturbance_setting
from trainers.core.options import flat_fields
from trainers.core.registry import METHODS, get_method
from trainers.experiments.presets import get_preset
from trainers.experiments.store import ENV_SEED_BASE, Job
from trainers.methods.library import PretrainConfig
from trainers.rounds.discovery import DiscoverConfig

__all__ = [
    "NOT_IN_PAPER",
    "compared_methods",
    "DIAL",
    "HUSKY",
    "PICKPLACE",
    "PROFILES",
    "TABLE_COLUMNS",
    "Context",
    "DataRef",
    "Experiment",
    "Profile",
    "Table",
    "data_key",
    "disturbance_params",
    "display_name",
    "method_row",
    "options_tag",
    "per_seed_text",
    "score_text",
    "seed_runs",
    "short_name",
    "split_data_key",
    "table_traces",
    "stat_text",
    "test_metric",
]

#: the two envs of the paper's experiments, the third env (Husky pick-and-place, sharing the Husky's primitives), and
#: their names in job labels
HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"
DIAL = "pico_gym/JacoDial-v0"
PICKPLACE = "pico_gym/HuskyUR5PickPlace-v0"
SHORT_NAMES = {HUSKY: "husky", DIAL: "dial", PICKPLACE: "pickplace"}
#: the paper columns of a method the paper did not run
NOT_IN_PAPER = ("-", "-")


def compared_methods() -> list[str]:
    """The registered methods with a row in the method comparisons beside PICO (``MethodSpec.compared``: the paper's
    baselines TACO and CTC, then any registered method that asks), in registry order."""
    return [name for name, spec in METHODS.items() if spec.compared]


@dataclasses.dataclass(frozen=True)
class Profile:
    """How big a sweep is: demos to collect per env, seeds, closed-loop episodes, and overrides of every run's settings."""

    name: str
    episodes: dict[str, int]
    seeds: tuple[int, ...]
    rollouts: int
    scale: dict[str, Any] = dataclasses.field(default_factory=dict)
    """config fields set in every pretrain and fit job whose config has them (quick: 1 epoch)"""
    trace_tries: int = 5
    """a disturbed PICO rollout also traces up to this many extra episodes to find one it recovered from (the figure)"""
    out: str = "results"
    """default results folder (the datasets: ``data/<env>.npz`` for full, ``OUT/data/<env>_<profile>.npz`` for the others)"""


PROFILES = {
    "full": Profile("full", {HUSKY: 100, DIAL: 1480, PICKPLACE: 100}, (0, 1, 2, 3, 4), 100),
    "quick": Profile(
        "quick",
        {HUSKY: 6, DIAL: 12, PICKPLACE: 6},
        (0, 1),
        1,
        {"epochs": 1, "refit_epochs": 1, "bc_epochs": 1, "patience": 1, "threads": 1},
        1,
        "results-quick",
    ),
    "demo": Profile("demo", {HUSKY: 100}, (0,), 20, {}, 0, "runs/demo"),
}


def data_key(env_id: str, disturbance: str | None = None, probability: float = 1.0) -> str:
    """The name of a sweep's dataset: the env id (its demos), or ``ENV+DISTURBANCE`` (demos collected under that env
    option), ``ENV+DISTURBANCE@P`` with ``P`` the share of disturbed episodes (env option ``disturbance_probability``)."""
    if disturbance is None:
        return env_id
    return f"{env_id}+{disturbance}" + ("" if probability == 1.0 else f"@{probability:g}")


def split_data_key(key: str) -> tuple[str, dict[str, Any]]:
    """(env id, the env options its demos were collected under) of a [`data_key`][trainers.experiments.catalog.base.data_key]."""
    env_id, _, rest = key.partition("+")
    if not rest:
        return env_id, {}
    disturbance, _, p = rest.partition("@")
    return env_id, {"disturbance": disturbance, **({"disturbance_probability": float(p)} if p else {})}


def options_tag(options: dict[str, Any], sep: str) -> str:
    """A data key's env options in a name, each after ``sep``: ``drop``, then ``p0.5`` for the share (data files, job labels)."""
    return "".join(f"{sep}{v}" if k == "disturbance" else f"{sep}p{v:g}" for k, v in options.items())


@dataclasses.dataclass(frozen=True)
class DataRef:
    """A dataset by path and content hash (the hash is part of every job id that reads it)."""

    env_id: str
    path: str
    sha256: str
    demos: int
    steps: int


@dataclasses.dataclass(frozen=True)
class Context:
    profile: Profile
    data: dict[str, DataRef]
    """by [`data_key`][trainers.experiments.catalog.base.data_key]; the job builders take a data key wherever they take an env id"""

    # -- job builders (the same arguments give the same job, hence one run) --

    def _scaled(self, config_class: type, config: dict[str, Any]) -> dict[str, Any]:
        fields = {f.name for f in flat_fields(config_class)}
        return {**config, **{k: v for k, v in self.profile.scale.items() if k in fields}}

    def _base(self, env_id: str, seed: int) -> dict[str, Any]:
        d = self.data[env_id]
        return {"data": d.path, "data_sha256": d.sha256, "seed": seed}

    def library(self, env_id: str, seed: int, preset: str | None = None) -> Job:
        config = get_preset(preset).pretrain if preset else {}
        tag = "" if not config else f"_{preset}"
        return Job.make(
            "pretrain",
            f"{short_name(env_id)}__library{tag}__s{seed}",
            {**self._base(env_id, seed), "config": self._scaled(PretrainConfig, config)},
        )

    def fit(
        self,
        env_id: str,
        method: str,
        seed: int,
        preset: str | None = None,
        library: Job | None = None,
        label: str | None = None,
        **config: Any,
    ) -> Job:
        cls = get_method(method).config_class
        fields = {f.name for f in flat_fields(cls)}
        # a PICO preset given to another method (plain BC under the closed-loop presets): the settings it has (features, epochs)
        cfg = {**{k: v for k, v in (get_preset(preset).fit if preset else {}).items() if k in fields}, **config}
        label = label or (preset or method)
        return Job.make(
            "fit",
            f"{short_name(env_id)}__{label}__s{seed}",
            {**self._base(env_id, seed), "method": method, "config": self._scaled(cls, cfg)},
            library=library,
        )

    def pico(self, env_id: str, seed: int, preset: str, label: str | None = None, **config: Any) -> Job:
        """PICO with the preset's library (its pretrain settings, on the same split) and fit settings."""
        return self.fit(env_id, "pico", seed, preset, self.library(env_id, seed, preset), label, **config)

    def rollout(
        self, fit: Job, seed: int, disturbance: str | None = None, trace: bool = False, disturbed_demos: bool = False
    ) -> Job:
        """``fit``'s model closed loop on the profile's episodes (with ``disturbance``: that env option; ``trace``: and a traced recovery).

        ``disturbed_demos``: ``fit`` learned from demos under a disturbance, which its env would inherit: the setting is then said
        in full (``disturbance=None``, or the disturbance in every episode)."""
        tag = "rollout" if disturbance is None else f"rollout_{disturbance}"
        env = {"env_kwargs": disturbance_setting(disturbance)} if disturbed_demos else disturbance_params(disturbance)
        extra = {**env, **({"trace_tries": self.profile.trace_tries} if trace and self.profile.trace_tries else {})}
        return Job.make(
            "rollout",
            fit.label.replace("__s", f"__{tag}__s", 1),
            {"episodes": self.profile.rollouts, "env_seed": ENV_SEED_BASE + seed, **extra},
            fit=fit,
        )

    def expert(self, env_id: str, seed: int, disturbance: str | None = None) -> Job:
        tag = "expert" if disturbance is None else f"expert_{disturbance}"
        return Job.make(
            "expert",
            f"{short_name(env_id)}__{tag}__s{seed}",
            {
                "env_id": env_id,
                "episodes": self.profile.rollouts,
                "env_seed": ENV_SEED_BASE + seed,
                **disturbance_params(disturbance),
            },
        )

    def discover(
        self,
        env_id: str,
        seed: int,
        preset: str,
        label: str,
        missing: tuple[str, ...] = (),
        library: Job | bool = True,
        search: str | None = None,
        em_window: int = 1,
        split: bool = False,
    ) -> Job:
        """Discovery of the number of gap primitives (``library``: True = the preset's pretrained library, a discover job = the
        library it grew, False = none) with ``missing`` primitives removed from the library; ``search``: the search's
        ``--search`` (with its EM settings; ``em_window`` only when not 1) when not its default (the jobs that use the default keep the
        ids they were measured under); ``split``: ``--split`` (only when set, for the same reason)."""
        lib = self.library(env_id, seed, preset) if library is True else (library or None)
        d = DiscoverConfig()  # the search's settings are part of the job's id: a changed default is a new run
        em = (
            {
                "em_rounds": d.em_rounds,
                "em_epochs": d.em_epochs,
                "em_seed_share": d.em_seed_share,
                **({"em_window": em_window} if em_window != 1 else {}),
                **({"split": True, "split_ratio": d.split_ratio} if split else {}),
            }
            if search == "em"
            else {}
        )
        config = {
            "max_new": d.max_new,
            "margin": d.margin,
            "min_share": d.min_share,
            **get_preset(preset).fit,
            **({"missing": list(missing)} if missing else {}),
            **({"search": search} if search is not None else {}),
            **em,
        }
        return Job.make(
            "discover",
            f"{short_name(env_id)}__{label}__s{seed}",
            {**self._base(env_id, seed), "config": self._scaled(DiscoverConfig, config)},
            library=lib,
        )

    def husky_frozen(self, seed: int) -> Job:
        return self.pico(HUSKY, seed, "husky-frozen")

    def compared(self, env_id: str, seed: int) -> dict[str, Job]:
        """``{"METHOD/sSEED": fit}`` of every compared method ([`compared_methods`][trainers.experiments.catalog.base.compared_methods])
        at its env defaults: the baseline rows of a method table."""
        return {f"{m}/s{seed}": self.fit(env_id, m, seed) for m in compared_methods()}


def disturbance_params(name: str | None) -> dict[str, Any]:
    """Job parameters of an env disturbance (none: no parameter, so undisturbed jobs keep their ids)."""
    return {} if name is None else {"env_kwargs": {"disturbance": name}}


def short_name(key: str) -> str:
    """A data key's name in job labels: husky, dial, or e.g. husky-drop (the Husky demos collected under ``drop``)."""
    env_id, options = split_data_key(key)
    short = SHORT_NAMES.get(env_id, env_id.split("/")[-1])
    return short + options_tag(options, "-").replace("_", "-")


@dataclasses.dataclass
class Table:
    """A results table: ``columns`` and ``rows`` (dicts), a title and notes, written as table.md and table.csv."""

    title: str
    columns: list[str]
    rows: list[dict[str, Any]]
    notes: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    help: str
    jobs: Callable[[Context], dict[str, Job]]
    """named jobs (the name is what the report reads)"""
    report: Callable[[Context, dict[str, dict[str, Any] | None], Path], tuple[list[Table], list[Path]]]
    """(the tables, the figures it wrote under the folder) from the named jobs' results (None = not run)"""
    envs: tuple[str, ...]
    """the datasets it reads, by [`data_key`][trainers.experiments.catalog.base.data_key] (an env id: its demos;
    ``ENV+DISTURBANCE``: demos under that disturbance)"""
    in_all: bool = True
    """part of ``experiment all``"""


# ---------------------------------------------------------------- statistics


def stat_text(values: list[float], pct: bool) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if not len(v):
        return "-"
    if pct:
        return f"{100 * v.mean():.1f}%" if len(v) == 1 else f"{100 * v.mean():.1f} +- {100 * v.std():.1f}%"
    return f"{v.mean():.3g}" if len(v) == 1 else f"{v.mean():.3g} +- {v.std():.2g}"


def score_text(values: list[float | None]) -> str:
    """Mean +- std of scores in [0, 1] (boundary F1) with two decimals; ``-`` without any."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if not len(v):
        return "-"
    return f"{v.mean():.2f}" if len(v) == 1 else f"{v.mean():.2f} +- {v.std():.2f}"


def per_seed_text(values: list[float | None], pct: bool) -> str:
    return " / ".join("-" if v is None else (f"{100 * v:.1f}" if pct else f"{v:.4f}") for v in values)


def test_metric(r: dict | None, key: str) -> float | None:
    """A test metric of a run's result; ``"boundary_f1"`` is its F1, ``"decoded.KEY"`` the decoded labels' (None where absent)."""
    if r is None:
        return None
    test = r.get("test", {})
    if key.startswith("decoded."):
        test, key = test.get("decoded") or {}, key.split(".", 1)[1]
    value = test.get(key.split(".", 1)[0])
    if isinstance(value, dict):  # boundary_f1 = {"precision", "recall", "f1"}
        value = value.get(key.split(".", 1)[1] if "." in key else "f1")
    return value


def seed_runs(results: dict[str, dict | None], prefix: str, seeds) -> list[dict | None]:
    return [results.get(f"{prefix}/s{s}") for s in seeds]


#: the label-trace figure's rows of a method table: (name in the figure, job key)
TRACE_ROWS = (("PICO", "pico"), ("TACO (MLP)", "taco-mlp"), ("CTC (MLP)", "ctc-mlp"))


def table_traces(results: dict[str, dict | None], seed: int) -> dict[str, dict | None]:
    """The runs of a method table's label-trace figure (PICO, TACO (MLP), CTC (MLP)) at ``seed``, by figure name."""
    return {name: results.get(f"{key}/s{seed}") for name, key in TRACE_ROWS}


def display_name(method: str) -> str:
    """A method's name in the tables (its registered title): ``taco-mlp`` -> ``TACO (MLP)``."""
    return get_method(method).display_name


def method_row(name: str, runs: list[dict | None], paper_acc: str, paper_mse: str) -> dict[str, Any]:
    acc = [test_metric(r, "label_accuracy") for r in runs]
    mse = [test_metric(r, "action_mse") for r in runs]
    f1 = [test_metric(r, "decoded.boundary_f1") for r in runs]
    pr = [(test_metric(r, "decoded.boundary_f1.precision"), test_metric(r, "decoded.boundary_f1.recall")) for r in runs]
    pr = [p for p in pr if None not in p]
    return {
        "method": name,
        "paper label accuracy": paper_acc,
        "label accuracy": stat_text(acc, True),
        "decoded label accuracy": stat_text([test_metric(r, "decoded.label_accuracy") for r in runs], True),
        "paper action MSE": paper_mse,
        "action MSE": stat_text(mse, False),
        "boundary F1": score_text([test_metric(r, "boundary_f1") for r in runs]),
        "decoded boundary F1": score_text(f1),
        "decoded P / R": (f"{np.mean([p for p, _ in pr]):.2f} / {np.mean([q for _, q in pr]):.2f}" if pr else "-"),
        "seeds": sum(a is not None for a in acc),
        "per seed (label accuracy, %)": per_seed_text(acc, True),
        "per seed (decoded boundary F1)": " / ".join("-" if v is None else f"{v:.2f}" for v in f1),
    }


TABLE_COLUMNS = [
    "method",
    "paper label accuracy",
    "label accuracy",
    "decoded label accuracy",
    "paper action MSE",
    "action MSE",
    "boundary F1",
    "decoded boundary F1",
    "decoded P / R",
    "seeds",
    "per seed (label accuracy, %)",
    "per seed (decoded boundary F1)",
]
"""Tables I and II (and the discovery table): boundary F1 within 5 steps of the raw (argmax) labels and of the decoded ones
([`trainers.core.segmentation`][trainers.core.segmentation], switch cost chosen on the validation demos); P / R = the
decoded boundaries' precision / recall."""

"""The paper's experiments (and ours beyond it) as lists of jobs, and how each one's table is read off them.

An :class:`Experiment` turns a :class:`Context` (the profile: datasets, seeds,
episodes, scale) into :class:`~trainers.experiments.jobs.Job` s and the finished
results into a :class:`Table` and figures. Jobs that two experiments share (the
Husky frozen-library PICO of Table I is Figure 4's full library and Figure 5's
model) have the same id and run once.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pico_gym import env_class
from pico_gym.envs.base import disturbance_setting
from trainers.core.registry import get_method
from trainers.discovery import DiscoverConfig
from trainers.experiments import figures
from trainers.experiments.jobs import ENV_SEED_BASE, Job
from trainers.experiments.presets import get_preset
from trainers.methods.library import PretrainConfig

__all__ = ["EXPERIMENTS", "PROFILES", "Context", "DataRef", "Experiment", "Profile", "TACO_METHODS", "TACO_STDS", "TACO_TUNED_STD", "Table", "data_key", "options_tag", "split_data_key"]

HUSKY = "pico_gym/HuskyUR5ReachGraspLift-v0"
DIAL = "pico_gym/JacoDial-v0"
BASELINES = ("taco-mlp", "taco-rnn", "ctc-mlp", "ctc-rnn")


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
    "full": Profile("full", {HUSKY: 100, DIAL: 1480}, (0, 1, 2, 3, 4), 100),
    "quick": Profile("quick", {HUSKY: 6, DIAL: 12}, (0, 1), 1,
                     {"epochs": 1, "refit_epochs": 1, "bc_epochs": 1, "patience": 1, "threads": 1}, 1, "results-quick"),
    "demo": Profile("demo", {HUSKY: 100}, (0,), 20, {}, 0, "runs/demo"),
}


def data_key(env_id: str, disturbance: str | None = None, probability: float = 1.0) -> str:
    """The name of a sweep's dataset: the env id (its demos), or ``ENV+DISTURBANCE`` (demos collected under that env
    option), ``ENV+DISTURBANCE@P`` with ``P`` the share of disturbed episodes (env option ``disturbance_probability``)."""
    if disturbance is None:
        return env_id
    return f"{env_id}+{disturbance}" + ("" if probability == 1.0 else f"@{probability:g}")


def split_data_key(key: str) -> tuple[str, dict[str, Any]]:
    """(env id, the env options its demos were collected under) of a :func:`data_key`."""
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
    """by :func:`data_key`; the job builders take a data key wherever they take an env id"""

    # -- job builders (the same arguments give the same job, hence one run) --

    def _scaled(self, config_class: type, config: dict[str, Any]) -> dict[str, Any]:
        fields = {f.name for f in dataclasses.fields(config_class)}
        return {**config, **{k: v for k, v in self.profile.scale.items() if k in fields}}

    def _base(self, env_id: str, seed: int) -> dict[str, Any]:
        d = self.data[env_id]
        return {"data": d.path, "data_sha256": d.sha256, "seed": seed}

    def library(self, env_id: str, seed: int, preset: str | None = None) -> Job:
        config = get_preset(preset).pretrain if preset else {}
        tag = "" if not config else f"_{preset}"
        return Job.make("pretrain", f"{_short(env_id)}__library{tag}__s{seed}",
                        {**self._base(env_id, seed), "config": self._scaled(PretrainConfig, config)})

    def fit(self, env_id: str, method: str, seed: int, preset: str | None = None, library: Job | None = None, label: str | None = None,
            **config: Any) -> Job:
        cls = get_method(method).config_class
        fields = {f.name for f in dataclasses.fields(cls)}
        # a PICO preset given to another method (plain BC under the closed-loop presets): the settings it has (features, epochs)
        cfg = {**{k: v for k, v in (get_preset(preset).fit if preset else {}).items() if k in fields}, **config}
        label = label or (preset or method)
        return Job.make("fit", f"{_short(env_id)}__{label}__s{seed}", {**self._base(env_id, seed), "method": method,
                                                                      "config": self._scaled(cls, cfg)}, library=library)

    def pico(self, env_id: str, seed: int, preset: str, label: str | None = None, **config: Any) -> Job:
        """PICO with the preset's library (its pretrain settings, on the same split) and fit settings."""
        return self.fit(env_id, "pico", seed, preset, self.library(env_id, seed, preset), label, **config)

    def rollout(self, fit: Job, seed: int, disturbance: str | None = None, trace: bool = False, disturbed_demos: bool = False) -> Job:
        """``fit``'s model closed loop on the profile's episodes (with ``disturbance``: that env option; ``trace``: and a traced recovery).

        ``disturbed_demos``: ``fit`` learned from demos under a disturbance, which its env would inherit: the setting is then said
        in full (``disturbance=None``, or the disturbance in every episode)."""
        tag = "rollout" if disturbance is None else f"rollout_{disturbance}"
        env = {"env_kwargs": disturbance_setting(disturbance)} if disturbed_demos else _disturbance(disturbance)
        extra = {**env, **({"trace_tries": self.profile.trace_tries} if trace and self.profile.trace_tries else {})}
        return Job.make("rollout", fit.label.replace("__s", f"__{tag}__s", 1),
                        {"episodes": self.profile.rollouts, "env_seed": ENV_SEED_BASE + seed, **extra}, fit=fit)

    def expert(self, env_id: str, seed: int, disturbance: str | None = None) -> Job:
        tag = "expert" if disturbance is None else f"expert_{disturbance}"
        return Job.make("expert", f"{_short(env_id)}__{tag}__s{seed}",
                        {"env_id": env_id, "episodes": self.profile.rollouts, "env_seed": ENV_SEED_BASE + seed, **_disturbance(disturbance)})

    def discover(self, env_id: str, seed: int, preset: str, label: str, missing: tuple[str, ...] = (), library: "Job | bool" = True,
                 search: str | None = None, em_window: int = 1) -> Job:
        """Discovery of the number of new primitives (``library``: True = the preset's pretrained library, a discover job = the
        library it grew, False = none) with ``missing`` primitives removed from the library; ``search``: the search's
        ``--search`` (with its EM settings; ``em_window`` only when not 1) when not its default (the jobs that use the default keep the
        ids they were measured under)."""
        lib = self.library(env_id, seed, preset) if library is True else (library or None)
        d = DiscoverConfig()  # the search's settings are part of the job's id: a changed default is a new run
        em = ({"em_rounds": d.em_rounds, "em_epochs": d.em_epochs, "em_seed_share": d.em_seed_share, **({"em_window": em_window} if em_window != 1 else {})}
              if search == "em" else {})
        config = {"max_new": d.max_new, "margin": d.margin, "min_share": d.min_share, **get_preset(preset).fit,
                  **({"missing": list(missing)} if missing else {}), **({"search": search} if search is not None else {}), **em}
        return Job.make("discover", f"{_short(env_id)}__{label}__s{seed}", {**self._base(env_id, seed), "config": self._scaled(DiscoverConfig, config)},
                        library=lib)

    def husky_frozen(self, seed: int) -> Job:
        return self.pico(HUSKY, seed, "husky-frozen")


def _disturbance(name: str | None) -> dict[str, Any]:
    """Job parameters of an env disturbance (none: no parameter, so undisturbed jobs keep their ids)."""
    return {} if name is None else {"env_kwargs": {"disturbance": name}}


def _short(key: str) -> str:
    """A data key's name in job labels: husky, dial, or e.g. husky-drop (the Husky demos collected under ``drop``)."""
    env_id, options = split_data_key(key)
    short = "husky" if "Husky" in env_id else "dial" if "Dial" in env_id else env_id.split("/")[-1]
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
    """the datasets it reads, by :func:`data_key` (an env id: its demos; ``ENV+DISTURBANCE``: demos under that disturbance)"""
    in_all: bool = True
    """part of ``experiment all``"""


# ---------------------------------------------------------------- statistics


def _stat(values: list[float], pct: bool) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if not len(v):
        return "-"
    if pct:
        return f"{100 * v.mean():.1f}%" if len(v) == 1 else f"{100 * v.mean():.1f} +- {100 * v.std():.1f}%"
    return f"{v.mean():.3g}" if len(v) == 1 else f"{v.mean():.3g} +- {v.std():.2g}"


def _per_seed(values: list[float | None], pct: bool) -> str:
    return " / ".join("-" if v is None else (f"{100 * v:.1f}" if pct else f"{v:.4f}") for v in values)


def _test(r: dict | None, key: str) -> float | None:
    return None if r is None else r.get("test", {}).get(key)


def _runs(results: dict[str, dict | None], prefix: str, seeds) -> list[dict | None]:
    return [results.get(f"{prefix}/s{s}") for s in seeds]


def _display_name(method: str) -> str:
    """A baseline's name in the tables: ``taco-mlp`` -> ``TACO (MLP)``."""
    return method.upper().replace("-", " (", 1) + ")"


def _method_row(name: str, runs: list[dict | None], paper_acc: str, paper_mse: str) -> dict[str, Any]:
    acc = [_test(r, "label_accuracy") for r in runs]
    mse = [_test(r, "action_mse") for r in runs]
    return {"method": name, "paper label accuracy": paper_acc, "label accuracy": _stat(acc, True), "paper action MSE": paper_mse,
            "action MSE": _stat(mse, False), "seeds": sum(a is not None for a in acc), "per seed (label accuracy, %)": _per_seed(acc, True)}


TABLE_COLUMNS = ["method", "paper label accuracy", "label accuracy", "paper action MSE", "action MSE", "seeds", "per seed (label accuracy, %)"]


# ---------------------------------------------------------------- husky-table (Table I)

HUSKY_PAPER = {"pico": ("96%", "0.053"), "taco-mlp": ("74%", "3.59"), "taco-rnn": ("73%", "3.75"), "ctc-mlp": ("25%", "4.20"), "ctc-rnn": ("33%", "2.68")}


def _husky_table_jobs(c: Context) -> dict[str, Job]:
    jobs = {}
    for s in c.profile.seeds:
        jobs[f"pico/s{s}"] = c.husky_frozen(s)
        for m in BASELINES:
            jobs[f"{m}/s{s}"] = c.fit(HUSKY, m, s)
        for m, sd in TACO_TUNED_STD.items():
            jobs[f"{m} tuned/s{s}"] = _taco_job(c, s, sd, m)  # taco-tuning's run
    return jobs


def _husky_table_report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    rows = [_method_row("PICO (frozen library)", _runs(results, "pico", seeds), *HUSKY_PAPER["pico"])]
    for m in BASELINES:
        name = _display_name(m)
        rows.append(_method_row(name, _runs(results, m, seeds), *HUSKY_PAPER[m]))
        if m in TACO_TUNED_STD:
            rows.append(_method_row(f"{name}, action std {TACO_TUNED_STD[m]:g} (tuned: taco-tuning)", _runs(results, f"{m} tuned", seeds),
                                    *HUSKY_PAPER[m]))
    table = Table("Table I: Husky UR5 reach, grasp, lift (test split, mean +- std over seeds)", TABLE_COLUMNS, rows,
                  ["Each seed is one random 80/20 split of the demos; PICO never sees labels or sketches, TACO and CTC get each demo's sketch.",
                   f"TACO's rows use the reference's settings (action std {TACO_STDS[0]:g}), except the tuned rows: the std the `taco-tuning` "
                   "experiment chose for each on the validation demos.",
                   "The paper's MSE is in its own action units; ours in the dataset's (joint velocities, 1 = pi rad/s)."])
    traces = {name: results.get(f"{key}/s{seeds[0]}") for name, key in (("PICO", "pico"), ("TACO (MLP)", "taco-mlp"), ("CTC (MLP)", "ctc-mlp"))}
    figs = [figures.label_traces(traces, out / "label_traces.png", f"Husky test demo, seed {seeds[0]}: predicted vs ground-truth primitive")]
    return [table], [f for f in figs if f]


# ---------------------------------------------------------------- taco-tuning (Table I's TACO, its action std)

#: the TACO variants ``taco-tuning`` tunes (Table I's two TACO rows)
TACO_METHODS = ("taco-mlp", "taco-rnn")
#: TACO's action std (normalized action units) tried on the Husky; the first is the reference's, the default of Table I
TACO_STDS = (0.6, 2.0)
#: the std ``taco-tuning`` chose for each variant (highest mean validation label accuracy over seeds 0-4; docs/results.md):
#: Table I's tuned TACO rows
TACO_TUNED_STD = {"taco-mlp": 2.0, "taco-rnn": 2.0}


def _taco_job(c: Context, seed: int, std: float, method: str = "taco-mlp") -> Job:
    """TACO ``method`` on the Husky at action std ``std``; at the reference std, Table I's TACO job itself (same id)."""
    default = get_method(method).config_class().action_std
    if default != TACO_STDS[0] or not set(TACO_TUNED_STD.values()) <= set(TACO_STDS) or not set(TACO_TUNED_STD) <= set(TACO_METHODS):
        raise ValueError(f"TACO_STDS must start with {method}'s default action std {default} and hold every std of TACO_TUNED_STD "
                         f"(for methods of TACO_METHODS), got {TACO_STDS} and {TACO_TUNED_STD}")
    if std == default:
        return c.fit(HUSKY, method, seed)
    return c.fit(HUSKY, method, seed, label=f"{method}-std{std:g}", action_std=std)


def _taco_tuning_jobs(c: Context) -> dict[str, Job]:
    """Each TACO variant of :data:`TACO_METHODS` on the Husky at each std of :data:`TACO_STDS`."""
    return {f"{m} std {sd:g}/s{s}": _taco_job(c, s, sd, m) for s in c.profile.seeds for m in TACO_METHODS for sd in TACO_STDS}


def _val(r: dict | None, key: str) -> float | None:
    return None if r is None else (r.get("val") or {}).get(key)


def _taco_tuning_report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    rows = []
    for m in TACO_METHODS:
        block, vals = [], {}
        for sd in TACO_STDS:
            runs = _runs(results, f"{m} std {sd:g}", seeds)
            val, test = [_val(r, "val_label_acc") for r in runs], [_test(r, "label_accuracy") for r in runs]
            vals[sd] = val
            block.append({"method": _display_name(m), "action std": f"{sd:g}" + (" (reference)" if sd == TACO_STDS[0] else ""),
                          "validation label accuracy": _stat(val, True), "per seed (validation, %)": _per_seed(val, True),
                          "test label accuracy": _stat(test, True), "per seed (test, %)": _per_seed(test, True),
                          "seeds": sum(v is not None for v in val)})
        # compared on the seeds every std has run (the same splits), so a missing seed cannot decide it
        paired = [i for i in range(len(seeds)) if all(vals[sd][i] is not None for sd in TACO_STDS)]
        means = {sd: float(np.mean([vals[sd][i] for i in paired])) for sd in TACO_STDS} if paired else {}
        chosen = max(means, key=means.get) if means else None
        for row, sd in zip(block, TACO_STDS):
            row["chosen (highest validation)"] = "-" if chosen is None else ("yes" if sd == chosen else "no") + f" ({len(paired)} seeds)"
        rows += block
    table = Table("TACO (MLP, RNN) on the Husky: the action std, chosen on the validation demos (mean +- std over seeds)",
                  ["method", "action std", "validation label accuracy", "per seed (validation, %)", "test label accuracy", "per seed (test, %)",
                   "seeds", "chosen (highest validation)"], rows,
                  ["Validation: the demos each fit holds out of its train split, at the epoch whose weights it keeps (lowest validation NLL). "
                   "Chosen, per method: the highest mean validation accuracy over the seeds every std has run (their number in brackets). "
                   "The test column is shown, not used to choose. Same splits as Table I (split seed = seed)."])
    return [table], []


# ---------------------------------------------------------------- husky-discovery (Figure 4)


def _discovery_preset(primitive: str) -> str:
    return "husky-gap-long" if primitive == "lift" else "husky-gap"


HUSKY_PRIMITIVES = ("reach", "grasp", "lift")


def _husky_discovery_jobs(c: Context) -> dict[str, Job]:
    jobs = {}
    for s in c.profile.seeds:
        jobs[f"full/s{s}"] = c.husky_frozen(s)
        for n in HUSKY_PRIMITIVES:
            jobs[f"missing {n}/s{s}"] = c.pico(HUSKY, s, _discovery_preset(n), label=f"missing_{n}", missing=[n])
    return jobs


def _gap_ratio(gap: dict | None, full: dict | None, name: str) -> float | None:
    if gap is None or full is None:
        return None
    g, f = gap["test"]["primitive_mse"].get(name), full["test"]["primitive_mse"].get(name)
    return None if g is None or not f else g / f


def _husky_discovery_report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    full = _runs(results, "full", seeds)
    rows = [{**_method_row("full library", full, "96%", "0.053"), "gap primitive MSE / pretrained": "-"}]
    for n in HUSKY_PRIMITIVES:
        runs = _runs(results, f"missing {n}", seeds)
        row = _method_row(f"{n} missing ({_discovery_preset(n)})", runs, "~96%", "-")
        row["gap primitive MSE / pretrained"] = _stat([_gap_ratio(g, f, n) for g, f in zip(runs, full)], False)
        rows.append(row)
    table = Table("Figure 4: Husky, one primitive replaced by a gap primitive (test split, mean +- std over seeds)",
                  TABLE_COLUMNS + ["gap primitive MSE / pretrained"], rows,
                  ["The gap primitive starts random and learns the missing behavior from reconstruction alone; it is matched to the "
                   "missing label by the Hungarian method. Its MSE is its own action's on the steps of the primitive it replaced."])
    bars = {r["method"]: ([_test(x, "label_accuracy") for x in _runs(results, key, seeds)], [_test(x, "action_mse") for x in _runs(results, key, seeds)])
            for r, key in zip(rows, ["full"] + [f"missing {n}" for n in HUSKY_PRIMITIVES])}
    figs = [figures.bars(bars, out / "discovery.png", "Husky: label accuracy and action MSE with one primitive missing (std over seeds)")]
    traces = {f"{n} missing": results.get(f"missing {n}/s{seeds[0]}") for n in HUSKY_PRIMITIVES}
    figs.append(figures.label_traces({"full library": results.get(f"full/s{seeds[0]}"), **traces}, out / "label_traces.png",
                                     f"Husky test demo, seed {seeds[0]}: with one primitive missing"))
    return [table], [f for f in figs if f]


# ---------------------------------------------------------------- dial-table (Table II)

DIAL_PAPER = {"taco-mlp": ("47%", "0.55"), "taco-rnn": ("NaN", "NaN"), "ctc-mlp": ("31%", "0.57"), "ctc-rnn": ("29%", "0.58")}


def _dial_table_jobs(c: Context) -> dict[str, Job]:
    jobs = {}
    for s in c.profile.seeds:
        jobs[f"pico-causal/s{s}"] = c.pico(DIAL, s, "dial-causal")
        jobs[f"pico-bidirectional/s{s}"] = c.pico(DIAL, s, "dial-bidirectional")
        for m in BASELINES:
            jobs[f"{m}/s{s}"] = c.fit(DIAL, m, s)
    return jobs


def _dial_table_report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    rows = [_method_row("PICO causal (the policy)", _runs(results, "pico-causal", seeds), "65%", "0.0061"),
            _method_row("PICO bidirectional (offline)", _runs(results, "pico-bidirectional", seeds), "-", "-")]
    rows += [_method_row(_display_name(m), _runs(results, m, seeds), *DIAL_PAPER[m]) for m in BASELINES]
    table = Table("Table II: Jaco dial, 4 keys of 10 shuffled every episode (test split, mean +- std over seeds)", TABLE_COLUMNS, rows,
                  ["PICO causal sees only the past (as a policy does); the bidirectional model, TACO and CTC label a whole demo offline, "
                   "and TACO and CTC are given its 4-digit sketch."])
    return [table], []


# ---------------------------------------------------------------- closed-loop (beyond the paper)

CLOSED_LOOP_PRESETS = {HUSKY: "husky-closed-loop", DIAL: "dial-closed-loop"}


#: the closed-loop tables' policies (job key, row name, the figure's bar label); the tuned TACO only on the Husky (where
#: ``taco-tuning`` chose its std) and only undisturbed
POLICY_NAMES = (("expert", "scripted expert", "expert"), ("pico", "PICO ({preset})", "PICO"), ("taco-mlp", "TACO (MLP)", "TACO"),
                ("taco-mlp tuned", f"TACO (MLP), action std {TACO_TUNED_STD['taco-mlp']:g} (tuned)", f"TACO std {TACO_TUNED_STD['taco-mlp']:g}"),
                ("bc", "plain BC (GRU, control features)", "plain BC"))


def _with_tuned_taco(env: str, disturbed: bool) -> bool:
    """Whether a closed-loop table of ``env`` has the tuned TACO row (the Husky, undisturbed)."""
    return env == HUSKY and not disturbed


def _policies(c: Context, env: str, s: int, disturbed: bool = False) -> dict[str, Job]:
    """The closed-loop table's trained policies of one env and seed (the keys of :data:`POLICY_NAMES` but the expert)."""
    preset = CLOSED_LOOP_PRESETS[env]
    jobs = {"pico": c.pico(env, s, preset), "taco-mlp": c.fit(env, "taco-mlp", s)}
    if _with_tuned_taco(env, disturbed):
        jobs["taco-mlp tuned"] = _taco_job(c, s, TACO_TUNED_STD["taco-mlp"])  # Table I's tuned TACO run
    return {**jobs, "bc": c.fit(env, "bc", s, preset, label=f"bc_{preset}")}


def _settings(disturbed: bool) -> list[tuple[str, str | None]]:
    """(env, disturbance) pairs: each env undisturbed, or each env under each of its disturbances (``env.disturbances``)."""
    return [(env, d) for env in (HUSKY, DIAL) for d in (env_class(env).disturbances if disturbed else (None,))]


#: env -> (disturbance, share of disturbed demos, preset) PICO is also trained under, in the disturbances table: the preset on
#: as many demos collected under that env option (the disturbed ones hold the expert's recoveries). On the Husky after a drop
#: the plain policy stays in lift; with a drop in every demo it learns to leave lift at the drop's height even without one.
#: ``husky-closed-loop-grip`` lets the metacontroller see the grasp timer (the filtered gripper command), which the
#: ``husky-closed-loop`` policies trained on the drop demos miss (they stay in grasp where the expert lifts)
RECOVERY_DEMOS = {HUSKY: (("drop", 1.0, "husky-closed-loop"), ("drop", 0.5, "husky-closed-loop"), ("drop", 0.5, "husky-closed-loop-grip"))}


def _variant(preset: str) -> str:
    """What a preset adds to its env's closed-loop preset: ``husky-closed-loop-grip`` -> ``grip``, the preset itself -> ``''``."""
    base = next((b for b in CLOSED_LOOP_PRESETS.values() if preset.startswith(b)), "")
    return preset.removeprefix(base).lstrip("-")


def _recovery(disturbance: str, p: float, preset: str) -> str:
    """The table's key of PICO (``preset``) trained on demos with ``disturbance`` in a share ``p`` of them."""
    variant = _variant(preset)
    return f"pico-{variant + '-' if variant else ''}{disturbance.replace('_', '-')}{'' if p == 1.0 else f'-p{p:g}'}-demos"


def _recovery_name(disturbance: str, p: float, preset: str) -> str:
    return f"PICO ({preset}) trained on {disturbance} demos" + ("" if p == 1.0 else f" ({p:.0%} of them; the rest undisturbed)")


def _recovery_label(disturbance: str, p: float, preset: str) -> str:
    """The figure's short name of :func:`_recovery_name`'s row (``PICO grip, drop demos 50%``)."""
    variant = _variant(preset)
    return f"PICO{' ' + variant if variant else ''}, {disturbance.replace('_', ' ')} demos" + ("" if p == 1.0 else f" {p:.0%}")


def _closed_loop_jobs(c: Context, disturbed: bool = False) -> dict[str, Job]:
    jobs = {}
    for env, d in _settings(disturbed):
        tag = _short(env) if d is None else f"{_short(env)}/{d}"
        for s in c.profile.seeds:
            jobs[f"{tag}/expert/s{s}"] = c.expert(env, s, d)
            for key, fit in _policies(c, env, s, disturbed).items():
                jobs[f"{tag}/{key}/s{s}"] = c.rollout(fit, s, d, trace=d is not None and key == "pico" and s == c.profile.seeds[0])
    for env, (u, p, preset), s in [(env, x, s) for env, under in RECOVERY_DEMOS.items() for x in under for s in c.profile.seeds] if disturbed else ():
        fit = c.pico(data_key(env, u, p), s, preset)
        for d in (None, *env_class(env).disturbances):
            tag = _short(env) if d is None else f"{_short(env)}/{d}"
            jobs[f"{tag}/{_recovery(u, p, preset)}/s{s}"] = c.rollout(fit, s, d, trace=d == u and s == c.profile.seeds[0], disturbed_demos=True)
    return jobs


def _closed_loop_report(c: Context, results, out: Path, disturbed: bool = False):
    seeds = c.profile.seeds
    rows, bars = [], {}
    policies = {env: [x for x in POLICY_NAMES if x[0] != "taco-mlp tuned" or _with_tuned_taco(env, disturbed)] for env in (HUSKY, DIAL)}
    recovery = {env: [(_recovery(*x), _recovery_name(*x), _recovery_label(*x)) for x in under] for env, under in (RECOVERY_DEMOS.items() if disturbed else ())}
    settings = [(env, None, recovery[env]) for env in recovery] + [(env, d, [*policies[env], *recovery.get(env, [])]) for env, d in _settings(disturbed)]
    for env, d, named in sorted(settings, key=lambda x: (x[0] != HUSKY, x[1] is not None)):
        tag = _short(env) if d is None else f"{_short(env)}/{d}"
        for key, name, label in named:
            name = name.format(preset=CLOSED_LOOP_PRESETS[env])
            runs = _runs(results, f"{tag}/{key}", seeds)
            succ = [None if r is None else r["success_rate"] for r in runs]
            fails: dict[str, int] = {}
            for r in runs:
                for k, v in (r or {}).get("outcomes", {}).items():
                    if k != "success" and v:
                        fails[k] = fails.get(k, 0) + v
            rows.append({"env": tag, "policy": name, "success": _stat(succ, True), "seeds": sum(v is not None for v in succ),
                         "per seed (%)": _per_seed(succ, True), "failures (all seeds)": ", ".join(f"{k} {v}" for k, v in fails.items()) or "none"})
            bars.setdefault(tag, {})[label] = succ
    what = "under each env's disturbances (env option `disturbance`, once per episode)" if disturbed else "undisturbed"
    notes = ["The expert runs the same episodes. TACO's sub-policies follow the env's task sketch and stop by their stop heads. "
             "The policies are the same trained models in both closed-loop tables (trained on undisturbed demos); TACO (MLP) at the "
             "reference's action std, and on the Husky undisturbed also at the std `taco-tuning` chose (Table I's tuned row, the same runs)."]
    if disturbed:
        notes.append("Except the rows 'trained on ... demos': PICO with the preset the row names on as many demos collected under that disturbance "
                     "(in every demo, or in the share given; a disturbed demo holds the expert's recovery), rolled out undisturbed (the first "
                     "rows) and under each disturbance in every episode.")
    table = Table(f"Closed loop, {what}: full-task success over {c.profile.rollouts} episodes per seed (evaluate_policy; env seeds "
                  f"{ENV_SEED_BASE} + seed, never used for a demo)", ["env", "policy", "success", "seeds", "per seed (%)", "failures (all seeds)"],
                  rows, notes)
    name = "disturbances" if disturbed else "closed_loop"
    figs = [figures.success_bars(bars, out / f"{name}.png", f"Closed-loop success, {what} (std over seeds)")]
    if disturbed:
        s0 = seeds[0]
        traces = {tag: (results.get(f"{tag}/pico/s{s0}") or {}).get("trace") for env, d in _settings(True)
                  for tag in [f"{_short(env)}/{d}"]}
        traces.update({f"{_short(env)}/{u}, {key}": (results.get(f"{_short(env)}/{u}/{key}/s{s0}") or {}).get("trace")
                       for env, under in RECOVERY_DEMOS.items() for u, p, preset in under for key in [_recovery(u, p, preset)]})
        figs.append(figures.recovery_traces(traces, out / "recovery_traces.png",
                                            f"PICO (seed {s0}) under each disturbance: its primitive and the one the shadowing expert needs"))
    return [table], [f for f in figs if f]


# ---------------------------------------------------------------- husky-count, dial-count, library-growth (beyond the paper)

#: (case, missing primitives, start from the pretrained library?) -> the true number of new primitives
HUSKY_COUNT_CASES = (("nothing missing", (), True), ("reach missing", ("reach",), True), ("grasp missing", ("grasp",), True),
                     ("lift missing", ("lift",), True), ("grasp and lift missing", ("grasp", "lift"), True), ("no library", (), False))
#: the dial's search grows its gap primitives by hard EM with the library frozen (``--search em``, scored by each step's closest
#: primitive): started from random weights inside a PICO fit, one gap primitive averaged several digits and the next one starved
#: (docs/results.md); the Husky keeps the PICO search its recorded results were measured with
DIAL_COUNT_SEARCH = "em"
#: ``--em-window`` of the dial's search: each step on its own (25, averaging the errors over 25 steps, was tried on seed 0 with
#: two digits missing and changed nothing; docs/results.md says how to rerun it)
DIAL_COUNT_EM_WINDOW = 1
DIAL_COUNT_CASES = tuple((f"{n} digit{'s' if n != 1 else ''} missing", tuple(f"press_{d}" for d in range(1, n + 1)), True) for n in range(4))


def _husky_count_preset(missing: tuple[str, ...], library: bool) -> str:
    return "husky-gap-long" if "lift" in missing or not library else "husky-gap"


def _count_label(case: str) -> str:
    return "count_" + case.replace(" missing", "").replace(" ", "_")


def _husky_count_job(c: Context, s: int, case: str, missing, library: bool) -> Job:
    return c.discover(HUSKY, s, _husky_count_preset(missing, library), _count_label(case), missing, library)


def _count_jobs(c: Context, env: str) -> dict[str, Job]:
    cases = HUSKY_COUNT_CASES if env == HUSKY else DIAL_COUNT_CASES
    jobs = {}
    for case, missing, library in cases:
        for s in c.profile.seeds:
            if env == HUSKY:
                jobs[f"{case}/s{s}"] = _husky_count_job(c, s, case, missing, library)
            else:  # the EM search fits PICO for the count it chose only: the run told the count is a fit of its own
                jobs[f"{case}/s{s}"] = c.discover(DIAL, s, "dial-gap", _count_label(case), missing, search=DIAL_COUNT_SEARCH,
                                                        em_window=DIAL_COUNT_EM_WINDOW)
                jobs[f"{case}/told/s{s}"] = c.pico(DIAL, s, "dial-gap", f"told_{_count_label(case)[6:]}", **({"missing": list(missing)} if missing else {}))
    return jobs


def _told(r: dict | None, n: int) -> dict | None:
    """The search's candidate with the true count ``n`` (the run that was told the count), when the search fitted it."""
    x = None if r is None else next((x for x in r.get("candidates", []) if x["new"] == n), None)
    return x if x is not None and x.get("test") else None


def _count_report(c: Context, results, out: Path, env: str):
    seeds = c.profile.seeds
    cases = HUSKY_COUNT_CASES if env == HUSKY else DIAL_COUNT_CASES
    rows, right_all = [], []
    for case, missing, library in cases:
        true = len(missing) if library else len(HUSKY_PRIMITIVES)
        runs = _runs(results, case, seeds)
        chosen = [None if r is None else r["chosen"] for r in runs]
        right = [x == true for x in chosen if x is not None]
        right_all += right
        h_found = [_test(r, "hungarian_accuracy") for r in runs]
        told = _runs(results, f"{case}/told", seeds) if env == DIAL else [_told(r, true) for r in runs]
        h_told = [_test(r, "hungarian_accuracy") for r in told]
        diffs = [a - b for a, b in zip(h_found, h_told) if a is not None and b is not None]
        rows.append({"case": case, "true count": true, "found (per seed)": " / ".join("-" if x is None else str(x) for x in chosen),
                     "right count": f"{sum(right)} of {len(right)}" if right else "-",
                     "hungarian accuracy (found count)": _stat(h_found, True), "hungarian accuracy (told the count)": _stat(h_told, True),
                     "found - told (points)": _stat([100 * d for d in diffs], False) if diffs else "-"})
    preset = "husky-gap / husky-gap-long" if env == HUSKY else "dial-gap"
    settings = DiscoverConfig()
    table = Table(f"{'Husky' if env == HUSKY else 'Dial'}: how many primitives are missing? (`pico-train discover`, {preset}; right count in "
                  f"{sum(right_all)} of {len(right_all)} (case, seed) pairs)",
                  ["case", "true count", "found (per seed)", "right count", "hungarian accuracy (found count)", "hungarian accuracy (told the count)",
                   "found - told (points)"], rows,
                  [f"Grow one gap primitive at a time: accept one more if the validation reconstruction MSE "
                   + ("(the chosen primitive's action at each step, `--score chosen`; each candidate a PICO fit, `--search pico`)" if env == HUSKY
                      else f"(the closest primitive's action at each step; the gap primitives grown by hard EM with the library frozen, "
                           f"`--search {DIAL_COUNT_SEARCH}`, then one PICO fit for the chosen count)")
                   + f" falls by {settings.margin:.0%} or more and "
                   f"every gap primitive wins {settings.min_share:.0%} of the validation steps (trainers/discovery.py). 'Told the count' is "
                   + ("the search's own candidate with the true count (the same fit as `fit --new-primitives N`), '-' where the search stopped before it."
                      if env == HUSKY else "`fit --preset dial-gap --missing ...` (random gap primitives, the paper's gap fit), a job of its own."),
                   "Targets: the right count in 90% of the pairs; Hungarian accuracy within 2 points of the told run."])
    curves = {case: (len(missing) if library else len(HUSKY_PRIMITIVES), _runs(results, case, seeds)) for case, missing, library in cases}
    figs = [figures.count_curves(curves, out / "counts.png", f"{'Husky' if env == HUSKY else 'Dial'}: validation MSE per candidate count")]
    return [table], [f for f in figs if f]


def _growth_jobs(c: Context) -> dict[str, Job]:
    jobs = {}
    for s in c.profile.seeds:
        first = _husky_count_job(c, s, "lift missing", ("lift",), True)
        jobs[f"add/s{s}"] = first
        jobs[f"add again/s{s}"] = c.discover(HUSKY, s, "husky-gap", "regrow_lift", library=first)
        jobs[f"pretrained/s{s}"] = c.husky_frozen(s)
    return jobs


def _growth_report(c: Context, results, out: Path):
    rows = []
    for s in c.profile.seeds:
        first, again, pre = results.get(f"add/s{s}"), results.get(f"add again/s{s}"), results.get(f"pretrained/s{s}")
        grown = _told(again, 0)
        second = "-" if again is None else ("- (the first add found nothing)" if again.get("chosen") is None else str(again["chosen"]))
        rows.append({"seed": s, "first add: primitives added": "-" if first is None else f"{first['chosen']} {first['new_names']}",
                     "second add (same data): added": second,
                     "label accuracy, grown library": _stat([None if grown is None else grown["test"].get("label_accuracy")], True),
                     "label accuracy, pretrained library": _stat([_test(pre, "label_accuracy")], True)})
    table = Table("A library that grows: Husky library without lift, `library add` of the Husky demos (which contain lift), then the same data again",
                  ["seed", "first add: primitives added", "second add (same data): added", "label accuracy, grown library",
                   "label accuracy, pretrained library"], rows,
                  ["Expected: exactly one primitive the first time, none the second. 'Grown library': PICO with the grown library frozen "
                   "(the second search's 0-new candidate; the new primitive is matched to lift by the Hungarian method); "
                   "'pretrained': Table I's PICO (husky-frozen) on the same split."])
    return [table], []


# ---------------------------------------------------------------- latent (Figure 5)


def _latent_jobs(c: Context) -> dict[str, Job]:
    s = c.profile.seeds[0]
    fit = c.husky_frozen(s)
    return {"latent": Job.make("latent", f"husky__latent__s{s}", {"data": c.data[HUSKY].path, "data_sha256": c.data[HUSKY].sha256, "seed": s}, fit=fit)}


def _latent_report(c: Context, results, out: Path):
    r = results.get("latent")
    rows = [] if r is None else [{"projection": "PCA", "explained variance (2 components)": f"{100 * sum(r['explained']):.1f}%",
                                  "points": len(r["labels"])}]
    table = Table("Figure 5: the metacontroller's states over the Husky test demos, projected to 2-D", ["projection", "explained variance (2 components)", "points"],
                  rows, ["Coloured by ground-truth primitive; t-SNE as well when scikit-learn is installed."])
    return [table], [f for f in [figures.latent(r, out / "latent.png")] if f]


# ---------------------------------------------------------------- demo (the README's main job)


#: the demo's runs train for fewer epochs than the tables' (PICO's preset: 40, the baselines' per-env defaults: 30), to fit in a few minutes
DEMO_PICO_EPOCHS = {"epochs": 20}
DEMO_TACO_EPOCHS = {"epochs": 10}
DEMO_CTC_EPOCHS = {"epochs": 10, "bc_epochs": 10}


def _demo_jobs(c: Context) -> dict[str, Job]:
    s = c.profile.seeds[0]
    pico, taco = c.pico(HUSKY, s, "husky-closed-loop", **DEMO_PICO_EPOCHS), c.fit(HUSKY, "taco-mlp", s, **DEMO_TACO_EPOCHS)
    return {f"pico/s{s}": pico, f"taco-mlp/s{s}": taco, f"ctc-mlp/s{s}": c.fit(HUSKY, "ctc-mlp", s, **DEMO_CTC_EPOCHS),
            f"pico rollout/s{s}": c.rollout(pico, s), f"taco-mlp rollout/s{s}": c.rollout(taco, s)}


def _demo_report(c: Context, results, out: Path):
    s = c.profile.seeds[0]
    rows = []
    for key, name, paper in (("pico", "PICO (husky-closed-loop)", "96%"), ("taco-mlp", "TACO (MLP)", "74%"), ("ctc-mlp", "CTC (MLP)", "25%")):
        fit, roll = results.get(f"{key}/s{s}"), results.get(f"{key} rollout/s{s}")
        rows.append({"method": name, "paper label accuracy": paper, "label accuracy": _stat([_test(fit, "label_accuracy")], True),
                     "action MSE": _stat([_test(fit, "action_mse")], False),
                     "closed-loop success": "- (not a policy)" if key == "ctc-mlp" else _stat([None if roll is None else roll["success_rate"]], True)})
    table = Table(f"Husky, {c.data[HUSKY].demos} demos, seed {s}: test-split labels and actions, then {c.profile.rollouts} closed-loop episodes",
                  ["method", "paper label accuracy", "label accuracy", "action MSE", "closed-loop success"], rows,
                  ["A small, fast version of `pico-train experiment husky-table` and `closed-loop` (docs/results.md has the full runs)."])
    traces = {name: results.get(f"{key}/s{s}") for name, key in (("PICO", "pico"), ("TACO (MLP)", "taco-mlp"), ("CTC (MLP)", "ctc-mlp"))}
    return [table], [f for f in [figures.label_traces(traces, out / "label_traces.png", f"Husky test demo, seed {s}: predicted vs ground truth")] if f]


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment("husky-table", "Table I: PICO (frozen library), TACO and CTC (MLP, RNN) on the Husky", _husky_table_jobs, _husky_table_report, (HUSKY,)),
        Experiment("taco-tuning", "beyond the paper: TACO's action std on the Husky, chosen on validation demos (Table I's baseline, tuned)",
                   _taco_tuning_jobs, _taco_tuning_report, (HUSKY,)),
        Experiment("husky-discovery", "Figure 4: full library, then reach, grasp, lift each replaced by a gap primitive", _husky_discovery_jobs,
                   _husky_discovery_report, (HUSKY,)),
        Experiment("dial-table", "Table II: PICO causal and bidirectional, TACO and CTC (MLP, RNN) on the dial", _dial_table_jobs, _dial_table_report, (DIAL,)),
        Experiment("closed-loop", "beyond the paper: success of the expert, PICO, TACO and plain BC on both envs", _closed_loop_jobs,
                   _closed_loop_report, (HUSKY, DIAL)),
        Experiment("disturbances", "beyond the paper: the closed-loop policies under each env's disturbances (cube moved or dropped; arm "
                   "pushed, keys re-shuffled)", lambda c: _closed_loop_jobs(c, True), lambda c, r, o: _closed_loop_report(c, r, o, True),
                   (HUSKY, DIAL, *dict.fromkeys(data_key(env, u, p) for env, under in RECOVERY_DEMOS.items() for u, p, _ in under))),
        Experiment("husky-count", "beyond the paper: how many primitives are missing (0, 1, 2, or no library) on the Husky, found by `discover`",
                   lambda c: _count_jobs(c, HUSKY), lambda c, r, o: _count_report(c, r, o, HUSKY), (HUSKY,)),
        Experiment("dial-count", "beyond the paper: how many digits are missing (0 to 3) on the dial, found by `discover`",
                   lambda c: _count_jobs(c, DIAL), lambda c, r, o: _count_report(c, r, o, DIAL), (DIAL,)),
        Experiment("library-growth", "beyond the paper: a Husky library without lift grows by exactly one primitive, then by none",
                   _growth_jobs, _growth_report, (HUSKY,)),
        Experiment("latent", "Figure 5: the metacontroller's hidden states, projected to 2-D", _latent_jobs, _latent_report, (HUSKY,)),
        Experiment("demo", "the main job: PICO, TACO and CTC side by side on a small Husky dataset, and closed loop", _demo_jobs, _demo_report,
                   (HUSKY,), in_all=False),
    )
}

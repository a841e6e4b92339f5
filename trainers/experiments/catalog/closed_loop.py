"""``closed-loop`` and ``disturbances``: closed-loop success of the expert, PICO, TACO and BC, undisturbed and under each env's disturbances."""

from __future__ import annotations

from pathlib import Path

from pico_gym import env_class
from trainers.experiments import figures
from trainers.experiments.catalog.base import (
    DIAL,
    HUSKY,
    Context,
    Experiment,
    Table,
    data_key,
    per_seed_text,
    seed_runs,
    short_name,
    stat_text,
)
from trainers.experiments.catalog.taco_tuning import TACO_TUNED_STD, taco_job
from trainers.experiments.store import ENV_SEED_BASE, Job

CLOSED_LOOP_PRESETS = {HUSKY: "husky-closed-loop", DIAL: "dial-closed-loop"}


#: the closed-loop tables' policies (job key, row name, the figure's bar label); the tuned TACO only on the Husky (where
#: ``taco-tuning`` chose its std) and only undisturbed
POLICY_NAMES = (
    ("expert", "scripted expert", "expert"),
    ("pico", "PICO ({preset})", "PICO"),
    ("taco-mlp", "TACO (MLP)", "TACO"),
    (
        "taco-mlp tuned",
        f"TACO (MLP), action std {TACO_TUNED_STD['taco-mlp']:g} (tuned)",
        f"TACO std {TACO_TUNED_STD['taco-mlp']:g}",
    ),
    ("bc", "plain BC (GRU, control features)", "plain BC"),
)


def _with_tuned_taco(env: str, disturbed: bool) -> bool:
    """Whether a closed-loop table of ``env`` has the tuned TACO row (the Husky, undisturbed)."""
    return env == HUSKY and not disturbed


def _policies(c: Context, env: str, s: int, disturbed: bool = False) -> dict[str, Job]:
    """The closed-loop table's trained policies of one env and seed (the keys of
    [`POLICY_NAMES`][trainers.experiments.catalog.closed_loop.POLICY_NAMES] but the expert)."""
    preset = CLOSED_LOOP_PRESETS[env]
    jobs = {"pico": c.pico(env, s, preset), "taco-mlp": c.fit(env, "taco-mlp", s)}
    if _with_tuned_taco(env, disturbed):
        jobs["taco-mlp tuned"] = taco_job(c, s, TACO_TUNED_STD["taco-mlp"])  # Table I's tuned TACO run
    return {**jobs, "bc": c.fit(env, "bc", s, preset, label=f"bc_{preset}")}


def _settings(disturbed: bool) -> list[tuple[str, str | None]]:
    """(env, disturbance) pairs: each env undisturbed, or each env under each of its disturbances (``env.disturbances``)."""
    return [(env, d) for env in (HUSKY, DIAL) for d in (env_class(env).disturbances if disturbed else (None,))]


#: env -> (disturbance, share of disturbed demos, preset) PICO is also trained under, in the disturbances table: the preset on
#: as many demos collected under that env option (the disturbed ones hold the expert's recoveries). On the Husky after a drop
#: the plain policy stays in lift; with a drop in every demo it learns to leave lift at the drop's height even without one.
#: ``husky-closed-loop-grip`` lets the metacontroller see the grasp timer (the filtered gripper command), which the
#: ``husky-closed-loop`` policies trained on the drop demos miss (they stay in grasp where the expert lifts)
RECOVERY_DEMOS = {
    HUSKY: (
        ("drop", 1.0, "husky-closed-loop"),
        ("drop", 0.5, "husky-closed-loop"),
        ("drop", 0.5, "husky-closed-loop-grip"),
    )
}


def _variant(preset: str) -> str:
    """What a preset adds to its env's closed-loop preset: ``husky-closed-loop-grip`` -> ``grip``, the preset itself -> ``''``."""
    base = next((b for b in CLOSED_LOOP_PRESETS.values() if preset.startswith(b)), "")
    return preset.removeprefix(base).lstrip("-")


def _recovery(disturbance: str, p: float, preset: str) -> str:
    """The table's key of PICO (``preset``) trained on demos with ``disturbance`` in a share ``p`` of them."""
    variant = _variant(preset)
    return (
        f"pico-{variant + '-' if variant else ''}{disturbance.replace('_', '-')}{'' if p == 1.0 else f'-p{p:g}'}-demos"
    )


def _recovery_name(disturbance: str, p: float, preset: str) -> str:
    return f"PICO ({preset}) trained on {disturbance} demos" + (
        "" if p == 1.0 else f" ({p:.0%} of them; the rest undisturbed)"
    )


def _recovery_label(disturbance: str, p: float, preset: str) -> str:
    """The figure's short name of [`_recovery_name`][trainers.experiments.catalog.closed_loop._recovery_name]'s row
    (``PICO grip, drop demos 50%``)."""
    variant = _variant(preset)
    return f"PICO{' ' + variant if variant else ''}, {disturbance.replace('_', ' ')} demos" + (
        "" if p == 1.0 else f" {p:.0%}"
    )


def _closed_loop_jobs(c: Context, disturbed: bool = False) -> dict[str, Job]:
    jobs = {}
    for env, d in _settings(disturbed):
        tag = short_name(env) if d is None else f"{short_name(env)}/{d}"
        for s in c.profile.seeds:
            jobs[f"{tag}/expert/s{s}"] = c.expert(env, s, d)
            for key, fit in _policies(c, env, s, disturbed).items():
                jobs[f"{tag}/{key}/s{s}"] = c.rollout(
                    fit, s, d, trace=d is not None and key == "pico" and s == c.profile.seeds[0]
                )
    for env, (u, p, preset), s in (
        [(env, x, s) for env, under in RECOVERY_DEMOS.items() for x in under for s in c.profile.seeds]
        if disturbed
        else ()
    ):
        fit = c.pico(data_key(env, u, p), s, preset)
        for d in (None, *env_class(env).disturbances):
            tag = short_name(env) if d is None else f"{short_name(env)}/{d}"
            jobs[f"{tag}/{_recovery(u, p, preset)}/s{s}"] = c.rollout(
                fit, s, d, trace=d == u and s == c.profile.seeds[0], disturbed_demos=True
            )
    return jobs


def _closed_loop_report(c: Context, results, out: Path, disturbed: bool = False):
    seeds = c.profile.seeds
    rows, bars = [], {}
    policies = {
        env: [x for x in POLICY_NAMES if x[0] != "taco-mlp tuned" or _with_tuned_taco(env, disturbed)]
        for env in (HUSKY, DIAL)
    }
    recovery = {
        env: [(_recovery(*x), _recovery_name(*x), _recovery_label(*x)) for x in under]
        for env, under in (RECOVERY_DEMOS.items() if disturbed else ())
    }
    settings = [(env, None, recovery[env]) for env in recovery] + [
        (env, d, [*policies[env], *recovery.get(env, [])]) for env, d in _settings(disturbed)
    ]
    for env, d, named in sorted(settings, key=lambda x: (x[0] != HUSKY, x[1] is not None)):
        tag = short_name(env) if d is None else f"{short_name(env)}/{d}"
        for key, name, label in named:
            name = name.format(preset=CLOSED_LOOP_PRESETS[env])
            runs = seed_runs(results, f"{tag}/{key}", seeds)
            succ = [None if r is None else r["success_rate"] for r in runs]
            fails: dict[str, int] = {}
            for r in runs:
                for k, v in (r or {}).get("outcomes", {}).items():
                    if k != "success" and v:
                        fails[k] = fails.get(k, 0) + v
            rows.append(
                {
                    "env": tag,
                    "policy": name,
                    "success": stat_text(succ, True),
                    "seeds": sum(v is not None for v in succ),
                    "per seed (%)": per_seed_text(succ, True),
                    "failures (all seeds)": ", ".join(f"{k} {v}" for k, v in fails.items()) or "none",
                }
            )
            bars.setdefault(tag, {})[label] = succ
    what = "under each env's disturbances (env option `disturbance`, once per episode)" if disturbed else "undisturbed"
    notes = [
        "The expert runs the same episodes. TACO's sub-policies follow the env's task sketch and stop by their stop heads. "
        "The policies are the same trained models in both closed-loop tables (trained on undisturbed demos); TACO (MLP) at the "
        "reference's action std, and on the Husky undisturbed also at the std `taco-tuning` chose (Table I's tuned row, the same runs)."
    ]
    if disturbed:
        notes.append(
            "Except the rows 'trained on ... demos': PICO with the preset the row names on as many demos collected under that disturbance "
            "(in every demo, or in the share given; a disturbed demo holds the expert's recovery), rolled out undisturbed (the first "
            "rows) and under each disturbance in every episode."
        )
    table = Table(
        f"Closed loop, {what}: full-task success over {c.profile.rollouts} episodes per seed (evaluate_policy; env seeds "
        f"{ENV_SEED_BASE} + seed, never used for a demo)",
        ["env", "policy", "success", "seeds", "per seed (%)", "failures (all seeds)"],
        rows,
        notes,
    )
    name = "disturbances" if disturbed else "closed_loop"
    figs = [figures.success_bars(bars, out / f"{name}.png", f"Closed-loop success, {what} (std over seeds)")]
    if disturbed:
        s0 = seeds[0]
        traces = {
            tag: (results.get(f"{tag}/pico/s{s0}") or {}).get("trace")
            for env, d in _settings(True)
            for tag in [f"{short_name(env)}/{d}"]
        }
        traces.update(
            {
                f"{short_name(env)}/{u}, {key}": (results.get(f"{short_name(env)}/{u}/{key}/s{s0}") or {}).get("trace")
                for env, under in RECOVERY_DEMOS.items()
                for u, p, preset in under
                for key in [_recovery(u, p, preset)]
            }
        )
        figs.append(
            figures.recovery_traces(
                traces,
                out / "recovery_traces.png",
                f"PICO (seed {s0}) under each disturbance: its primitive and the one the shadowing expert needs",
            )
        )
    return [table], [f for f in figs if f]


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "closed-loop",
        "beyond the paper: success of the expert, PICO, TACO and plain BC on both envs",
        _closed_loop_jobs,
        _closed_loop_report,
        (HUSKY, DIAL),
    ),
    Experiment(
        "disturbances",
        "beyond the paper: the closed-loop policies under each env's disturbances (cube moved or dropped; arm "
        "pushed, keys re-shuffled)",
        lambda c: _closed_loop_jobs(c, True),
        lambda c, r, o: _closed_loop_report(c, r, o, True),
        (
            HUSKY,
            DIAL,
            *dict.fromkeys(data_key(env, u, p) for env, under in RECOVERY_DEMOS.items() for u, p, _ in under),
        ),
    ),
)

"""``taco-tuning``: TACO's action std on the Husky, chosen on validation demos (Table I's baseline, tuned)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trainers.core.registry import get_method
from trainers.experiments.catalog.base import (
    HUSKY,
    Context,
    Experiment,
    Table,
    display_name,
    per_seed_text,
    seed_runs,
    stat_text,
    test_metric,
)
from trainers.experiments.store import Job

#: the TACO variants ``taco-tuning`` tunes (Table I's two TACO rows)
TACO_METHODS = ("taco-mlp", "taco-rnn")
#: TACO's action std (normalized action units) tried on the Husky; the first is the reference's, the default of Table I
TACO_STDS = (0.6, 2.0)
#: the std ``taco-tuning`` chose for each variant (highest mean validation label accuracy over seeds 0-4; docs/results.md):
#: Table I's tuned TACO rows
TACO_TUNED_STD = {"taco-mlp": 2.0, "taco-rnn": 2.0}


def taco_job(c: Context, seed: int, std: float, method: str = "taco-mlp") -> Job:
    """TACO ``method`` on the Husky at action std ``std``; at the reference std, Table I's TACO job itself (same id)."""
    default = get_method(method).config_class().action_std
    if (
        default != TACO_STDS[0]
        or not set(TACO_TUNED_STD.values()) <= set(TACO_STDS)
        or not set(TACO_TUNED_STD) <= set(TACO_METHODS)
    ):
        raise ValueError(
            f"TACO_STDS must start with {method}'s default action std {default} and hold every std of TACO_TUNED_STD "
            f"(for methods of TACO_METHODS), got {TACO_STDS} and {TACO_TUNED_STD}"
        )
    if std == default:
        return c.fit(HUSKY, method, seed)
    return c.fit(HUSKY, method, seed, label=f"{method}-std{std:g}", action_std=std)


def _taco_tuning_jobs(c: Context) -> dict[str, Job]:
    """Each TACO variant of [`TACO_METHODS`][trainers.experiments.catalog.taco_tuning.TACO_METHODS] on the Husky at each
    std of [`TACO_STDS`][trainers.experiments.catalog.taco_tuning.TACO_STDS]."""
    return {
        f"{m} std {sd:g}/s{s}": taco_job(c, s, sd, m) for s in c.profile.seeds for m in TACO_METHODS for sd in TACO_STDS
    }


def val_metric(r: dict | None, key: str) -> float | None:
    return None if r is None else (r.get("val") or {}).get(key)


def _taco_tuning_report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    rows = []
    for m in TACO_METHODS:
        block, vals = [], {}
        for sd in TACO_STDS:
            runs = seed_runs(results, f"{m} std {sd:g}", seeds)
            val, test = [val_metric(r, "val_label_acc") for r in runs], [test_metric(r, "label_accuracy") for r in runs]
            vals[sd] = val
            block.append(
                {
                    "method": display_name(m),
                    "action std": f"{sd:g}" + (" (reference)" if sd == TACO_STDS[0] else ""),
                    "validation label accuracy": stat_text(val, True),
                    "per seed (validation, %)": per_seed_text(val, True),
                    "test label accuracy": stat_text(test, True),
                    "per seed (test, %)": per_seed_text(test, True),
                    "seeds": sum(v is not None for v in val),
                }
            )
        # compared on the seeds every std has run (the same splits), so a missing seed cannot decide it
        paired = [i for i in range(len(seeds)) if all(vals[sd][i] is not None for sd in TACO_STDS)]
        means = {sd: float(np.mean([vals[sd][i] for i in paired])) for sd in TACO_STDS} if paired else {}
        chosen = max(means, key=means.get) if means else None
        for row, sd in zip(block, TACO_STDS):
            row["chosen (highest validation)"] = (
                "-" if chosen is None else ("yes" if sd == chosen else "no") + f" ({len(paired)} seeds)"
            )
        rows += block
    table = Table(
        "TACO (MLP, RNN) on the Husky: the action std, chosen on the validation demos (mean +- std over seeds)",
        [
            "method",
            "action std",
            "validation label accuracy",
            "per seed (validation, %)",
            "test label accuracy",
            "per seed (test, %)",
            "seeds",
            "chosen (highest validation)",
        ],
        rows,
        [
            "Validation: the demos each fit holds out of its train split, at the epoch whose weights it keeps (lowest validation NLL). "
            "Chosen, per method: the highest mean validation accuracy over the seeds every std has run (their number in brackets). "
            "The test column is shown, not used to choose. Same splits as Table I (split seed = seed)."
        ],
    )
    return [table], []


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "taco-tuning",
        "beyond the paper: TACO's action std on the Husky, chosen on validation demos (Table I's baseline, tuned)",
        _taco_tuning_jobs,
        _taco_tuning_report,
        (HUSKY,),
    ),
)

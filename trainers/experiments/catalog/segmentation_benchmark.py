"""``segmentation-benchmark``: every compared method on both envs under both protocols, with the segmentation field's
metrics, in one table; its figure is one test demo per env with each method's segments under the ground truth.

The runs are those of Tables I and II (the same jobs, so they run once): PICO's headline presets and every method of
[`compared_methods`][trainers.experiments.catalog.base.compared_methods]. **K-free** (ours) scores the decoded labels
of the model alone, matched to the true ones (Hungarian; MoF is that accuracy); **K-given** (OMPN's and CompILE's
protocol on the dial) gives each demo's segment count and order and scores where the model puts the boundaries
([`trainers.core.evaluation.k_given_scores`][trainers.core.evaluation.k_given_scores]).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trainers.experiments.catalog.base import (
    DIAL,
    HUSKY,
    Context,
    Experiment,
    Table,
    compared_methods,
    display_name,
    score_text,
    seed_runs,
    short_name,
    stat_text,
)
from trainers.experiments.store import Job

#: PICO's rows: (env, job name prefix, row name, preset)
PICO_ROWS = (
    (HUSKY, "pico", "PICO (frozen library)", "husky-frozen"),
    (DIAL, "pico-causal", "PICO causal (the policy)", "dial-causal"),
    (DIAL, "pico-bidirectional", "PICO bidirectional (offline)", "dial-bidirectional"),
)

COLUMNS = [
    "env",
    "method",
    "K-free MoF",
    "K-free F1 @0 / 1 / 2 / 5",
    "K-free edit",
    "K-free F1 @IoU .10 / .25 / .50",
    "K-given task accuracy",
    "K-given F1 @0 / 1 / 2 / 5",
    "K-given F1 @IoU .10 / .25 / .50",
    "fit time (min)",
    "seeds",
]


def _prefixes() -> list[tuple[str, str, str]]:
    """``(env, job name prefix, row name)`` of every row, PICO's first."""
    rows = [(env, prefix, name) for env, prefix, name, _ in PICO_ROWS]
    return rows + [(env, m, display_name(m)) for env in (HUSKY, DIAL) for m in compared_methods()]


def _jobs(c: Context) -> dict[str, Job]:
    jobs = {}
    for s in c.profile.seeds:
        for env, prefix, _, preset in PICO_ROWS:
            jobs[f"{short_name(env)}/{prefix}/s{s}"] = c.pico(env, s, preset)
        for env in (HUSKY, DIAL):
            for m in compared_methods():
                jobs[f"{short_name(env)}/{m}/s{s}"] = c.fit(env, m, s)
    return jobs


def _scores(r: dict | None) -> tuple[dict | None, dict | None]:
    """(the K-free field block: the decoded labels' where the run has them, else the raw ones'; the K-given block)."""
    if r is None:
        return None, None
    test = r.get("test", {})
    decoded = test.get("decoded") or {}
    kfree = None
    if "field" in decoded or "field" in test:
        src = decoded if "field" in decoded else test
        kfree = {**src["field"], "mof": src.get("hungarian_accuracy"), "f1_5": (src.get("boundary_f1") or {}).get("f1")}
    return kfree, test.get("k_given")


def _join(values: list[list[float | None]]) -> str:
    """``a / b / c`` of per-column means over seeds (two decimals)."""
    return " / ".join(score_text(v).split(" +- ")[0] for v in values)


def _row(env: str, name: str, runs: list[dict | None]) -> dict[str, Any]:
    kfree = [k for k, _ in map(_scores, runs) if k is not None]
    kgiven = [g for _, g in map(_scores, runs) if g is not None]
    done = [r for r in runs if r is not None]

    def col(blocks, key, sub=None):
        return [(b.get(key) or {}).get(sub) if sub is not None else b.get(key) for b in blocks]

    f1_keys = ("0", "1", "2")
    iou_keys = ("0.10", "0.25", "0.50")
    kg_f1_5 = [(b.get("boundary_f1") or {}).get("f1") for b in kgiven]
    minutes = [r.get("wall_s", np.nan) / 60 for r in done]
    return {
        "env": short_name(env),
        "method": name,
        "K-free MoF": stat_text(col(kfree, "mof"), True),
        "K-free F1 @0 / 1 / 2 / 5": _join([col(kfree, "boundary_f1_at", k) for k in f1_keys] + [col(kfree, "f1_5")])
        if kfree
        else "-",
        "K-free edit": stat_text(col(kfree, "edit"), True),
        "K-free F1 @IoU .10 / .25 / .50": _join([col(kfree, "f1_at_iou", k) for k in iou_keys]) if kfree else "-",
        "K-given task accuracy": stat_text(col(kgiven, "task_accuracy"), True),
        "K-given F1 @0 / 1 / 2 / 5": _join([col(kgiven, "boundary_f1_at", k) for k in f1_keys] + [kg_f1_5])
        if kgiven
        else "-",
        "K-given F1 @IoU .10 / .25 / .50": _join([col(kgiven, "f1_at_iou", k) for k in iou_keys]) if kgiven else "-",
        "fit time (min)": f"{np.mean(minutes):.1f}" if minutes else "-",
        "seeds": len(kfree),
    }


def _report(c: Context, results, out: Path):
    from trainers.experiments import figures

    seeds = c.profile.seeds
    rows = [
        _row(env, name, seed_runs(results, f"{short_name(env)}/{prefix}", seeds)) for env, prefix, name in _prefixes()
    ]
    table = Table(
        "Segmentation benchmark: every method on both envs, K-free and K-given (test split, mean over seeds)",
        COLUMNS,
        rows,
        [
            "K-free: the model's own decoded labels, matched to the true ones (Hungarian); MoF is that per-step accuracy. "
            "K-given: each demo's segment count and order given, the boundaries from the model (OMPN's task_acc). "
            "F1 @k: boundary F1 within k steps, one to one; F1 @IoU: segmental F1 at that overlap; edit: segmental edit "
            "score. A run without the field's metrics (measured before they were computed) shows '-'.",
        ],
    )
    s = seeds[0]
    strips = {
        short_name(env): {
            name: results.get(f"{short_name(env)}/{prefix}/s{s}") for env2, prefix, name in _prefixes() if env2 == env
        }
        for env in (HUSKY, DIAL)
    }
    fig = figures.segment_strips(strips, out / "segments.png", f"one test demo per env, seed {s}: decoded segments")
    return [table], [fig] if fig else []


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "segmentation-benchmark",
        "every compared method on both envs, K-free and K-given, the segmentation field's metrics",
        _jobs,
        _report,
        (HUSKY, DIAL),
        in_all=False,  # its block goes on the results page once Tables I and II are rerun with the field's metrics
    ),
)

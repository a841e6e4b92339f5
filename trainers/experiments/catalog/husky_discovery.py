"""``husky-discovery``: the paper's Figure 4, each Husky primitive replaced by a gap primitive in turn."""

from __future__ import annotations

from pathlib import Path

from trainers.experiments import figures
from trainers.experiments.catalog.base import (
    HUSKY,
    TABLE_COLUMNS,
    Context,
    Experiment,
    Table,
    method_row,
    seed_runs,
    stat_text,
    test_metric,
)
from trainers.experiments.store import Job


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
    full = seed_runs(results, "full", seeds)
    rows = [{**method_row("full library", full, "96%", "0.053"), "gap primitive MSE / pretrained": "-"}]
    for n in HUSKY_PRIMITIVES:
        runs = seed_runs(results, f"missing {n}", seeds)
        row = method_row(f"{n} missing ({_discovery_preset(n)})", runs, "~96%", "-")
        row["gap primitive MSE / pretrained"] = stat_text([_gap_ratio(g, f, n) for g, f in zip(runs, full)], False)
        rows.append(row)
    table = Table(
        "Figure 4: Husky, one primitive replaced by a gap primitive (test split, mean +- std over seeds)",
        TABLE_COLUMNS + ["gap primitive MSE / pretrained"],
        rows,
        [
            "The gap primitive starts random and learns the missing behavior from reconstruction alone; it is matched to the "
            "missing label by the Hungarian method. Its MSE is its own action's on the steps of the primitive it replaced."
        ],
    )
    bars = {
        r["method"]: (
            [test_metric(x, "label_accuracy") for x in seed_runs(results, key, seeds)],
            [test_metric(x, "action_mse") for x in seed_runs(results, key, seeds)],
        )
        for r, key in zip(rows, ["full"] + [f"missing {n}" for n in HUSKY_PRIMITIVES])
    }
    figs = [
        figures.bars(
            bars,
            out / "discovery.png",
            "Husky: label accuracy and action MSE with one primitive missing (std over seeds)",
        )
    ]
    traces = {f"{n} missing": results.get(f"missing {n}/s{seeds[0]}") for n in HUSKY_PRIMITIVES}
    figs.append(
        figures.label_traces(
            {"full library": results.get(f"full/s{seeds[0]}"), **traces},
            out / "label_traces.png",
            f"Husky test demo, seed {seeds[0]}: with one primitive missing",
        )
    )
    return [table], [f for f in figs if f]


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "husky-discovery",
        "Figure 4: full library, then reach, grasp, lift each replaced by a gap primitive",
        _husky_discovery_jobs,
        _husky_discovery_report,
        (HUSKY,),
    ),
)

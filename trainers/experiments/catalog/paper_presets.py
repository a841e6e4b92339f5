"""``paper-presets``: the paper's PICO as published (``husky-paper``, ``dial-paper``) beside the headline presets,
one change at a time, so that each change's gain is measured on the same splits and seeds."""

from __future__ import annotations

from pathlib import Path

from trainers.experiments.catalog.base import (
    DIAL,
    HUSKY,
    TABLE_COLUMNS,
    Context,
    Experiment,
    Table,
    method_row,
    seed_runs,
)
from trainers.experiments.store import Job

#: (row key, env, what it changes from the row before it, how to build its job); the first row of an env is its
#: ``paper`` preset, the last causal one its headline preset (the dial's bidirectional row branches off ``dial-paper``)
STEPS = (
    ("husky/paper", HUSKY, "the paper's PICO (`husky-paper`)", lambda c, s: c.pico(HUSKY, s, "husky-paper")),
    (
        "husky/frozen",
        HUSKY,
        "+ Gaussian-mixture NLL loss instead of the blended-action MSE = `husky-frozen` (Table I)",
        lambda c, s: c.husky_frozen(s),
    ),
    ("dial/paper", DIAL, "the paper's PICO (`dial-paper`)", lambda c, s: c.pico(DIAL, s, "dial-paper")),
    (
        "dial/slots",
        DIAL,
        "+ slot-input library and slot metacontroller (primitive k reads key k's vector)",
        lambda c, s: c.pico(
            DIAL, s, "dial-causal", label="dial-paper+slots", motion_evidence=False, evidence_change=False
        ),
    ),
    (
        "dial/evidence",
        DIAL,
        "+ motion evidence (each primitive's inverse-dynamics residual of the last motion)",
        lambda c, s: c.pico(DIAL, s, "dial-causal", label="dial-paper+slots+evidence", evidence_change=False),
    ),
    (
        "dial/causal",
        DIAL,
        "+ the evidence's change since the previous step = `dial-causal` (Table II)",
        lambda c, s: c.pico(DIAL, s, "dial-causal"),
    ),
    (
        "dial/bidirectional",
        DIAL,
        "from `dial-paper`: slot metacontroller (full-state library), bidirectional (offline only), 10 epochs "
        "= `dial-bidirectional` (Table II)",
        lambda c, s: c.pico(DIAL, s, "dial-bidirectional"),
    ),
)


def _jobs(c: Context) -> dict[str, Job]:
    return {f"{key}/s{s}": make(c, s) for key, _, _, make in STEPS for s in c.profile.seeds}


def _report(c: Context, results, out: Path):
    seeds = c.profile.seeds
    tables = []
    for env, title in ((HUSKY, "Husky UR5 reach, grasp, lift"), (DIAL, "Jaco dial, 4 keys of 10")):
        rows = [
            {"change": change, **method_row(key, seed_runs(results, key, seeds), "-", "-")}
            for key, e, change, _ in STEPS
            if e == env
        ]
        columns = ["change"] + [col for col in TABLE_COLUMNS if not col.startswith("paper ")]
        tables.append(
            Table(
                f"The paper's PICO and what each headline change buys: {title} (test split, mean +- std over seeds)",
                columns,
                [{k: r[k] for k in columns} for r in rows],
                [
                    "Each row adds one change to the row above it (the same splits and seeds; the library is the paper's "
                    "full-state one until the slot row). `pico-train fit --preset NAME` runs a named row."
                ],
            )
        )
    return tables, []


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "paper-presets",
        "the paper's PICO (husky-paper, dial-paper) and the headline presets, one change at a time",
        _jobs,
        _report,
        (HUSKY, DIAL),
        in_all=False,  # its block is in docs/methods.md; `all` is the results page
    ),
)

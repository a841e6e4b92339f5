"""``demo``: the README's main job, PICO, TACO and CTC side by side on a small Husky dataset, then closed loop."""

from __future__ import annotations

from pathlib import Path

from trainers.experiments import figures
from trainers.experiments.catalog.base import HUSKY, Context, Experiment, Table, score_text, stat_text, test_metric
from trainers.experiments.store import Job

#: the demo's runs train for fewer epochs than the tables' (PICO's preset: 40, the baselines' per-env defaults: 30), to fit in a few minutes
DEMO_PICO_EPOCHS = {"epochs": 20}
DEMO_TACO_EPOCHS = {"epochs": 10}
DEMO_CTC_EPOCHS = {"epochs": 10, "bc_epochs": 10}


def _demo_jobs(c: Context) -> dict[str, Job]:
    s = c.profile.seeds[0]
    pico, taco = (
        c.pico(HUSKY, s, "husky-closed-loop", **DEMO_PICO_EPOCHS),
        c.fit(HUSKY, "taco-mlp", s, **DEMO_TACO_EPOCHS),
    )
    return {
        f"pico/s{s}": pico,
        f"taco-mlp/s{s}": taco,
        f"ctc-mlp/s{s}": c.fit(HUSKY, "ctc-mlp", s, **DEMO_CTC_EPOCHS),
        f"pico rollout/s{s}": c.rollout(pico, s),
        f"taco-mlp rollout/s{s}": c.rollout(taco, s),
    }


#: below these, a row looks broken; the report says why it is expected
CTC_COLLAPSE_ACCURACY = 0.10
TACO_WEAK_SUCCESS = 0.5


def _why_notes(results, s: int) -> list[str]:
    """A few words for each row that looks broken but is expected, with where docs/results.md explains it."""
    notes = []
    ctc = test_metric(results.get(f"ctc-mlp/s{s}"), "label_accuracy")
    if ctc is not None and ctc < CTC_COLLAPSE_ACCURACY:
        notes.append(
            f"CTC (MLP) {100 * ctc:.1f}%: the degenerate alignment its objective allows (reach on the first step, lift on the "
            'last, grasp on the rest; other seeds reach 32-69%): docs/results.md, "Table I".'
        )
    roll = results.get(f"taco-mlp rollout/s{s}")
    if roll is not None and roll["success_rate"] < TACO_WEAK_SUCCESS:
        notes.append(
            f"TACO (MLP) closed loop {100 * roll['success_rate']:.0f}%: its stop heads learn a per-step hazard spread thin "
            "around the switches, so the policy leaves a sub-policy too early or too late: "
            'docs/results.md, "Closed loop, undisturbed".'
        )
    return notes


def _demo_report(c: Context, results, out: Path):
    s = c.profile.seeds[0]
    rows = []
    for key, name, paper in (
        ("pico", "PICO (husky-closed-loop)", "96%"),
        ("taco-mlp", "TACO (MLP)", "74%"),
        ("ctc-mlp", "CTC (MLP)", "25%"),
    ):
        fit, roll = results.get(f"{key}/s{s}"), results.get(f"{key} rollout/s{s}")
        rows.append(
            {
                "method": name,
                "paper label accuracy": paper,
                "label accuracy": stat_text([test_metric(fit, "label_accuracy")], True),
                "action MSE": stat_text([test_metric(fit, "action_mse")], False),
                "boundary F1 (decoded)": score_text([test_metric(fit, "decoded.boundary_f1")]),
                "closed-loop success": "- (not a policy)"
                if key == "ctc-mlp"
                else stat_text([None if roll is None else roll["success_rate"]], True),
            }
        )
    table = Table(
        f"Husky, {c.data[HUSKY].demos} demos, seed {s}: test-split labels and actions, then {c.profile.rollouts} closed-loop episodes",
        [
            "method",
            "paper label accuracy",
            "label accuracy",
            "action MSE",
            "boundary F1 (decoded)",
            "closed-loop success",
        ],
        rows,
        [
            "A small, fast version of `pico-train experiment husky-table` and `closed-loop` (docs/results.md has the full runs).",
            *_why_notes(results, s),
        ],
    )
    traces = {
        name: results.get(f"{key}/s{s}")
        for name, key in (("PICO", "pico"), ("TACO (MLP)", "taco-mlp"), ("CTC (MLP)", "ctc-mlp"))
    }
    return [table], [
        f
        for f in [
            figures.label_traces(
                traces, out / "label_traces.png", f"Husky test demo, seed {s}: predicted vs ground truth"
            )
        ]
        if f
    ]


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "demo",
        "the main job: PICO, TACO and CTC side by side on a small Husky dataset, and closed loop",
        _demo_jobs,
        _demo_report,
        (HUSKY,),
        in_all=False,
    ),
)

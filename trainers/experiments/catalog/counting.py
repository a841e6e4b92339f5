"""``husky-count``, ``dial-count`` and ``library-growth``: how many primitives are missing, found by ``discover``; a library that grows."""

from __future__ import annotations

from pathlib import Path

from trainers.experiments import figures
from trainers.experiments.catalog.base import (
    DIAL,
    HUSKY,
    Context,
    Experiment,
    Table,
    score_text,
    seed_runs,
    stat_text,
    test_metric,
)
from trainers.experiments.catalog.husky_discovery import HUSKY_PRIMITIVES
from trainers.experiments.store import Job
from trainers.rounds.discovery import DiscoverConfig

#: (case, missing primitives, start from the pretrained library?) -> the true number of gap primitives
HUSKY_COUNT_CASES = (
    ("nothing missing", (), True),
    ("reach missing", ("reach",), True),
    ("grasp missing", ("grasp",), True),
    ("lift missing", ("lift",), True),
    ("grasp and lift missing", ("grasp", "lift"), True),
    ("no library", (), False),
)
#: the dial's search grows its gap primitives by hard EM with the library frozen (``--search em``, scored by each step's closest
#: primitive): started from random weights inside a PICO fit, one gap primitive averaged several digits and the next one starved
#: (docs/results.md); the Husky keeps the PICO search its recorded results were measured with
DIAL_COUNT_SEARCH = "em"
#: ``--em-window`` of the dial's search: each step on its own (25, averaging the errors over 25 steps, was tried on seed 0 with
#: two digits missing and changed nothing: set it here and rerun that case)
DIAL_COUNT_EM_WINDOW = 1
#: ``--split`` in the dial's search: each count also tries splitting a gap primitive in two (the first gap primitive averages
#: the missing digits, and a grown second one does not take them apart)
DIAL_COUNT_SPLIT = True
DIAL_COUNT_CASES = tuple(
    (f"{n} digit{'s' if n != 1 else ''} missing", tuple(f"press_{d}" for d in range(1, n + 1)), True) for n in range(4)
)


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
                jobs[f"{case}/s{s}"] = c.discover(
                    DIAL,
                    s,
                    "dial-gap",
                    _count_label(case),
                    missing,
                    search=DIAL_COUNT_SEARCH,
                    em_window=DIAL_COUNT_EM_WINDOW,
                    split=DIAL_COUNT_SPLIT,
                )
                jobs[f"{case}/told/s{s}"] = c.pico(
                    DIAL,
                    s,
                    "dial-gap",
                    f"told_{_count_label(case)[6:]}",
                    **({"missing": list(missing)} if missing else {}),
                )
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
        runs = seed_runs(results, case, seeds)
        chosen = [None if r is None else r["chosen"] for r in runs]
        right = [x == true for x in chosen if x is not None]
        right_all += right
        h_found = [test_metric(r, "hungarian_accuracy") for r in runs]
        told = seed_runs(results, f"{case}/told", seeds) if env == DIAL else [_told(r, true) for r in runs]
        h_told = [test_metric(r, "hungarian_accuracy") for r in told]
        diffs = [a - b for a, b in zip(h_found, h_told) if a is not None and b is not None]
        rows.append(
            {
                "case": case,
                "true count": true,
                "found (per seed)": " / ".join("-" if x is None else str(x) for x in chosen),
                "right count": f"{sum(right)} of {len(right)}" if right else "-",
                "hungarian accuracy (found count)": stat_text(h_found, True),
                "hungarian accuracy (told the count)": stat_text(h_told, True),
                "found - told (points)": stat_text([100 * d for d in diffs], False) if diffs else "-",
                "decoded boundary F1 (found count)": score_text([test_metric(r, "decoded.boundary_f1") for r in runs]),
            }
        )
    preset = "husky-gap / husky-gap-long" if env == HUSKY else "dial-gap"
    settings = DiscoverConfig()
    table = Table(
        f"{'Husky' if env == HUSKY else 'Dial'}: how many primitives are missing? (`pico-train discover`, {preset}; right count in "
        f"{sum(right_all)} of {len(right_all)} (case, seed) pairs)",
        [
            "case",
            "true count",
            "found (per seed)",
            "right count",
            "hungarian accuracy (found count)",
            "hungarian accuracy (told the count)",
            "found - told (points)",
            "decoded boundary F1 (found count)",
        ],
        rows,
        [
            "Grow one gap primitive at a time: accept one more if the validation reconstruction MSE "
            + (
                "(the chosen primitive's action at each step, `--score chosen`; each candidate a PICO fit, `--search pico`)"
                if env == HUSKY
                else f"(the closest primitive's action at each step; the gap primitives grown by hard EM with the library frozen, "
                f"`--search {DIAL_COUNT_SEARCH}`, then one PICO fit for the chosen count"
                + (
                    f"; `--split`: each count first tries splitting each gap primitive in two, kept instead when the half that "
                    f"explains a run of its steps does so {settings.split_ratio:g} times better than the other, geometric mean)"
                    if DIAL_COUNT_SPLIT
                    else ")"
                )
            )
            + f" falls by {settings.margin:.0%} or more and "
            f"every gap primitive wins {settings.min_share:.0%} of the validation steps (trainers/rounds/discovery.py). 'Told the count' is "
            + (
                "the search's own candidate with the true count (the same fit as `fit --gap-primitives N`), '-' where the search stopped before it."
                if env == HUSKY
                else "`fit --preset dial-gap --missing ...` (random gap primitives, the paper's gap fit), a job of its own."
            ),
            "Targets: the right count in 90% of the pairs; Hungarian accuracy within 2 points of the told run.",
        ],
    )
    curves = {
        case: (len(missing) if library else len(HUSKY_PRIMITIVES), seed_runs(results, case, seeds))
        for case, missing, library in cases
    }
    figs = [
        figures.count_curves(
            curves, out / "counts.png", f"{'Husky' if env == HUSKY else 'Dial'}: validation MSE per candidate count"
        )
    ]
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
        second = (
            "-"
            if again is None
            else ("- (the first add found nothing)" if again.get("chosen") is None else str(again["chosen"]))
        )
        rows.append(
            {
                "seed": s,
                "first add: primitives added": "-" if first is None else f"{first['chosen']} {first['new_names']}",
                "second add (same data): added": second,
                "label accuracy, grown library": stat_text(
                    [None if grown is None else grown["test"].get("label_accuracy")], True
                ),
                "label accuracy, pretrained library": stat_text([test_metric(pre, "label_accuracy")], True),
            }
        )
    table = Table(
        "A library that grows: Husky library without lift, `library add` of the Husky demos (which contain lift), then the same data again",
        [
            "seed",
            "first add: primitives added",
            "second add (same data): added",
            "label accuracy, grown library",
            "label accuracy, pretrained library",
        ],
        rows,
        [
            "Expected: exactly one primitive the first time, none the second. 'Grown library': PICO with the grown library frozen "
            "(the second search's 0-new candidate; the new primitive is matched to lift by the Hungarian method); "
            "'pretrained': Table I's PICO (husky-frozen) on the same split."
        ],
    )
    return [table], []


#: this module's experiments (``pico-train experiment NAME``)
EXPERIMENTS = (
    Experiment(
        "husky-count",
        "beyond the paper: how many primitives are missing (0, 1, 2, or no library) on the Husky, found by `discover`",
        lambda c: _count_jobs(c, HUSKY),
        lambda c, r, o: _count_report(c, r, o, HUSKY),
        (HUSKY,),
    ),
    Experiment(
        "dial-count",
        "beyond the paper: how many digits are missing (0 to 3) on the dial, found by `discover`",
        lambda c: _count_jobs(c, DIAL),
        lambda c, r, o: _count_report(c, r, o, DIAL),
        (DIAL,),
    ),
    Experiment(
        "library-growth",
        "beyond the paper: a Husky library without lift grows by exactly one primitive, then by none",
        _growth_jobs,
        _growth_report,
        (HUSKY,),
    ),
)

"""scripts/compare_recorded.py: a sweep's rows beside the recorded ones, moves beyond the seed spread flagged."""

from __future__ import annotations

import runpy
from pathlib import Path

SCRIPT = runpy.run_path(str(Path(__file__).parents[1] / "scripts" / "compare_recorded.py"), run_name="compare_recorded")


def _fit(name: str, acc: float, f1: float | None = None, sha: str = "a" * 64) -> dict:
    test = {"label_accuracy": acc, **({"decoded": {"boundary_f1": {"f1": f1}}} if f1 is not None else {})}
    return {
        "name": name,
        "result": {"kind": "fit", "test": test, "params": {"data_sha256": sha}, "code": {"tree": "t1"}},
    }


def test_a_row_whose_new_mean_leaves_the_recorded_range_is_flagged():
    old = [
        _fit("pico/s0", 0.99),
        _fit("pico/s1", 0.97),
        _fit("taco/s0", 0.60),
        _fit("taco/s1", 0.80),
        {"name": "bc/s0", "result": {"kind": "rollout", "success_rate": 0.5}},
    ]
    new = [
        _fit("pico/s0", 0.98, 0.95),
        _fit("pico/s1", 0.985, 0.9),
        _fit("taco/s0", 0.95),
        _fit("taco/s1", 0.90),
        {"name": "bc/s0", "result": {"kind": "rollout", "success_rate": 0.5}},
        _fit("ctc/s0", 0.04),
    ]
    lines, moved = SCRIPT["compare"](old, new)
    text = "\n".join(lines)
    assert moved == 1
    assert "- taco [label accuracy %]: recorded 60 / 80 | new 95 / 90  MOVED (new mean 92.5 outside 60..80)" in lines
    assert "- pico [label accuracy %]: recorded 99 / 97 | new 98 / 98.5" in lines  # inside 97..99: not flagged
    assert (
        "- pico [decoded F1]: recorded - | new 0.95 / 0.9" in lines
        and "- bc [success %]: recorded 50 | new 50" in lines
    )
    assert "- ctc [label accuracy %]: recorded - | new 4" in text
    assert SCRIPT["_provenance"](new) == "data aaaaaaaaaaaa; code not recorded, t1"  # the rollout records none


def test_unknown_experiments_are_refused(capsys):
    import pytest

    with pytest.raises(SystemExit) as e:
        SCRIPT["main"](["husky-tabel", "--old", "HEAD"])
    assert e.value.code == 2 and "husky-tabel" in capsys.readouterr().err

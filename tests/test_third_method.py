"""A method from outside the package (tests/method_plugin/pg_perstep.py), registered by entry point, goes through every
command: fit, eval, segment, rollout and a DAgger round, with nothing under trainers/ naming it; and the code those
commands run names no built-in method either."""

from __future__ import annotations

import ast
import csv
import io
import json
from pathlib import Path

import pytest

from pico_gym import datasets
from trainers.cli import main
from trainers.core.checkpoint import TrainedModel, load_checkpoint
from trainers.core.registry import BUILT_IN, METHODS, acting_methods, labeling_methods

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "tests" / "method_plugin"  # pg_perstep.py and its dist-info with the entry point
DIAL = "pico_gym/JacoDial-v0"


@pytest.fixture
def plugin(monkeypatch):
    """The plugin's folder on sys.path, as if `pip install`ed: its entry point is found there."""
    monkeypatch.syspath_prepend(str(PLUGIN))
    METHODS.reload()
    yield
    monkeypatch.undo()
    METHODS.reload()


def test_the_entry_point_registers_the_method(plugin):
    assert "perstep" in METHODS and METHODS["perstep"].model_class.__module__ == "pg_perstep"
    assert list(METHODS)[: len(BUILT_IN)] == [m.name for m in BUILT_IN]  # the built-ins first, then the entry points'
    assert "perstep" in acting_methods() and "perstep" in labeling_methods()


def test_without_the_package_the_method_is_unknown():
    METHODS.reload()
    assert "perstep" not in METHODS


def test_a_plugin_method_through_every_command(plugin, tmp_path, capsys):
    data = datasets.save(datasets.collect(DIAL, episodes=4, seed=0, progress=False), tmp_path / "dial.npz")
    runs = tmp_path / "runs"
    assert (
        main(
            [
                "fit",
                str(data),
                "--method",
                "perstep",
                "--epochs",
                "2",
                "--run-dir",
                str(runs),
                "--name",
                "p",
                "--no-progress",
            ]
        )
        == 0
    )
    assert load_checkpoint(runs / "p")["method"] == "perstep" and TrainedModel.load(runs / "p").method == "perstep"
    assert main(["eval", str(runs / "p"), "--json", str(tmp_path / "eval.json")]) == 0
    scores = json.loads((tmp_path / "eval.json").read_text())
    assert 0 <= scores["label_accuracy"] <= 1 and "decoded" in scores and scores["action_mse"] >= 0
    assert main(["segment", str(runs / "p"), "--out", str(tmp_path / "segments.json")]) == 0
    segments = json.loads((tmp_path / "segments.json").read_text())
    assert len(segments["episodes"]) == 4 and all(e["segments"] for e in segments["episodes"])
    assert main(["rollout", str(runs / "p"), "--episodes", "1", "--json", str(tmp_path / "rollout.json")]) == 0
    assert json.loads((tmp_path / "rollout.json").read_text())["episodes"] == 1
    out = tmp_path / "dagger"
    assert (
        main(
            [
                "dagger-rounds",
                str(runs / "p"),
                "--out",
                str(out),
                "--max-rounds",
                "1",
                "--episodes",
                "1",
                "--eval-episodes",
                "1",
                "--patience",
                "1",
            ]
        )
        == 0
    )
    rounds = json.loads((out / "rounds.json").read_text())["rounds"]
    assert (
        len(rounds) == 2 and TrainedModel.load(rounds[1]["run"]).method == "perstep"
    )  # retrained by the method it records
    capsys.readouterr()


#: the shared code every method's commands run: it may not name a built-in method (the registry lists them, and the
#: version-1 checkpoint upgrade maps the old kinds to them)
SHARED = [p for p in sorted((REPO / "trainers" / "core").glob("*.py")) if p.name != "registry.py"] + [
    REPO / "trainers" / "rounds" / "dagger.py",
    REPO / "trainers" / "rounds" / "dart.py",
    REPO / "trainers" / "experiments" / "store.py",
]


def _names_of_built_ins(path: Path) -> list[str]:
    """String constants in ``path`` that are a built-in method's name (the v1 upgrade table left out)."""
    names = {m.name for m in BUILT_IN} - {"library"}  # "library" is also the primitive library's key and folder
    tree = ast.parse(path.read_text())
    skip = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "_V1_METHOD_OF_KIND" for t in node.targets)
        for n in ast.walk(node)
    }
    return [
        f"{path.relative_to(REPO)}:{n.lineno}: {n.value!r}"
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and n.value in names and id(n) not in skip
    ]


def test_the_shared_code_names_no_built_in_method():
    found = [hit for p in SHARED for hit in _names_of_built_ins(p)]
    assert found == [], found


def test_the_check_finds_a_built_in_name(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text('def f(tm):\n    return tm.method == "taco-mlp"\n')
    (tmp_path / "trainers").mkdir()
    assert [h.split(": ", 1)[1] for h in _names_of_built_ins_at(bad)] == ["'taco-mlp'"]


def _names_of_built_ins_at(path: Path) -> list[str]:
    global REPO
    saved, REPO = REPO, path.parent
    try:
        return _names_of_built_ins(path)
    finally:
        REPO = saved


def test_no_file_under_trainers_names_the_plugin():
    hits = [str(p.relative_to(REPO)) for p in (REPO / "trainers").rglob("*.py") if "perstep" in p.read_text()]
    assert hits == []


def test_a_plugin_method_joins_the_method_comparison(plugin, tmp_path):
    """Table I lists the registered methods that ask for a comparison row (``compared``): the plugin's row is run and reported."""
    from trainers.experiments.runner import run_experiments

    r = run_experiments(["husky-table"], profile="quick", out=tmp_path, jobs=1, progress=False, only=["perstep/*"])
    assert not r["failed"], r["failed"]
    rows = list(csv.DictReader(io.StringIO((tmp_path / "husky-table" / "table.csv").read_text())))
    row = next(x for x in rows if x["method"] == "per-step classifier")
    assert (
        row["seeds"] == "2"
        and row["label accuracy"] != "-"
        and row["paper label accuracy"] == row["paper action MSE"] == "-"
    ), row

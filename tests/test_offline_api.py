"""``pico-train eval`` / ``segment`` and the Python API (trainers.core.offline) give the same numbers and files: the
rules that pick the demos (the fit's own split, the dataset's content check) live in the library, not the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic import two_primitive_dataset

from pico_gym import datasets
from pico_gym.files import atomic_write_json
from trainers.cli import main
from trainers.core.data import make_splits
from trainers.core.offline import demos_to_score, evaluate_checkpoint, segment_checkpoint


@pytest.fixture(scope="module", params=["pico", "taco-mlp"])
def fitted(request, tmp_path_factory):
    """A 2-epoch fit of ``method`` on 16 synthetic demos, with a split seed other than the file's (7)."""
    root = tmp_path_factory.mktemp(request.param)
    data = root / "syn.npz"
    datasets.save(two_primitive_dataset(16), data)
    runs = root / "runs"
    argv = ["fit", str(data), "--method", request.param, "--name", "m", "--run-dir", str(runs)]
    assert main([*argv, "--epochs", "2", "--split-seed", "7", "--no-progress"]) == 0
    return root, data, runs / "m"


def _json(path) -> dict:
    return json.loads(path.read_text())


@pytest.mark.parametrize("split", ["test", "all"])
def test_eval_is_the_python_api(fitted, split, capsys):
    root, _, ckpt = fitted
    assert main(["eval", str(ckpt), "--split", split, "--json", str(root / "cli.json")]) == 0
    m, demos = evaluate_checkpoint(ckpt, split=split)
    atomic_write_json(root / "api.json", m)
    assert _json(root / "cli.json") == _json(root / "api.json")
    assert f"data: {demos.path} [{split}]" in capsys.readouterr().out


@pytest.mark.parametrize("cost", [None, "0.5"])
def test_segment_is_the_python_api(fitted, cost):
    root, _, ckpt = fitted
    extra = [] if cost is None else ["--switch-cost", cost]
    assert main(["segment", str(ckpt), "--out", str(root / "cli_seg.json"), *extra]) == 0
    doc = segment_checkpoint(ckpt, switch_cost=cost)
    atomic_write_json(root / "api_seg.json", doc)
    assert _json(root / "cli_seg.json") == _json(root / "api_seg.json")
    assert doc["checkpoint"] == str(ckpt) and (cost is None or doc["switch_cost"] == 0.5)
    assert [e["episode"] for e in doc["episodes"]] == list(range(16))  # every demo by default, as the CLI


def test_the_fit_s_own_split_is_used(fitted):
    """The training file, named or not, is split with the fit's seed (7), not the file's stored split; --split-seed
    re-splits a named file; another file's content is not checked but its own split is used."""
    root, data, ckpt = fitted
    dataset = datasets.load(data)
    own = [int(i) for i in make_splits(dataset, 7)["test"]]
    stored = [int(i) for i in make_splits(dataset, None)["test"]]
    assert own != stored  # the rule is visible on this data
    assert list(demos_to_score(ckpt).indices) == own
    assert list(demos_to_score(ckpt, data=data).indices) == own
    assert list(demos_to_score(ckpt, data=data, split_seed=3).indices) == [
        int(i) for i in make_splits(dataset, 3)["test"]
    ]
    other = root / "other.npz"
    datasets.save(two_primitive_dataset(16, seed=1), other)
    assert list(demos_to_score(ckpt, data=other).indices) == [
        int(i) for i in make_splits(datasets.load(other), None)["test"]
    ]


def test_a_changed_training_file_is_refused(fitted, tmp_path):
    root, data, ckpt = fitted
    saved = data.read_bytes()
    try:
        datasets.save(two_primitive_dataset(16, seed=2), data)
        with pytest.raises(ValueError, match="changed since .* was trained on it"):
            evaluate_checkpoint(ckpt)
        with pytest.raises(ValueError, match="changed since"):
            segment_checkpoint(ckpt)
        assert main(["eval", str(ckpt)]) == 2  # the CLI says the same (as a usage error)
    finally:
        data.write_bytes(saved)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"split": "val2"}, "dataset has no split 'val2'"),
        ({"switch_cost": -1.0}, "--switch-cost must be a finite number >= 0"),
        ({"switch_cost": "cheap"}, "--switch-cost must be a finite number >= 0"),
        ({"split_seed": 3}, "--split-seed re-splits a --data file"),
        ({"tolerance": -1}, "--tolerance must be an integer >= 0, got -1"),
    ],
)
def test_bad_arguments_are_named(fitted, kwargs, message):
    _, _, ckpt = fitted
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        evaluate_checkpoint(ckpt, **kwargs)


def test_split_indices_are_plain_ints(fitted):
    assert all(type(i) is int for i in demos_to_score(fitted[2], split="all").indices)
    assert np.array_equal(demos_to_score(fitted[2], split="all").indices, np.arange(16))

"""CompILE (trainers/methods/compile.py): it finds the phase boundary of the synthetic two-primitive demos, it trains
and evaluates through ``pico-train``, a seed fixes its weights, and a bad setting is refused naming the option."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

from pico_gym import datasets
from trainers.cli import main
from trainers.core import metrics
from trainers.core.data import SequenceData, pad_batch, sequence_data
from trainers.core.evaluation import evaluate
from trainers.core.options import ConfigError
from trainers.core.registry import get_method
from trainers.methods.compile import CompileConfig, CompileModel, compile_loss, fit_compile

torch.set_num_threads(1)

#: small enough for a one-core test run, enough updates (6 a epoch) to place the boundaries
FAST = {"run_dir": "", "progress": False, "batch_size": 4, "lr": 3e-3, "patience": 20}


@pytest.fixture(scope="module")
def synthetic():
    return two_primitive_dataset(30, seed=0)


def _segment_f1(model, trained, episodes) -> float:
    """Boundary F1 (tolerance 5 steps) of ``model``'s own segments (their order, not their codes) against the truth."""
    data = sequence_data(episodes, trained.features, trained.state_norm, trained.action_norm)
    batch = pad_batch(data, list(range(len(episodes))))
    model.eval()
    index = model.segment_index(batch).numpy()
    pred = [index[i, :n] for i, n in enumerate(batch.lengths.tolist())]
    return metrics.boundary_f1(pred, [e.primitives for e in episodes])["f1"]


def test_compile_finds_the_boundary(synthetic):
    """Trained 15 epochs, its segments end within 5 steps of the true switch on most demos (measured 0.63-0.90 over
    six seeds; untrained 0.23-0.37), and
    ``evaluate`` reads its codes as labels (matched to the two primitives)."""
    trained, summary = fit_compile(CompileConfig(epochs=15, seed=0, **FAST), synthetic)
    before = CompileModel(trained.features.size, 2, codes=2)  # untrained
    demos = synthetic.episodes  # train and test demos: the boundaries are inferred per demo, unsupervised
    f1, f1_before = _segment_f1(trained.model, trained, demos), _segment_f1(before, trained, demos)
    # a decoder that ignores the codes gives 0.30-0.47 (and within 0.23 of the untrained model's): no reason to cut
    assert f1 >= 0.55 and f1 - f1_before >= 0.25, (f1, f1_before)
    scores = evaluate(trained, synthetic.split("test"))
    assert trained.primitive_names == ["code_0", "code_1"] and set(scores["mapping"].values()) <= {
        "to_first",
        "to_second",
    }
    assert 0.5 <= scores["hungarian_accuracy"] <= 1.0 and math.isfinite(scores["action_mse"])
    assert summary["monitor"] == "val_loss" and summary["history"][-1]["val_loss"] < summary["history"][0]["val_loss"]


def test_predict_batch_shapes_and_lambda(synthetic):
    model = CompileModel(10, 2, codes=3, segments=2, hidden=8)
    ep = synthetic.episodes[:3]
    seq = SequenceData(
        [np.asarray(e.observations["observation"], np.float32) for e in ep],
        [e.actions for e in ep],
        [e.primitives for e in ep],
    )
    batch = pad_batch(seq, [0, 1, 2])
    model.eval()
    with torch.no_grad():
        out = model.predict_batch(batch)
        loss, _ = compile_loss(model, batch)
    B, T = batch.mask.shape
    assert out.lam.shape == (B, T, 3) and out.primitive_actions.shape == (B, T, 3, 2) and out.action.shape == (B, T, 2)
    real = batch.mask
    assert torch.allclose(out.lam.sum(-1)[real], torch.ones(int(real.sum())), atol=1e-5)
    assert math.isfinite(float(loss))
    assert CompileModel.lam_reads_actions and not CompileModel.causal and model.needs_sketch is False
    assert CompileModel(10, 2, codes=2).needs_sketch is True  # segments=0: each demo's sketch length


def test_a_seed_fixes_the_weights(synthetic):
    small = two_primitive_dataset(8, seed=1)
    cfg = {"epochs": 2, "seed": 3, "hidden": 8, **FAST}
    a, _ = fit_compile(CompileConfig(**cfg), small)
    b, _ = fit_compile(CompileConfig(**cfg), small)
    c, _ = fit_compile(CompileConfig(**{**cfg, "seed": 4}), small)
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


@pytest.mark.parametrize(
    "values, message",
    [
        ({"segments": 0}, "--segments must be an integer >= 1 (or none), got 0"),
        ({"beta_b": -0.1}, "--beta-b must be a finite number >= 0"),
        ({"temp_z": 0.0}, "--temp-z must be a finite number > 0"),
        ({"window": 50}, "--window must be unset: CompILE encodes whole demos"),
    ],
)
def test_a_bad_setting_is_a_config_error(values, message):
    with pytest.raises(ConfigError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        CompileConfig(run_dir="", **values)


def test_unlabeled_demos_need_segments_and_codes(synthetic):
    unlabeled = two_primitive_dataset(4, seed=2)
    unlabeled.metadata["primitive_names"] = []
    for e in unlabeled.episodes:
        e.primitives[:] = -1
    with pytest.raises(ValueError, match="no ground-truth primitive labels"):
        fit_compile(CompileConfig(epochs=1, **FAST), unlabeled)
    with pytest.raises(ConfigError, match="^--codes must be given"):
        fit_compile(CompileConfig(epochs=1, segments=2, **FAST), unlabeled)


def test_fit_and_eval_through_the_cli(tmp_path, capsys):
    data = datasets.save(two_primitive_dataset(6, seed=4), tmp_path / "syn.npz")
    runs = tmp_path / "runs"
    argv = ["fit", str(data), "--method", "compile", "--epochs", "2", "--hidden", "8", "--batch-size", "2"]
    assert main([*argv, "--run-dir", str(runs), "--name", "c", "--no-progress"]) == 0
    assert main(["eval", str(runs / "c"), "--json", str(tmp_path / "eval.json")]) == 0
    scores = json.loads((tmp_path / "eval.json").read_text())
    assert 0.0 <= scores["label_accuracy"] <= 1.0 and 0.0 <= scores["boundary_f1"]["f1"] <= 1.0
    assert json.loads((runs / "c" / "config.json").read_text())["hidden"] == 8
    assert get_method("compile").title == "CompILE" and not get_method("compile").compared
    assert main(["fit", str(data), "--method", "compile", "--temp-b", "-1"]) == 2  # refused before any work
    assert "--temp-b must be a finite number > 0" in capsys.readouterr().err

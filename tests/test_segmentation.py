"""The segmentation decoder (trainers.core.segmentation), its switch cost chosen without labels, and `pico-train segment`."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from synthetic import two_primitive_dataset

from pico_gym import datasets
from trainers.cli import main
from trainers.core import metrics
from trainers.core import segmentation as seg
from trainers.core.data import make_splits


def _brute_force(lam: np.ndarray, cost: float) -> float:
    best = -np.inf
    for z in itertools.product(range(lam.shape[1]), repeat=len(lam)):
        s = np.log(np.maximum(lam[np.arange(len(lam)), z], 1e-12)).sum() - cost * np.count_nonzero(np.diff(z))
        best = max(best, s)
    return float(best)


def _score(lam: np.ndarray, z: np.ndarray, cost: float) -> float:
    return float(np.log(np.maximum(lam[np.arange(len(lam)), z], 1e-12)).sum() - cost * np.count_nonzero(np.diff(z)))


def test_viterbi_finds_the_best_labeling_of_episodes_of_any_length():
    rng = np.random.default_rng(0)
    for _ in range(20):
        eps = [rng.dirichlet(np.full(3, 0.5), size=int(rng.integers(1, 7))) for _ in range(3)]
        for cost in (0.0, 0.3, 1.0, 3.0):
            for lam, z in zip(eps, seg.viterbi(eps, cost)):
                assert len(z) == len(lam)
                assert _score(lam, z, cost) == pytest.approx(_brute_force(lam, cost), abs=1e-9)


def test_zero_cost_gives_the_raw_labels_and_many_costs_equal_one_at_a_time():
    rng = np.random.default_rng(1)
    eps = [rng.dirichlet(np.ones(4), size=n) for n in (5, 40, 17)]
    many = seg.viterbi(eps, [0.0, 2.0, 50.0])
    assert all(np.array_equal(z, lam.argmax(-1)) for z, lam in zip(many[0], eps))
    for cost, paths in zip((0.0, 2.0, 50.0), many):
        assert all(np.array_equal(a, b) for a, b in zip(paths, seg.viterbi(eps, cost)))
    assert sum(np.count_nonzero(np.diff(z)) for z in many[2]) <= sum(np.count_nonzero(np.diff(z)) for z in many[1])


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_bad_switch_cost_is_an_error(bad):
    with pytest.raises(ValueError, match="switch_cost"):
        seg.viterbi([np.full((3, 2), 0.5)], bad)


def test_lambda_of_the_wrong_shape_is_an_error():
    with pytest.raises(ValueError, match="episode 1"):
        seg.viterbi([np.full((3, 2), 0.5), np.full((3, 3), 1 / 3)], 1.0)


def _flickering(seed: int, n: int = 6, length: int = 120, flips: int = 4):
    """Two primitives with distinct actions; the truth switches once; lambda is right except for short flips near it."""
    rng = np.random.default_rng(seed)
    lam, prim, acts, truth = [], [], [], []
    for _ in range(n):
        b = int(rng.integers(40, 80))
        z = (np.arange(length) >= b).astype(int)
        own = np.stack([np.full((length, 2), -1.0), np.full((length, 2), 1.0)], 1) + 0.05 * rng.standard_normal(
            (length, 2, 2)
        )
        a = own[np.arange(length), z] + 0.05 * rng.standard_normal((length, 2))
        p = np.where(z[:, None] == np.arange(2), 0.9, 0.1)
        for t in rng.choice(
            np.arange(b - 8, b + 8), size=flips, replace=False
        ):  # wrong, less sure flips around the boundary
            p[t] = [0.35, 0.65] if z[t] == 0 else [0.65, 0.35]
        lam.append(p)
        prim.append(own)
        acts.append(a)
        truth.append(z)
    return lam, prim, acts, truth


def test_the_switch_cost_chosen_without_labels_removes_the_flicker():
    lam, prim, acts, truth = _flickering(0)
    raw = [p.argmax(-1) for p in lam]
    assert metrics.boundary_f1(raw, truth)["precision"] < 0.5  # the raw labels switch back and forth
    choice = seg.choose_switch_cost(lam, prim, acts)
    assert choice["rule"] == "mdl" and choice["switch_cost"] > 0
    floor = seg.switch_cost_floor(2, [len(x) for x in lam])
    assert floor == pytest.approx(np.log(2) + np.log(120)) and choice["floor"] == floor
    assert [s["cost"] for s in choice["scores"]] == [floor] + [c for c in sorted(seg.SWITCH_COSTS) if c > floor]
    decoded = seg.decode(lam, choice["switch_cost"])
    assert metrics.boundary_f1(decoded, truth)["f1"] == 1.0
    assert metrics.label_accuracy(decoded, truth) >= metrics.label_accuracy(raw, truth)
    # a cost so large that nothing switches describes the actions worse: the rule does not pick it
    assert choice["switch_cost"] < max(seg.SWITCH_COSTS)


def test_a_switch_pays_at_least_for_its_segment_even_where_the_actions_follow_the_flicker():
    """Flips whose actions match the flipped primitive shorten the action code; a switch still costs ln K + ln T."""
    lam, prim, acts, truth = _flickering(2)
    for p, own, a, z in zip(lam, prim, acts, truth):
        flipped = np.flatnonzero(p.argmax(-1) != z)
        a[flipped] = own[flipped, 1 - z[flipped]]  # the recorded action is the other primitive's there
    choice = seg.choose_switch_cost(lam, prim, acts)
    assert choice["switch_cost"] >= choice["floor"]
    assert metrics.boundary_f1(seg.decode(lam, choice["switch_cost"]), truth)["f1"] == 1.0
    # by the actions alone the flicker would stay: the raw labels describe these demos' actions best
    raw = seg.description_length([p.argmax(-1) for p in lam], prim, acts, 2)["actions"]
    assert raw < seg.description_length(truth, prim, acts, 2)["actions"]


def test_description_length_counts_segments_and_penalizes_wrong_primitives():
    lam, prim, acts, truth = _flickering(1, n=2)
    right = seg.description_length(truth, prim, acts, 2)
    wrong = seg.description_length([1 - z for z in truth], prim, acts, 2)
    assert right["n_segments"] == 4 and right["actions"] < wrong["actions"]
    assert right["segments"] == pytest.approx(sum(2 * (np.log(2) + np.log(len(z))) for z in truth))


def _refine_objective(z, lam, prim, act, var) -> float:
    t = np.arange(len(z))
    return float(np.log(np.maximum(lam[t, z], 1e-12)).sum() - 0.5 * (((prim[t, z] - act) ** 2) / var).sum())


def test_refine_keeps_the_segments_and_finds_the_best_boundaries():
    rng = np.random.default_rng(3)
    for _ in range(10):
        eps = []
        for _ in range(3):
            T = int(rng.integers(3, 9))
            z = np.sort(rng.integers(0, 3, size=T))  # 1-3 segments in increasing order
            z[rng.integers(0, T)] = rng.integers(0, 3)  # and sometimes one more, out of order
            eps.append((z, rng.dirichlet(np.ones(3), size=T), rng.normal(size=(T, 3, 2)), rng.normal(size=(T, 2))))
        labels, lam, prim, act = (list(x) for x in zip(*eps))
        out = seg.refine(labels, lam, prim, act)
        res = np.concatenate([p[np.arange(len(z)), z] - a for z, p, a in zip(labels, prim, act)])
        var = (res**2).mean(0)
        for z, w, p, a, r in zip(labels, lam, prim, act, out):
            sketch = z[np.r_[True, np.diff(z) != 0]]
            assert np.array_equal(r[np.r_[True, np.diff(r) != 0]], sketch)  # same segments, same order
            best = -np.inf  # every placement of the len(sketch) - 1 boundaries
            for cuts in itertools.combinations(range(1, len(z)), len(sketch) - 1):
                cand = np.repeat(sketch, np.diff([0, *cuts, len(z)]))
                best = max(best, _refine_objective(cand, w, p, a, var))
            assert _refine_objective(r, w, p, a, var) == pytest.approx(best, abs=1e-9)


def test_refine_moves_a_boundary_to_where_the_actions_change():
    T, true_switch, lam_switch = 40, 25, 15
    act = np.where(np.arange(T)[:, None] < true_switch, 1.0, -1.0) + 0.01 * np.random.default_rng(0).normal(size=(T, 1))
    prim = np.broadcast_to(np.array([[1.0], [-1.0]]), (T, 2, 1)).copy()  # primitive 0 acts +1, primitive 1 acts -1
    lam = np.full((T, 2), 0.5)
    lam[:lam_switch] = [0.7, 0.3]  # the metacontroller switches 10 steps early, mildly
    lam[lam_switch:] = [0.3, 0.7]
    (z,) = seg.decode([lam], 5.0)
    assert np.flatnonzero(np.diff(z)).tolist() == [lam_switch - 1]
    (r,) = seg.decode([lam], 5.0, [prim], [act])
    assert np.flatnonzero(np.diff(r)).tolist() == [true_switch - 1]


def test_only_models_whose_lambda_reads_the_states_alone_are_refined():
    from types import SimpleNamespace

    from trainers.core.evaluation import decode_labels
    from trainers.methods.pico import PicoModel
    from trainers.methods.taco import TacoModel

    T = 12
    lam = np.tile([[0.9, 0.1]], (T, 1))
    lam[6:] = [0.1, 0.9]
    preds = [{"lam": lam, "primitive_actions": np.zeros((T, 2, 1))}]
    demos = [SimpleNamespace(actions=np.zeros((T, 1)))]
    assert PicoModel.lam_reads_actions is False and TacoModel.lam_reads_actions is True
    _, refined = decode_labels(SimpleNamespace(model=SimpleNamespace(lam_reads_actions=False)), preds, demos, 2.0)
    assert refined is True
    z, refined = decode_labels(SimpleNamespace(model=SimpleNamespace(lam_reads_actions=True)), preds, demos, 2.0)
    assert refined is False and np.array_equal(z[0], seg.viterbi([lam], 2.0)[0])


def test_segments_cover_every_step_once():
    z = np.array([2, 2, 0, 0, 0, 1])
    s = seg.segments(z, ["a", "b", "c"])
    assert [(x["start"], x["end"], x["name"]) for x in s] == [(0, 2, "c"), (2, 5, "a"), (5, 6, "b")]
    assert seg.segments(np.array([], dtype=int)) == []


def test_fit_chooses_a_cost_and_eval_and_segment_report_the_decoded_labels(tmp_path, capsys):
    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(24, seed=0), data)
    runs = str(tmp_path / "runs")
    common = ["--run-dir", runs, "--no-progress", "--features", "observation"]
    assert main(["pretrain", str(data), "--name", "lib", "--epochs", "5", "--split-seed", "3", *common]) == 0
    assert (
        main(
            [
                "fit",
                str(data),
                "--library",
                f"{runs}/lib",
                "--name",
                "pico",
                "--epochs",
                "3",
                "--split-seed",
                "3",
                *common,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "decoded (switch cost" in out
    eval_json = json.loads((tmp_path / "runs" / "pico" / "eval.json").read_text())
    chosen = eval_json["segmentation"]["switch_cost"]
    assert chosen >= eval_json["segmentation"]["floor"] > 0 and eval_json["test"]["decoded"]["switch_cost"] == chosen
    assert main(["eval", f"{runs}/pico", "--json", str(tmp_path / "m.json"), "--switch-cost", "0"]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert (
        m["decoded"]["switch_cost"] == 0.0 and m["decoded"]["refined"] is True
    )  # PICO: boundaries placed by the actions
    assert m["decoded"]["boundary_f1"]["recall"] <= 1.0 and 0.0 <= m["decoded"]["label_accuracy"] <= 1.0
    assert main(["eval", f"{runs}/pico", "--json", str(tmp_path / "auto.json"), "--switch-cost", "auto"]) == 0
    assert (
        json.loads((tmp_path / "auto.json").read_text())["decoded"]["switch_cost"] == chosen
    )  # the same demos and rule as the fit
    assert main(["eval", f"{runs}/pico", "--switch-cost", "auto", "--data", str(data)]) == 2
    assert main(["eval", f"{runs}/pico", "--switch-cost", "cheap"]) == 2
    assert "--switch-cost" in capsys.readouterr().err
    out_file = tmp_path / "segments.json"
    assert main(["segment", f"{runs}/pico", "--out", str(out_file)]) == 0
    doc = json.loads(out_file.read_text())
    assert (
        doc["format"] == seg.SEGMENTS_FORMAT
        and doc["switch_cost"] == chosen
        and doc["split"] == "all"
        and doc["refined"] is True
    )
    ds = datasets.load(data)
    assert [e["episode"] for e in doc["episodes"]] == list(range(len(ds.episodes)))
    for e, ep in zip(doc["episodes"], ds.episodes):
        s = e["segments"]
        assert s[0]["start"] == 0 and s[-1]["end"] == e["steps"] == len(ep.actions)
        assert all(a["end"] == b["start"] and a["primitive"] != b["primitive"] for a, b in zip(s, s[1:]))
        assert all(x["name"] == doc["primitive_names"][x["primitive"]] for x in s)
    # the fit's own split (seed 3) whenever the file is its training data, named by --data or not; another seed on request
    fit_test = [int(i) for i in make_splits(ds, 3)["test"]]
    assert fit_test != [int(i) for i in ds.splits["test"]]  # the stored split differs, so using it would be caught
    for extra, expected in [
        ([], fit_test),
        (["--data", str(data)], fit_test),
        (["--data", str(data), "--split-seed", "5"], [int(i) for i in make_splits(ds, 5)["test"]]),
    ]:
        assert main(["segment", f"{runs}/pico", "--out", str(tmp_path / "t.json"), "--split", "test", *extra]) == 0
        assert [e["episode"] for e in json.loads((tmp_path / "t.json").read_text())["episodes"]] == expected, extra
    assert main(["eval", f"{runs}/pico", "--split-seed", "5"]) == 2
    assert "--split-seed re-splits a --data file" in capsys.readouterr().err
    assert main(["segment", f"{runs}/pico", "--out", str(tmp_path / "bad.json"), "--switch-cost", "-1"]) == 2
    assert "--switch-cost" in capsys.readouterr().err and not (tmp_path / "bad.json").exists()
    assert main(["segment", f"{runs}/pico", "--out", str(tmp_path / "bad.txt")]) == 2
    assert main(["segment", f"{runs}/pico", "--out", str(tmp_path / "s.json"), "--split", "nope"]) == 2
    assert "nope" in capsys.readouterr().err

"""Discovery of the number of missing primitives, and library files with versions (`pico-train discover`, `pico-train library`)."""

import dataclasses
import json
import runpy
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic import two_primitive_dataset

from pico_gym import datasets
from trainers.cli import main
from trainers.core.checkpoint import CheckpointError, TrainedModel
from trainers.core.nets import StackedMLP
from trainers.methods.library import (
    PretrainConfig,
    grow_library,
    library_record,
    load_library,
    next_library_path,
    pretrain_library,
    remove_primitives,
    rename_primitive,
    save_library,
)
from trainers.methods.pico import PicoConfig, fit_pico
from trainers.rounds.discovery import (
    DiscoverConfig,
    _end_state_deal,
    _scores,
    _split_ratio,
    _stretch_ids,
    _window_mean,
    base_method,
    discover,
    split_gain,
)

torch.set_num_threads(1)

#: every candidate fit of these tests (the synthetic task: 2 primitives, 60 demos)
FIT = {"epochs": 15, "loss": "nll", "refit_epochs": 20, "progress": False}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("disc")
    path = folder / "syn.npz"
    datasets.save(two_primitive_dataset(60, seed=0), path)
    lib, _ = pretrain_library(
        PretrainConfig(data=str(path), epochs=30, progress=False, run_dir=str(folder), name="lib"), datasets.load(path)
    )
    return folder, path, folder / "lib" / "library.pt"


def _discover(folder, path, name, **kw):
    return discover(
        DiscoverConfig.of(data=str(path), run_dir=str(folder), name=name, **{**FIT, **kw}), progress=lambda line: None
    )


def test_a_library_that_explains_the_data_gets_nothing_new(data):
    folder, path, lib = data
    r = _discover(folder, path, "full", library=str(lib))
    assert r["chosen"] == 0 and r["library"] is None and r["new_names"] == []
    assert [c["new"] for c in r["candidates"]] == [0, 1] and not r["candidates"][1]["accepted"]
    assert json.loads((folder / "full" / "discovery.json").read_text())["chosen"] == 0


def test_one_missing_primitive_is_found_and_grows_the_library_by_one(data):
    folder, path, lib = data
    r = _discover(folder, path, "one", library=str(lib), missing=("to_second",))
    assert r["chosen"] == 1 and [c["new"] for c in r["candidates"]] == [0, 1, 2]
    assert r["candidates"][1]["gain"] > 0.5  # the missing behaviour costs the library most of its error
    assert r["test"]["mapping"]["new_0"] == "to_second" and r["test"]["hungarian_accuracy"] > 0.85
    grown = load_library(r["library"])
    rec = library_record(grown)
    assert (
        grown.primitive_names == ["to_first", "new_0"] and rec["version"] == 3
    )  # v1, v2 without to_second, v3 with the new one
    assert [p["origin"] for p in rec["primitives"]] == ["pretrained", "discovered"] and rec["primitives"][1][
        "run"
    ] == r["model"]
    # the grown library's new network is the chosen model's gap primitive, the old one the pretrained network
    chosen = TrainedModel.load(r["model"])
    x = torch.randn(5, grown.model.in_size)
    assert torch.equal(grown.model(x)[:, 1], chosen.model.gap(x)[:, 0])
    assert torch.equal(grown.model(x)[:, 0], load_library(lib).model(x)[:, 0])


def test_without_a_library_the_search_finds_both_primitives(data):
    folder, path, _ = data
    r = _discover(folder, path, "none")
    assert r["chosen"] == 2 and r["candidates"][0]["new"] == 1
    # the 'best' score (each step's closest primitive) is never above the chosen primitive's, step by step, on the same model
    trained, ds = TrainedModel.load(r["model"]), datasets.load(path)
    eps = [ds.episodes[i] for i in ds.splits["test"]]
    chosen, best = _scores(trained, eps, "nll", "chosen"), _scores(trained, eps, "nll", "best")
    assert 0 < best["val_mse"] <= chosen["val_mse"] and best["shares"] == chosen["shares"]
    assert r["settings"]["score"] == "chosen"
    grown = load_library(r["library"])
    assert grown.primitive_names == ["new_0", "new_1"] and library_record(grown)["version"] == 1


def test_library_add_writes_the_next_version_and_adding_again_adds_nothing(data, capsys):
    folder, path, lib = data
    small = folder / "no_second.pt"
    assert main(["library", "remove", str(lib), "to_second", "--out", str(small)]) == 0
    fit = ["--epochs", "15", "--loss", "nll", "--refit-epochs", "20", "--no-progress", "--run-dir", str(folder)]
    assert main(["library", "add", str(small), str(path), "--names", "second", "--name", "add1", *fit]) == 0
    out = capsys.readouterr().out
    v3 = next_library_path(small, 3)
    assert v3.name == "no_second.v3.pt" and f"{v3}: library version 3" in out
    assert load_library(v3).primitive_names == ["to_first", "second"]
    assert main(["library", "add", str(v3), str(path), "--name", "add2", *fit]) == 0
    assert "nothing added" in capsys.readouterr().out
    assert not next_library_path(v3, 4).exists()
    assert main(["library", "show", str(v3)]) == 0
    shown = capsys.readouterr().out
    assert "second" in shown and "discovered" in shown and "v3" in shown


def test_rename_and_remove_write_new_versions_and_never_overwrite(data, tmp_path, capsys):
    _, _, lib = data
    before = lib.read_bytes()
    out = tmp_path / "renamed.pt"
    assert main(["library", "rename", str(lib), "to_first", "first", "--out", str(out)]) == 0
    assert (
        load_library(out).primitive_names == ["first", "to_second"]
        and library_record(load_library(out))["version"] == 2
    )
    assert (
        main(["library", "rename", str(lib), "to_first", "again", "--out", str(out)]) == 2
    )  # exists: refused before any change
    assert "never overwritten" in capsys.readouterr().err and load_library(out).primitive_names == [
        "first",
        "to_second",
    ]
    assert lib.read_bytes() == before
    trained = load_library(lib)
    with pytest.raises(ValueError, match="no primitive"):
        rename_primitive(trained, "nope", "x")
    with pytest.raises(ValueError, match="already has"):
        rename_primitive(trained, "to_first", "to_second")
    with pytest.raises(ValueError, match="empty"):
        remove_primitives(trained, ["to_first", "to_second"])
    with pytest.raises(OSError, match="never overwritten"):
        save_library(trained, out)


def test_a_library_from_before_versions_reads_as_version_1_and_an_unknown_format_is_refused(data, tmp_path):
    _, _, lib = data
    trained = load_library(lib)
    old = tmp_path / "old.pt"
    trained.extra.pop("library")
    trained.save(old)
    rec = library_record(load_library(old))
    assert rec["version"] == 1 and [p["name"] for p in rec["primitives"]] == ["to_first", "to_second"]
    future = tmp_path / "future.pt"
    trained.extra["library"] = {"format": 99, "version": 7, "primitives": []}
    trained.save(future)
    with pytest.raises(CheckpointError, match=r"future\.pt.*library format 99"):
        load_library(future)


def test_bad_discovery_input_is_a_clear_error(data, tmp_path):
    folder, path, lib = data
    with pytest.raises(ValueError, match="more primitives than the .* training steps"):
        _discover(folder, path, "huge", library=str(lib), max_new=10**7)
    with pytest.raises(ValueError, match="--gap-primitives must be unset"):
        DiscoverConfig.of(data=str(path), gap_primitives=1)
    with pytest.raises(ValueError, match="--margin"):
        DiscoverConfig.of(data=str(path), margin=1.5)
    with pytest.raises(ValueError, match="--score must be 'chosen' or 'best'"):
        DiscoverConfig.of(data=str(path), score="min")
    other = tmp_path / "other.npz"  # same env id, 3-D actions instead of 2-D
    ds = two_primitive_dataset(8, seed=1)
    wide = [
        dataclasses.replace(
            e, actions=np.zeros((e.length, 3), np.float32), executed_actions=np.zeros((e.length, 3), np.float32)
        )
        for e in ds.episodes
    ]
    datasets.save(dataclasses.replace(ds, episodes=wide, metadata={**ds.metadata, "action_size": 3}), other)
    with pytest.raises(
        ValueError, match=r"library\.pt: the library's primitives output 2-D actions, the dataset's actions are 3-D"
    ):
        _discover(folder, other, "bad", library=str(lib), epochs=1)
    pico, _ = fit_pico(
        PicoConfig(data=str(path), library=str(lib), epochs=1, run_dir="", progress=False), datasets.load(path)
    )
    pico.save(tmp_path / "pico.pt")
    with pytest.raises(CheckpointError, match=r"pico\.pt: expected a primitive library"):
        load_library(tmp_path / "pico.pt")


def test_stacked_networks_concatenate_in_order():
    torch.manual_seed(0)
    a, b = StackedMLP(2, 4, (8,), 3), StackedMLP(1, 4, (8,), 3)
    x = torch.randn(6, 4)
    both = StackedMLP.concat([a, b])
    assert both.num == 3 and torch.equal(both(x), torch.cat([a(x), b(x)], -2))
    with pytest.raises(ValueError, match="per-network inputs"):
        StackedMLP.concat([a, StackedMLP(1, 4, (8,), 3, inputs=[[0, 1]])])
    with pytest.raises(ValueError, match="cannot stack"):
        StackedMLP.concat([a, StackedMLP(1, 4, (9,), 3)])


def test_grow_library_refuses_a_name_it_has(data):
    _, _, lib = data
    trained = load_library(lib)
    with pytest.raises(ValueError, match="already taken"):
        grow_library(
            trained,
            StackedMLP(1, trained.model.in_size, trained.model.hidden, trained.model.out_size),
            trained,
            ["to_first"],
            {},
        )


def test_new_demos_from_another_dataset_grow_a_library_trained_elsewhere(data, tmp_path):
    folder, _, lib = data
    small = remove_primitives(load_library(lib), ["to_second"], lib)
    save_library(small, tmp_path / "first_only.pt")
    other = (
        tmp_path / "new_demos.npz"
    )  # other demos of the same task, other splits: the library's split is not this data's
    datasets.save(two_primitive_dataset(60, seed=7), other)
    r = _discover(tmp_path, other, "other", library=str(tmp_path / "first_only.pt"))
    assert r["chosen"] == 1 and r["test"]["mapping"]["new_0"] == "to_second"
    prov = library_record(load_library(r["library"]))["primitives"]
    assert (
        prov[0]["dataset_sha256"] == load_library(lib).dataset_sha256
        and prov[1]["dataset_sha256"] == datasets.load(other).sha256
    )


def test_split_gain_sees_two_behaviours_that_the_state_does_not_tell_apart(data):
    """The synthetic task's phase is not in the state: one network for both targets fits far worse than one per target."""
    _, path, _ = data
    ds = datasets.load(path)
    r = split_gain(ds, ["to_first", "to_second"], (32,), epochs=15)
    assert r["gain"] > 0.4 and r["separate"] < r["merged"]
    assert set(r["steps"]) == {"to_first", "to_second"} and all(n > 0 for n in r["steps"].values())
    assert split_gain(ds, ["to_first", "to_second"], (32,), epochs=15) == r  # seeded: the same figures again


def test_split_gain_refuses_a_bad_group_and_unlabeled_data(data):
    _, path, _ = data
    ds = datasets.load(path)
    with pytest.raises(ValueError, match="2 or more distinct primitives"):
        split_gain(ds, ["to_first", "nope"], (8,))
    with pytest.raises(ValueError, match="2 or more distinct primitives"):
        split_gain(ds, ["to_first", "to_first"], (8,))
    with pytest.raises(ValueError, match="epochs"):
        split_gain(ds, ["to_first", "to_second"], (8,), epochs=0)
    unlabeled = dataclasses.replace(ds, metadata={**ds.metadata, "primitive_names": []})
    with pytest.raises(ValueError, match="no ground-truth primitive labels"):
        split_gain(unlabeled, ["to_first", "to_second"], (8,))


def test_count_probe_script_prints_one_row_per_group_and_size(data, capsys):
    _, path, _ = data
    probe = runpy.run_path(str(Path(__file__).parents[1] / "research" / "count_probe.py"), run_name="count_probe")
    assert (
        probe["main"]([str(path), "--group", "to_first", "to_second", "--hidden", "--hidden", "8", "--epochs", "1"])
        == 0
    )
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| to_first + to_second")]
    assert [r.split(" | ")[1] for r in rows] == ["linear", "(8,)"]
    assert probe["main"]([str(path), "--group", "to_first", "--epochs", "1"]) == 2
    assert "2 or more distinct primitives" in capsys.readouterr().err


def test_the_em_search_finds_the_missing_primitive_with_one_pico_fit(data):
    """``--search em``: the gap primitive grown by hard EM is the missing behaviour; only the chosen count is a PICO fit."""
    folder, path, lib = data
    r = _discover(folder, path, "em_one", library=str(lib), missing=("to_second",), search="em")
    assert r["chosen"] == 1 and [c["new"] for c in r["candidates"]] == [0, 1, 2]
    assert r["candidates"][1]["gain"] > 0.5 and not r["candidates"][2]["accepted"]
    assert [c["run"] is not None for c in r["candidates"]] == [False, True, False]  # one PICO fit, the chosen count's
    assert r["settings"]["search"] == "em" and r["settings"]["score"] == "best" and r["settings"]["em_rounds"] == 4
    assert r["test"]["mapping"]["new_0"] == "to_second" and r["test"]["hungarian_accuracy"] > 0.85
    assert load_library(r["library"]).primitive_names == ["to_first", "new_0"]
    # the search's figures are those of its own fit: the same seed repeats them exactly
    again = _discover(folder, path, "em_one_again", library=str(lib), missing=("to_second",), search="em", max_new=1)
    assert [c["val_mse"] for c in again["candidates"]] == [c["val_mse"] for c in r["candidates"][:2]]


def test_the_em_search_adds_nothing_to_a_library_that_explains_the_data_and_finds_both_without_one(data):
    folder, path, lib = data
    full = _discover(folder, path, "em_full", library=str(lib), search="em")
    assert full["chosen"] == 0 and full["library"] is None and full["candidates"][0]["run"] is not None
    none = _discover(folder, path, "em_none", search="em")
    assert none["chosen"] == 2 and none["candidates"][0]["new"] == 1
    # the count is right, but per-step EM may split the two behaviours by region of the state where the state does not tell
    # them apart (this task's phase is not in the state), and the PICO fit started from such primitives labels poorly
    assert set(none["test"]["mapping"]) == {"new_0", "new_1"}


def test_bad_em_search_settings_are_clear_errors(data):
    folder, path, lib = data
    with pytest.raises(ValueError, match="--search must be 'pico' or 'em'"):
        DiscoverConfig.of(data=str(path), search="grid")
    with pytest.raises(ValueError, match="--search em .* use --score best"):
        DiscoverConfig.of(data=str(path), search="em", score="chosen")
    with pytest.raises(ValueError, match="--em-rounds must be an integer >= 0"):
        DiscoverConfig.of(data=str(path), search="em", em_rounds=-1)
    with pytest.raises(ValueError, match="--em-epochs must be an integer >= 1"):
        DiscoverConfig.of(data=str(path), search="em", em_epochs=0)
    with pytest.raises(ValueError, match="--em-seed-share must be in"):
        DiscoverConfig.of(data=str(path), search="em", em_seed_share=1.0)
    with pytest.raises(ValueError, match="--em-window must be an integer >= 1"):
        DiscoverConfig.of(data=str(path), search="em", em_window=0)
    with pytest.raises(ValueError, match="--split .* use it with --search em"):
        DiscoverConfig.of(data=str(path), split=True)
    with pytest.raises(ValueError, match="--split-ratio must be"):
        DiscoverConfig.of(data=str(path), search="em", split=True, split_ratio=0.5)
    assert (
        DiscoverConfig.of(data=str(path)).score == "chosen"
        and DiscoverConfig.of(data=str(path), search="em").score == "best"
    )
    with pytest.raises(ValueError, match="gap_init does not fit the 1 gap primitive"):
        fit_pico(
            PicoConfig(data=str(path), library=str(lib), missing=("to_second",), epochs=1, run_dir="", progress=False),
            datasets.load(path),
            gap_init=StackedMLP(2, 4, (8,), 2).state_dict(),
        )


def test_the_em_window_averages_each_error_within_its_demo_only():
    """``--em-window``: a centred moving mean of each primitive's error that never reaches into the next demo."""
    E = np.random.default_rng(0).random((12, 3)).astype(np.float32)
    lengths = np.array([5, 7])
    assert _window_mean(E, lengths, 1) is E
    want = np.concatenate(
        [np.stack([E[s : s + n][max(0, i - 1) : i + 2].mean(0) for i in range(n)]) for s, n in ((0, 5), (5, 7))]
    )
    np.testing.assert_allclose(_window_mean(E, lengths, 3), want, rtol=1e-5)
    wide = _window_mean(E, lengths, 50)  # wider than a demo: every step of a demo gets its demo's mean
    np.testing.assert_allclose(wide[:5], np.broadcast_to(E[:5].mean(0), (5, 3)), rtol=1e-5)
    np.testing.assert_allclose(wide[5:], np.broadcast_to(E[5:].mean(0), (7, 3)), rtol=1e-5)


def test_the_em_search_with_a_window_finds_the_missing_primitive(data):
    folder, path, lib = data
    r = _discover(
        folder, path, "em_window", library=str(lib), missing=("to_second",), search="em", em_window=5, max_new=1
    )
    assert r["chosen"] == 1 and r["settings"]["em_window"] == 5
    assert r["test"]["mapping"]["new_0"] == "to_second" and r["test"]["hungarian_accuracy"] > 0.85


def test_primitive_errors_script_shows_which_behaviour_a_discovered_primitive_learned(data, capsys):
    folder, path, lib = data
    grown = _discover(folder, path, "em_errors", library=str(lib), missing=("to_second",), search="em", max_new=1)[
        "library"
    ]
    script = runpy.run_path(
        str(Path(__file__).parents[1] / "research" / "primitive_errors.py"), run_name="primitive_errors"
    )
    assert script["main"]([grown, str(path)]) == 0
    rows = {
        line.split(" | ")[0][2:]: line.split(" | ")
        for line in capsys.readouterr().out.splitlines()
        if line.startswith("| to_")
    }
    assert (
        rows["to_second"][2] == "-" and rows["to_first"][2] != "-"
    )  # the grown library has no primitive named to_second
    assert float(rows["to_second"][3]) < 0.25 * float(rows["to_first"][3])  # new_0 reproduces to_second, not to_first
    assert script["main"]([str(path), str(path)]) == 2
    assert "primitive_errors" in capsys.readouterr().err


def test_stretches_are_runs_of_consecutive_steps_that_never_cross_a_demo_end():
    mask = np.array(
        [1, 1, 0, 1, 1, 1, 0, 0, 1, 1], bool
    )  # demos of 5 and 5 steps: steps 3-4 and 5 are in different demos
    np.testing.assert_array_equal(_stretch_ids(mask, np.array([5, 5])), [0, 0, 1, 1, 2, 3, 3])
    np.testing.assert_array_equal(_stretch_ids(mask, np.array([10])), [0, 0, 1, 1, 1, 2, 2])
    assert len(_stretch_ids(np.zeros(4, bool), np.array([4]))) == 0


def _two_goal_stretches(n: int, seed: int):
    """Stretches of two behaviours that one parent averages: each stretch drives one of two relative-goal features
    to zero (its goal: dims 0-1 for behaviour 0, dims 2-3 for 1) and acts along it; the other dims are distractors:
    noise of larger spread, and a 4-D switch that ends off in a random half of the stretches (the end states' largest
    principal component), so the deal must not follow the variance."""
    rng = np.random.default_rng(seed)
    S, A, runs, who = [], [], [], []
    for i in range(n):
        b, T = i % 2, int(rng.integers(8, 20))
        goal = rng.normal(0, 1, 4)
        d = np.linspace(1, 0, T)[:, None]
        flag = rng.integers(0, 2) * rng.normal(
            1, 0.1, 4
        )  # a switch that is off at the end of half the stretches, either behaviour
        s = np.concatenate([np.tile(goal, (T, 1)) * d, rng.normal(0, 5, (T, 6)), np.tile(flag, (T, 1))], 1)
        s[:, [2, 3] if b == 0 else [0, 1]] = goal[[2, 3] if b == 0 else [0, 1]]  # the other goal does not move
        S.append(s)
        A.append(-s[:, [0, 1]] if b == 0 else -s[:, [2, 3]])
        runs += [i] * T
        who += [b] * T
    S, A = np.concatenate(S), np.concatenate(A)
    X = np.concatenate([S, np.ones((len(S), 1))], 1)  # the parent's "last layer": the state itself, linear
    return (S, A, np.array(runs), X), np.array(who)


def test_the_end_state_deal_separates_two_behaviours_by_where_they_end_not_by_the_largest_variance():
    train, who = _two_goal_stretches(60, 0)
    val, who_v = _two_goal_stretches(20, 1)
    side, side_v = _end_state_deal([train, val])
    purity = max((side == who).mean(), (side != who).mean())
    assert purity > 0.95, purity
    assert max((side_v == who_v).mean(), (side_v != who_v).mean()) > 0.95  # the validation stretches get the same sides
    # constant within each stretch, and deterministic
    assert all(len(set(side[train[2] == r])) == 1 for r in range(60))
    again = _end_state_deal([train, val])
    np.testing.assert_array_equal(again[0], side)
    one = _two_goal_stretches(1, 0)[0]  # a single stretch: nothing to deal
    assert not _end_state_deal([one, one])[0].any()


def test_the_dial_discovers_with_the_split_search_by_default_and_the_husky_keeps_its_own():
    dial, husky = (
        base_method().defaults_for(e) for e in ("pico_gym/JacoDial-v0", "pico_gym/HuskyUR5ReachGraspLift-v0")
    )
    assert (
        dial["search"] == "em" and dial["split"] is True and dial["window"] is None
    )  # PICO's dial defaults stay under it
    assert "search" not in husky and "split" not in husky


def test_a_split_search_records_each_split_it_tried_and_repeats_itself(data):
    """``--split``: with the missing behaviour found, splitting it in two is tried and its figures recorded; the two
    halves of one behaviour explain its stretches about as well (a ratio below ``split_ratio``), so the count stays 1."""
    folder, path, lib = data
    kw = dict(library=str(lib), missing=("to_second",), search="em", split=True, max_new=2)
    r = _discover(folder, path, "em_split", **kw)
    assert r["chosen"] == 1 and r["settings"]["split"] is True and r["settings"]["split_ratio"] == 2.0
    two = r["candidates"][2]
    assert set(two["splits"]) == {"new_0"} and 1.0 <= two["splits"]["new_0"]["ratio"] < 2.0
    assert two["how"] == "grow" and not two["accepted"]
    assert r["test"]["mapping"]["new_0"] == "to_second"
    again = _discover(folder, path, "em_split_again", **kw)
    assert [c["val_mse"] for c in again["candidates"]] == [c["val_mse"] for c in r["candidates"]]
    assert again["candidates"][2]["splits"] == two["splits"]
    # a ratio any split reaches keeps it: the count grows by the split
    loose = _discover(folder, path, "em_split_loose", **kw, split_ratio=1.0)
    assert loose["chosen"] == 2 and loose["candidates"][2]["how"] == "split new_0"


def test_the_split_ratio_is_the_weighted_geometric_mean_of_each_stretchs_better_half():
    assert _split_ratio(np.array([[1.0, 1.0], [2.0, 2.0]])) == pytest.approx(1.0)
    assert _split_ratio(np.array([[1.0, 4.0], [4.0, 1.0]])) == pytest.approx(4.0)  # either half, the same
    # weighted by the larger error: the stretch with most error counts most
    assert _split_ratio(np.array([[1.0, 8.0], [1.0, 1.0]])) == pytest.approx(np.exp(8 * np.log(8) / 9))
    assert _split_ratio(np.zeros((2, 2))) == 1.0

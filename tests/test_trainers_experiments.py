"""The experiment runner (`pico-train experiment`) end to end on the quick profile: every experiment's tables and figures,
shared runs, resumed sweeps, recorded rows, plans, the Ray backend. (The runner's parts: tests/test_trainers_jobs.py.)"""

import csv
import json
import re
import time
from pathlib import Path

import pytest

from pico_gym import datasets
from trainers.experiments.catalog import EXPERIMENTS
from trainers.experiments.catalog.taco_tuning import TACO_METHODS, TACO_STDS, TACO_TUNED_STD
from trainers.experiments.runner import _busy_time, run_experiments, runs_json_text

IN_ALL = {n for n, e in EXPERIMENTS.items() if e.in_all}

PNG = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------- jobs


# ---------------------------------------------------------------- the quick profile, end to end


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """``pico-train experiment all --quick --jobs 2`` once for the module: (out folder, result, seconds)."""
    out = tmp_path_factory.mktemp("quick")
    docs = out / "results.md"
    docs.write_text("# Results\n\nhand-written text stays\n")
    t0 = time.perf_counter()
    r = run_experiments(["all"], profile="quick", out=out, jobs=2, progress=False, docs=docs)
    return out, r, time.perf_counter() - t0


def _csv(path: Path) -> list[list[str]]:
    return list(csv.reader(path.open()))


def test_quick_all_writes_every_experiments_tables_and_figures(quick):
    out, r, _ = quick
    assert not r["failed"]
    figures = {
        "husky-table": ["label_traces.png"],
        "husky-discovery": ["discovery.png", "label_traces.png"],
        "dial-table": [],
        "closed-loop": ["closed_loop.png"],
        "disturbances": ["disturbances.png", "recovery_traces.png"],
        "latent": ["latent.png"],
        "husky-count": ["counts.png"],
        "dial-count": ["counts.png"],
        "library-growth": [],
        "taco-tuning": [],
    }
    assert set(r["tables"]) == IN_ALL == set(figures) and "demo" not in IN_ALL  # the main job is not part of `all`
    for name, pngs in figures.items():
        folder = out / name
        for f in pngs:
            assert (folder / f).read_bytes()[:8] == PNG, f"{name}/{f}"
        md = (folder / "table.md").read_text()
        assert "runs complete" in md and "sha256" in md and "CPU cores" in md
        runs = json.loads((folder / "runs.json").read_text())
        assert runs and all(x["result"] is not None for x in runs)
    rows = _csv(out / "husky-table" / "table.csv")
    assert rows[0][:4] == ["table", "method", "paper label accuracy", "label accuracy"]
    by_method = {row[1]: row for row in rows[1:]}
    tuned = {f"TACO ({m[5:].upper()}), action std {sd:g} (tuned: taco-tuning)" for m, sd in TACO_TUNED_STD.items()}
    assert set(by_method) == {"PICO (frozen library)", "TACO (MLP)", "TACO (RNN)", "CTC (MLP)", "CTC (RNN)"} | tuned
    names = [row[1] for row in rows[1:]]
    assert all(
        names.index(t) == names.index(t.split(",")[0]) + 1 for t in tuned
    )  # a tuned row right below its reference row
    col = {name: i for i, name in enumerate(rows[0])}
    assert by_method["TACO (MLP)"][2] == "74%" and all(
        row[col["seeds"]] == "2" for row in rows[1:]
    )  # the paper beside ours; 2 seeds each
    # every method labels steps: its raw and decoded boundary F1 (switch cost chosen on validation demos) are numbers
    for row in rows[1:]:
        for c in ("boundary F1", "decoded boundary F1"):
            assert 0.0 <= float(row[col[c]].split(" +- ")[0]) <= 1.0, (row[1], c)
        assert len(row[col["per seed (decoded boundary F1)"]].split(" / ")) == 2 and "/" in row[col["decoded P / R"]]
    dial_rows = _csv(out / "dial-table" / "table.csv")
    dial = {row[1]: row for row in dial_rows[1:]}
    assert dial["TACO (RNN)"][2] == "NaN" and dial["PICO causal (the policy)"][dial_rows[0].index("seeds")] == "2"
    assert "decoded boundary F1 (found count)" in _csv(out / "husky-count" / "table.csv")[0]


def test_quick_closed_loop_runs_the_expert_on_the_same_episodes_and_it_succeeds(quick):
    out, _, _ = quick
    rows = {(row[1], row[2]): row for row in _csv(out / "closed-loop" / "table.csv")[1:]}
    assert (
        rows[("husky", "scripted expert")][3] == "100.0 +- 0.0%"
        and rows[("dial", "scripted expert")][3] == "100.0 +- 0.0%"
    )
    tuned = f"TACO (MLP), action std {TACO_TUNED_STD['taco-mlp']:g} (tuned)"
    assert {p for _, p in rows} == {
        "scripted expert",
        "PICO (husky-closed-loop)",
        "PICO (dial-closed-loop)",
        "TACO (MLP)",
        tuned,
        "plain BC (GRU, control features)",
    }
    assert {e for e, p in rows if p == tuned} == {"husky"}  # tuned on the Husky only
    # the tuned TACO rolled out is Table I's tuned run (the same fit job), not another fit
    table = {x["name"]: x["job"] for x in json.loads((out / "husky-table" / "runs.json").read_text())}
    loop = {x["name"]: x["result"] for x in json.loads((out / "closed-loop" / "runs.json").read_text())}
    assert [loop[f"husky/taco-mlp tuned/s{s}"]["inputs"]["fit"] for s in (0, 1)] == [
        table[f"taco-mlp tuned/s{s}"] for s in (0, 1)
    ]
    assert loop["husky/taco-mlp tuned/s0"]["inputs"]["fit"] != loop["husky/taco-mlp/s0"]["inputs"]["fit"]
    disturbed = {(row[1], row[2]): row for row in _csv(out / "disturbances" / "table.csv")[1:]}
    assert tuned not in {p for _, p in disturbed}
    assert {e for e, _ in disturbed} == {"husky", "husky/cube_shift", "husky/drop", "dial/impulse", "dial/reshuffle"}
    assert all(
        disturbed[(e, "scripted expert")][3] == "100.0 +- 0.0%" for e, _ in disturbed if e != "husky"
    )  # the closed-loop experts recover
    # PICO trained on demos collected under `drop` (in every demo, or in half), undisturbed and under each Husky disturbance
    recovery = [
        "PICO (husky-closed-loop) trained on drop demos",
        "PICO (husky-closed-loop) trained on drop demos (50% of them; the rest undisturbed)",
        "PICO (husky-closed-loop-grip) trained on drop demos (50% of them; the rest undisturbed)",
    ]
    for name in recovery:
        assert {e for e, p in disturbed if p == name} == {"husky", "husky/cube_shift", "husky/drop"}
    assert [p for e, p in disturbed if e == "husky"] == recovery
    # the disturbed rollouts reuse the closed-loop table's trained policies (same fit jobs), on the same env seeds
    runs = {x["name"]: x["result"] for x in json.loads((out / "disturbances" / "runs.json").read_text())}
    plain = {x["name"]: x["result"] for x in json.loads((out / "closed-loop" / "runs.json").read_text())}
    assert runs["husky/drop/pico/s0"]["inputs"] == plain["husky/pico/s0"]["inputs"]
    assert runs["husky/drop/pico/s0"]["params"] == {
        **plain["husky/pico/s0"]["params"],
        "env_kwargs": {"disturbance": "drop"},
        "trace_tries": 1,
    }
    trace = runs["husky/drop/pico/s0"][
        "trace"
    ]  # PICO's primitive and the shadowing expert's label at every step of one episode
    assert (
        len(trace["policy"]) == len(trace["expert"]) > 0
        and set(trace["policy"]) <= {0, 1, 2}
        and trace["primitive_names"] == ["reach", "grasp", "lift"]
    )
    assert "trace" not in runs["husky/drop/pico/s1"] and "trace" not in plain["husky/pico/s0"]
    for key, file, options in (
        ("pico-drop-demos", "husky_drop_quick.npz", {"disturbance": "drop"}),
        ("pico-drop-p0.5-demos", "husky_drop_p0.5_quick.npz", {"disturbance": "drop", "disturbance_probability": 0.5}),
        (
            "pico-grip-drop-p0.5-demos",
            "husky_drop_p0.5_quick.npz",
            {"disturbance": "drop", "disturbance_probability": 0.5},
        ),
    ):
        fit = json.loads((out / "runs" / runs[f"husky/{key}/s0"]["inputs"]["fit"] / "result.json").read_text())
        demos = datasets.load(fit["params"]["data"])
        assert Path(fit["params"]["data"]).name == file and demos.metadata["env_kwargs"] == options
        assert len(demos) == len(
            datasets.load(out / "data" / "husky_quick.npz")
        )  # as many demos as the undisturbed set
        # the same model under each setting, said in full, or its env would inherit its demos' options
        assert runs[f"husky/{key}/s0"]["params"]["env_kwargs"] == {"disturbance": None}
        assert runs[f"husky/drop/{key}/s0"]["params"]["env_kwargs"] == {
            "disturbance": "drop",
            "disturbance_probability": 1.0,
        }
        assert runs[f"husky/drop/{key}/s0"]["trace"] and "trace" not in runs[f"husky/cube_shift/{key}/s0"]
        assert len({runs[f"{t}/{key}/s0"]["inputs"]["fit"] for t in ("husky", "husky/cube_shift", "husky/drop")}) == 1
        assert fit["params"]["config"]["features"] == ("control-grip" if "grip" in key else "control")
    # the grip variant differs from the p0.5 row by its feature set only: another fit and library, the same demos
    grip, p05 = (
        json.loads((out / "runs" / runs[f"husky/{k}/s0"]["inputs"]["fit"] / "result.json").read_text())
        for k in ("pico-grip-drop-p0.5-demos", "pico-drop-p0.5-demos")
    )
    assert grip["params"]["data"] == p05["params"]["data"] and grip["inputs"]["library"] != p05["inputs"]["library"]
    assert {k: v for k, v in grip["params"]["config"].items() if k != "features"} == {
        k: v for k, v in p05["params"]["config"].items() if k != "features"
    }


def test_shared_runs_run_once(quick):
    out, r, _ = quick
    tables = {k: json.loads((out / k / "runs.json").read_text()) for k in ("husky-table", "husky-discovery", "latent")}
    pico = next(x["job"] for x in tables["husky-table"] if x["name"] == "pico/s0")
    assert (
        next(x["job"] for x in tables["husky-discovery"] if x["name"] == "full/s0") == pico
    )  # Figure 4's full library is Table I's run
    assert tables["latent"][0]["result"]["inputs"]["fit"] == pico
    assert len(list((out / "runs").iterdir())) == r["runs"]
    tuning = {x["name"]: x for x in json.loads((out / "taco-tuning" / "runs.json").read_text())}
    taco = {x["name"]: x["job"] for x in tables["husky-table"]}
    for m in TACO_METHODS:  # the reference std is Table I's run, and the tuned std its tuned row
        assert [tuning[f"{m} std {TACO_STDS[0]:g}/s{s}"]["job"] for s in (0, 1)] == [taco[f"{m}/s0"], taco[f"{m}/s1"]]
        if m in TACO_TUNED_STD:
            assert [tuning[f"{m} std {TACO_TUNED_STD[m]:g}/s{s}"]["job"] for s in (0, 1)] == [
                taco[f"{m} tuned/s0"],
                taco[f"{m} tuned/s1"],
            ]


def test_the_dial_count_grows_by_em_beside_a_told_fit_and_the_husky_count_keeps_its_ids(quick):
    out, _, _ = quick
    dial = {x["name"]: x["result"] for x in json.loads((out / "dial-count" / "runs.json").read_text())}
    husky = json.loads((out / "husky-count" / "runs.json").read_text())
    searches = [r for n, r in dial.items() if "/told/" not in n]
    assert searches and all(
        r["params"]["config"]["search"] == "em" == r["settings"]["search"] and r["settings"]["score"] == "best"
        for r in searches
    )
    # one PICO fit per search (the chosen count), and a told fit of its own per (case, seed) with the case's missing digits
    assert all([c["run"] is not None for c in r["candidates"]].count(True) == 1 for r in searches)
    told = {n: r for n, r in dial.items() if "/told/" in n}
    assert len(told) == len(searches) and told["2 digits missing/told/s0"]["params"]["config"]["missing"] == [
        "press_1",
        "press_2",
    ]
    # the Husky jobs use the default search and score and name neither, so their ids are the ones their results were measured under
    assert husky and all(
        "score" not in x["result"]["params"]["config"]
        and "search" not in x["result"]["params"]["config"]
        and x["result"]["settings"]["score"] == "chosen"
        for x in husky
    )
    assert (
        "`--search em`" in (out / "dial-count" / "table.md").read_text()
        and "`--score chosen`" in (out / "husky-count" / "table.md").read_text()
    )


def test_quick_taco_tuning_chooses_the_std_on_validation_and_shows_test(quick):
    out, _, _ = quick
    runs = {x["name"]: x["result"] for x in json.loads((out / "taco-tuning" / "runs.json").read_text())}
    for m in TACO_METHODS:
        for sd in TACO_STDS:
            r = runs[f"{m} std {sd:g}/s0"]
            assert r["params"]["config"].get("action_std", TACO_STDS[0]) == sd and r["params"]["method"] == m
            assert (
                0.0 <= r["val"]["val_label_acc"] <= 1.0 and r["val"]["monitor"] == "val_loss"
            )  # the kept epoch's validation figures
    rows = _csv(out / "taco-tuning" / "table.csv")
    assert [(row[1], row[2].split(" ")[0]) for row in rows[1:]] == [
        (f"TACO ({m[5:].upper()})", f"{sd:g}") for m in TACO_METHODS for sd in TACO_STDS
    ]
    for m in TACO_METHODS:  # per method, the highest mean validation accuracy is chosen (on both quick seeds)
        block = [row for row in rows[1:] if row[1] == f"TACO ({m[5:].upper()})"]
        val = [float(row[3].split(" ")[0].rstrip("%")) for row in block]
        chosen = [row[-1] for row in block]
        assert [c.split(" ")[0] for c in chosen].count("yes") == 1 and chosen[val.index(max(val))] == "yes (2 seeds)", (
            block
        )


def test_runs_json_puts_a_list_of_numbers_on_one_line_and_reads_back_unchanged(quick):
    out, _, _ = quick
    runs = json.loads((out / "disturbances" / "runs.json").read_text())
    trace = runs_json_text(runs)
    assert (out / "disturbances" / "runs.json").read_text() == trace and json.loads(trace) == runs
    steps = next(x["result"]["trace"]["policy"] for x in runs if (x["result"] or {}).get("trace"))
    assert len(steps) > 10 and json.dumps(steps) in trace  # the trace on one line
    tricky = [
        {"text": "[\n1,\n2\n]", "nested": [[1, -2.5e-3], [3]], "empty": [], "flags": [True, 1], "name": "a [1, 2]"}
    ]
    text = runs_json_text(tricky)
    assert (
        json.loads(text) == tricky
        and '"nested": [\n   [1, -0.0025],\n   [3]\n  ]' in text
        and '"flags": [\n   true,' in text
    )


def test_docs_get_each_table_between_markers_and_keep_the_rest(quick):
    out, _, _ = quick
    text = (out / "results.md").read_text()
    assert text.startswith("# Results\n\nhand-written text stays\n")
    for name in IN_ALL:
        assert text.count(f"<!-- experiment {name} -->") == 1 and text.count(f"<!-- /experiment {name} -->") == 1
    assert "](closed-loop/closed_loop.png)" in text  # figure links relative to the docs file


def test_a_resumed_sweep_runs_only_what_is_missing_and_gives_the_same_tables(quick, capsys):
    out, r, _ = quick
    before = {n: (out / n / "table.csv").read_text() for n in IN_ALL}
    (out / "husky-table" / "table.csv").unlink()
    missing = json.loads((out / "husky-table" / "runs.json").read_text())[1]["job"]  # a TACO run, as if killed
    (out / "runs" / missing / "result.json").unlink()
    again = run_experiments(["husky-table", "husky-discovery"], profile="quick", out=out, jobs=1, progress=False)
    printed = capsys.readouterr().out
    assert f"{again['runs'] - 1} already complete" in printed and f"done {missing}" in printed
    assert printed.count("done ") == 1
    for n in ("husky-table", "husky-discovery"):
        assert (out / n / "table.csv").read_text() == before[n]


def test_a_fresh_checkout_reports_the_recorded_rows_and_runs_only_the_new_ones(quick, tmp_path, capsys):
    """--recorded: a clone has results/*/runs.json but no store; the recorded rows are reported, not run again."""
    out, _, _ = quick
    clone = tmp_path / "clone"
    for n in ("husky-table", "husky-discovery"):
        (clone / n).mkdir(parents=True)
        (clone / n / "runs.json").write_bytes((out / n / "runs.json").read_bytes())
    rows = json.loads((clone / "husky-table" / "runs.json").read_text())
    lost = next(x for x in rows if x["name"] == "ctc-mlp/s1")  # one row never recorded: it runs, and only it
    lost["result"] = None
    (clone / "husky-table" / "runs.json").write_text(json.dumps(rows))
    r = run_experiments(
        ["husky-table"], profile="quick", out=clone, data_dir=out / "data", jobs=1, progress=False, recorded=True
    )
    printed = capsys.readouterr().out
    assert (
        "1 to run" in printed and f"done {lost['job']}" in printed and printed.count("done ") == 1 and not r["failed"]
    )
    assert (clone / "husky-table" / "table.csv").read_text() == (out / "husky-table" / "table.csv").read_text()
    assert "(13 of them from the committed `runs.json`" in (clone / "husky-table" / "table.md").read_text()
    assert [x["job"] for x in json.loads((clone / "husky-table" / "runs.json").read_text())] == [x["job"] for x in rows]
    plan = run_experiments(
        ["husky-table"], profile="quick", out=clone, data_dir=out / "data", recorded=True, plan_only=True
    )["plan"]
    assert f"| husky-table | {r['runs']} | {r['runs']} | " in plan and "| 0 | 0.0 | 0 |" in plan  # nothing left
    (clone / "husky-discovery" / "runs.json").write_text('[{"name": "x"}]')
    with pytest.raises(ValueError, match="husky-discovery/runs.json: not a runs.json the runner wrote"):
        run_experiments(
            ["husky-table"], profile="quick", out=clone, data_dir=out / "data", recorded=True, report_only=True
        )


def test_only_runs_the_matching_runs_and_their_inputs(quick, capsys):
    out, _, _ = quick
    runs = {x["name"]: x["job"] for x in json.loads((out / "husky-table" / "runs.json").read_text())}
    for name in ("ctc-mlp/s1", "taco-mlp/s1"):  # two runs lost, as if killed
        (out / "runs" / runs[name] / "result.json").unlink()
    r = run_experiments(["husky-table"], profile="quick", out=out, jobs=1, progress=False, only=["ctc-*/s1"])
    printed = capsys.readouterr().out
    assert (
        r["runs"] == 2 and f"done {runs['ctc-mlp/s1']}" in printed and printed.count("done ") == 1
    )  # the lost CTC run only
    assert not (out / "runs" / runs["taco-mlp/s1"] / "result.json").exists()
    assert (
        "13 of 14 runs complete" in (out / "husky-table" / "table.md").read_text()
    )  # the table shows everything complete
    with pytest.raises(ValueError, match="matches no run of husky-table; their runs are named like pico/s0"):
        run_experiments(["husky-table"], profile="quick", out=out, progress=False, only=["dial/*"])
    run_experiments(
        ["husky-table"], profile="quick", out=out, jobs=1, progress=False
    )  # leave the module's sweep complete
    assert (out / "runs" / runs["taco-mlp/s1"] / "result.json").exists()


def test_plan_counts_what_is_left_and_estimates_it_from_the_other_seeds(quick, capsys):
    out, _, _ = quick
    runs = {x["name"]: x for x in json.loads((out / "husky-table" / "runs.json").read_text())}
    table = (out / "husky-table" / "table.md").read_text()
    lost = out / "runs" / runs["taco-mlp/s1"]["job"] / "result.json"
    kept = lost.read_text()
    lost.unlink()
    try:
        r = run_experiments(
            ["husky-table", "latent"],
            profile="quick",
            out=out,
            jobs=2,
            progress=False,
            plan_only=True,
            docs=out / "plan.md",
        )
    finally:
        lost.write_text(kept)
    rows = {
        line.split(" | ")[0].strip("| "): line.split(" | ")[1:]
        for line in r["plan"].splitlines()
        if line.startswith("| ")
    }
    est = runs["taco-mlp/s0"]["result"]["wall_s"] / 60  # the same run type on the other seed
    assert (
        rows["husky-table"][:2] == ["16", "15"]
        and rows["husky-table"][3] == "1"
        and rows["latent"][3] == "0"
        and rows["all of them"][3] == "1"
    )
    spent = sum(x["result"]["wall_s"] for x in runs.values() if x["name"] != "taco-mlp/s1") / 60  # + the 2 libraries
    assert float(rows["husky-table"][2]) >= round(spent, 1) - 0.05
    assert rows["husky-table"][4] == f"{est:.1f}" and rows["husky-table"][5] == "0 |"
    assert f"estimated wall time with --jobs 2: {est / 2:.1f} min" in r["plan"] and r["plan"] in capsys.readouterr().out
    assert (out / "husky-table" / "table.md").read_text() == table  # nothing ran, no table was rewritten
    assert r["plan"] in (out / "plan.md").read_text() and "<!-- experiment plan -->" in (out / "plan.md").read_text()
    busy, span = map(
        float,
        re.search(
            r"complete runs: ([\d.]+) min with at least one of them running \(([\d.]+) min from", r["plan"]
        ).groups(),
    )
    longest = max(x["result"]["wall_s"] for x in runs.values() if x["name"] != "taco-mlp/s1") / 60
    assert (
        round(longest, 1) - 0.05 <= busy <= span and busy <= float(rows["all of them"][2]) + 0.05
    )  # union: <= the sum


def test_busy_time_is_the_union_of_the_runs_intervals():
    assert _busy_time([(5.0, 6.0), (0.0, 2.0), (1.0, 3.0)]) == 4.0  # overlap counted once, the gap not at all
    assert _busy_time([(0.0, 10.0), (2.0, 3.0), (9.0, 12.0)]) == 12.0  # nested, then one sticking out
    assert _busy_time([]) == 0.0


def test_ray_backend_gives_the_same_runs_as_the_local_pool(quick, tmp_path):
    pytest.importorskip(
        "ray", reason="the Ray backend is the optional extra pico_gym[ray]; scripts/_venv.sh installs it for the tests"
    )
    out, _, _ = quick
    r = run_experiments(
        ["husky-table"],
        profile="quick",
        out=tmp_path,
        data_dir=out / "data",
        jobs=2,
        backend="ray",
        progress=False,
        seeds=[0],
        only=["pico/s0", "taco-mlp/s0"],
    )
    assert not r["failed"] and r["runs"] == 3  # the library and the two fits of seed 0, as Ray tasks
    local = {x["job"]: x["result"] for x in json.loads((out / "husky-table" / "runs.json").read_text())}
    remote = [x for x in json.loads((tmp_path / "husky-table" / "runs.json").read_text()) if x["result"] is not None]
    assert len(remote) == 2 and all(x["job"] in local for x in remote)  # the same job ids
    for x in remote:
        assert x["result"]["test"] == local[x["job"]]["test"], x["name"]  # and the same metrics, to the last digit
        assert x["result"]["trace"] == local[x["job"]]["trace"]


# ---------------------------------------------------------------- bad input, presets


# ---------------------------------------------------------------- SIGTERM


def test_the_demo_report_says_why_a_row_looks_broken():
    """CTC's collapse and TACO's weak closed loop get a few words and a pointer; healthy rows get none."""
    from trainers.experiments.catalog.demo import _why_notes

    broken = {"ctc-mlp/s0": {"test": {"label_accuracy": 0.041}}, "taco-mlp rollout/s0": {"success_rate": 0.3}}
    notes = _why_notes(broken, 0)
    assert (
        len(notes) == 2
        and "CTC (MLP) 4.1%: the degenerate alignment" in notes[0]
        and "TACO (MLP) closed loop 30%" in notes[1]
    )
    assert all("docs/results.md" in n for n in notes)
    healthy = {"ctc-mlp/s0": {"test": {"label_accuracy": 0.65}}, "taco-mlp rollout/s0": {"success_rate": 0.9}}
    assert _why_notes(healthy, 0) == [] and _why_notes({}, 0) == []


def test_the_paper_presets_rows_change_one_thing_at_a_time():
    """paper-presets builds each row as its text says: the paper's PICO first (blended MSE, flat metacontroller,
    the full-state library), then one change per row, the last causal row being the headline preset's own job."""
    from trainers.experiments.catalog import paper_presets
    from trainers.experiments.catalog.base import DIAL, HUSKY, PROFILES, Context, DataRef

    data = {e: DataRef(e, f"data/{e[-8:]}.npz", f"{i}" * 64, 10, 1000) for i, e in enumerate((HUSKY, DIAL))}
    c = Context(PROFILES["full"], data)
    jobs = paper_presets._jobs(c)
    assert len(jobs) == len(paper_presets.STEPS) * 5

    def cfg(key: str) -> dict:
        return jobs[f"{key}/s0"].p["config"]

    def library(key: str) -> dict:
        return dict(jobs[f"{key}/s0"].deps)["library"].p["config"]

    assert cfg("husky/paper") == {"loss": "blend", "metacontroller": "flat", "epochs": 20}
    assert jobs["husky/frozen/s0"].id == c.husky_frozen(0).id  # Table I's own run
    assert cfg("dial/paper")["loss"] == "blend" and cfg("dial/paper")["metacontroller"] == "flat"
    assert library("dial/paper") == {}  # the default full-state library
    assert library("dial/slots") == {"primitive_inputs": "slot"}
    assert cfg("dial/slots")["motion_evidence"] is False and cfg("dial/slots")["evidence_change"] is False
    assert cfg("dial/evidence")["motion_evidence"] is True and cfg("dial/evidence")["evidence_change"] is False
    assert jobs["dial/causal/s0"].id == c.pico(DIAL, 0, "dial-causal").id
    assert jobs["dial/bidirectional/s0"].id == c.pico(DIAL, 0, "dial-bidirectional").id


def test_quick_segmentation_benchmark_reads_the_table_runs_and_reports_both_protocols(quick):
    """segmentation-benchmark runs nothing new after `all` (Tables I and II's fits) and fills both protocols' columns."""
    out, _, _ = quick
    before = {p.name for p in (out / "runs").iterdir()}
    r = run_experiments(["segmentation-benchmark"], profile="quick", out=out, jobs=1, progress=False)
    assert not r["failed"] and {p.name for p in (out / "runs").iterdir()} == before  # no run of its own
    rows = _csv(out / "segmentation-benchmark" / "table.csv")
    col = {name: i for i, name in enumerate(rows[0])}
    by = {(row[col["env"]], row[col["method"]]): row for row in rows[1:]}
    assert {("husky", "PICO (frozen library)"), ("dial", "PICO causal (the policy)"), ("dial", "CTC (RNN)")} <= set(by)
    for row in rows[1:]:
        for c in ("K-free MoF", "K-given task accuracy", "K-free edit"):
            assert row[col[c]].endswith("%"), (row[col["method"]], c, row[col[c]])
        f1 = [float(v) for v in row[col["K-given F1 @0 / 1 / 2 / 5"]].split(" / ")]
        assert len(f1) == 4 and all(0 <= a <= b <= 1 for a, b in zip(f1, f1[1:])), row  # a wider window finds more
        assert row[col["seeds"]] == "2"
    assert (out / "segmentation-benchmark" / "segments.png").read_bytes()[:8] == PNG

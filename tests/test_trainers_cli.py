"""pico-train CLI: --help documents every option, locked config files, and collect -> pretrain -> fit -> eval -> rollout -> dart -> dagger."""

import dataclasses
import json

import pytest

from trainers.cli import build_parser, main
from trainers.core.options import ConfigError, config_from_dict, field_docs
from trainers.core.registry import METHODS
from trainers.methods.pico import PicoConfig


def _command(spec) -> list[str]:
    return [spec.command] if spec.command else ["fit", "--method", spec.name]


@pytest.mark.parametrize("spec", METHODS.values(), ids=list(METHODS))
def test_every_config_field_has_a_docstring(spec):
    cls = spec.config_class
    docs = field_docs(cls)
    assert all(docs.get(f.name) for f in dataclasses.fields(cls)), [
        f.name for f in dataclasses.fields(cls) if not docs.get(f.name)
    ]


@pytest.mark.parametrize("spec", METHODS.values(), ids=list(METHODS))
def test_help_documents_every_option(spec, capsys):
    cls = spec.config_class
    with pytest.raises(SystemExit):
        main([*_command(spec), "--help"])
    out = "".join(capsys.readouterr().out.split())  # argparse re-wraps lines
    docs = field_docs(cls)
    fixed = dict(spec.fixed)
    for f in dataclasses.fields(cls):
        if f.name != "data" and f.name not in fixed:  # the fields a variant fixes are not options
            assert "--" + f.name.replace("_", "-") in out
            assert "".join(docs[f.name].split()) in out
    for name in fixed:
        assert "--" + name.replace("_", "-") not in out


def test_fit_rejects_an_unknown_method(capsys):
    """A bad --method is a one-line error listing the registered methods, before the dataset is read."""
    assert main(["fit", "data.npz", "--method", "tacoo"]) == 2
    err = capsys.readouterr().err
    assert "pico-train fit: error: --method must be 'pico', 'taco-mlp'" in err and "got 'tacoo'" in err, err


def test_unknown_config_keys_are_errors(tmp_path):
    with pytest.raises(ConfigError, match="lerning_rate"):
        config_from_dict(PicoConfig, {"lerning_rate": 1.0})
    with pytest.raises(ConfigError, match="integer"):
        config_from_dict(PicoConfig, {"epochs": "many"})
    assert config_from_dict(PicoConfig, {"encoder": [32, 32], "missing": ["grasp"]}).encoder == (32, 32)


def test_cli_rejects_a_bad_config_file(tmp_path, capsys):
    from synthetic import two_primitive_dataset

    from pico_gym import datasets

    data = tmp_path / "syn.npz"
    datasets.save(two_primitive_dataset(6), data)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"epochz": 3}))
    assert main(["fit", str(data), "--config", str(cfg), "--run-dir", str(tmp_path / "runs")]) == 2
    assert "epochz" in capsys.readouterr().err


def test_end_to_end_husky(tmp_path, capsys):
    d = tmp_path / "husky.npz"
    runs = str(tmp_path / "runs")
    assert (
        main(
            [
                "collect",
                "pico_gym/HuskyUR5ReachGraspLift-v0",
                "--episodes",
                "3",
                "--out",
                str(d),
                "--seed",
                "0",
                "--noise-levels",
                "0",
                "0.1",
            ]
        )
        == 0
    )
    assert main(["dataset-info", str(d)]) == 0
    assert "steps per primitive" in capsys.readouterr().out
    common = ["--run-dir", runs, "--epochs", "1", "--no-progress"]
    assert main(["pretrain", str(d), "--name", "lib", *common]) == 0
    cfg = tmp_path / "fit.json"
    cfg.write_text(
        json.dumps(
            {"window": 100, "hidden": 16, "encoder": [16], "meta_exclude": ["gripper_target", "arm_servo_error"]}
        )
    )
    assert (
        main(
            [
                "fit",
                str(d),
                "--library",
                f"{runs}/lib",
                "--missing",
                "lift",
                "--name",
                "gap",
                "--config",
                str(cfg),
                *common,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "label accuracy" in out and "new_0->" in out and "switch lag" in out
    saved = json.loads((tmp_path / "runs" / "gap" / "config.json").read_text())
    assert saved["window"] == 100 and saved["missing"] == ["lift"] and saved["hidden"] == 16
    assert saved["meta_exclude"] == ["gripper_target", "arm_servo_error"]
    assert main(["eval", f"{runs}/gap", "--json", str(tmp_path / "m.json")]) == 0
    assert "label_accuracy" in json.loads((tmp_path / "m.json").read_text())
    assert main(["rollout", f"{runs}/gap", "--episodes", "1", "--mode", "argmax"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out
    ends = out.split("outcomes:")[1].splitlines()[0].split(",")
    assert sum(int(e.split()[-1]) for e in ends) == 1  # one episode, one way it ended
    gif = tmp_path / "gap.gif"
    assert main(["rollout", f"{runs}/gap", "--episodes", "1", "--video", str(gif), "--video-steps", "3"]) == 0
    from PIL import Image

    from trainers.core.video import PANEL_WIDTH

    with Image.open(gif) as im:  # the robot, then the panel: step, primitive run, expert label, one bar per primitive
        assert im.n_frames == 4 and im.size == (480 + PANEL_WIDTH, 360)
    capsys.readouterr()
    assert main(["rollout", f"{runs}/gap", "--episodes", "1", "--disturbance", "cube_shift"]) == 0
    assert (
        "(blend, {'disturbance': 'cube_shift', 'disturbance_probability': 1.0})" in capsys.readouterr().out
    )  # every episode
    assert main(["dart", f"{runs}/gap", "--episodes", "1", "--out", str(tmp_path / "dart.npz")]) == 0
    assert "covariance" in capsys.readouterr().out and (tmp_path / "dart.npz").is_file()
    agg = tmp_path / "dagger.npz"
    assert main(["dagger", f"{runs}/gap", "--episodes", "1", "--takeover-steps", "5", "--out", str(agg)]) == 0
    assert "the expert took over in 1" in capsys.readouterr().out
    assert main(["pretrain", str(agg), "--name", "lib2", *common]) == 0
    assert main(["dagger", f"{runs}/gap", "--episodes", "1", "--out", "x", "--format", "minari"]) == 2
    assert "npz only" in capsys.readouterr().err
    assert main(["fit", str(d), "--library", f"{runs}/lib", "--missing", "nope", "--name", "bad", *common]) == 2
    assert "nope" in capsys.readouterr().err
    assert (
        main(["fit", str(d), "--library", f"{runs}/lib", "--meta-exclude", "no_such_field", "--name", "bad2", *common])
        == 2
    )
    assert "no_such_field" in capsys.readouterr().err


def test_parser_lists_all_commands():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"collect", "dataset-info", "pretrain", "fit", "eval", "rollout", "dart", "dagger", "demo"} <= set(
        sub.choices
    )

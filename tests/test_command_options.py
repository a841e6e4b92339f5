"""Every ``pico-train`` command's options come from dataclasses (``trainers/commands.py``, the method configs and the
library's own, e.g. DAgger's ``Takeover``): no option is hand-written, the allowed values and ranges show in
``--help``, and a rule is enforced by the one declaration the CLI and the Python API share."""

from __future__ import annotations

import argparse
import dataclasses
import re
from pathlib import Path

import pytest

from trainers.cli import COMMANDS, build_parser, main
from trainers.core.options import ConfigError, add_dataclass_arguments, flat_fields, option, parse_options

REPO = Path(__file__).resolve().parents[1]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def _leaves(name: str) -> list[tuple[str, argparse.ArgumentParser]]:
    """``[(command words, parser)]`` of a command: the command, or each action of ``library``."""
    parser = _subparsers(build_parser([name, "--help"]))[name]
    nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not nested:
        return [(name, parser)]
    return [(f"{name} {sub}", p) for sub, p in nested[0].choices.items()]


LEAVES = [leaf for name in COMMANDS for leaf in _leaves(name)]


@pytest.mark.parametrize("words,parser", LEAVES, ids=[w for w, _ in LEAVES])
def test_every_option_of_every_command_is_a_dataclass_field(words, parser):
    """Each argument of each command (but -h) is a field of its options dataclass, of a part it passes on, or of the
    method config it layers: one kind of declaration."""
    defaults = parser._defaults
    assert dataclasses.is_dataclass(defaults.get("options")), f"{words}: no options dataclass"
    classes = [
        defaults["options"],
        *defaults.get("parts", ()),
        *([defaults["config_class"]] if defaults.get("config_class") else []),
    ]
    fields = {f.name for cls in classes for f in flat_fields(cls)}
    dests = {a.dest for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))}
    assert dests and dests <= fields, f"{words}: hand-written options {sorted(dests - fields)}"


def test_the_cli_writes_no_option_and_no_range_rule_itself():
    """trainers/cli.py declares no argparse option and checks no number range (the dataclasses do)."""
    text = (REPO / "trainers" / "cli.py").read_text()
    assert ".add_argument(" not in text
    assert not re.findall(r"must be (an integer |a finite number )?[<>]=?", text)


def test_help_shows_the_allowed_values_and_ranges(capsys):
    with pytest.raises(SystemExit):
        main(["rollout", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--episodes INT evaluation episodes (an integer >= 1; default: 100)" in out
    with pytest.raises(SystemExit):
        main(["collect", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--format {npz,minari}" in out and "(in [0, 1]; default: 1.0)" in out
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    from trainers.core.registry import METHODS

    fit_methods = ",".join(m.name for m in METHODS.values() if m.command is None)
    assert f"--method {{{fit_methods}}}" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,library_error",
    [
        (
            ["dagger", "ck", "--episodes", "1", "--out", "d.npz", "--beta", "2"],
            ("trainers.rounds.dagger", "Takeover", {"beta": 2.0}),
        ),
        (
            ["dagger-rounds", "ck", "--out", "o", "--takeover-steps", "0"],
            ("trainers.rounds.dagger", "DaggerRounds", {"takeover_steps": 0}),
        ),
        (["eval", "ck", "--tolerance", "-1"], ("trainers.core.offline", "Evaluation", {"tolerance": -1})),
        (
            ["segment", "ck", "--out", "s.json", "--split-seed", "-1"],
            ("trainers.core.offline", "Segmenting", {"split_seed": -1}),
        ),
        (["eval", "ck", "--switch-cost", "-2"], ("trainers.core.offline", "Evaluation", {"switch_cost": "-2"})),
    ],
    ids=["dagger-beta", "rounds-takeover", "eval-tolerance", "segment-split-seed", "eval-switch-cost"],
)
def test_the_cli_and_the_library_refuse_with_one_rule(argv, library_error, capsys):
    """The CLI's message is the library dataclass's, word for word (one declaration), before the checkpoint is read."""
    import importlib

    module, cls, kwargs = library_error
    with pytest.raises(ConfigError) as exc:
        getattr(importlib.import_module(module), cls)(**kwargs)
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == f"pico-train {argv[0]}: error: {exc.value}"


def test_a_range_is_kept_by_a_subclass_that_changes_the_default():
    @dataclasses.dataclass(frozen=True)
    class Base:
        n: int = option(3, minimum=1)
        """n"""

        def __post_init__(self):
            from trainers.core.options import check_config

            check_config(self)

    @dataclasses.dataclass(frozen=True)
    class Child(Base):
        n: int = 7
        """n, another default"""

    assert Child().n == 7
    with pytest.raises(ConfigError, match=re.escape("--n must be an integer >= 1, got 0")):
        Child(n=0)


def test_positional_required_and_exclusive_fields_on_the_command_line():
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Opts:
        files: tuple[str, ...] = option(positional=True)
        """inputs"""
        out: str
        """output"""
        a: str | None = option(None, exclusive="one")
        """a"""
        b: str | None = option(None, exclusive="one")
        """b"""
        rate: float = option(0.5, minimum=0.0, maximum=1.0)
        """rate"""

        option_groups = {"options": ("out", "a", "b", "rate")}

        def __post_init__(self):
            from trainers.core.options import check_config

            check_config(self)

    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_dataclass_arguments(p, Opts)
    o = parse_options(Opts, p.parse_args(["x", "y", "--out", "o", "--a", "1"]))
    assert o == Opts(files=("x", "y"), out="o", a="1")
    with pytest.raises(SystemExit):  # --out is required
        p.parse_args(["x"])
    with pytest.raises((SystemExit, argparse.ArgumentError)):  # --a and --b exclude each other
        p.parse_args(["x", "--out", "o", "--a", "1", "--b", "2"])
    with pytest.raises(ConfigError, match=re.escape("--rate must be in [0, 1], got 2.0")):
        parse_options(Opts, p.parse_args(["x", "--out", "o", "--rate", "2"]))


# ---------------------------------------------------------------- a renamed option reads old files


def test_a_renamed_field_reads_its_old_name_from_files(tmp_path):
    """``new_primitives`` is now ``gap_primitives``: a JSON config, a dict (a checkpoint's, a recorded run's) with
    the old key give the same config; both names at once are an error."""
    import json

    from trainers.core.options import config_from_dict, read_config_file
    from trainers.methods.pico import PicoConfig

    assert config_from_dict(PicoConfig, {"new_primitives": 2}).gap_primitives == 2
    f = tmp_path / "old.json"
    f.write_text(json.dumps({"new_primitives": 3}))
    assert read_config_file(PicoConfig, f) == {"gap_primitives": 3}
    with pytest.raises(ConfigError, match="'new_primitives' is the old name of 'gap_primitives'"):
        config_from_dict(PicoConfig, {"new_primitives": 2, "gap_primitives": 2})


def test_a_rename_keeps_the_ids_of_recorded_runs():
    """A job id hashes a renamed field under its old name, so the committed results of runs made before the rename
    still count (``--recorded``, ``--report-only``)."""
    import hashlib
    import json

    from trainers.experiments.store import Job

    job = Job.make("fit", "x", {"config": {"gap_primitives": 1, "epochs": 2}, "method": "pico"})
    before = {"kind": "fit", "params": {"config": {"epochs": 2, "new_primitives": 1}, "method": "pico"}, "deps": {}}
    digest = hashlib.sha1(json.dumps(before, sort_keys=True).encode()).hexdigest()[:10]
    assert job.id == f"x__{digest}"
    other = Job.make("fit", "x", {"config": {"gap_primitives": 2, "epochs": 2}, "method": "pico"})
    assert other.id != job.id

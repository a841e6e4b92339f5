"""The training configs' option help and validation (issue 33, item 2).

* every field of every training config has a one-line ``--help`` (at most `MAX_HELP` characters, as
  `field_docs` reads it); so has every ``--preset``;
* every check of their ``__post_init__`` raises `ConfigError` with a message that
  starts with the option's ``--kebab-case`` name (`BAD_VALUES`: one row or more per check);
* through ``pico-train``, such an error is exit code 2 and one line naming the option, before any dataset or
  checkpoint is read.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import re
import textwrap

import pytest

from trainers.core.config import TrainConfig
from trainers.core.options import ConfigError, field_docs, flat_fields
from trainers.methods.bc import BCConfig
from trainers.methods.compile import CompileConfig
from trainers.methods.ctc import CTCConfig
from trainers.methods.library import PretrainConfig
from trainers.methods.ompn import OmpnConfig
from trainers.methods.pico import PicoConfig
from trainers.methods.taco import TacoConfig
from trainers.rounds.dagger import DaggerRounds
from trainers.rounds.discovery import DiscoverConfig

MAX_HELP = 110
"""the longest ``--help`` of one option (whitespace collapsed), without argparse's ``(default: ...)``"""

CONFIGS = [
    TrainConfig,
    PicoConfig,
    PretrainConfig,
    BCConfig,
    TacoConfig,
    CTCConfig,
    CompileConfig,
    OmpnConfig,
    DiscoverConfig,
    DaggerRounds,
]


@pytest.mark.parametrize("cls", CONFIGS, ids=[c.__name__ for c in CONFIGS])
def test_every_option_has_a_one_line_help(cls):
    docs = field_docs(cls)
    missing = [f.name for f in flat_fields(cls) if not docs.get(f.name)]
    too_long = {name: f"{len(text)}: {text}" for name, text in docs.items() if len(text) > MAX_HELP}
    assert not missing, f"{cls.__name__} fields without a help: {missing}"
    assert not too_long, (
        f"{cls.__name__} helps over {MAX_HELP} characters (move the rest to docs/methods.md): {too_long}"
    )


def test_every_preset_has_a_one_line_help():
    from trainers.experiments.presets import PRESETS

    too_long = {
        name: f"{len(p.help)}: {p.help}" for name, p in PRESETS.items() if len(p.help) > MAX_HELP or "\n" in p.help
    }
    assert not too_long, f"preset helps over {MAX_HELP} characters (move the rest to docs/methods.md): {too_long}"


# ---------------------------------------------------------------- bad values


#: keyword arguments every row of a class starts from (valid on their own: test_the_base_configs_are_valid)
def _make(cls: type, values: dict):
    """A config from flat settings, as the command line gives them (DiscoverConfig's PICO part included)."""
    if cls is not DiscoverConfig:
        return cls(**values)
    pico = {
        f.name for f in flat_fields(PicoConfig)
    }  # built directly (no coercion), so each check of __post_init__ is what fails
    return DiscoverConfig(
        pico=PicoConfig(**{"exp_name": "discover", **{k: v for k, v in values.items() if k in pico}}),
        **{k: v for k, v in values.items() if k not in pico},
    )


BASE: dict[type, dict] = {
    TrainConfig: {"data": "", "run_dir": ""},
    PicoConfig: {"data": "", "run_dir": ""},
    PretrainConfig: {"data": "", "run_dir": ""},
    BCConfig: {"data": "", "run_dir": ""},
    TacoConfig: {"data": "", "run_dir": ""},
    CTCConfig: {"data": "", "run_dir": ""},
    CompileConfig: {"data": "", "run_dir": ""},
    OmpnConfig: {"data": "", "run_dir": ""},
    DiscoverConfig: {"data": ""},  # discover needs a --run-dir (its default "runs")
    DaggerRounds: {},
}


@dataclasses.dataclass(frozen=True)
class Bad:
    cls: type
    values: dict
    message: str
    """how the error message starts: the option's CLI name, then enough to tell this check from the option's others"""


BAD_VALUES: list[Bad] = [
    # TrainConfig (every method's config calls it first)
    Bad(TrainConfig, {"seed": -1}, "--seed must be an integer >= 0, got -1"),
    Bad(TrainConfig, {"seed": 1.5}, "--seed must be an integer >= 0, got 1.5"),
    Bad(TrainConfig, {"split_seed": -1}, "--split-seed must be an integer >= 0 (or none)"),
    Bad(TrainConfig, {"epochs": 0}, "--epochs must be an integer >= 1, got 0"),
    Bad(TrainConfig, {"epochs": True}, "--epochs must be an integer >= 1, got True"),
    Bad(TrainConfig, {"batch_size": 0}, "--batch-size must be an integer >= 1"),
    Bad(TrainConfig, {"window": 0}, "--window must be an integer >= 1 (or none)"),
    Bad(TrainConfig, {"patience": 0}, "--patience must be an integer >= 1"),
    Bad(TrainConfig, {"threads": 0}, "--threads must be an integer >= 1"),
    Bad(TrainConfig, {"lr": 0.0}, "--lr must be a finite number > 0"),
    Bad(TrainConfig, {"lr": math.nan}, "--lr must be a finite number > 0, got nan"),
    Bad(TrainConfig, {"weight_decay": -0.1}, "--weight-decay must be a finite number >= 0"),
    Bad(TrainConfig, {"grad_clip": math.inf}, "--grad-clip must be a finite number >= 0"),
    Bad(TrainConfig, {"max_train_noise": -0.1}, "--max-train-noise must be a finite number >= 0"),
    Bad(TrainConfig, {"val_fraction": 1.0}, "--val-fraction must be in [0, 1)"),
    Bad(TrainConfig, {"val_fraction": -0.1}, "--val-fraction must be in [0, 1)"),
    Bad(TrainConfig, {"resume": True}, "--resume needs the --name"),
    Bad(TrainConfig, {"device": "gpu"}, "--device must be one of auto, cpu, cuda or cuda:N, got 'gpu'"),
    # PicoConfig
    Bad(PicoConfig, {"loss": "l1"}, "--loss must be 'blend', 'mixture' or 'nll', got 'l1'"),
    Bad(PicoConfig, {"cell": "rnn"}, "--cell must be 'gru' or 'lstm', got 'rnn'"),
    Bad(PicoConfig, {"refit_epochs": -1}, "--refit-epochs must be an integer >= 0, got -1"),
    Bad(PicoConfig, {"sigma": 0.0}, "--sigma must be a finite number > 0"),
    Bad(PicoConfig, {"sigma": math.inf}, "--sigma must be a finite number > 0, got inf"),
    Bad(PicoConfig, {"gap_primitives": -1}, "--gap-primitives must be an integer >= 0 (or none), got -1"),
    Bad(PicoConfig, {"eval_batch_size": 0}, "--eval-batch-size must be an integer >= 1, got 0"),
    Bad(PicoConfig, {"evidence_change": True}, "--evidence-change needs --motion-evidence"),
    Bad(PicoConfig, {"metacontroller": "deep"}, "--metacontroller must be 'flat' or 'slots', got 'deep'"),
    Bad(PicoConfig, {"epochs": 0}, "--epochs must be an integer >= 1"),  # TrainConfig's checks first
    # PretrainConfig
    Bad(PretrainConfig, {"primitive_inputs": "digits"}, "--primitive-inputs must be 'state' or 'slot', got 'digits'"),
    Bad(PretrainConfig, {"patience": 0}, "--patience must be an integer >= 1"),
    # BCConfig (TrainConfig's checks only)
    Bad(BCConfig, {"batch_size": 0}, "--batch-size must be an integer >= 1"),
    # TacoConfig
    Bad(TacoConfig, {"network": "gru"}, "--network must be 'mlp' or 'rnn', got 'gru'"),
    Bad(TacoConfig, {"action_std": -1.0}, "--action-std must be a finite number > 0, got -1.0"),
    Bad(TacoConfig, {"action_std": 0.0}, "--action-std must be a finite number > 0, got 0.0"),
    Bad(TacoConfig, {"window": 200}, "--window must be unset: TACO aligns whole episodes"),
    Bad(TacoConfig, {"lr": -1.0}, "--lr must be a finite number > 0"),
    # CTCConfig
    Bad(CTCConfig, {"network": "lstm"}, "--network must be 'mlp' or 'rnn', got 'lstm'"),
    Bad(CTCConfig, {"window": 100}, "--window must be unset: CTC aligns whole episodes"),
    Bad(CTCConfig, {"bc_epochs": 0}, "--bc-epochs must be an integer >= 1, got 0"),
    Bad(CTCConfig, {"threads": 0}, "--threads must be an integer >= 1"),
    # CompileConfig
    Bad(CompileConfig, {"window": 200}, "--window must be unset: CompILE encodes whole demos"),
    Bad(CompileConfig, {"segments": 0}, "--segments must be an integer >= 1 (or none), got 0"),
    Bad(CompileConfig, {"codes": 0}, "--codes must be an integer >= 1 (or none), got 0"),
    Bad(CompileConfig, {"prior_rate": 0.0}, "--prior-rate must be a finite number > 0 (or none)"),
    Bad(CompileConfig, {"action_var": -1.0}, "--action-var must be a finite number > 0, got -1.0"),
    Bad(CompileConfig, {"temp_b": 0.0}, "--temp-b must be a finite number > 0"),
    Bad(CompileConfig, {"beta_z": -1.0}, "--beta-z must be a finite number >= 0"),
    # OmpnConfig
    Bad(OmpnConfig, {"window": 64}, "--window must be unset: OMPN's loss reads each episode's last step"),
    Bad(OmpnConfig, {"slots": 1}, "--slots must be an integer >= 2, got 1"),
    Bad(OmpnConfig, {"bptt": 0}, "--bptt must be an integer >= 1, got 0"),
    Bad(OmpnConfig, {"boundary_threshold": 0.0}, "--boundary-threshold must be in (0, 1) (or none), got 0.0"),
    Bad(OmpnConfig, {"action_var": 0.0}, "--action-var must be a finite number > 0, got 0.0"),
    Bad(OmpnConfig, {"task": "bag"}, "--task must be 'sum', 'gru' or 'none', got 'bag'"),
    # DiscoverConfig
    Bad(DiscoverConfig, {"gap_primitives": 1}, "--gap-primitives must be unset: discover finds"),
    Bad(DiscoverConfig, {"max_new": -1}, "--max-new must be an integer >= 0, got -1"),
    Bad(DiscoverConfig, {"max_new": True}, "--max-new must be an integer >= 0, got True"),
    Bad(DiscoverConfig, {"margin": 1.0}, "--margin must be in [0, 1)"),
    Bad(DiscoverConfig, {"min_share": -0.1}, "--min-share must be in [0, 1)"),
    Bad(DiscoverConfig, {"search": "grid"}, "--search must be 'pico' or 'em', got 'grid'"),
    Bad(DiscoverConfig, {"score": "worst"}, "--score must be 'chosen' or 'best', got 'worst'"),
    Bad(DiscoverConfig, {"search": "em", "score": "chosen"}, "--search em fits no metacontroller per candidate"),
    Bad(DiscoverConfig, {"em_rounds": -1}, "--em-rounds must be an integer >= 0"),
    Bad(DiscoverConfig, {"em_epochs": 0}, "--em-epochs must be an integer >= 1"),
    Bad(DiscoverConfig, {"em_window": 0}, "--em-window must be an integer >= 1"),
    Bad(DiscoverConfig, {"em_seed_share": 0.0}, "--em-seed-share must be in (0, 1)"),
    Bad(DiscoverConfig, {"em_seed_share": 1.0}, "--em-seed-share must be in (0, 1)"),
    Bad(DiscoverConfig, {"max_new": 0}, "--max-new must be >= 1 without a --library"),
    Bad(DiscoverConfig, {"run_dir": ""}, "--run-dir must be given"),
    Bad(DiscoverConfig, {"loss": "l2"}, "--loss must be"),  # PicoConfig's checks first
    # DaggerRounds
    Bad(DaggerRounds, {"max_rounds": 0}, "--max-rounds must be an integer >= 1"),
    Bad(DaggerRounds, {"episodes": 0}, "--episodes must be an integer >= 1"),
    Bad(DaggerRounds, {"eval_episodes": 0}, "--eval-episodes must be an integer >= 1"),
    Bad(DaggerRounds, {"weight": 0}, "--weight must be an integer >= 1"),
    Bad(DaggerRounds, {"takeover_steps": 0}, "--takeover-steps must be an integer >= 1"),
    Bad(DaggerRounds, {"patience": 0}, "--patience must be an integer >= 1"),
    Bad(DaggerRounds, {"beta": 1.5}, "--beta must be in [0, 1], got 1.5"),
    Bad(DaggerRounds, {"beta": -0.1}, "--beta must be in [0, 1]"),
    Bad(DaggerRounds, {"takeover_threshold": -1.0}, "--takeover-threshold must be a finite number >= 0"),
    Bad(DaggerRounds, {"takeover_threshold": math.nan}, "--takeover-threshold must be a finite number >= 0"),
]


def _id(b: Bad) -> str:
    return f"{b.cls.__name__}-" + "-".join(f"{k}={v}" for k, v in b.values.items())


@pytest.mark.parametrize("cls", CONFIGS, ids=[c.__name__ for c in CONFIGS])
def test_the_base_configs_are_valid(cls):
    _make(cls, BASE[cls])  # so a row's error comes from its bad value


@pytest.mark.parametrize("case", BAD_VALUES, ids=[_id(b) for b in BAD_VALUES])
def test_a_bad_value_is_a_config_error_naming_the_option(case: Bad):
    assert case.message.startswith("--")
    option = case.message.split()[0]
    for name in case.values:  # the row names (one of) the options it sets
        assert name in {f.name for f in flat_fields(case.cls)}, name
    assert any(option == "--" + name.replace("_", "-") for name in case.values), (option, case.values)
    with pytest.raises(ConfigError, match="^" + re.escape(case.message)):
        _make(case.cls, {**BASE[case.cls], **case.values})


def _post_init_raises(cls: type) -> list[ast.Raise]:
    """The ``raise`` statements of ``cls``'s own ``__post_init__`` (none when it inherits it)."""
    if "__post_init__" not in vars(cls):
        return []
    tree = ast.parse(textwrap.dedent(inspect.getsource(vars(cls)["__post_init__"])))
    return [n for n in ast.walk(tree) if isinstance(n, ast.Raise)]


@pytest.mark.parametrize("cls", CONFIGS, ids=[c.__name__ for c in CONFIGS])
def test_every_check_raises_config_error_and_has_a_row(cls):
    raises = _post_init_raises(cls)
    # TrainConfig raises through its helper ``bad`` (a ConfigError naming the option)
    names = [r.exc.func.id for r in raises if isinstance(r.exc, ast.Call) and isinstance(r.exc.func, ast.Name)]
    assert len(names) == len(raises) and set(names) <= {"ConfigError", "bad"}, (cls.__name__, names)
    rows = [b for b in BAD_VALUES if b.cls is cls]
    assert len(rows) >= len(raises), f"{cls.__name__}: {len(raises)} checks, {len(rows)} rows in BAD_VALUES"
    if "__post_init__" in vars(cls):
        assert rows


# ---------------------------------------------------------------- through the CLI


@pytest.mark.parametrize(
    "argv, option",
    [
        (["fit", "{tmp}/x.npz", "--method", "taco-mlp", "--action-std", "-1"], "--action-std"),
        (["pretrain", "{tmp}/x.npz", "--primitive-inputs", "digits"], "--primitive-inputs"),
        (["discover", "{tmp}/x.npz", "--margin", "1.5"], "--margin"),
        (["dagger-rounds", "{tmp}/run", "--out", "{tmp}/rounds", "--beta", "2"], "--beta"),
    ],
    ids=["fit-taco-action-std", "pretrain-primitive-inputs", "discover-margin", "dagger-rounds-beta"],
)
def test_the_cli_names_the_option_before_reading_any_file(argv, option, tmp_path, capsys):
    """The dataset / checkpoint named does not exist: the config is checked before it is read."""
    from trainers.cli import main

    rc = main([a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.strip() and len(err.strip().splitlines()) == 1, err
    assert re.match(rf"pico-train {re.escape(argv[0])}: error: {re.escape(option)} ", err), err
    assert list(tmp_path.iterdir()) == [], "nothing written"


# ---------------------------------------------------------------- three layers, grouped help


def test_the_three_layers_override_in_order():
    """defaults (the env's over the dataclass's) < a preset or config file < the command line; a variant's fixed field holds."""
    from trainers.core.options import layered_config
    from trainers.methods.taco import TacoConfig

    cfg = layered_config(
        TacoConfig, {"epochs": 30, "patience": 5}, {"epochs": 5, "lr": 0.1}, {"epochs": 7}, {"network": "mlp"}
    )
    assert (cfg.epochs, cfg.lr, cfg.patience, cfg.network, cfg.batch_size) == (
        7,
        0.1,
        5,
        "mlp",
        TacoConfig().batch_size,
    )
    with pytest.raises(ConfigError, match=re.escape("--network: this method fixes network='mlp'")):
        layered_config(TacoConfig, {}, {"network": "rnn"}, {}, {"network": "mlp"})


def test_preset_and_config_file_are_one_layer(tmp_path, capsys):
    """``--preset`` and ``--config`` are the same layer: giving both is a usage error, before any work."""
    from trainers.cli import main

    f = tmp_path / "c.json"
    f.write_text("{}")
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(tmp_path / "none.npz"), "--preset", "husky-frozen", "--config", str(f)])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_option_is_in_exactly_one_help_group(cls):
    from trainers.core.options import option_groups

    groups = option_groups(cls)
    listed = [n for names in groups.values() for n in names]
    assert sorted(listed) == sorted(f.name for f in flat_fields(cls)) and len(listed) == len(set(listed))


def test_fit_help_shows_the_main_options_first(capsys):
    from trainers.cli import main

    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    out = capsys.readouterr().out
    groups = re.findall(r"^(\S[^\n]*):$", out, flags=re.M)
    assert groups[:4] == ["positional arguments", "options", "main options", "library and primitives"], groups
    main_block = out.split("\nmain options:\n")[1].split("\n\n")[0]
    assert "--library" in main_block and "--missing" in main_block and "--lr" not in main_block

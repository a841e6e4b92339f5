"""The package's shape as a contract: the import-linter contracts of pyproject.toml, what the core install loads, and the
ruff lint and format rules of pyproject.toml."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"
RUFF = Path(sys.executable).parent / "ruff"
HEAVY = ("torch", "stable_baselines3", "scipy", "matplotlib", "ray")


def _run(code: str, cwd: Path) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_contracts_hold():
    """pico_gym never imports trainers; trainers.core no method, experiment or command; nothing imports the CLI; no cycles."""
    out = subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "0 broken" in out.stdout, out.stdout + out.stderr


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=["lint", "format"])
def test_ruff_passes(command):
    """The whole tree passes ``ruff check`` and ``ruff format --check`` with pyproject.toml's settings."""
    out = subprocess.run(
        [str(RUFF), *command, "--no-cache", "."], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_reports_a_violation(tmp_path):
    """The check can fail: an unused import and an unformatted line in a file under the same settings."""
    (tmp_path / "pyproject.toml").write_text((REPO / "pyproject.toml").read_text())
    (tmp_path / "bad.py").write_text("import os\nx = [1,2]\n")
    lint = subprocess.run(
        [str(RUFF), "check", "--no-cache", "."], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    fmt = subprocess.run(
        [str(RUFF), "format", "--check", "--no-cache", "."], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert lint.returncode == 1 and "F401" in lint.stdout, lint.stdout + lint.stderr
    assert fmt.returncode == 1 and "bad.py" in fmt.stdout, fmt.stdout + fmt.stderr


def test_a_broken_contract_is_reported(tmp_path):
    """The check can fail: a copy of the tree where trainers.core imports a method breaks the second contract."""
    for name in ("pico_gym", "trainers"):
        (tmp_path / name).symlink_to(REPO / name)
    (tmp_path / "pyproject.toml").write_text((REPO / "pyproject.toml").read_text())
    bad = tmp_path / "extra"
    bad.mkdir()
    # a package beside the real ones, declared a part of trainers.core for the contract: import-linter reads the source
    (tmp_path / "pyproject.toml").write_text(
        (REPO / "pyproject.toml")
        .read_text()
        .replace('source_modules = ["trainers.core"]', 'source_modules = ["trainers.core", "extra"]')
        .replace('root_packages = ["pico_gym", "trainers"]', 'root_packages = ["pico_gym", "trainers", "extra"]')
    )
    (bad / "__init__.py").write_text("from trainers.methods import pico  # noqa: F401\n")
    out = subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
    )
    assert out.returncode != 0 and "trainers.core never imports a method" in out.stdout and "BROKEN" in out.stdout, (
        out.stdout + out.stderr
    )


def test_the_core_install_needs_no_training_stack(tmp_path):
    """``import pico_gym``, gym.make, the expert, a DART collection, ``pico-train collect`` and ``dataset-info`` load
    none of the extras' packages (torch, stable-baselines3, scipy, matplotlib, Ray)."""
    code = f"""
import json, sys
import gymnasium as gym
import pico_gym
from pico_gym import datasets
env = gym.make("pico_gym/JacoDial-v0")
obs, _ = env.reset(seed=0)
action, primitive = pico_gym.make_expert(env).act(obs)
ds = datasets.collect("pico_gym/HuskyUR5ReachGraspLift-v0", episodes=1, seed=0, workers=1)
from trainers.cli import main
rc = main(["collect", "pico_gym/JacoDial-v0", "--episodes", "1", "--out", {str(tmp_path / "d.npz")!r}, "--workers", "1", "--seed", "3"])
rc2 = main(["dataset-info", {str(tmp_path / "d.npz")!r}])
print(json.dumps({{"rc": [rc, rc2], "episodes": len(ds), "loaded": [m for m in {HEAVY!r} if m in sys.modules]}}))
"""
    r = _run(code, tmp_path)
    assert r == {"rc": [0, 0], "episodes": 1, "loaded": []}


def test_the_check_sees_torch_when_it_is_loaded(tmp_path):
    """The same probe reports torch once a training module is imported (so an empty list above means something)."""
    r = _run(
        f"import json, sys\nimport trainers.core.loop\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))",
        tmp_path,
    )
    assert "torch" in r


@pytest.mark.parametrize("command", ["fit", "experiment"])
def test_training_commands_say_which_extra_they_need(command, monkeypatch, capsys):
    """Without torch, a training command stops with the extra to install, not a traceback."""
    from trainers import cli

    def no_torch(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    monkeypatch.setitem(cli.COMMANDS, command, (cli.COMMANDS[command][0], no_torch))
    assert cli.main([command, "x"]) == 2
    assert "pip install 'pico_gym[" in capsys.readouterr().err

"""Checkpoint format 2 names the method that trained it; a version-1 file (which named its network kind) still loads."""

from __future__ import annotations

import json

import pytest
import torch
from synthetic import two_primitive_dataset

import pico_gym
from trainers.core.checkpoint import CHECKPOINT_VERSION, CheckpointError, TrainedModel, load_checkpoint
from trainers.methods.bc import BCConfig, fit_bc
from trainers.methods.ctc import CTCConfig, fit_ctc
from trainers.methods.library import PretrainConfig, pretrain_library
from trainers.methods.taco import TacoConfig, fit_taco

TINY = dict(epochs=1, run_dir="", progress=False)
#: the method a version-1 checkpoint of each kind was trained by (the variant of TACO and CTC is its config's network)
V1_KINDS = {"bc": "bc_gru", "taco-rnn": "taco", "ctc-mlp": "ctc", "library": "library"}


@pytest.fixture(scope="module")
def models():
    data = two_primitive_dataset(6)
    return {
        "bc": fit_bc(BCConfig(**TINY, hidden=8, encoder=(8,), head=(8,)), data)[0],
        "taco-rnn": fit_taco(TacoConfig(**TINY, network="rnn"), data)[0],
        "ctc-mlp": fit_ctc(CTCConfig(**TINY, network="mlp", hidden=(8,)), data)[0],
        "library": pretrain_library(PretrainConfig(**TINY, primitive_hidden=(8,)), data)[0],
    }


def _as_version_1(path, kind: str) -> None:
    """Rewrite a checkpoint as format 1 wrote it: ``kind`` instead of the method, and the first files' shorter ``meta``."""
    p = torch.load(path, weights_only=True)
    meta = json.loads(p["meta"])
    for k in ("env_kwargs", "train_episodes", "extra", "dataset_sha256"):
        meta.pop(k)
    p = {
        **{k: v for k, v in p.items() if k not in ("method", "pico_gym_version")},
        "version": 1,
        "kind": kind,
        "meta": json.dumps(meta),
    }
    torch.save(p, path)


@pytest.mark.parametrize("method", list(V1_KINDS))
def test_a_checkpoint_names_its_method_and_a_version_1_file_reads_as_the_same(method, models, tmp_path):
    path = models[method].save(tmp_path / "m.pt")
    raw = torch.load(path, weights_only=True)
    assert (
        raw["version"] == CHECKPOINT_VERSION == 2
        and raw["method"] == method
        and raw["pico_gym_version"] == pico_gym.__version__
    )
    _as_version_1(path, V1_KINDS[method])
    old = TrainedModel.load(path)
    assert old.method == method and old.train_episodes == [] and old.dataset_sha256 is None
    assert all(torch.equal(v, old.model.state_dict()[k]) for k, v in models[method].model.state_dict().items())


def test_an_unknown_version_or_kind_is_refused_naming_the_file(models, tmp_path):
    path = models["bc"].save(tmp_path / "m.pt")
    raw = torch.load(path, weights_only=True)
    torch.save({**raw, "version": 7}, tmp_path / "v7.pt")
    with pytest.raises(
        CheckpointError, match=r"v7.pt: unsupported checkpoint version 7 \(this pico_gym reads versions 1 and 2\)"
    ):
        load_checkpoint(tmp_path / "v7.pt")
    _as_version_1(path, "gru_thing")
    with pytest.raises(CheckpointError, match="m.pt: unknown model kind 'gru_thing' in a version-1 checkpoint"):
        load_checkpoint(path)
    torch.save({**raw, "method": "no-such-method"}, tmp_path / "x.pt")
    with pytest.raises(
        CheckpointError, match="unknown method 'no-such-method'.*is the package that registers it installed"
    ):
        TrainedModel.load(tmp_path / "x.pt")


def test_a_checkpoint_written_before_a_field_was_renamed_reads_it_under_the_new_name(tmp_path):
    """PICO's ``new_primitives`` is ``gap_primitives`` now: a checkpoint that recorded the old key loads with the new."""
    from trainers.methods.pico import PicoConfig, fit_pico

    tm, _ = fit_pico(PicoConfig(**TINY, gap_primitives=2, hidden=8, encoder=(8,)), two_primitive_dataset(6))
    path = tm.save(tmp_path / "m.pt")
    raw = torch.load(path, weights_only=True)
    config = json.loads(raw["config"])
    config["new_primitives"] = config.pop("gap_primitives")
    torch.save({**raw, "config": json.dumps(config)}, path)
    old = TrainedModel.load(path)
    assert old.config["gap_primitives"] == 2 and "new_primitives" not in old.config

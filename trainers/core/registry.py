"""The method registry: every training method and model kind, by name, resolved lazily.

A method is one module under ``trainers/methods/`` holding its config
dataclass, model, loss and fit function; this table is the only place that
names it. The CLI, checkpoint loading, the policy wrapper, the experiment
runner and the tests loop over `METHODS` and `MODEL_KINDS`.
Entries are ``"module:attribute"`` strings resolved on first use (as
Gymnasium's ``entry_point``), so the shared core never imports a method
module at import time and no import cycle can form.

Adding a method = one module + one [`MethodSpec`][trainers.core.registry.MethodSpec] line here (+ a model
kind if it saves a new network class).
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Callable

import pico_gym

__all__ = ["METHODS", "MODEL_KINDS", "MethodSpec", "get_method", "model_class", "resolve"]


def resolve(entry_point: str) -> Any:
    """The object named by ``"package.module:attribute"``."""
    module, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One trainable method.

    ``config`` and ``fit`` are entry points of the method's config dataclass and
    ``fit(cfg, dataset) -> (TrainedModel, summary)``; per-env defaults come from
    the env's task spec ([`pico_gym.envs.task.TaskSpec.training_defaults`][pico_gym.envs.task.TaskSpec.training_defaults]); ``preset`` fixes config fields that define this variant (TACO's
    MLP vs RNN sub-policies). ``command`` is the ``pico-train`` subcommand that
    also trains it on its own (``pretrain``), if any.
    """

    name: str
    help: str
    config: str
    fit: str
    preset: tuple[tuple[str, Any], ...] = ()
    command: str | None = None

    @property
    def config_class(self) -> type:
        return resolve(self.config)

    @property
    def fit_function(self) -> Callable:
        return resolve(self.fit)

    def defaults_for(self, env_id: str) -> dict[str, Any]:
        """The env's defaults for this method (its task spec's ``training``), then the variant's preset (which wins)."""
        return {**pico_gym.task_spec(env_id).training_defaults(self.name), **dict(self.preset)}


#: every method `pico-train fit --method NAME` trains (CLI order)
METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        MethodSpec("pico", "PICO: recurrent metacontroller blending a primitive library, trained on action reconstruction only",
                   "trainers.methods.pico:PicoConfig", "trainers.methods.pico:fit_pico"),
        MethodSpec("taco-mlp", "TACO with MLP sub-policies (action likelihood + stop head), aligned to the task sketch",
                   "trainers.methods.taco:TacoConfig", "trainers.methods.taco:fit_taco",
                   preset=(("network", "mlp"),)),
        MethodSpec("taco-rnn", "TACO with sub-policies fed by a GRU over the trajectory",
                   "trainers.methods.taco:TacoConfig", "trainers.methods.taco:fit_taco",
                   preset=(("network", "rnn"),)),
        MethodSpec("ctc-mlp", "CTC for control: per-step MLP classifier on (state, action) aligned to the sketch, then BC per segment",
                   "trainers.methods.ctc:CTCConfig", "trainers.methods.ctc:fit_ctc",
                   preset=(("network", "mlp"),)),
        MethodSpec("ctc-rnn", "CTC for control with a bidirectional GRU classifier over the trajectory",
                   "trainers.methods.ctc:CTCConfig", "trainers.methods.ctc:fit_ctc",
                   preset=(("network", "rnn"),)),
        MethodSpec("bc", "plain recurrent behavior cloning (no primitives)",
                   "trainers.methods.bc:BCConfig", "trainers.methods.bc:fit_bc"),
        MethodSpec("library", "the primitive library: one MLP per primitive, BC on its ground-truth-labeled steps",
                   "trainers.methods.library:PretrainConfig", "trainers.methods.library:pretrain_library", command="pretrain"),
    )
}

#: checkpoint ``kind`` -> the network class that [`trainers.core.checkpoint.build_model`][trainers.core.checkpoint.build_model] rebuilds
MODEL_KINDS: dict[str, str] = {
    "pico": "trainers.methods.pico:PicoModel",
    "bc_gru": "trainers.methods.bc:GRUBCModel",
    "library": "trainers.core.nets:StackedMLP",
    "taco": "trainers.methods.taco:TacoModel",
    "ctc": "trainers.methods.ctc:CTCModel",
}


def get_method(name: str) -> MethodSpec:
    """The registered method ``name`` (the error lists the valid names)."""
    if name not in METHODS:
        raise KeyError(f"unknown method {name!r}; registered methods are {sorted(METHODS)}")
    return METHODS[name]


def model_class(kind: str) -> type:
    """The network class saved under checkpoint ``kind`` (the error lists the known kinds)."""
    if kind not in MODEL_KINDS:
        raise KeyError(f"unknown model kind {kind!r}; known kinds are {sorted(MODEL_KINDS)}")
    return resolve(MODEL_KINDS[kind])

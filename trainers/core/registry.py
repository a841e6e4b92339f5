"""The method registry: every training method, by name, resolved lazily.

A method is one module holding its config dataclass, network, loss and fit function, and one
[`MethodSpec`][trainers.core.registry.MethodSpec]. The built-in ones are listed here; any installed package adds its
own through the entry point group ``pico_gym.methods`` (each entry point names a ``MethodSpec``), as Gymnasium's
plugins add envs. The CLI, checkpoint loading, the policy wrapper, DAgger, the experiment runner and the tests loop
over [`METHODS`][trainers.core.registry.METHODS], built-ins and entry points alike. Entries are ``"module:attribute"``
strings resolved on first use (as Gymnasium's ``entry_point``), so the shared core never imports a method module at
import time and no import cycle can form.

A checkpoint records the name of the method that trained it; its network class is that method's ``model``.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import pico_gym
from trainers.core.model import PolicyModel, StepModel

__all__ = ["ENTRY_POINT_GROUP", "METHODS", "MethodSpec", "acting_methods", "get_method", "labeling_methods", "resolve"]

#: the entry point group through which an installed package registers its methods
ENTRY_POINT_GROUP = "pico_gym.methods"


def resolve(entry_point: str) -> Any:
    """The object named by ``"package.module:attribute"``."""
    module, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One trainable method.

    ``config``, ``fit`` and ``model`` are entry points of the method's config dataclass, of
    ``fit(cfg, dataset) -> (TrainedModel, summary)`` and of its network class (a
    [`StepModel`][trainers.core.model.StepModel], or [`PolicyModel`][trainers.core.model.PolicyModel] if it acts);
    per-env defaults come from the env's task spec
    ([`pico_gym.envs.task.TaskSpec.training_defaults`][pico_gym.envs.task.TaskSpec.training_defaults]); ``fixed``
    fixes config fields that define this variant (TACO's MLP vs RNN sub-policies). ``command`` is the ``pico-train``
    subcommand that also trains it on its own (``pretrain``), if any; ``title`` its name in figures and reports.
    ``compared``: the method has a row in the runner's method comparisons (Tables I and II), as the paper's
    baselines do; a registered method that sets it joins them.
    """

    name: str
    help: str
    config: str
    fit: str
    model: str
    fixed: tuple[tuple[str, Any], ...] = ()
    command: str | None = None
    title: str = ""
    compared: bool = False
    family: str = ""
    """the key of this method's defaults in an env's task spec ``training`` when its own name has none: the variants
    of one method share it (``taco-mlp``, ``taco-rnn``: ``taco``)"""

    @property
    def config_class(self) -> type:
        return resolve(self.config)

    @property
    def fit_function(self) -> Callable:
        return resolve(self.fit)

    @property
    def model_class(self) -> type:
        return resolve(self.model)

    @property
    def display_name(self) -> str:
        return self.title or self.name

    def defaults_for(self, env_id: str) -> dict[str, Any]:
        """The env's defaults for this method (its task spec's ``training``), then the fields the variant fixes (which win)."""
        names = (self.name, self.family) if self.family else (self.name,)
        return {**pico_gym.task_spec(env_id).training_defaults(*names), **dict(self.fixed)}


#: the methods this package ships (CLI order)
BUILT_IN: tuple[MethodSpec, ...] = (
    MethodSpec(
        "pico",
        "PICO: recurrent metacontroller blending a primitive library, trained on action reconstruction only",
        "trainers.methods.pico:PicoConfig",
        "trainers.methods.pico:fit_pico",
        "trainers.methods.pico:PicoModel",
        title="PICO",
    ),
    MethodSpec(
        "taco-mlp",
        "TACO with MLP sub-policies (action likelihood + stop head), aligned to the task sketch",
        "trainers.methods.taco:TacoConfig",
        "trainers.methods.taco:fit_taco",
        "trainers.methods.taco:TacoModel",
        fixed=(("network", "mlp"),),
        family="taco",
        title="TACO (MLP)",
        compared=True,
    ),
    MethodSpec(
        "taco-rnn",
        "TACO with sub-policies fed by a GRU over the trajectory",
        "trainers.methods.taco:TacoConfig",
        "trainers.methods.taco:fit_taco",
        "trainers.methods.taco:TacoModel",
        fixed=(("network", "rnn"),),
        family="taco",
        title="TACO (RNN)",
        compared=True,
    ),
    MethodSpec(
        "ctc-mlp",
        "CTC for control: per-step MLP classifier on (state, action) aligned to the sketch, then BC per segment",
        "trainers.methods.ctc:CTCConfig",
        "trainers.methods.ctc:fit_ctc",
        "trainers.methods.ctc:CTCModel",
        fixed=(("network", "mlp"),),
        family="ctc",
        title="CTC (MLP)",
        compared=True,
    ),
    MethodSpec(
        "ctc-rnn",
        "CTC for control with a bidirectional GRU classifier over the trajectory",
        "trainers.methods.ctc:CTCConfig",
        "trainers.methods.ctc:fit_ctc",
        "trainers.methods.ctc:CTCModel",
        fixed=(("network", "rnn"),),
        family="ctc",
        title="CTC (RNN)",
        compared=True,
    ),
    MethodSpec(
        "bc",
        "plain recurrent behavior cloning (no primitives)",
        "trainers.methods.bc:BCConfig",
        "trainers.methods.bc:fit_bc",
        "trainers.methods.bc:GRUBCModel",
        title="BC",
    ),
    MethodSpec(
        "ompn",
        "OMPN: ordered-memory policy network on the task sketch; boundaries where its memory expands",
        "trainers.methods.ompn:OmpnConfig",
        "trainers.methods.ompn:fit_ompn",
        "trainers.methods.ompn:OmpnModel",
        title="OMPN",
        compared=False,
    ),
    MethodSpec(
        "compile",
        "CompILE: VAE cutting each demo into segments (concrete boundaries), one discrete latent code per segment",
        "trainers.methods.compile:CompileConfig",
        "trainers.methods.compile:fit_compile",
        "trainers.methods.compile:CompileModel",
        title="CompILE",
        compared=False,
    ),
    MethodSpec(
        "library",
        "the primitive library: one MLP per primitive, BC on its ground-truth-labeled steps",
        "trainers.methods.library:PretrainConfig",
        "trainers.methods.library:pretrain_library",
        "trainers.core.nets:StackedMLP",
        command="pretrain",
        title="primitive library",
    ),
)


def _entry_point_methods() -> list[MethodSpec]:
    """The ``MethodSpec`` of every installed entry point of `ENTRY_POINT_GROUP` (each one checked)."""
    found = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        spec = ep.load()
        if not isinstance(spec, MethodSpec):
            raise TypeError(
                f"entry point {ep.name!r} = {ep.value!r} of group {ENTRY_POINT_GROUP!r} is a {type(spec).__name__}, not a MethodSpec"
            )
        if spec.name != ep.name:
            raise ValueError(
                f"entry point {ep.name!r} = {ep.value!r} of group {ENTRY_POINT_GROUP!r} names the method {spec.name!r}: give both one name"
            )
        found.append(spec)
    return found


class _Methods(Mapping):
    """The built-in methods, then those of the installed entry points (read once, at first use)."""

    def __init__(self) -> None:
        self._table: dict[str, MethodSpec] | None = None

    def _methods(self) -> dict[str, MethodSpec]:
        if self._table is None:
            table = {m.name: m for m in BUILT_IN}
            for m in _entry_point_methods():
                if m.name in table:
                    raise ValueError(
                        f"method {m.name!r} of entry point group {ENTRY_POINT_GROUP!r} is registered twice (or is a built-in's name)"
                    )
                table[m.name] = m
            self._table = table
        return self._table

    def reload(self) -> None:
        """Read the entry points again (after installing a method package in this process)."""
        self._table = None

    def __getitem__(self, name: str) -> MethodSpec:
        return self._methods()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._methods())

    def __len__(self) -> int:
        return len(self._methods())


METHODS: _Methods = _Methods()
"""Every registered method by name, in CLI order: the built-ins, then the entry points' (a read-only mapping)."""


def acting_methods() -> list[str]:
    """The registered methods whose network acts (a [`PolicyModel`][trainers.core.model.PolicyModel]; imports their modules)."""
    return [name for name, spec in METHODS.items() if issubclass(spec.model_class, PolicyModel)]


def labeling_methods() -> list[str]:
    """The registered methods whose network labels every step with a primitive (imports their modules)."""
    return [
        name
        for name, spec in METHODS.items()
        if issubclass(spec.model_class, StepModel) and spec.model_class.labels_steps
    ]


def get_method(name: str) -> MethodSpec:
    """The registered method ``name`` (the error lists the valid names)."""
    if name not in METHODS:
        raise KeyError(f"unknown method {name!r}; registered methods are {sorted(METHODS)}")
    return METHODS[name]

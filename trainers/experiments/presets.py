"""Named settings behind every headline number of docs/results.md.

A preset is the pair of config overrides for the library pretraining
(``pico-train pretrain --preset NAME``) and for the fit (``pico-train fit
--preset NAME``), on top of the method's per-env defaults; options given on the
command line still win. The experiment runner (``pico-train experiment``) uses
exactly these, so a reader never has to copy flags from a table::

    pico-train pretrain data/dial.npz --preset dial-causal --name dial_lib
    pico-train fit data/dial.npz --preset dial-causal --library runs/dial_lib --name dial_pico
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["PRESETS", "Preset", "get_preset"]


@dataclasses.dataclass(frozen=True)
class Preset:
    """``pretrain``: :class:`~trainers.methods.library.PretrainConfig` fields; ``fit``: the method's config fields."""

    name: str
    env: str
    """the env it was tuned on ('husky' or 'dial')"""
    help: str
    pretrain: dict[str, Any] = dataclasses.field(default_factory=dict)
    fit: dict[str, Any] = dataclasses.field(default_factory=dict)
    method: str = "pico"
    """the registered method whose config ``fit`` overrides"""


_DIAL_META = {"hidden": 64, "encoder": (64,), "lr": 0.003}

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset("husky-frozen", "husky", "Table I: frozen pretrained library, Gaussian-mixture NLL loss, 20 epochs",
               fit={"loss": "nll", "epochs": 20}),
        Preset("husky-gap", "husky", "Figure 4: one primitive replaced by a gap primitive (set `missing`), NLL loss, 20 epochs, then a 40-epoch refit of the gap primitive on the steps it won",
               fit={"loss": "nll", "epochs": 20, "refit_epochs": 40}),
        Preset("husky-gap-long", "husky", "Figure 4, missing lift: as husky-gap with 40 epochs (lift is found late: at 20 epochs 2 of 5 seeds stay at 83%)",
               fit={"loss": "nll", "epochs": 40, "refit_epochs": 40}),
        Preset("husky-closed-loop", "husky", "closed loop: the metacontroller and library read the `control` feature set (no traces of the expert's previous commands), 40 epochs",
               pretrain={"features": "control"}, fit={"features": "control", "epochs": 40}),
        Preset("husky-closed-loop-grip", "husky", "closed loop with the grasp timer in view: as husky-closed-loop on the `control-grip` feature set "
               "(the metacontroller also sees the filtered gripper command, which tells how long the gripper has been closing)",
               pretrain={"features": "control-grip"}, fit={"features": "control-grip", "epochs": 40}),
        Preset("dial-causal", "dial", "Table II, causal PICO: slot-input library (primitive k reads the joint angles + key k), slot metacontroller with motion evidence and its change, 30 epochs",
               pretrain={"primitive_inputs": "slot"}, fit={**_DIAL_META, "epochs": 30, "motion_evidence": True, "evidence_change": True}),
        Preset("dial-bidirectional", "dial", "Table II, offline segmentation: bidirectional slot metacontroller (sees the whole demo), 10 epochs",
               fit={**_DIAL_META, "epochs": 10, "bidirectional": True}),
        Preset("dial-gap", "dial", "discovery on the dial (digits missing): state-input library, flat bidirectional metacontroller (sees the whole demo), NLL loss, "
               "8 demos a batch (4x the updates of the default 32: at 32 and 10 epochs it labels 51% of the steps, still rising), 15 epochs, then a 20-epoch refit of the gap primitives",
               fit={**_DIAL_META, "epochs": 15, "batch_size": 8, "bidirectional": True, "metacontroller": "flat", "loss": "nll", "refit_epochs": 20}),
        Preset("dial-closed-loop", "dial", "closed loop: slot-input library on the `control-slots` feature set (no joint velocities; primitive k reads the joint angles, the task and key k), "
               "flat metacontroller that reads the task and its progress only (meta_exclude joint_pos key_vectors: where the arm is must not pick the key), 15 epochs; the dial's policy mode is argmax",
               pretrain={"features": "control-slots", "primitive_inputs": "slot"},
               fit={"features": "control-slots", "metacontroller": "flat", "meta_exclude": ("joint_pos", "key_vectors"), "epochs": 15}),
    )
}


def get_preset(name: str) -> Preset:
    """The preset ``name`` (the error lists the valid names)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; presets are {sorted(PRESETS)}")
    return PRESETS[name]

"""A method from outside the package, for tests/test_third_method.py: a per-step classifier that also acts.

Each step's primitive is classified from its state alone (an MLP trained on the labeled steps with cross-entropy),
and each primitive has a linear action head; the action is the heads blended by the classifier's distribution. It is
written against pico_gym's public trainer API only, as a third party would write one, and registered through the
entry point group ``pico_gym.methods`` (``pg_perstep-0.1.dist-info/entry_points.txt`` beside this file).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pico_gym import datasets
from trainers.core.checkpoint import TrainedModel
from trainers.core.config import TrainConfig
from trainers.core.data import Normalizer, fit_state_normalizer, require_labels
from trainers.core.fit import fit_sequence_model
from trainers.core.loop import masked_mse, seeded_setup
from trainers.core.model import PolicyModel
from trainers.core.nets import mlp
from trainers.core.registry import MethodSpec


@dataclasses.dataclass
class PerStepConfig(TrainConfig):
    """A per-step primitive classifier with one linear action head per primitive."""

    hidden: tuple[int, ...] = (32,)
    """classifier hidden layer sizes"""
    exp_name: str = "perstep"
    """experiment name used in the run name"""


@dataclasses.dataclass
class PerStepOutput:
    action: torch.Tensor
    lam: torch.Tensor
    primitive_actions: torch.Tensor


class PerStepModel(nn.Module, PolicyModel):
    """``lam = softmax(MLP(s))``, ``a = sum_k lam_k W_k s``; no recurrent state (a one-wide zero stands for it)."""

    def __init__(self, state_size: int, action_size: int, primitive_names: list[str], hidden: list[int]):
        super().__init__()
        self.primitive_names = list(primitive_names)
        self.classifier = mlp(state_size, hidden, len(self.primitive_names))
        self.heads = nn.Linear(state_size, len(self.primitive_names) * action_size)
        self.action_size = int(action_size)

    def forward(self, states: torch.Tensor) -> PerStepOutput:
        logits = self.classifier(states)
        lam = logits.softmax(-1)
        prim = self.heads(states).unflatten(-1, (len(self.primitive_names), self.action_size))
        action = (lam.unsqueeze(-1) * prim).sum(-2)
        return PerStepOutput(action, lam, prim)

    def predict_batch(self, batch) -> PerStepOutput:
        return self(batch.states)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, 1)

    def act(self, x: torch.Tensor, state: torch.Tensor, mode: str, sketch=None):
        out = self(x)
        return out.action, state, out.lam


def _loss(model: PerStepModel, batch, state):
    logits = model.classifier(batch.states)
    m = batch.mask.bool()
    ce = F.cross_entropy(logits[m], batch.labels[m].clamp(min=0))
    return ce + masked_mse(model(batch.states).action, batch.actions, batch.mask), state


def fit_perstep(cfg: PerStepConfig, dataset: datasets.DemoDataset | None = None) -> tuple[TrainedModel, dict[str, Any]]:
    dataset = dataset if dataset is not None else datasets.load_any(cfg.data, cfg.minari_root)
    require_labels(dataset, "the per-step classifier", "it is trained on the labeled steps")
    splits, features, train_all = seeded_setup(cfg, dataset)
    kwargs = {
        "state_size": features.size,
        "action_size": int(dataset.episodes[0].actions.shape[1]),
        "primitive_names": list(dataset.primitive_names),
        "hidden": list(cfg.hidden),
    }
    trained = TrainedModel.for_dataset(
        "perstep",
        PerStepModel(**kwargs),
        kwargs,
        cfg,
        dataset,
        splits["train"],
        dataset.primitive_names,
        features,
        fit_state_normalizer(features, train_all),
        Normalizer.fit([e.actions for e in train_all]),
    )
    return fit_sequence_model(cfg, dataset, trained, splits, _loss, desc=f"perstep s{cfg.seed}")


SPEC = MethodSpec(
    "perstep",
    "a per-step primitive classifier with linear action heads (a test-only plugin)",
    "pg_perstep:PerStepConfig",
    "pg_perstep:fit_perstep",
    "pg_perstep:PerStepModel",
    title="per-step classifier",
    compared=True,
)

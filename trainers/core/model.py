"""What a trained network can do, declared in one place: the two protocols every method's network follows.

Each method's network subclasses one of them (beside ``torch.nn.Module``) and overrides the declarations that
differ from the defaults below; the shared code (evaluation, segmentation, the Gym policy, closed loop, DART,
DAgger, the runner) reads the declarations and never probes a model for an attribute.

| declaration | default | meaning |
|---|---|---|
| `labels_steps` | True | ``predict_batch``'s output has ``lam (B, T, K)`` and ``primitive_actions (B, T, K, A)`` |
| `lam_reads_actions` | True | lambda reads the recorded actions (TACO, CTC): a decoded segmentation keeps its boundaries; False (PICO): they are placed by the actions ([`refine`][trainers.core.segmentation.refine]) |
| `decodes_labels` | True | its labels are decoded with a switch cost (each primitive's own action tells the segments apart); False (OMPN): its labels are its own segmentation, used as they are |
| `reports_log_likelihood` | False | the output has ``log_likelihood (B,)``, minus the training loss of each demo (TACO, CTC) |
| `needs_sketch` | False | the model reads the task sketch (training batches; the policy reads it from the env: ``pico_gym.task_sketch``) |
| `causal` | True | the output at step t reads steps up to t only (an attribute: PICO's bidirectional metacontroller is not) |
| `policy_modes` | () | [`PolicyModel`][trainers.core.model.PolicyModel] only: the closed-loop modes, the first the default |

A network that acts ([`PolicyModel`][trainers.core.model.PolicyModel]) adds ``initial_state`` and ``act``;
[`acts`][trainers.core.model.acts] says whether a loaded model can run as a policy.
"""  # noqa: E501 (a table row is one line)

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the declarations load no torch: the registry (and so the light CLI commands) read them
    import numpy as np
    import torch

__all__ = ["PolicyModel", "StepModel", "acts"]


class StepModel(abc.ABC):
    """A network over demonstration sequences: ``predict_batch(batch)`` on a padded [`Batch`][trainers.core.data.Batch].

    Its output has ``action (B, T, A)`` in normalized units and, as declared, ``lam``, ``primitive_actions`` and
    ``log_likelihood``. ``primitive_names`` names the ``K`` primitives ``lam`` ranges over (none for BC).
    """

    labels_steps: bool = True
    """``predict_batch`` gives a distribution over the model's primitives at every step"""
    lam_reads_actions: bool = True
    """lambda reads the recorded actions (so decoded boundaries are not moved by them)"""
    decodes_labels: bool = True
    """its labels are decoded with a switch cost chosen on the validation demos (False: they are its own segmentation)"""
    reports_log_likelihood: bool = False
    """``predict_batch`` gives each demo's log-likelihood (the negative training loss)"""
    needs_sketch: bool = False
    """the model reads the task sketch"""
    causal: bool = True
    """the output at step t depends on steps up to t only"""
    primitive_names: list[str]

    @abc.abstractmethod
    def predict_batch(self, batch) -> Any:
        """The outputs on a padded batch (evaluation; training calls the method's own loss)."""

    def step_cache(self, states: Sequence[np.ndarray]) -> dict[str, list[np.ndarray]]:
        """Per-episode arrays that depend on the states alone and never change in training (computed once per split and
        handed back in [`Batch.cached`][trainers.core.data.Batch.cached]); none by default."""
        return {}


class PolicyModel(StepModel):
    """A network that also acts, one control step at a time (a Gym policy through [`TrainedPolicy`][trainers.core.policy.TrainedPolicy])."""

    policy_modes: tuple[str, ...] = ("blend",)
    """the closed-loop modes, the first the default"""

    def default_policy_mode(self, env_id: str) -> str:
        """The mode used for ``env_id`` when none is asked for (default: the first of `policy_modes`)."""
        return self.policy_modes[0]

    @abc.abstractmethod
    def initial_state(self, batch: int) -> torch.Tensor:
        """The zero recurrent state of ``batch`` envs ``(..., batch, S)``."""

    @abc.abstractmethod
    def act(self, x: torch.Tensor, state: torch.Tensor, mode: str, sketch: torch.Tensor | None = None):
        """One control step on normalized states ``x (n, F)``: ``(action (n, A), new state, lambda (n, K) or None)``."""


def acts(model: Any) -> bool:
    """Whether ``model`` can run as a policy: it acts, and causally (PICO with a bidirectional metacontroller does not)."""
    return isinstance(model, PolicyModel) and bool(model.causal)

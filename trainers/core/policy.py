"""A trained causal model as a Gym policy (stable-baselines3 ``predict`` interface).

[`TrainedPolicy`][trainers.core.policy.TrainedPolicy] wraps a PICO (or recurrent BC, or TACO) checkpoint the way
robomimic's ``RolloutPolicy`` does: it extracts the model's state features
from raw (batched) Dict observations, normalizes them, steps the recurrent
metacontroller one control step, de-normalizes the action and clips it to the
action space. The recurrent state travels in ``state`` (numpy, batch axis
second to last) and is zeroed for every env whose ``episode_start`` is True,
as ``stable_baselines3.common.evaluation.evaluate_policy`` expects.
Closed-loop evaluation is [`trainers.core.closed_loop`][trainers.core.closed_loop], videos [`trainers.core.video`][trainers.core.video].
"""

from __future__ import annotations

import os

import numpy as np
import torch

import pico_gym  # registers the envs
from trainers.core.checkpoint import TrainedModel
from trainers.core.model import PolicyModel, acts
from trainers.core.registry import acting_methods, get_method

__all__ = ["PicoPolicy", "TrainedPolicy"]


class TrainedPolicy:
    """``predict(observation, state, episode_start, deterministic) -> (action, state)`` for a trained model.

    Works for every model kind that acts (PICO, recurrent BC, TACO): the model
    declares ``policy_modes`` (the first is its default), optionally
    ``default_policy_mode(env_id)``, ``needs_sketch`` (TACO follows the task
    sketch the env reads from the observation: ``pico_gym.task_sketch``), and
    ``act(x, state, mode, sketch) -> (action, state, lambda or None)`` on
    normalized single steps.

    Args:
        trained: a [`TrainedModel`][trainers.core.checkpoint.TrainedModel] or a checkpoint path / run folder.
        mode: one of the model's ``policy_modes``; for PICO ``"blend"`` (the paper's
            ``sum_k lambda_k pi_k(s)``) or ``"argmax"`` (execute only the most likely primitive's action);
            default: the model's default for the env (PICO on the dial: argmax).
        action_low: lower clip bound of the action (default -1, the pico_gym action space).
        action_high: upper clip bound of the action (default 1).
        device: where the model runs (``cpu``, default: one step of a few envs is far too small for a GPU to pay;
            ``auto``, ``cuda`` or ``cuda:N`` as for training). Observations, state and actions stay numpy on the CPU.
    """

    def __init__(
        self,
        trained: TrainedModel | str | os.PathLike,
        mode: str | None = None,
        action_low: float | np.ndarray = -1.0,
        action_high: float | np.ndarray = 1.0,
        device: str = "cpu",
    ):
        from trainers.core.devices import resolve_device

        self.device = resolve_device(device)
        self.trained = trained if isinstance(trained, TrainedModel) else TrainedModel.load(trained)
        model = self.trained.model
        if not acts(model):
            raise ValueError(not_a_policy(self.trained))
        modes = tuple(model.policy_modes)
        if mode is None:
            mode = model.default_policy_mode(self.trained.env_id)
        if mode not in modes:
            raise ValueError(
                f"mode {mode!r} is not one of this {self.trained.method!r} model's policy modes {list(modes)}"
            )
        self.model, self.mode = model.to(self.device).eval(), mode
        self.low, self.high = action_low, action_high
        self.last_lambda: np.ndarray | None = None  # (n_envs, K) primitive distribution of the last call
        vector = lambda v: torch.as_tensor(v, dtype=torch.float32, device=self.device)  # noqa: E731
        self._s_mean, self._s_std = vector(self.trained.state_norm.mean), vector(self.trained.state_norm.std)
        self._a_mean, self._a_std = vector(self.trained.action_norm.mean), vector(self.trained.action_norm.std)

    @property
    def primitive_names(self) -> list[str]:
        return list(self.trained.primitive_names)

    def initial_state(self, n_envs: int) -> np.ndarray:
        """Zero recurrent state for ``n_envs`` envs."""
        return self.model.initial_state(n_envs).cpu().numpy()

    @torch.inference_mode()
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One control step for a batch of envs (or one unbatched observation).

        The model is deterministic; ``deterministic`` is accepted for API compatibility.
        """
        obs0 = np.asarray(observation["observation"])
        single = obs0.ndim == 1
        batched = {k: np.atleast_2d(np.asarray(v)) for k, v in observation.items()}
        feats = self.trained.features.extract(batched)
        n = feats.shape[0]
        x = (torch.from_numpy(feats).to(self.device) - self._s_mean) / self._s_std
        if self.trained.state_norm.clip is not None:
            x = x.clamp(-self.trained.state_norm.clip, self.trained.state_norm.clip)
        h = (
            self.model.initial_state(n)
            if state is None
            else torch.as_tensor(np.array(state, dtype=np.float32, copy=True), device=self.device)
        )
        if h.shape[-2] != n:
            raise ValueError(f"recurrent state is for {h.shape[-2]} envs, observation has {n}")
        if episode_start is not None:
            start = torch.as_tensor(np.asarray(episode_start, dtype=bool).reshape(-1), device=self.device)
            h[..., start, :] = 0.0
        sketch = None
        if self.model.needs_sketch:
            sketch = torch.from_numpy(pico_gym.task_sketch(self.trained.env_id, batched)).to(self.device)
        a, new_state, lam = self.model.act(x, h, self.mode, sketch)
        if lam is not None:
            self.last_lambda = lam.cpu().numpy()
        action = np.clip((a * self._a_std + self._a_mean).cpu().numpy(), self.low, self.high).astype(np.float32)
        return (action[0] if single else action), new_state.cpu().numpy()


def not_a_policy(trained: TrainedModel) -> str:
    """Why ``trained`` cannot run as a policy (for an error message)."""
    if isinstance(trained.model, PolicyModel):
        return f"this {trained.method!r} model is not a policy: it sees the future (a bidirectional metacontroller)"
    return (
        f"a {get_method(trained.method).display_name} ({trained.method}) checkpoint is not a policy: its network does not act; "
        f"a policy is a causal model of a method that acts, from `pico-train fit` ({', '.join(acting_methods())})"
    )


#: the name this adapter had when PICO was the only model it wrapped
PicoPolicy = TrainedPolicy

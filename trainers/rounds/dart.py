"""Iterative DART (Laskey et al., 2017): noise matched to the learner's own errors.

``Sigma = mean over held-out demo steps of (pi*(s) - pi_learner(s)) (pi*(s) - pi_learner(s))^T``,
in the env's normalized action units (those of ``DartNoise``). The learner is
run causally over each whole held-out demo, as it would act. Pass the result
as ``DartNoise(covariance=...)`` to ``pico_gym.datasets.collect``
(``pico-train dart CHECKPOINT --episodes N --out new.npz``), retrain, repeat.
"""

from __future__ import annotations

import numpy as np

from pico_gym.datasets import DemoDataset
from trainers.core.checkpoint import TrainedModel
from trainers.core.data import make_splits
from trainers.core.evaluation import predict_episodes
from trainers.core.model import acts
from trainers.core.policy import not_a_policy

__all__ = ["estimate_covariance"]


def estimate_covariance(
    trained: TrainedModel, dataset: DemoDataset, split: str = "test", isotropic: bool = False
) -> np.ndarray:
    """The ``A x A`` DART covariance of ``trained``'s action errors on ``dataset``'s ``split`` demos.

    ``trained`` must be a policy (a model that acts: not a primitive library) of ``dataset``'s env.
    """
    if not acts(trained.model):
        raise ValueError(f"DART needs a policy's errors; {not_a_policy(trained)}")
    if dataset.env_id != trained.env_id:
        raise ValueError(f"the dataset is a {dataset.env_id} dataset, the policy a {trained.env_id} one")
    splits = make_splits(dataset, trained.config.get("split_seed"))
    if split not in splits or len(splits[split]) == 0:
        raise KeyError(f"dataset has no (non-empty) split {split!r}; splits are {sorted(splits)}")
    episodes = [dataset.episodes[i] for i in splits[split]]
    preds = predict_episodes(trained, episodes)
    err = np.concatenate([e.actions.astype(np.float64) - p["action"] for e, p in zip(episodes, preds)])
    cov = err.T @ err / len(err)
    cov = 0.5 * (cov + cov.T)
    if isotropic:
        cov = np.eye(cov.shape[0]) * np.trace(cov) / cov.shape[0]
    return cov

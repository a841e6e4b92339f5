"""Export a pico_gym dataset to Minari, Farama's offline-dataset standard.

Needs the optional extra ``pip install "pico_gym[minari]"`` (minari + h5py;
jax is *not* needed: we hand Minari complete episode buffers instead of
stepping its ``DataCollector``). The written dataset opens with
``minari.load_dataset(dataset_id)``; primitive labels, the executed (noisy)
actions and the DART noise level are kept in each episode's ``infos``, and the
recorded ``actions`` are the clean expert actions, as in the ``.npz`` file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pico_gym.datasets.format import OBS_KEYS, DemoDataset

__all__ = ["export_minari"]


def _require_minari():
    try:
        import minari  # noqa: F401
        from minari.data_collector.episode_buffer import EpisodeBuffer
        from minari.utils import create_dataset_from_buffers
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError('Minari export needs the optional extra: pip install "pico_gym[minari]"') from exc
    return EpisodeBuffer, create_dataset_from_buffers


def export_minari(dataset: DemoDataset, dataset_id: str, root: str | os.PathLike | None = None):
    """Write ``dataset`` as the Minari dataset ``dataset_id`` (e.g. ``"pico_gym/dial/expert-v0"``).

    Args:
        dataset: a loaded or freshly collected :class:`DemoDataset`.
        dataset_id: Minari id, ``(namespace/)(env_name/)name-vN``.
        root: Minari's datasets folder (default: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).

    Returns:
        the ``minari.MinariDataset``.
    """
    EpisodeBuffer, create_dataset_from_buffers = _require_minari()
    import warnings

    import gymnasium as gym

    import pico_gym  # noqa: F401

    buffers = []
    for i, ep in enumerate(dataset.episodes):
        obs = {k: np.concatenate([ep.observations[k], ep.final_observation[k][None]]) for k in OBS_KEYS}
        T = ep.length
        terminations = np.zeros(T, dtype=bool)
        terminations[-1] = ep.success
        truncations = np.zeros(T, dtype=bool)
        truncations[-1] = not ep.success
        # Minari infos hold one entry per observation (T + 1); the reset entry repeats step 0
        infos = {
            "primitive": np.concatenate([ep.primitives[:1], ep.primitives]),
            "executed_action": np.concatenate([ep.executed_actions[:1], ep.executed_actions]),
            "noise_level": np.full(T + 1, ep.noise_level),
        }
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=ep.seed,
                observations=obs,
                actions=ep.actions,
                rewards=ep.rewards.astype(np.float64),
                terminations=terminations,
                truncations=truncations,
                infos=infos,
            )
        )
    old = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        Path(root).mkdir(parents=True, exist_ok=True)
        os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        env = gym.make(dataset.env_id, **dataset.metadata.get("env_kwargs", {}))
        names = ", ".join(dataset.primitive_names)
        with warnings.catch_warnings():
            # Minari advises setting a code permalink / contact email / separate eval env: none applies
            warnings.filterwarnings("ignore", message=r"`(code_permalink|author_email|eval_env)` is set to None")
            return create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=env,
                algorithm_name="pico_gym scripted expert + DART noise",
                author="pico_gym",
                description=(
                    f"Scripted-expert demonstrations of {dataset.env_id} collected by pico_gym "
                    f"{dataset.metadata.get('pico_gym_version')}. Actions are the clean expert actions; "
                    f"infos['executed_action'] the noisy executed ones; infos['primitive'] the primitive label ({names})."
                ),
                data_format="hdf5",
            )
    finally:
        if root is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old

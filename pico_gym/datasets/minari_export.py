"""Export a pico_gym dataset to Minari, Farama's offline-dataset standard.

Needs the optional extra ``pip install "pico_gym[minari]"`` (minari + h5py;
jax is *not* needed: we hand Minari complete episode buffers instead of
stepping its ``DataCollector``). The written dataset opens with
``minari.load_dataset(dataset_id)``; primitive labels, the executed (noisy)
actions and the DART noise level are kept in each episode's ``infos``, and the
recorded ``actions`` are the clean expert actions, as in the ``.npz`` file.
The dataset's own metadata (env, primitive names, observation layout,
collection settings), its splits and each episode's success and seed are kept
as one JSON string under the Minari metadata key ``pico_gym``
([`MINARI_METADATA_KEY`][pico_gym.datasets.minari_export.MINARI_METADATA_KEY]), so
[`pico_gym.datasets.minari_import.load_minari`][pico_gym.datasets.minari_import.load_minari]
gives back what the ``.npz`` file holds. A dataset of an env id Gymnasium does
not know (the synthetic test data) is written with its spaces instead of its env.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from pico_gym.datasets.format import OBS_KEYS, DemoDataset
from pico_gym.files import OutputError, check_writable_folder

__all__ = [
    "MINARI_METADATA_FORMAT",
    "MINARI_METADATA_KEY",
    "check_minari_output",
    "export_minari",
    "minari_dataset_path",
    "require_minari",
]

#: the Minari metadata key holding the pico_gym metadata, splits and episode facts (a JSON string)
MINARI_METADATA_KEY = "pico_gym"
#: the ``format`` inside it
MINARI_METADATA_FORMAT = "pico_gym.minari"


def require_minari(what: str = "Minari export"):
    """Import Minari (the optional extra) or raise an ImportError saying how to install it; returns
    ``(EpisodeBuffer, create_dataset_from_buffers)``."""
    try:
        import minari  # noqa: F401
        from minari.data_collector.episode_buffer import EpisodeBuffer
        from minari.utils import create_dataset_from_buffers
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(f'{what} needs the optional extra: pip install "pico_gym[minari]" (minari and h5py)') from exc
    return EpisodeBuffer, create_dataset_from_buffers


def _spaces(dataset: DemoDataset):
    """Observation and action spaces read off the data, for an env id Gymnasium cannot make."""
    from gymnasium import spaces

    ep = dataset.episodes[0]
    obs = spaces.Dict(
        {k: spaces.Box(-np.inf, np.inf, shape=(ep.observations[k].shape[1],), dtype=np.float64) for k in OBS_KEYS}
    )
    return obs, spaces.Box(-1.0, 1.0, shape=(ep.actions.shape[1],), dtype=np.float32)


def _pico_metadata(dataset: DemoDataset) -> str:
    """What the Minari fields do not hold: the metadata, the splits, each episode's success and seed (JSON)."""
    return json.dumps(
        {
            "format": MINARI_METADATA_FORMAT,
            "version": 1,
            "metadata": dataset.metadata,
            "splits": {k: [int(i) for i in v] for k, v in sorted(dataset.splits.items())},
            "success": [bool(e.success) for e in dataset.episodes],
            "seed": [int(e.seed) for e in dataset.episodes],
        },
        sort_keys=True,
    )


def minari_dataset_path(dataset_id: str, root: str | os.PathLike | None = None) -> Path:
    """The folder Minari keeps ``dataset_id`` in: ``root`` or ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``, then the id."""
    base = root if root is not None else os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets"
    return Path(base) / dataset_id


def check_minari_output(dataset_id: str, root: str | os.PathLike | None = None, overwrite: bool = False) -> Path:
    """Check before the work that ``dataset_id`` can be written: the extra is installed, the id is well formed,
    no such dataset exists (unless ``overwrite``) and its folder is writable; returns the dataset's folder."""
    require_minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # 'nope' (no -vN) is a TypeError inside Minari
        raise OutputError(
            f"--out {dataset_id!r} is not a Minari dataset id: with --format minari give one like 'pico_gym/dial/expert-v0' "
            "((namespace/)name-vN); for a .npz file use --format npz"
        ) from None
    folder = minari_dataset_path(dataset_id, root)
    if folder.exists() and not overwrite:
        raise OutputError(
            f"Minari dataset {dataset_id!r} exists ({str(folder)!r}); pass --overwrite to replace it, or pick another id"
        )
    check_writable_folder(folder.parent, f"Minari dataset {dataset_id!r}", "--minari-root")
    return folder


@contextlib.contextmanager
def _datasets_root(root: str | os.PathLike | None):
    """Point Minari at ``root`` (made absolute: Minari joins a relative root onto the dataset's own folder when it sizes
    it) for the block, and restore ``MINARI_DATASETS_PATH`` after it, also after an error; ``None``: leave it as it is."""
    if root is None:
        yield None
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    root = Path(root).absolute()
    root.mkdir(parents=True, exist_ok=True)
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield root
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


@contextlib.contextmanager
def _replacing(folder: Path, dataset_id: str, overwrite: bool):
    """The block writes the dataset ``folder``: an existing one (only with ``overwrite``) is set aside, not deleted, and
    comes back if the block fails; a partly written one is removed."""
    if folder.exists() and not overwrite:
        raise FileExistsError(
            f"Minari dataset {dataset_id!r} exists ({str(folder)!r}); pass overwrite=True to replace it"
        )
    backup = None
    if folder.exists():
        backup = folder.with_name(f".{folder.name}.{os.getpid()}.replaced")
        os.replace(folder, backup)
    written = False
    try:
        yield
        written = True
    finally:
        if not written and folder.exists():  # a partly written dataset is garbage
            shutil.rmtree(folder, ignore_errors=True)
        if backup is not None:
            if written:
                shutil.rmtree(backup, ignore_errors=True)
            else:
                os.replace(backup, folder)


def _episode_buffer(EpisodeBuffer, i: int, ep, labeled: bool):
    """One demo as a Minari ``EpisodeBuffer``: T + 1 observations, the clean actions, termination at a success (else
    truncation), and per-observation infos (the executed action, the noise level, the primitive label if any)."""
    obs = {k: np.concatenate([ep.observations[k], ep.final_observation[k][None]]) for k in OBS_KEYS}
    T = ep.length
    terminations = np.zeros(T, dtype=bool)
    terminations[-1] = ep.success
    truncations = np.zeros(T, dtype=bool)
    truncations[-1] = not ep.success
    # Minari infos hold one entry per observation (T + 1); the reset entry repeats step 0
    infos = {
        "executed_action": np.concatenate([ep.executed_actions[:1], ep.executed_actions]),
        "noise_level": np.full(T + 1, ep.noise_level),
    }
    if labeled:  # an unlabeled dataset has no labels to write
        infos["primitive"] = np.concatenate([ep.primitives[:1], ep.primitives])
    return EpisodeBuffer(
        id=i,
        seed=ep.seed,
        observations=obs,
        actions=ep.actions,
        rewards=ep.rewards.astype(np.float64),
        terminations=terminations,
        truncations=truncations,
        infos=infos,
    )


def export_minari(
    dataset: DemoDataset, dataset_id: str, root: str | os.PathLike | None = None, overwrite: bool = False
):
    """Write ``dataset`` as the Minari dataset ``dataset_id`` (e.g. ``"pico_gym/dial/expert-v0"``).

    Args:
        dataset: a loaded or freshly collected [`DemoDataset`][pico_gym.datasets.format.DemoDataset].
        dataset_id: Minari id, ``(namespace/)(env_name/)name-vN``.
        root: Minari's datasets folder (default: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        overwrite: replace an existing dataset of that id (it is kept until the new one is written).

    Returns:
        the ``minari.MinariDataset``.
    """
    EpisodeBuffer, create_dataset_from_buffers = require_minari()
    import warnings

    import gymnasium as gym

    import pico_gym  # noqa: F401

    buffers = [_episode_buffer(EpisodeBuffer, i, ep, dataset.labeled) for i, ep in enumerate(dataset.episodes)]
    with _datasets_root(root) as root, _replacing(minari_dataset_path(dataset_id, root), dataset_id, overwrite):
        if dataset.env_id in gym.registry:
            where = {"env": gym.make(dataset.env_id, **dataset.metadata.get("env_kwargs", {}))}
        else:  # not an env Gymnasium can make (the synthetic data): the spaces say what the data is
            obs_space, action_space = _spaces(dataset)
            where = {"observation_space": obs_space, "action_space": action_space}
        names = ", ".join(dataset.primitive_names)
        with warnings.catch_warnings():
            # Minari advises setting a code permalink / contact email / separate eval env: none applies
            warnings.filterwarnings("ignore", message=r"`(code_permalink|author_email|eval_env)` is set to None")
            warnings.filterwarnings(
                "ignore", message=r"env_spec is None"
            )  # an env Gymnasium cannot make: the spaces are given
            result = create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                **where,
                algorithm_name="pico_gym scripted expert + DART noise",
                author="pico_gym",
                description=(
                    f"Scripted-expert demonstrations of {dataset.env_id} collected by pico_gym "
                    f"{dataset.metadata.get('pico_gym_version')}. Actions are the clean expert actions; "
                    f"infos['executed_action'] the noisy executed ones; infos['primitive'] the primitive label ({names})."
                ),
                data_format="hdf5",
            )
            result.storage.update_metadata({MINARI_METADATA_KEY: _pico_metadata(dataset)})
    return result

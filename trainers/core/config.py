"""The settings every trainer shares: [`TrainConfig`][trainers.core.config.TrainConfig], which each method's config extends.

Each field is followed by its one-line ``--help`` ([`trainers.core.options`][trainers.core.options] turns the fields into
command-line options and JSON keys); a field's range is declared on it
([`option`][trainers.core.options.option]), and ``__post_init__`` refuses a bad value with a
[`ConfigError`][trainers.core.options.ConfigError] naming the option.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from trainers.core.devices import resolve_device
from trainers.core.options import ConfigError, check_config, option

__all__ = ["TrainConfig"]


@dataclasses.dataclass
class TrainConfig:
    """Settings shared by every trainer."""

    data: str = ""
    """dataset file (.npz) written by `pico-train collect`, or minari:<dataset id> for a Minari dataset"""
    minari_root: str | None = None
    """with a minari:<id> dataset: Minari's datasets folder (default $MINARI_DATASETS_PATH or ~/.minari/datasets)"""
    seed: int = option(0, minimum=0)
    """seed of weight init, minibatch order and the train/validation carve-out"""
    split_seed: int | None = option(None, minimum=0)
    """re-split the dataset's demos into train/test with this seed (default: the split stored in the dataset)"""
    features: str | None = None
    """named state feature set from the env's task spec (pico_gym.task_spec; default: the env's default set)"""
    epochs: int = option(100, minimum=1)
    """maximum number of epochs"""
    batch_size: int = option(16, minimum=1)
    """episodes per minibatch (steps per minibatch for per-step trainers)"""
    lr: float = option(1e-3, above=0.0)
    """Adam learning rate"""
    weight_decay: float = option(0.0, minimum=0.0)
    """Adam weight decay"""
    grad_clip: float = option(1.0, minimum=0.0)
    """clip the global gradient norm to this value (0 = off)"""
    window: int | None = option(None, minimum=1)
    """truncated-BPTT window in steps, recurrent state carried between windows (default: full sequences)"""
    patience: int = option(15, minimum=1)
    """early stopping: stop after this many epochs without a better validation MSE"""
    val_fraction: float = option(0.1, minimum=0.0, below=1.0)
    """fraction of the training demos held out for validation / early stopping"""
    max_train_noise: float | None = option(None, minimum=0.0)
    """train and validate only on demos whose DART noise level is <= this (the test split is never filtered)"""
    run_dir: str = "runs"
    """parent folder of the run folders"""
    name: str | None = None
    """run name (default: <env>__<exp>__s<seed>__<time>)"""
    exp_name: str = "run"
    """experiment name used in the run name (each method's config names its own)"""
    resume: bool = False
    """continue the run folder `name` from its last.pt if it exists"""
    progress: bool = True
    """show a progress bar"""
    threads: int = option(1, minimum=1)
    """torch CPU threads"""
    device: str = "auto"
    """training device: auto (a CUDA GPU if torch sees one, else the CPU), cpu, cuda or cuda:N"""
    eval_batch_size: int = option(32, minimum=1)
    """episodes per batch when evaluating whole test episodes"""
    tensorboard: str | None = None
    """also write the training curves to this TensorBoard log folder, one sub-folder per run (extra tensorboard)"""

    #: ``--help`` groups (`option_groups`; a method's config puts its own first)
    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "data": ("data", "minari_root", "features", "split_seed", "val_fraction", "max_train_noise"),
        "optimization": ("epochs", "batch_size", "lr", "weight_decay", "grad_clip", "window", "patience"),
        "run": (
            "seed",
            "run_dir",
            "name",
            "exp_name",
            "resume",
            "progress",
            "threads",
            "device",
            "eval_batch_size",
            "tensorboard",
        ),
    }

    def __post_init__(self):
        """Refuse values that would train garbage or fail late (the message names the option and the valid range)."""
        check_config(self)  # the choices and the ranges declared on the fields
        if self.resume and not self.name:
            raise ConfigError("--resume needs the --name of the run folder to continue")
        resolve_device(self.device)  # an unknown name, or a GPU torch does not see, fails here, before any work

"""Where training and inference run: ``--device auto|cpu|cuda|cuda:N`` resolved to a torch device."""

from __future__ import annotations

import itertools

import torch
from torch import nn

from trainers.core.options import ConfigError

__all__ = ["DEVICES", "model_device", "resolve_device"]

#: what ``--device`` accepts (``cuda:N`` too); ``auto`` = the first CUDA GPU torch sees, else the CPU
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """The torch device of a ``--device`` value ([`DEVICES`][trainers.core.devices.DEVICES], or ``cuda:N``); a GPU torch
    does not see is a ConfigError.

    MPS is not offered: TACO's and CTC's alignment runs in float64, which MPS lacks.
    """
    if not isinstance(name, str) or not (name in DEVICES or (name.startswith("cuda:") and name[5:].isdigit())):
        raise ConfigError(f"--device must be one of {', '.join(DEVICES)} or cuda:N, got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(name[5:]) if ":" in name else 0
        if index >= count:
            raise ConfigError(
                f"--device {name}: torch sees {count} CUDA GPU(s) (torch {torch.__version__}, "
                f"CUDA build {torch.version.cuda or 'none'}); use --device cpu or auto"
            )
    return torch.device(name)


def model_device(model: nn.Module) -> torch.device:
    """The device of ``model``'s first parameter or buffer (the CPU for a model with neither)."""
    for t in itertools.chain(model.parameters(), model.buffers()):
        return t.device
    return torch.device("cpu")

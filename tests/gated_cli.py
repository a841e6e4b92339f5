"""``pico-train`` held at known points, for tests that must signal a process while it is busy.

    python tests/gated_cli.py GATE ARGS...   # = pico-train ARGS, held as below

Kinds of point, each counted from 1 in this process: ``epoch``, the save of each training epoch (after the epoch
is trained, before its line and checkpoints are written); ``attempt``, each collection attempt run in this process
(``collect --workers 1``). Before point k of a kind whose ``GATE/allow_<kind>`` holds a number below k, the process
writes k to ``GATE/held_<kind>`` and waits until the number is raised (a missing file holds nothing). A signal
reaches it in that wait as in any other moment of its work (a Ctrl-C raises KeyboardInterrupt there).
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

from trainers.core import loop

collect = importlib.import_module(
    "pico_gym.datasets.collect"
)  # the module (the package's name `collect` is its function)

GATE = Path(sys.argv[1])
_COUNT = {"epoch": 0, "attempt": 0}


def _hold(kind: str) -> None:
    _COUNT[kind] += 1
    k, allowed = _COUNT[kind], GATE / f"allow_{kind}"
    if allowed.exists() and int(allowed.read_text() or 0) < k:
        (GATE / f"held_{kind}").write_text(str(k))
        while int(allowed.read_text() or 0) < k:
            time.sleep(0.02)


def _gate(kind: str, real):
    def held(*args, **kwargs):
        _hold(kind)
        return real(*args, **kwargs)

    return held


loop._save_epoch = _gate("epoch", loop._save_epoch)
collect._attempt = _gate("attempt", collect._attempt)

if __name__ == "__main__":
    from trainers.cli import main

    sys.exit(main(sys.argv[2:]))

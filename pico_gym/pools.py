"""Process pools whose workers leave Ctrl-C to the process that started them.

A Ctrl-C in a terminal sends SIGINT to the whole foreground process group: the command and each of its pool
workers. A worker that takes it prints a traceback of its own (``KeyboardInterrupt`` in whatever it was doing,
importing numpy at start-up as often as not) while the command reports the interrupt once and ends the pool
itself. [`spawn_pool`][pico_gym.pools.spawn_pool] starts its workers with SIGINT blocked (the signal mask is inherited by a spawned
process, and by the pool's own threads, which start replacement workers); [`ignore_ctrl_c`][pico_gym.pools.ignore_ctrl_c], run first in
each worker's initializer, ignores it from then on. A Ctrl-C that reaches the starting process while the pool
starts is delivered to it once the pool stands.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.pool
import signal
from collections.abc import Callable
from multiprocessing import resource_tracker
from typing import Any

__all__ = ["ignore_ctrl_c", "spawn_pool"]

#: signal masks exist on POSIX systems only (not on Windows, where a Ctrl-C reaches workers as an event instead)
_MASKS = hasattr(signal, "pthread_sigmask")


def ignore_ctrl_c() -> None:
    """In a pool worker: ignore SIGINT from now on (it was blocked since the worker started; a pending one is dropped)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _MASKS:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def spawn_pool(
    workers: int, initializer: Callable[..., Any] = ignore_ctrl_c, initargs: tuple = ()
) -> multiprocessing.pool.Pool:
    """A ``spawn`` pool of ``workers`` processes that start with SIGINT blocked; ``initializer`` must call
    [`ignore_ctrl_c`][pico_gym.pools.ignore_ctrl_c] first (the default is that alone)."""
    if not _MASKS:
        return mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs)
    # multiprocessing's resource tracker unblocks SIGINT once it has started its own process: start it before the mask
    resource_tracker.ensure_running()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        return mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)

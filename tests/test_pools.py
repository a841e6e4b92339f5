"""pico_gym.pools: the workers of a spawned pool never take a Ctrl-C; the process that starts the pool always does."""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.pool
import os
import signal

import pytest

from pico_gym.pools import spawn_pool


def _sigint_of_worker(_) -> tuple[str, bool]:
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    return str(signal.getsignal(signal.SIGINT)), blocked


def test_the_workers_ignore_sigint_and_leave_it_unblocked():
    pool = spawn_pool(2)
    try:
        assert pool.map(_sigint_of_worker, range(4)) == [(str(signal.SIG_IGN), False)] * 4
    finally:
        pool.terminate()
        pool.join()
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())  # this process's mask is as it was


def test_a_ctrl_c_while_the_pool_starts_reaches_the_starting_process(monkeypatch):
    real = mp.context.SpawnContext.Pool
    made = []

    def ctrl_c_meanwhile(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the workers are being started
        made.append(real(self, *args, **kwargs))
        return made[-1]

    monkeypatch.setattr(mp.context.SpawnContext, "Pool", ctrl_c_meanwhile)
    # SIGINT at its default, as in a terminal: a suite started in the background by a non-interactive shell inherits
    # it ignored, and then no Ctrl-C would arrive
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            spawn_pool(2)  # the Ctrl-C was held while the workers started, and is raised once the pool stands
    finally:
        signal.signal(signal.SIGINT, previous)
        for pool in made:
            pool.terminate()
            pool.join()


def _no_terminate(self):
    raise AssertionError("Pool.terminate called although every task had come back")


def test_a_collection_ends_its_pool_without_terminate(monkeypatch):
    """``Pool.terminate`` can kill a worker while it sends an episode, leaving the result pipe's lock taken and the
    terminate hanging: a collection whose attempts have all come back closes its pool instead (the attempts still
    running when the last demo arrives are waited for)."""
    from pico_gym import datasets

    monkeypatch.setattr(mp.pool.Pool, "terminate", _no_terminate)
    ds = datasets.collect("pico_gym/JacoDial-v0", episodes=2, seed=0, workers=2, progress=False)
    assert len(ds) == 2
    assert (
        ds.episodes[0].actions.tobytes()
        == datasets.collect("pico_gym/JacoDial-v0", episodes=1, seed=0, workers=1, progress=False)
        .episodes[0]
        .actions.tobytes()
    )


def test_a_sweep_ends_its_pool_without_terminate(tmp_path):
    import procs

    (tmp_path / "gate").touch()  # the probe's jobs finish at once
    env = procs.subprocess_env(SWEEP_PROBE_NO_TERMINATE="1")
    p = procs.start(str(procs.SWEEP_PROBE), str(tmp_path), "2", "2", cwd=tmp_path, env=env)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0 and "Pool.terminate" not in err, err

"""A tiny experiment for the runner's fault tests: ``waits``, whose jobs wait for a gate file.

Each job ``w<n>`` writes ``started_<n>`` (holding its pid) into the probe folder, waits until ``gate`` (all jobs)
or ``gate_<n>`` (that job) exists there, and returns ``{"value": 10 n}``; the table lists the values. In-process
tests register it with `register` (under ``monkeypatch``); run as a script it is a real sweep on the command
line::

    python tests/sweep_probe.py FOLDER JOBS [N]   # = pico-train experiment waits --quick --out FOLDER/out --jobs JOBS

Spawned pool workers import this file again (as ``__mp_main__``), so the job kind is registered in them too. With
the environment variable ``SWEEP_PROBE_HOLD_IMPORT=FOLDER``, each worker writes ``importing_<pid>`` there while it
imports this file and waits for ``import_gate``: the pool is held while its workers start. With
``SWEEP_PROBE_NO_TERMINATE=1`` the sweep's ``Pool.terminate`` raises: a sweep whose jobs all came back must end its
pool without it.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from trainers.experiments import catalog
from trainers.experiments import store as jobs
from trainers.experiments.store import Job

#: the probe folder and the number of jobs (set by `register`)
SETTINGS = {"folder": None, "n": 2}


def _wait(p, inputs, store, name, progress):
    folder = Path(p["folder"])
    (folder / f"started_{p['n']}").write_text(str(os.getpid()))
    while not ((folder / "gate").exists() or (folder / f"gate_{p['n']}").exists()):
        time.sleep(0.05)
    return {"value": 10 * p["n"]}


def _jobs(ctx) -> dict[str, Job]:
    return {
        f"w{n}": Job.make("wait", f"w{n}", {"folder": str(SETTINGS["folder"]), "n": n}) for n in range(SETTINGS["n"])
    }


def _report(ctx, results, folder):
    rows = [{"run": k, "value": "-" if r is None else r["value"]} for k, r in sorted(results.items())]
    return [catalog.Table("waits", ["run", "value"], rows)], []


EXPERIMENT = catalog.Experiment(
    "waits", "jobs that wait for a gate file (tests only)", _jobs, _report, envs=(), in_all=False
)


def register(folder: str | os.PathLike, n: int = 2, setitem=None) -> None:
    """Add the ``waits`` experiment and the ``wait`` job kind (``setitem``: ``monkeypatch.setitem``, undone after the test)."""
    setitem = setitem or (lambda d, k, v: d.__setitem__(k, v))
    SETTINGS.update(folder=str(folder), n=n)
    setitem(jobs._KINDS, "wait", _wait)
    setitem(catalog.EXPERIMENTS, "waits", EXPERIMENT)


if __name__ == "__mp_main__" and os.environ.get("SWEEP_PROBE_HOLD_IMPORT"):
    _held = Path(os.environ["SWEEP_PROBE_HOLD_IMPORT"])
    (_held / f"importing_{os.getpid()}").write_text(str(os.getpid()))
    while not (_held / "import_gate").exists():
        time.sleep(0.05)
if __name__ in ("__main__", "__mp_main__"):
    jobs._KINDS["wait"] = _wait  # a spawned worker needs the job kind only
if __name__ == "__main__":
    from trainers.cli import main

    if os.environ.get("SWEEP_PROBE_NO_TERMINATE"):
        import multiprocessing.pool

        def _no_terminate(self):
            raise AssertionError("Pool.terminate was called on a sweep whose jobs all came back")

        multiprocessing.pool.Pool.terminate = _no_terminate

    probe, workers = Path(sys.argv[1]), sys.argv[2]
    register(probe, int(sys.argv[3]) if len(sys.argv) > 3 else 2)
    sys.exit(main(["experiment", "waits", "--quick", "--out", str(probe / "out"), "--jobs", workers, "--no-progress"]))

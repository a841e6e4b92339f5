"""Child processes for the fault tests: started as a terminal starts a command, held at known points, never left behind.

* `start` runs ``python ARGS`` with this checkout's packages, headless, with SIGINT at its default whatever
  the suite's own disposition: a non-interactive shell starts a background job (``bash scripts/test.sh &`` in a
  script) with SIGINT ignored, every child inherits that, and a Ctrl-C test would then wait for a process that
  never hears it. Each child is killed at the end of the test that started it (`end_leftovers`).
* ``tests/gated_cli.py`` runs ``pico-train`` held at the k-th training epoch or collection attempt, so a test knows
  the process is busy at the moment it signals it, however fast or loaded the machine.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GATED_CLI = REPO / "tests" / "gated_cli.py"
SWEEP_PROBE = REPO / "tests" / "sweep_probe.py"

#: the children of the running test (killed by `end_leftovers`)
_CHILDREN: list[subprocess.Popen] = []


def subprocess_env(**extra: str) -> dict[str, str]:
    """A child runs this checkout's packages (not an installed copy) headless."""
    return {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl", **extra}


def as_in_a_terminal() -> None:
    """``preexec_fn``: SIGINT at its default and unblocked, as for a command started in the foreground of a terminal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def start(*args: str, cwd: Path, env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """``python ARGS`` in ``cwd`` (pipes for stdout and stderr unless given), as a terminal starts it."""
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("stderr", subprocess.PIPE)
    proc = subprocess.Popen(
        [sys.executable, *args], cwd=cwd, env=env or subprocess_env(), text=True, preexec_fn=as_in_a_terminal, **kw
    )
    _CHILDREN.append(proc)
    return proc


def end_leftovers() -> None:
    """Kill what the test left running (its own process group too, when it has one)."""
    while _CHILDREN:
        proc = _CHILDREN.pop()
        if proc.poll() is None:
            try:
                if os.getpgid(proc.pid) == proc.pid:
                    os.killpg(proc.pid, signal.SIGKILL)
                else:
                    proc.kill()
            except ProcessLookupError:
                pass
            proc.wait()


def wait_for(done, proc: subprocess.Popen, what: str, timeout: float = 300) -> None:
    """Wait until ``done()`` or ``proc`` ended; the timeout bounds a hang (it measures nothing)."""
    deadline = time.monotonic() + timeout
    while not done():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(
                f"the process ended (rc {proc.returncode}) before {what}: {err[-3000:] if err else ''}"
            )
        assert time.monotonic() < deadline, f"no {what} within {timeout:.0f} s"
        time.sleep(0.02)


def gated(gate: Path, *cli_args: str, cwd: Path, allow: dict[str, int]) -> subprocess.Popen:
    """``pico-train CLI_ARGS`` held at each epoch save / collection attempt past ``allow`` (``{"epoch": 1}``: one epoch
    saved, the second held before its save); `held` says where it waits, `allow` lets it go on."""
    gate.mkdir(parents=True, exist_ok=True)
    for kind, n in allow.items():
        (gate / f"allow_{kind}").write_text(str(n))
    return start(str(GATED_CLI), str(gate), *cli_args, cwd=cwd)


def held(gate: Path, kind: str) -> int:
    """The point (1-based) at which a gated process now waits (0: none yet)."""
    f = gate / f"held_{kind}"
    text = f.read_text() if f.exists() else ""
    return int(text) if text else 0


def allow(gate: Path, kind: str, n: int) -> None:
    """Let the gated process run through point ``n`` of ``kind``."""
    tmp = gate / f".allow_{kind}.tmp"
    tmp.write_text(str(n))
    os.replace(tmp, gate / f"allow_{kind}")

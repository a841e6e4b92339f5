"""``pico-train experiment NAME``: run an experiment's jobs (resumable, in parallel) and write its tables and figures.

Every run is an independent job ([`trainers.experiments.store`][trainers.experiments.store]) stored by
content under ``OUT/runs/``; the runner collects the datasets it needs, runs
the jobs that have not completed, wave by wave (libraries, then fits, then
rollouts), in a local process pool (``--jobs N``) or as Ray tasks
(``--backend ray``), and writes ``OUT/<experiment>/``: ``table.md``,
``table.csv``, the figures (PNG) and ``runs.json`` (every run's settings and
metrics). An interrupted sweep started again skips what is complete and gives
the same tables. The store is not committed, ``runs.json`` is: with ``--recorded`` a row
whose run is not in the store is reported from the ``runs.json`` of ``OUT``
([`recorded_results`][trainers.experiments.runner.recorded_results], the committed record of earlier sweeps) and not run again,
while the inputs a new row needs are (so a fresh clone can add seeds to the tables
without re-running the recorded ones). ``--quick`` runs the whole sweep on tiny data in a few minutes::

    pico-train experiment husky-table --jobs 2
    pico-train experiment all --quick
    pico-train experiment dial-table --backend ray --address auto
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import fnmatch
import io
import json
import os
import queue
import re
import signal
import socket
import statistics
import sys
import threading
import time
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar, Literal

from pico_gym import datasets
from pico_gym.files import atomic_write, sha256_file
from pico_gym.pools import ignore_ctrl_c, spawn_pool
from pico_gym.progress import progress_bar
from trainers.core.devices import resolve_device
from trainers.core.options import add_dataclass_arguments, check_config, option, parse_options
from trainers.experiments import store as store_module
from trainers.experiments.catalog import (
    EXPERIMENTS,
    PROFILES,
    Context,
    DataRef,
    Profile,
    Table,
    options_tag,
    split_data_key,
)
from trainers.experiments.catalog.base import SHORT_NAMES
from trainers.experiments.store import Job, job_result, machine, result_problem, run_job

__all__ = ["ExperimentOptions", "run_experiments", "main"]

#: during a sweep the tables are rewritten at most this often (and at the end)
REPORT_INTERVAL_S = 300.0


def _profile_words(profile: Profile) -> str:
    """``6 Husky / 12 dial demos, seeds 0 1, 1 epoch, 1 episode``: a profile's size, for the help."""
    demos = " / ".join(f"{n} {SHORT_NAMES.get(env, env)}" for env, n in profile.episodes.items())
    epochs = profile.scale.get("epochs")
    plural = lambda n, word: f"{n} {word}{'' if n == 1 else 's'}"  # noqa: E731
    return (
        f"{demos} demos, seeds {' '.join(map(str, profile.seeds))}"
        + (f", {plural(epochs, 'epoch')}" if epochs else "")
        + f", {plural(profile.rollouts, 'episode')}"
    )


# ---------------------------------------------------------------- backends
#
# A backend runs jobs handed to it one at a time (``submit``) and gives back finished ones (``next_done``):
# the sweep submits a job as soon as every job it reads has completed.

Outcome = tuple[Job, "dict[str, Any] | None", "str | None"]


def _call(job: Job, store: str, device: str = "cpu") -> Outcome:
    """Run one job (its training on ``device``); never raises (a failure comes back as its traceback, so the sweep goes on with the others)."""
    try:
        return job, run_job(job, store, device=device), None
    except Exception:  # noqa: BLE001 - reported to the user with the job's name
        return job, None, traceback.format_exc()


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


#: PR_SET_PDEATHSIG of Linux's prctl(2): the signal a process gets when its parent ends
_PR_SET_PDEATHSIG = 1


def _die_with(sweep: int) -> None:
    """Pool worker initializer: end this worker when the sweep ``sweep`` (its parent) ends, even by ``kill -9``.

    Linux: the kernel sends SIGKILL at the parent's death (``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon
    thread checks once a second that the parent is still there. Either way the worker's job lock is freed
    with it, and the lock names the sweep ([`SWEEP_PID`][trainers.experiments.store.SWEEP_PID]), so a rerun started at once
    waits the moment it takes instead of failing the job.
    """
    ignore_ctrl_c()  # Ctrl-C reaches the whole process group: the sweep ends its workers itself
    store_module.SWEEP_PID = sweep
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    else:

        def watch() -> None:
            while os.getppid() == sweep:
                time.sleep(1.0)
            os.kill(os.getpid(), signal.SIGKILL)

        threading.Thread(target=watch, daemon=True, name="die-with-sweep").start()
    if os.getppid() != sweep:  # the sweep ended before the line above took effect
        os.kill(os.getpid(), signal.SIGKILL)


class LocalBackend:
    """This process (``workers`` = 1) or a pool of ``workers`` spawned processes.

    A SIGTERM to the sweep ends the pool's workers too (by default they would run on, orphaned), and so does a
    ``kill -9`` of the sweep ([`_die_with`][trainers.experiments.runner._die_with]). A Ctrl-C is the sweep's alone
    ([`pico_gym.pools.spawn_pool`][pico_gym.pools.spawn_pool]): it
    ends its workers itself.
    """

    def __init__(self, store: str, workers: int, device: str = "cpu"):
        self.store, self.workers, self.device = store, workers, device
        self.finished: queue.Queue = queue.Queue()
        self.pool = spawn_pool(workers, initializer=_die_with, initargs=(os.getpid(),)) if workers > 1 else None
        self._previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if self.pool else None

    def submit(self, job: Job) -> None:
        if self.pool is None:
            self.finished.put(_call(job, self.store, self.device))
        else:
            self.pool.apply_async(_call, (job, self.store, self.device), callback=self.finished.put)

    def next_done(self) -> Outcome:
        return self.finished.get()

    def close(self, completed: bool = False) -> None:
        """End the pool: gracefully once every job has come back (``completed``), else at once (an interrupt, an error).

        ``Pool.terminate`` kills a worker that may be sending its result, and the result pipe's lock it held stays
        taken (terminate then never returns): it is kept for the early end, when the workers are busy with jobs."""
        if self.pool is not None:
            if completed:
                self.pool.close()
            else:
                self.pool.terminate()
            self.pool.join()
            signal.signal(signal.SIGTERM, self._previous)


#: seconds a Ray cluster address given with --address has to accept a connection
RAY_CONNECT_TIMEOUT_S = 10.0


def check_ray_address(address: str | None, timeout: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Fail within ``timeout`` seconds, naming ``address``, when nothing listens at a ``host:port`` (or ``ray://host:port``)
    Ray address; ``None``, ``auto`` and ``local`` are Ray's to resolve. Without it ``ray.init`` retries for minutes."""
    if address is None or address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rstrip("/").rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(
            f"--address {address!r}: give a Ray cluster address as HOST:PORT (or ray://HOST:PORT, or auto)"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RuntimeError(
            f"--address {address}: no Ray cluster answers there ({exc.strerror or exc} within {timeout:.0f} s); "
            "start one with `ray start --head`, or pass --address auto for the running one"
        ) from None


class RayBackend:
    """Ray tasks of one CPU each: on the cluster at ``address`` (``auto`` = the running one), else a local Ray with ``workers`` CPUs.

    The store must be a folder every Ray node sees (a shared file system on a real cluster). An address where
    nothing listens is an error within [`RAY_CONNECT_TIMEOUT_S`][trainers.experiments.runner.RAY_CONNECT_TIMEOUT_S]
    ([`check_ray_address`][trainers.experiments.runner.check_ray_address]).
    """

    def __init__(self, store: str, workers: int, address: str | None = None, device: str = "cpu"):
        self.device = device
        try:
            import ray
        except ImportError:
            raise RuntimeError("--backend ray needs Ray: pip install 'pico_gym[experiments]'") from None
        check_ray_address(address)
        self.ray, self.store = ray, str(Path(store).resolve())
        self.started_here = not ray.is_initialized()
        if self.started_here:
            kw = {"address": address} if address else {"num_cpus": max(1, workers), "include_dashboard": False}
            ray.init(
                **kw, log_to_driver=False, runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}}
            )
        self.remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        self.pending: list = []

    def submit(self, job: Job) -> None:
        self.pending.append(self.remote.remote(job, self.store, self.device))

    def next_done(self) -> Outcome:
        ready, self.pending = self.ray.wait(self.pending, num_returns=1)
        return self.ray.get(ready[0])

    def close(self, completed: bool = False) -> None:
        for ref in self.pending:
            self.ray.cancel(ref, force=True)
        if self.started_here:
            self.ray.shutdown()


# ---------------------------------------------------------------- datasets


def ensure_datasets(
    profile: Profile, keys: Iterable[str], data_dir: Path, workers: int, progress: bool, collect: bool = True
) -> dict[str, DataRef]:
    """The profile's dataset of each data key ([`data_key`][trainers.experiments.catalog.base.data_key]), collected (seed 0) when missing.

    ``DATA_DIR/<env>.npz`` (``<env>_quick.npz`` for quick); a key with a disturbance: ``DATA_DIR/<env>_<disturbance>[_p<P>].npz``,
    the same number of demos collected under those env options (every episode disturbed, or a share ``P`` of them).
    """
    out = {}
    for key in keys:
        env, env_kwargs = split_data_key(key)
        suffix = options_tag(env_kwargs, "_") + ("" if profile.name == "full" else f"_{profile.name}")
        path = data_dir / f"{SHORT_NAMES[env]}{suffix}.npz"
        if path.is_file():
            ds = datasets.load(path)
            if ds.env_id != env or (ds.metadata.get("env_kwargs") or {}) != env_kwargs:
                raise ValueError(
                    f"{path}: demos of {ds.env_id!r} {ds.metadata.get('env_kwargs') or {}}, the experiment needs {env!r} "
                    f"{env_kwargs}; move it away or pass another --data-dir"
                )
        elif not collect:
            raise FileNotFoundError(
                f"{path}: no dataset to report on (run the experiment without --report-only / --plan to collect it)"
            )
        else:
            n = profile.episodes[env]
            print(
                f"collecting {n} demos of {env}{f' {env_kwargs}' if env_kwargs else ''} -> {path} (seed 0)", flush=True
            )
            ds = datasets.collect(env, episodes=n, seed=0, workers=workers, progress=progress, env_kwargs=env_kwargs)
            datasets.save(ds, path)
        out[key] = DataRef(env, str(path), sha256_file(path), len(ds), int(ds.num_steps))
    return out


# ---------------------------------------------------------------- reports


def _markdown(t: Table) -> str:
    cols = t.columns
    lines = [f"### {t.title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in cols) + " |" for r in t.rows]
    return "\n".join(lines + [""] + t.notes)


def recorded_results(out: Path) -> dict[str, dict[str, Any]]:
    """Job id -> result of every complete row in ``out/*/runs.json`` (what earlier sweeps wrote, committed with the docs).

    A job id hashes the run's settings and the ids of its inputs (datasets by sha256), so a recorded result stands
    for exactly the run the sweep would do. A malformed file, or a row whose result is not a complete record of its
    job ([`result_problem`][trainers.experiments.store.result_problem], e.g. a metric that is not a number), is an error naming
    the file and the row, not an empty record.
    """
    record: dict[str, dict[str, Any]] = {}
    for f in sorted(Path(out).glob("*/runs.json")):
        try:
            rows = json.loads(f.read_text())
            for row in rows:
                name, job, result = row["name"], row["job"], row["result"]
                if result is not None:
                    problem = result_problem(result, job)
                    if problem is not None:
                        raise ValueError(f"row {name!r}: {problem}")
                    record[job] = result
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ValueError(
                f"{f}: not a runs.json the runner wrote ({e}); move it away or restore it from git"
            ) from None
    return record


def _to_run(chosen: Iterable[Job], store: Path, record: dict[str, dict[str, Any]]) -> list[Job]:
    """The jobs to run for rows ``chosen``: rows with no result (store or record) and their inputs not in the store."""
    missing = [j for j in chosen if j.id not in record and job_result(store, j) is None]
    return [j for j in _dependencies(missing) if job_result(store, j) is None]


def _timing(
    store: Path, jobs: list[Job], record: dict[str, dict[str, Any]] | None = None
) -> tuple[float, float, float]:
    """(sum of the complete runs' run times, wall time from the first one's start to the last one's end, busy wall
    time), seconds.

    A run's end is its ``result.json``'s modification time and its start that less its run time. The busy wall time
    is how long at least one of the runs was running (the union of their intervals): the sweep's wall time without
    its interruptions. A run only in ``record`` adds its run time to the sum, not to either wall time (its end time
    is not known).
    """
    total, spans = 0.0, []
    for j in jobs:
        r = job_result(store, j)
        if r is None and j.id in (record or {}):
            total += float(record[j.id].get("wall_s", 0.0))
        elif r is not None:
            try:
                end = (store / j.id / "result.json").stat().st_mtime
            except OSError:  # set aside or removed meanwhile
                continue
            wall = float(r["wall_s"])
            total += wall
            spans.append((end - wall, end))
    if not spans:
        return total, 0.0, 0.0
    return total, max(e for _, e in spans) - min(s for s, _ in spans), _busy_time(spans)


def _busy_time(spans: Iterable[tuple[float, float]]) -> float:
    """Length of the union of intervals ``(start, end)``: the time at least one of them covers."""
    busy, reach = 0.0, float("-inf")
    for start, end in sorted(spans):
        if end > reach:
            busy += end - max(start, reach)
            reach = end
    return busy


def _label(job_id: str) -> str:
    """A job id without its hash: ``husky__taco-rnn__s3__0123456789`` -> ``husky__taco-rnn__s3``."""
    return re.sub(r"__[0-9a-f]{10}$", "", job_id)


def _run_type(label: str) -> str:
    """A run's kind without its seed: ``husky__taco-rnn__s3`` -> ``husky__taco-rnn`` (rollouts keep ``__rollout``)."""
    return re.sub(r"__s\d+$", "", label)


def measured_run_times(store: Path) -> dict[str, list[float]]:
    """Run time (s) of every complete run in ``store``, by run type ([`_run_type`][trainers.experiments.runner._run_type])."""
    times: dict[str, list[float]] = {}
    for f in sorted(Path(store).glob("*/result.json")):
        label = _label(f.parent.name)
        try:
            r = json.loads(f.read_text())
        except (OSError, ValueError):  # broken: set aside when its job is looked at; no time to learn from
            continue
        if result_problem(r, f.parent.name) is None:
            times.setdefault(_run_type(label), []).append(float(r["wall_s"]))
    return times


def plan(
    named: dict[str, dict[str, Job]], store: Path, jobs: int, record: dict[str, dict[str, Any]] | None = None
) -> str:
    """What is left to run, per experiment and in all, with run times estimated from the store's complete runs.

    A pending run's estimate is the median run time of the complete runs of its type (the same settings on
    other seeds), else of the nearest measured type it extends (``husky__expert_drop`` -> ``husky__expert``, a
    disturbed rollout -> the undisturbed one); types with neither are listed as unmeasured. Runs shared by experiments count
    once in the total. The wall-time estimate is run time / ``jobs`` (runs at once, one CPU core each). Rows in
    ``record`` ([`recorded_results`][trainers.experiments.runner.recorded_results]) are complete, and their run times count as measured.
    """
    record = record or {}
    measured = measured_run_times(store)
    for r in record.values():
        if r.get("wall_s") is not None:
            measured.setdefault(_run_type(_label(r["job"])), []).append(float(r["wall_s"]))
    measured = {t: statistics.median(v) for t, v in measured.items()}

    def time_of(t: str) -> float | None:
        while t not in measured and "_" in t.strip("_"):
            t = t.rsplit("_", 1)[0].rstrip("_")
        return measured.get(t)

    groups = {n: _dependencies(js.values()) for n, js in named.items()}
    groups["all of them"] = _dependencies(j for js in named.values() for j in js.values())
    pending = {
        j.id: _run_type(j.label) for j in _to_run([j for js in named.values() for j in js.values()], store, record)
    }
    lines = [
        f"plan (store {store}): a pending run's time is the median of the complete runs of its type (other seeds, or the "
        "nearest measured type it extends)",
        "",
        "| experiment | runs | complete | their run time (min) | to run | estimated run time (min) | of them unmeasured |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, group in groups.items():  # the last group is "all of them": the totals below are its figures
        todo = [pending[j.id] for j in group if j.id in pending]
        spent, span, busy = _timing(store, [j for j in group if j.id not in pending], record)
        spent /= 60
        est = sum(time_of(t) or 0.0 for t in todo) / 60
        lines.append(
            f"| {name} | {len(group)} | {len(group) - len(todo)} | {spent:.1f} | {len(todo)} | {est:.1f} | "
            f"{sum(time_of(t) is None for t in todo)} |"
        )
    unmeasured = sorted({t for t in pending.values() if time_of(t) is None})
    plus, those = (", plus the unmeasured runs", " plus those") if unmeasured else ("", "")
    lines += [
        "",
        f"estimated wall time with --jobs {jobs}: {est / jobs:.1f} min{plus} "
        f"(the whole sweep from nothing: {(spent + est) / jobs:.1f} min{those})",
    ]
    if unmeasured:
        lines.append("unmeasured run types (no complete run yet): " + ", ".join(unmeasured))
    if busy:
        lines.append(
            f"measured wall time of the complete runs: {busy / 60:.1f} min with at least one of them running "
            f"({span / 60:.1f} min from the first one's start to the last one's end, interruptions included; "
            "collecting the datasets is not a run)"
        )
    return "\n".join(lines)


def write_report(
    name: str,
    ctx: Context,
    jobs: dict[str, Job],
    store: Path,
    out: Path,
    command: str,
    record: dict[str, dict[str, Any]] | None = None,
) -> str:
    """``out/<name>/``: table.md, table.csv, figures, runs.json; returns the markdown.

    A row not in the store comes from ``record`` ([`recorded_results`][trainers.experiments.runner.recorded_results]) when it is there.
    """
    exp = EXPERIMENTS[name]
    record = record or {}
    stored = {k: job_result(store, j) for k, j in jobs.items()}
    results = {k: stored[k] if stored[k] is not None else record.get(j.id) for k, j in jobs.items()}
    folder = out / name
    tables, figs = exp.report(ctx, results, folder)
    complete = sum(r is not None for r in results.values())
    from_record = sum(r is None and results[k] is not None for k, r in stored.items())
    compute_s, span, _ = _timing(store, _dependencies(jobs.values()), record)
    code_words, apart = rows_apart(ctx, jobs, results, store, record)
    data = "; ".join(
        f"`{d.path}` ({d.demos} demos, {d.steps:,} steps, sha256 {d.sha256[:12]})"
        for e, d in ctx.data.items()
        if e in exp.envs
    )
    md = [
        f"## {exp.help}",
        "",
        f"`{command}` (profile {ctx.profile.name}: seeds {list(ctx.profile.seeds)}, closed loop {ctx.profile.rollouts} episodes per seed). "
        f"{complete} of {len(results)} runs complete"
        + (
            f" ({from_record} of them from the committed `runs.json` of earlier sweeps, their inputs' run time not counted)"
            if from_record
            else ""
        )
        + f". Data: {data}. Compute: {compute_s / 60:.1f} min of run time; "
        f"{span / 60:.1f} min from the first run's start to the last one's end in this store. {_machines(results.values())} "
        f"Measured by {code_words}.",
        "",
    ]
    if apart:
        md += [
            "**Rows measured apart from the rest of this block** (on another data file or by other code; compare them with care): "
            + "; ".join(f"`{k}` ({why})" for k, why in apart.items()),
            "",
        ]
    for t in tables:
        md += [_markdown(t), ""]
    md += [f"![{f.stem}]({f.name})" for f in figs]
    text = "\n".join(md).rstrip() + "\n"
    atomic_write(folder / "table.md", lambda f: f.write(text.encode()))
    buf = io.StringIO()
    w = csv.writer(buf)
    for t in tables:
        w.writerow(["table"] + t.columns)
        w.writerows([[t.title] + [r.get(c, "") for c in t.columns] for r in t.rows])
    atomic_write(folder / "table.csv", lambda f: f.write(buf.getvalue().encode()))
    before = {row["job"]: row.get("config") for row in _read_runs(folder / "runs.json")}
    runs = [
        {"name": k, "job": j.id, "config": _run_config(results[k]) or before.get(j.id), "result": results[k]}
        for k, j in jobs.items()
    ]
    text_runs = runs_json_text(runs)
    atomic_write(folder / "runs.json", lambda f: f.write(text_runs.encode()))
    return text


#: a JSON list of numbers as ``json.dumps(indent=1)`` writes it (one number a line); JSON strings hold no raw newline,
#: so only real lists match, and only innermost ones (no bracket or brace inside)
_NUMBER_LIST = re.compile(r"\[\n\s*([-+0-9.eE,\s]+?)\n\s*\]")


def runs_json_text(runs: list[dict[str, Any]]) -> str:
    """``runs.json``'s text: indented JSON, but each list of numbers (a per-step trace, a shape) on one line, so the
    committed file stays small and its diffs short (``json.loads`` gives back ``runs``)."""
    text = json.dumps(runs, indent=1)
    return _NUMBER_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"


def _machines(results: Iterable[dict[str, Any] | None]) -> str:
    """Where the complete rows ran (each result names its machine; results written before 2026-12-18 do not)."""
    seen = collections.Counter(
        r.get("machine", "a machine the result does not name (written before 2026-12-18)") for r in results if r
    )
    if len(seen) <= 1:
        return f"Run on {next(iter(seen), machine())}."
    return "Rows run on: " + "; ".join(f"{m} ({n})" for m, n in seen.most_common()) + "."


def _code_words(code: dict[str, Any] | None) -> str:
    if not code:
        return "code not recorded (written before results named their code)"
    return f"code {code.get('tree')}" + (f" (commit {code['commit']})" if code.get("commit") else "")


def rows_apart(
    ctx: Context,
    jobs: dict[str, Job],
    results: dict[str, dict[str, Any] | None],
    store: Path,
    record: dict[str, dict[str, Any]],
) -> tuple[str, dict[str, str]]:
    """``(the block's code in words, {run name: why it stands apart})`` for a report's complete rows.

    A row stands apart when its result (or the result of a run it reads, such as a rollout's fit) records a dataset
    other than the file the block reads at that path (its sha256 differs from the context's), or when it was measured
    by other code than most rows ([`code_version`][trainers.experiments.store.code_version]'s ``tree``; a row that records no
    code, among rows that do, stands apart too).
    """
    expected = {d.path: d.sha256 for d in ctx.data.values()}
    loaded = {jobs[k].id: r for k, r in results.items() if r is not None}

    def data_of(job: Job, result: dict[str, Any] | None, depth: int = 0) -> list[tuple[str, str]]:
        found = []
        p = (result or {}).get("params", {})
        if p.get("data") is not None and p.get("data_sha256") is not None:
            found.append((str(p["data"]), str(p["data_sha256"])))
        if depth < 3:
            for _, d in job.deps:
                found += data_of(d, loaded.get(d.id) or job_result(store, d) or record.get(d.id), depth + 1)
        return found

    complete = {k: r for k, r in results.items() if r is not None}
    trees = collections.Counter(json.dumps(r.get("code"), sort_keys=True) for r in complete.values())
    usual = json.loads(trees.most_common(1)[0][0]) if trees else None
    apart: dict[str, str] = {}
    for k, r in complete.items():
        why = [
            f"data {path} sha256 {sha[:12]}, not {expected[path][:12]}"
            for path, sha in dict.fromkeys(data_of(jobs[k], r))
            if path in expected and sha != expected[path]
        ]
        code = r.get("code")
        if len(trees) > 1 and (code or {}).get("tree") != (usual or {}).get("tree"):
            why.append(_code_words(code))
        if why:
            apart[k] = "; ".join(why)
    words = (
        "no complete row"
        if not complete
        else _code_words(usual) + (f" ({len(complete) - len(apart)} of {len(complete)} rows)" if apart else "")
    )
    return words, apart


def _read_runs(f: Path) -> list[dict[str, Any]]:
    """The rows of a ``runs.json`` this runner wrote ([] when there is none). One that does not parse or is not a list of
    rows (truncated by a crash, edited by hand) is renamed ``runs.json.broken-<time>`` beside it (kept for a look) and
    named on stderr; the report then rewrites ``runs.json`` from the store."""
    if not f.is_file():
        return []
    try:
        rows = json.loads(f.read_text())
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "job" in r for r in rows):
            raise ValueError("not a list of rows with a 'job'")
    except ValueError as exc:
        aside = f.with_name(f"{f.name}.broken-{time.strftime('%Y%m%d-%H%M%S')}")
        os.replace(f, aside)
        print(
            f"warning: {f} is broken ({exc}); it is moved to {aside} and written again from the store",
            file=sys.stderr,
            flush=True,
        )
        return []
    return rows


def _run_config(result: dict[str, Any] | None) -> dict[str, Any] | None:
    """The full settings of a training job's run (its run folder's config.json), when it is here."""
    run = (result or {}).get("run") or (result or {}).get("library")
    if not run:
        return None
    f = Path(run).parent / "config.json" if str(run).endswith(".pt") else Path(run) / "config.json"
    return json.loads(f.read_text()) if f.is_file() else None


def update_docs(doc: Path, name: str, text: str, figure_dir: Path) -> None:
    """Replace the block between ``<!-- experiment NAME -->`` and ``<!-- /experiment NAME -->`` in ``doc`` (appended when absent)."""
    rel = os.path.relpath(figure_dir, doc.parent)
    text = re.sub(r"!\[([^\]]*)\]\(([^)/]+\.png)\)", lambda m: f"![{m.group(1)}]({rel}/{m.group(2)})", text)
    block = f"<!-- experiment {name} -->\n{text}<!-- /experiment {name} -->"
    old = doc.read_text() if doc.is_file() else ""
    pattern = re.compile(rf"<!-- experiment {re.escape(name)} -->.*?<!-- /experiment {re.escape(name)} -->", re.S)
    new = pattern.sub(lambda m: block, old) if pattern.search(old) else old.rstrip() + "\n\n" + block + "\n"
    atomic_write(doc, lambda f: f.write(new.encode()))


# ---------------------------------------------------------------- the sweep


def _dependencies(jobs: Iterable[Job]) -> list[Job]:
    """Every job and what it reads, each once, dependencies first."""
    seen: dict[str, Job] = {}

    def visit(j: Job) -> None:
        for _, d in j.deps:
            visit(d)
        seen.setdefault(j.id, j)

    for j in jobs:
        visit(j)
    return list(seen.values())


def _resolve_profile(names: list[str], profile: str | Profile, seeds: list[int] | None) -> tuple[list[str], Profile]:
    """The experiments (``all`` = every one in it) and the profile (by name; ``seeds`` replace its seeds), checked."""
    names = [n for n, e in EXPERIMENTS.items() if e.in_all] if "all" in names else names
    for n in names:
        if n not in EXPERIMENTS:
            raise KeyError(f"unknown experiment {n!r}; experiments are {sorted(EXPERIMENTS)} and 'all'")
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise KeyError(f"unknown profile {profile!r}; profiles are {sorted(PROFILES)}")
        profile = PROFILES[profile]
    return names, dataclasses.replace(profile, seeds=tuple(seeds)) if seeds else profile


def _brief(result: dict[str, Any]) -> str:
    """A finished run's figures in a few words (its progress line)."""
    m = result.get("test", {})
    brief = ", ".join(f"{k} {m[k]:.4g}" for k in ("label_accuracy", "action_mse") if k in m)
    if "success_rate" in result:
        brief = f"success {result['success_rate']:.0%} of {result['episodes']}"
    if "chosen" in result:
        brief = result.get("skipped") or f"{result['chosen']} gap primitive(s) found; " + brief
    return brief


class _Sweep:
    """The runs of one ``run_experiments`` call in flight: which are complete or failed, the progress bar, and the
    tables, rewritten every [`REPORT_INTERVAL_S`][trainers.experiments.runner.REPORT_INTERVAL_S] seconds and at the end."""

    def __init__(
        self,
        names: list[str],
        ctx: Context,
        named: dict[str, dict[str, Job]],
        store: Path,
        out: Path,
        command: str,
        record: dict[str, dict[str, Any]],
        docs: str | Path | None,
        complete_ids: set[str],
        bar,
    ):
        self.names, self.ctx, self.named, self.store, self.out, self.command = names, ctx, named, store, out, command
        self.record, self.docs, self.complete_ids, self.bar = record, docs, complete_ids, bar
        self.failed: dict[str, str] = {}
        self.last_report = time.perf_counter()

    def done(self, job: Job, result: dict[str, Any] | None, error: str | None) -> None:
        self.bar.update(1)
        if error is not None:
            self.failed[job.id] = error
            print(f"FAILED {job.id}:\n{error}", file=sys.stderr, flush=True)
            return
        self.complete_ids.add(job.id)
        brief = _brief(result)
        self.bar.write(f"done {job.id} in {result['wall_s']:.0f} s" + (f": {brief}" if brief else ""))

    def report(self) -> dict[str, str]:
        self.last_report = time.perf_counter()
        texts = {
            n: write_report(n, self.ctx, self.named[n], self.store, self.out, self.command, self.record)
            for n in self.names
        }
        if self.docs is not None:
            for n, text in texts.items():
                update_docs(Path(self.docs), n, text, self.out / n)
        return texts

    def report_now_and_then(self) -> None:
        if time.perf_counter() - self.last_report <= REPORT_INTERVAL_S:
            return
        try:
            self.report()
        except Exception as exc:  # noqa: BLE001 - a table that cannot be written now must not end the running jobs
            self.last_report = time.perf_counter()
            print(
                f"warning: the tables could not be written ({type(exc).__name__}: {exc}); the sweep goes on and "
                "writes them again later",
                file=sys.stderr,
                flush=True,
            )

    def run(self, pending: list[Job], be, capacity: int) -> None:
        """Submit ``pending`` jobs in sweep order, each as soon as its inputs are complete, at most ``capacity`` at once."""
        running: set[str] = set()
        while pending or running:
            for j in list(pending):
                if any(d.id in self.failed for _, d in j.deps):
                    pending.remove(j)
                    self.done(j, None, "not run: an input failed")
                elif len(running) < capacity and all(d.id in self.complete_ids for _, d in j.deps):
                    pending.remove(j)
                    running.add(j.id)
                    be.submit(j)
            if not running:
                if pending:  # nothing runs and nothing can start: an input vanished from the store under the sweep
                    raise RuntimeError(
                        f"cannot start {', '.join(j.id for j in pending)}: their inputs are not complete"
                    )
                continue
            job, result, error = be.next_done()
            running.discard(job.id)
            self.done(job, result, error)
            self.report_now_and_then()


def run_experiments(
    names: list[str],
    profile: str | Profile = "full",
    out: str | Path | None = None,
    data_dir: str | Path | None = None,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    docs: str | Path | None = None,
    command: str = "pico-train experiment",
    seeds: list[int] | None = None,
    report_only: bool = False,
    only: list[str] | None = None,
    plan_only: bool = False,
    recorded: bool = False,
    device: str = "cpu",
) -> dict[str, Any]:
    """Run experiments ``names`` (``all`` = every one); returns ``{"tables": {name: markdown}, "failed": {job id: traceback}}``.

    ``only``: shell patterns on the runs' names in the tables (``dial/pico/*``, ``taco-*/s0``); only the matching runs and
    their inputs run, and the tables show every run complete so far. ``jobs``: runs at once, one torch thread each
    (more than one spawns processes: a script calling this needs an ``if __name__ == "__main__":`` guard; the CLI's
    ``--jobs`` defaults to the CPU cores). ``device``: where the training jobs train (``cpu``, ``auto``, ``cuda``, ``cuda:N``;
    not part of a run's id: a run done on one device is not run again on another; its result records the device).
    ``plan_only``: run nothing and write no
    table; print (and return as ``"plan"``) what is left to run, with run times estimated from the store ([`plan`][trainers.experiments.runner.plan]),
    and with ``docs`` write it there between ``<!-- experiment plan -->`` markers. ``recorded``: rows in the committed
    ``OUT/*/runs.json`` ([`recorded_results`][trainers.experiments.runner.recorded_results]) count as complete (reported from there, not run again).
    """
    names, profile = _resolve_profile(names, profile, seeds)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs!r}")
    resolve_device(device)  # before any dataset is collected
    if backend == "ray" and not (report_only or plan_only):
        check_ray_address(address)  # before any dataset is collected
    out = Path(out if out is not None else profile.out)
    data_dir = Path(data_dir if data_dir is not None else ("data" if profile.name == "full" else out / "data"))
    store = out / "runs"
    t0 = time.perf_counter()
    record = recorded_results(out) if recorded else {}  # a broken record is an error before any dataset is collected
    envs = sorted({e for n in names for e in EXPERIMENTS[n].envs})
    ctx = Context(
        profile, ensure_datasets(profile, envs, data_dir, jobs, progress, collect=not (report_only or plan_only))
    )
    named = {n: EXPERIMENTS[n].jobs(ctx) for n in names}
    chosen = [
        j
        for js in named.values()
        for k, j in js.items()
        if not only or any(fnmatch.fnmatchcase(k, pat) for pat in only)
    ]
    if only and not chosen:
        raise ValueError(
            f"--only {' '.join(only)} matches no run of {', '.join(names)}; their runs are named like "
            f"{', '.join(list(k for js in named.values() for k in js)[:3])}"
        )
    everything = _dependencies(chosen)
    if plan_only:
        ids = {j.id for j in chosen}
        text = plan({n: {k: j for k, j in js.items() if j.id in ids} for n, js in named.items()}, store, jobs, record)
        print(text, flush=True)
        if docs is not None:  # the plan's block: `<!-- experiment plan -->`
            update_docs(
                Path(docs),
                "plan",
                f"`{command} --plan{' --recorded' if recorded else ''}`, on {machine()}:\n\n{text}\n",
                out,
            )
        return {"plan": text, "tables": {}, "failed": {}, "runs": len(everything)}
    to_run = _to_run(chosen, store, record)
    complete_ids = {j.id for j in everything if job_result(store, j) is not None}
    from_record = sum(j.id in record and j.id not in complete_ids for j in chosen)
    print(
        f"{', '.join(names)}: {len(everything)} runs, {len(complete_ids)} already complete"
        + (f", {from_record} more rows from the record (runs.json)" if recorded else "")
        + f"; {len(to_run)} to run; store {store}",
        flush=True,
    )
    sweep = _Sweep(
        names,
        ctx,
        named,
        store,
        out,
        command,
        record,
        docs,
        complete_ids,
        progress_bar(total=len(to_run), desc="runs", unit="run", disable=not progress),
    )
    pending = [] if report_only else to_run
    be, completed = None, False
    try:
        if pending:
            be = (
                RayBackend(str(store), jobs, address, device)
                if backend == "ray"
                else LocalBackend(str(store), jobs, device)
            )
        sweep.run(pending, be, max(1, jobs))
        completed = True
    finally:
        if be is not None:
            be.close(completed)
        sweep.bar.close()
        texts = sweep.report()
    print(
        f"wrote {', '.join(str(out / n / 'table.md') for n in names)} in {(time.perf_counter() - t0) / 60:.1f} min",
        flush=True,
    )
    return {"tables": texts, "failed": sweep.failed, "runs": len(everything)}


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentOptions:
    """``pico-train experiment``'s options (the arguments of [`run_experiments`][trainers.experiments.runner.run_experiments])."""

    command: ClassVar[str] = "experiment"
    names: tuple[str, ...] = option(
        positional=True,
        metavar="NAME",
        help=f"experiments: {', '.join(EXPERIMENTS)}, or all; "
        + "; ".join(f"{k}: {e.help}" for k, e in EXPERIMENTS.items()),
    )
    quick: bool = option(
        False, help=f"the whole sweep on tiny data ({_profile_words(PROFILES['quick'])}) in a few minutes"
    )
    seeds: tuple[int, ...] | None = option(None, minimum=0)
    """only these seeds (default: the profile's, 0-4 full, 0 1 quick); a later run with more adds to the same tables"""
    device: str = "cpu"
    """where the training runs train: cpu (the recorded tables), auto (a CUDA GPU when torch sees one), cuda or cuda:N"""
    jobs: int | None = option(None, minimum=1)
    """runs at once, one core each (local processes, or a local Ray's CPUs; default: the CPU cores); no effect on results"""
    backend: Literal["local", "ray"] = "local"
    """local process pool, or Ray tasks (extra pico_gym[experiments])"""
    address: str | None = None
    """with --backend ray: a Ray cluster address ('auto' = the running one); default a local Ray"""
    out: str | None = None
    """results folder (default results/, results-quick/ with --quick)"""
    data_dir: str | None = None
    """where the datasets are (collected there when missing; default data/, OUT/data with --quick)"""
    docs: str | None = None
    """also write each table into this markdown file, between <!-- experiment NAME --> markers"""
    only: tuple[str, ...] | None = option(None, metavar="PATTERN")
    """run only the runs whose table names match one of these shell patterns (e.g. 'dial/pico/*'), and their inputs"""
    plan: bool = False
    """run nothing: print the runs left to do and their estimated run time (from the complete runs of the same kind)"""
    report_only: bool = False
    """run nothing: write the tables and figures of the runs complete so far"""
    progress: bool = True
    """a progress bar (without it, one line per finished run is still printed)"""
    recorded: bool = False
    """rows in OUT/*/runs.json (committed results of earlier sweeps) count as complete; what a new row needs still runs"""

    option_groups: ClassVar[dict[str, tuple[str, ...]]] = {
        "what to run": ("quick", "seeds", "only", "recorded", "plan", "report_only"),
        "where": ("jobs", "device", "backend", "address", "out", "data_dir", "docs", "progress"),
    }

    def __post_init__(self):
        check_config(self)


def cmd_experiment(o: ExperimentOptions) -> int:
    jobs = datasets.available_cores() if o.jobs is None else o.jobs
    r = run_experiments(
        list(o.names),
        "quick" if o.quick else "full",
        o.out,
        o.data_dir,
        jobs,
        o.backend,
        o.address,
        o.progress,
        o.docs,
        seeds=list(o.seeds) if o.seeds is not None else None,
        report_only=o.report_only,
        only=list(o.only) if o.only is not None else None,
        plan_only=o.plan,
        recorded=o.recorded,
        device=o.device,
        command="pico-train experiment "
        + " ".join(
            a
            for a in (sys.argv[2:] if sys.argv[1:2] == ["experiment"] else o.names)
            if a not in ("--report-only", "--plan", "--recorded")
        ),
    )
    for text in r["tables"].values():
        print(text)
    if r["failed"]:
        print(f"{len(r['failed'])} runs failed: {', '.join(r['failed'])}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pico-train experiment", description=__doc__.split("\n\n")[0])
    add_dataclass_arguments(p, ExperimentOptions)
    return cmd_experiment(parse_options(ExperimentOptions, p.parse_args(argv)))

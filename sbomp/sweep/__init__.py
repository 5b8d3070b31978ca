"""One executor interface for the sweeps (datasets, audits, OCP references): ``--engine``.

A *sweep* is a list of independent :class:`Task` objects (one per dataset shard, one per audit
or reference scenario), each run by a module-level function ``fn(payload) -> value``. The sweep's
code hands its tasks to :class:`Sweep` and receives one :class:`Outcome` per task, in the order
they finish; it does not know which engine runs them:

* ``local`` (the default, nothing to install): a pool of ``workers`` spawned processes on this
  machine (``concurrent.futures.ProcessPoolExecutor``), or the driver process itself when one
  worker (or one task) is asked for;
* ``dask`` (the optional extra ``pip install -e '.[distributed]'``): Dask's ``distributed``
  scheduler, either a running cluster (``--address tcp://HOST:8786``, started with
  ``dask scheduler`` and ``dask worker``) or, without an address, a local cluster of
  ``workers`` single-threaded worker processes started for the sweep.

Guarantees the sweeps build on (docs/CONVENTIONS.md, issue 31):

* a task's function raising an exception is a failure *of its input*: the outcome carries the
  error and its traceback, nothing is retried (it would fail the same way), the sweep goes on;
* a task whose worker died (a machine failure) is rerun on another worker by the engine (Dask's
  scheduler does so up to ``distributed.scheduler.allowed-failures`` times, then reports it as a
  machine failure); the outcome counts the retries. The local pool cannot tell which queued
  task a dead process held, so there a dead worker fails the unfinished tasks (a rerun resumes);
* tasks write their output under the sweep's output folder, which must therefore be visible at
  the same path to the driver and every worker (a shared file system on a cluster; any folder on
  one machine): :meth:`Sweep.check_shared` proves it before the first task is sent;
* the CPU-seconds of an outcome are the CPU time of the task's function on its worker
  (:func:`task_cpu_clock`): on a worker's main thread (a local pool's process, or the driver
  running the tasks itself) the process's CPU time, which includes the helper threads the task
  starts (``sbomp.interrupt`` builds large tables in one); on another thread (a Dask worker's
  executor thread, where those helpers are not used) that thread's CPU time, so the worker's own
  threads (Dask's event loop, other tasks) are not counted;
* an engine can be started in the background while the driver prepares the sweep
  (:class:`EngineStart`: loading a suite takes seconds); its start-up still counts in the
  sweep's wall time.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from sbomp.sweep.progress import SweepProgress

ENGINES = ("local", "dask")
#: what an outcome's ``kind`` says: done, failed because of its input, lost to the machine
OK, INPUT, MACHINE = "ok", "input", "machine"


class EngineError(ValueError):
    """An engine that cannot run the sweep (missing extra, unreachable cluster, storage not
    shared, version mismatch); the message names the option."""


@dataclass(frozen=True)
class EngineConfig:
    """Which engine runs a sweep.

    engine: ``local`` or ``dask``; address: the Dask scheduler (``tcp://HOST:PORT`` or a
    scheduler file ``*.json``); None starts a local cluster; workers: local processes, or the
    worker processes of the local Dask cluster (0: the CPU count).
    """

    engine: str = "local"
    address: str | None = None
    workers: int = 0

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise EngineError(f"--engine: must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.address is not None and self.engine == "local":
            raise EngineError("--address: only with a distributed engine (--engine dask)")
        if self.workers < 0:
            raise EngineError(f"--workers: must be >= 0, got {self.workers}")

    def resolved_workers(self, tasks: int | None = None) -> int:
        n = self.workers or os.cpu_count() or 1
        return max(1, min(n, tasks)) if tasks is not None else n


@dataclass(frozen=True)
class Task:
    """One unit of a sweep: a stable ``key`` (unique in the sweep) and a picklable payload."""

    key: str
    payload: Any


@dataclass
class Outcome:
    """What became of a task: ``kind`` is ``ok`` (``value`` set), ``input`` (the function
    raised: ``error`` and ``traceback``) or ``machine`` (its workers died)."""

    key: str
    kind: str
    value: Any = None
    error: str | None = None
    traceback: str | None = None
    retries: int = 0
    cpu_seconds: float = 0.0
    wall_seconds: float = 0.0
    worker: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == OK


@dataclass
class SweepReport:
    """The cost and the fate of a sweep's tasks (``failures``: key, kind and error of each)."""

    engine: str
    address: str | None
    workers: int
    total: int = 0
    reused: int = 0
    tasks: int = 0
    done: int = 0
    retries: int = 0
    failures: list[dict[str, Any]] = field(default_factory=list)
    cpu_seconds: float = 0.0
    wall_seconds: float = 0.0

    def add(self, o: Outcome) -> None:
        self.retries += o.retries
        self.cpu_seconds += o.cpu_seconds
        if o.ok:
            self.done += 1
        else:
            self.failures.append({"key": o.key, "kind": o.kind, "error": o.error})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SweepReport:
        """The report of a manifest's run entry (its other keys ignored)."""
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})

    def line(self) -> str:
        where = f" at {self.address}" if self.address else ""
        return (
            f"sweep on {self.engine}{where} ({self.workers} workers): {self.total} tasks, "
            f"{self.reused} reused, {self.done} run, {self.retries} retries, "
            f"{len(self.failures)} failures, {self.cpu_seconds:.1f} CPU-s, "
            f"{self.wall_seconds:.1f} s"
        )


def versions() -> dict[str, str]:
    """Versions of what a task's output depends on (recorded in manifests; compared between the
    driver and the workers): Python, the packages, and the hash of sbomp's sources (an edited
    checkout has the version number of the release it came from).

    Computed once per process (the package metadata look-ups take 0.1-0.3 s, and the driver
    records the versions with every manifest it writes): the versions of the code this process
    runs, which a later edit on disk does not change."""
    return dict(_versions())


@functools.cache
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    from sbomp.numba_cache import sources_hash

    out = {"python": platform.python_version(), "sbomp_sources": sources_hash()}
    for name in ("sbomp", "numpy", "numba", "scipy", "h5py", "casadi"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


def task_cpu_clock() -> Callable[[], float]:
    """The clock of a task's CPU seconds on this thread: the process's CPU time on the main
    thread (the task owns the process there, and ``sbomp.interrupt`` runs its large tables in a
    helper thread that the thread's own clock would miss), the thread's elsewhere (a Dask
    executor thread: the helpers run inline there, and the worker's other threads are not the
    task's)."""
    if threading.current_thread() is threading.main_thread():
        return time.process_time
    return time.thread_time


def run_attempt(fn: Callable[[Any], Any], payload: Any) -> dict[str, Any]:
    """Run one attempt of a task on a worker: its value, or the error its input raised, with
    its CPU and wall seconds and where it ran. Never raises (a raise here would be mistaken
    for a machine failure)."""
    clock = task_cpu_clock()
    c0, w0 = clock(), time.perf_counter()
    out: dict[str, Any] = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        out["value"] = fn(payload)
        out["ok"] = True
    except Exception as e:
        out.update(ok=False, error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc())
    out["cpu"] = clock() - c0
    out["wall"] = time.perf_counter() - w0
    return out


def outcome_of(key: str, att: dict[str, Any], retries: int = 0) -> Outcome:
    return Outcome(
        key=key,
        kind=OK if att["ok"] else INPUT,
        value=att.get("value"),
        error=att.get("error"),
        traceback=att.get("traceback"),
        retries=retries,
        cpu_seconds=float(att["cpu"]),
        wall_seconds=float(att["wall"]),
        worker=att["worker"],
    )


class Engine:
    """What an engine provides to :class:`Sweep` (see :mod:`sbomp.sweep.local` and
    :mod:`sbomp.sweep.dask_engine`)."""

    name = "engine"
    address: str | None = None
    workers = 1

    def map_unordered(self, fn: Callable[[Any], Any], tasks: list[Task]) -> Iterator[Outcome]:
        raise NotImplementedError

    def warm(self, modules: tuple[str, ...]) -> None:
        """Start every worker process now and import ``modules`` in it (default: nothing);
        may return before the workers are ready."""

    def worker_view(self, probe: Path) -> dict[str, dict[str, Any]]:
        """Per worker: whether it sees the file ``probe`` and its :func:`versions`."""
        return {"driver": {"sees": probe.exists(), "versions": versions()}}

    def close(self) -> None:
        pass


def open_engine(cfg: EngineConfig, tasks: int | None = None) -> Engine:
    """Start (or connect to) the engine of ``cfg``; ``tasks`` caps a local pool's size."""
    if cfg.engine == "local":
        from sbomp.sweep.local import LocalEngine

        return LocalEngine(cfg.resolved_workers(tasks))
    from sbomp.sweep.dask_engine import DaskEngine

    return DaskEngine(cfg)


class EngineStart:
    """An engine being started (or connected to) while the driver prepares the sweep (a
    suite's scenarios load in seconds; a local Dask cluster and a pool's processes take about
    as long to start): Dask's in a background thread, a local pool's processes spawned at once
    (they start asynchronously). Hand it to :class:`Sweep`
    (``starting=``), which waits for it on first use and closes it; :meth:`close` stops an
    engine that turned out not to be needed.

    ``warm``: after the start, bring every worker process up and import these modules in it
    (:meth:`Engine.warm`), so that the first tasks do not wait for it."""

    def __init__(self, cfg: EngineConfig, warm: tuple[str, ...] = ()) -> None:
        self.cfg, self.t0 = cfg, time.perf_counter()
        self._engine: Engine | None = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if cfg.engine == "local":
            # a pool's processes start asynchronously already, and must be children of this
            # thread: Linux's parent-death signal (sbomp.workers) fires when the thread that
            # started them ends
            self._start(warm)
            return
        self._thread = threading.Thread(
            target=self._start, args=(warm,), name="sbomp-engine-start", daemon=True
        )
        self._thread.start()

    def _start(self, warm: tuple[str, ...]) -> None:
        try:
            self._engine = open_engine(self.cfg)
            self._engine.warm(warm)
        except BaseException as e:  # re-raised in the driver's thread by result()
            self._error = e

    def result(self) -> Engine:
        """The started engine (the start's error, e.g. EngineError, raised here)."""
        if self._thread is not None:
            self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._engine is not None
        return self._engine

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join()
        if self._engine is not None:
            self._engine.close()
            self._engine = None


def warm_worker(modules: tuple[str, ...]) -> int:
    """Run on a worker by :meth:`Engine.warm`: import ``modules`` and compute :func:`versions`
    (what :meth:`Sweep.check_shared` asks next); returns the worker's process id."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    versions()
    return os.getpid()


def probe_worker(path: str) -> dict[str, Any]:
    """Run on a worker: does it see ``path``, and which versions does it run."""
    return {"sees": os.path.exists(path), "versions": versions()}


class Sweep:
    """Runs a sweep's tasks on an engine with a progress bar; collects :class:`SweepReport`.

    Use as a context manager (the engine is closed at the end, a local Dask cluster stopped)::

        with Sweep(engine_cfg, total=n, reused=k, label="shards") as sw:
            sw.check_shared(out)
            for outcome in sw.run(fn, tasks):
                ...
        print(sw.report.line())
    """

    def __init__(
        self,
        cfg: EngineConfig,
        *,
        total: int,
        reused: int = 0,
        label: str = "tasks",
        progress: Any = None,
        describe: Callable[[Outcome], str] | None = None,
        pending: int | None = None,
        starting: EngineStart | None = None,
    ) -> None:
        self.cfg, self.pending, self.starting = cfg, pending, starting
        # the engine's start-up is part of the sweep's cost (started before: from then on)
        self.t0 = starting.t0 if starting is not None else time.perf_counter()
        self._engine: Engine | None = None
        self._releasing: threading.Thread | None = None
        self.report = SweepReport(cfg.engine, cfg.address, 0, total=total, reused=reused)
        self.label, self.describe = label, describe
        self.bar = SweepProgress(total, reused, label, progress) if progress is not None else None

    @property
    def engine(self) -> Engine:
        """The engine, started (or connected to) on first use: a sweep with nothing left to
        run starts none."""
        if self._engine is None:
            if self.starting is not None:
                self._engine, self.starting = self.starting.result(), None
            else:
                self._engine = open_engine(self.cfg, self.pending)
            self.report.workers = self._engine.workers
        return self._engine

    def __enter__(self) -> Sweep:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def release(self) -> None:
        """The tasks are done: stop the engine in the background (a local Dask cluster takes
        about a second to stop) while the driver writes its results; :meth:`close` waits for
        it. The report's wall time ends here."""
        if self._releasing is not None:
            return
        self.report.wall_seconds = time.perf_counter() - self.t0
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        engine, starting, self._engine, self.starting = self._engine, self.starting, None, None

        def stop() -> None:
            if engine is not None:
                engine.close()
            if starting is not None:  # started for nothing (every task was done before)
                starting.close()

        self._releasing = threading.Thread(target=stop, name="sbomp-engine-stop", daemon=True)
        self._releasing.start()

    def close(self) -> None:
        """Stop the engine (see :meth:`release`) and wait until it has stopped."""
        self.release()
        if self._releasing is not None:
            self._releasing.join()

    def check_shared(self, out: str | Path) -> None:
        """Prove that every worker sees the output folder ``out`` and runs the driver's
        versions (EngineError naming ``--out`` or the package otherwise)."""
        out = Path(out)
        probe = out / f".sweep-probe-{uuid.uuid4().hex}"
        probe.write_text("probe\n")
        try:
            view = self.engine.worker_view(probe.resolve())
        finally:
            probe.unlink(missing_ok=True)
        mine = versions()
        for worker, v in view.items():
            if not v["sees"]:
                raise EngineError(
                    f"--out: {out.resolve()} is not visible from worker {worker}; the output "
                    "folder must be on storage shared by the driver and every worker, at the "
                    "same path"
                )
            diff = {
                k: (mine[k], v["versions"].get(k)) for k in mine if v["versions"].get(k) != mine[k]
            }
            if diff:
                detail = ", ".join(f"{k} {a} here, {b} there" for k, (a, b) in diff.items())
                raise EngineError(f"--engine: worker {worker} runs other versions ({detail})")

    def run(self, fn: Callable[[Any], Any], tasks: Iterable[Task]) -> Iterator[Outcome]:
        """Yield the outcome of every task as it finishes (machine and input failures
        included), updating the progress bar and the report."""
        todo = list(tasks)
        keys = [t.key for t in todo]
        if len(set(keys)) != len(keys):
            raise ValueError("tasks: keys must be unique")
        self.report.tasks += len(todo)
        if not todo:
            return
        for o in self.engine.map_unordered(fn, todo):
            self.report.add(o)
            if self.bar is not None:
                note = self.describe(o) if self.describe is not None else ""
                if not o.ok:
                    note = f"{o.key} FAILED ({o.kind}): {o.error}"
                self.bar.update(note, retries=self.report.retries)
            yield o
        self.report.wall_seconds = time.perf_counter() - self.t0


# ------------------------------------------------------------------- command-line options


def add_engine_arguments(p: argparse.ArgumentParser, *, workers_flag: str | None = None) -> None:
    """``--engine local|dask`` and ``--address ADDR`` (the sweeps' common options)."""
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="local",
        help="who runs the tasks: local processes (default) or a Dask cluster "
        "(pip install -e '.[distributed]')",
    )
    p.add_argument(
        "--address",
        default=None,
        help="dask: the scheduler (tcp://HOST:8786 or a scheduler file); default: start a "
        "local cluster of --workers/--jobs single-threaded workers",
    )


def engine_from_args(args: argparse.Namespace, workers: int) -> EngineConfig:
    return EngineConfig(engine=args.engine, address=args.address, workers=workers)


__all__ = [
    "ENGINES",
    "Engine",
    "EngineConfig",
    "EngineError",
    "EngineStart",
    "Outcome",
    "Sweep",
    "SweepReport",
    "Task",
    "add_engine_arguments",
    "engine_from_args",
    "open_engine",
    "run_attempt",
    "versions",
]

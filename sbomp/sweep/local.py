"""``--engine local``: the tasks in spawned processes of this machine (or in the driver itself).

A process that dies (killed, out of memory) breaks a ``ProcessPoolExecutor``: every unfinished
task is then reported as a machine failure (the pool cannot say which one the dead process
held); the sweep's output of the finished tasks is kept, and a rerun resumes.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from sbomp.sweep import MACHINE, Engine, Outcome, Task, outcome_of, run_attempt, warm_worker


def _pool(workers: int) -> cf.ProcessPoolExecutor:
    from sbomp.workers import worker_init  # workers die with this process (CONVENTIONS 27)

    return cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=worker_init,
        initargs=(os.getpid(),),
    )


class LocalEngine(Engine):
    """``workers`` spawned processes; one worker runs the tasks in the driver process."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._warm_pool: cf.ProcessPoolExecutor | None = None

    def warm(self, modules: tuple[str, ...]) -> None:
        """Spawn the pool's processes now (one warm-up task each: the pool starts a process
        per task submitted while none is idle) and import ``modules`` in them; returns at once
        (the processes start in the background, and the warm-up tasks run before the sweep's)."""
        if self.workers <= 1 or self._warm_pool is not None:
            return
        self._warm_pool = _pool(self.workers)
        for _ in range(self.workers):
            self._warm_pool.submit(warm_worker, modules)

    def map_unordered(self, fn: Callable[[Any], Any], tasks: list[Task]) -> Iterator[Outcome]:
        warm, self._warm_pool = self._warm_pool, None
        if self.workers <= 1 or len(tasks) <= 1:
            if warm is not None:
                warm.shutdown(wait=True)
            for t in tasks:
                yield outcome_of(t.key, run_attempt(fn, t.payload))
            return
        pool = warm if warm is not None else _pool(min(self.workers, len(tasks)))
        clean = False
        try:
            futures = {pool.submit(run_attempt, fn, t.payload): t for t in tasks}
            for fut in cf.as_completed(futures):
                task = futures[fut]
                try:
                    att = fut.result()
                except BrokenProcessPool as e:
                    yield Outcome(task.key, MACHINE, error=f"worker process died: {e}")
                    continue
                yield outcome_of(task.key, att)
            clean = True
        finally:
            if not clean:  # interrupted: stop the running tasks now, not when they finish
                for p in list(getattr(pool, "_processes", {}).values()):
                    p.terminate()
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self._warm_pool is not None:  # warmed, never used
            self._warm_pool.shutdown(wait=True)
            self._warm_pool = None

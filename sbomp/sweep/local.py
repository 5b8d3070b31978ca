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

from sbomp.sweep import MACHINE, Engine, Outcome, Task, outcome_of, run_attempt


class LocalEngine(Engine):
    """``workers`` spawned processes; one worker runs the tasks in the driver process."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))

    def map_unordered(self, fn: Callable[[Any], Any], tasks: list[Task]) -> Iterator[Outcome]:
        if self.workers <= 1 or len(tasks) <= 1:
            for t in tasks:
                yield outcome_of(t.key, run_attempt(fn, t.payload))
            return
        ctx = multiprocessing.get_context("spawn")
        from sbomp.workers import worker_init  # workers die with this process (CONVENTIONS 27)

        pool = cf.ProcessPoolExecutor(
            max_workers=min(self.workers, len(tasks)),
            mp_context=ctx,
            initializer=worker_init,
            initargs=(os.getpid(),),
        )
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

"""The sweep executor's start, stop and cost accounting (issue 31): an engine started in the
background while the driver prepares, stopped in the background while it writes, and the
CPU-seconds of a task that runs part of its work in a helper thread."""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from sbomp.interrupt import run_interruptibly
from sbomp.sweep import EngineConfig, EngineStart, Sweep, Task, run_attempt, versions

BURN = 0.3  # CPU seconds a task burns in a helper thread


def _burn(seconds: float) -> float:
    t0 = time.thread_time()
    x = 0
    while time.thread_time() - t0 < seconds:
        x += 1
    return seconds


def _burn_in_helper(seconds: float) -> float:
    """A task that, on the main thread, does its work in sbomp.interrupt's helper thread."""
    return run_interruptibly(lambda: _burn(seconds), expected_seconds=10.0)


def test_cpu_seconds_count_the_helper_thread_of_a_task_on_the_main_thread() -> None:
    att = run_attempt(_burn_in_helper, BURN)
    assert att["ok"] and att["cpu"] >= 0.9 * BURN


def test_cpu_seconds_of_a_task_on_another_thread_are_that_threads() -> None:
    box: dict[str, Any] = {}
    idle = threading.Thread(target=time.sleep, args=(0.5,))  # another thread, not the task's
    idle.start()
    th = threading.Thread(target=lambda: box.update(att=run_attempt(_burn_in_helper, BURN)))
    th.start()
    th.join()
    idle.join()
    assert box["att"]["ok"] and box["att"]["cpu"] >= 0.9 * BURN


def test_versions_are_computed_once_and_not_shared_mutably() -> None:
    a = versions()
    a["sbomp_sources"] = "edited"
    assert versions()["sbomp_sources"] != "edited"


def test_an_engine_started_early_runs_the_sweep_of_a_late_one() -> None:
    cfg = EngineConfig("local", workers=2)
    tasks = [Task(f"t{i}", -i) for i in range(6)]
    with Sweep(cfg, total=6) as late:
        want = {o.key: o.value for o in late.run(abs, tasks)}
    starting = EngineStart(cfg, warm=("sbomp.sweep",))
    with Sweep(cfg, total=6, starting=starting) as early:
        outcomes = list(early.run(abs, tasks))
        assert early.report.workers == 2
    assert {o.key: o.value for o in outcomes} == want == {f"t{i}": i for i in range(6)}
    pids = {o.worker.rsplit(":", 1)[1] for o in outcomes}
    assert str(os.getpid()) not in pids and len(pids) <= 2  # the warmed pool's processes
    assert early.report.wall_seconds >= 0 and early.report.done == 6


def test_an_engine_started_for_nothing_is_stopped() -> None:
    starting = EngineStart(EngineConfig("local", workers=2), warm=("sbomp.sweep",))
    with Sweep(EngineConfig("local", workers=2), total=3, reused=3, starting=starting) as sw:
        assert list(sw.run(abs, [])) == []
    assert starting._engine is None  # closed: its warmed pool shut down


def test_a_released_sweep_keeps_its_report_and_stops_its_engine() -> None:
    sw = Sweep(EngineConfig("local", workers=2), total=3)
    assert sorted(o.value for o in sw.run(abs, [Task(str(i), -i) for i in range(3)])) == [0, 1, 2]
    sw.release()
    wall = sw.report.wall_seconds
    assert wall > 0 and sw._engine is None
    sw.close()
    assert sw.report.wall_seconds == wall  # the wall time ends at the release
    assert sw._releasing is not None and not sw._releasing.is_alive()

"""Ctrl-C during a long table build: run the numba kernel in a worker thread, wait interruptibly.

A numba kernel runs native code: Python's signal handlers run only between bytecodes of the
main thread, so a SIGINT that arrives while the main thread is inside a kernel takes effect
when the kernel returns (minutes for a large h_ST or oracle table). :func:`run_interruptibly`
runs the computation in a daemon worker thread and has the main thread wait on an event in
short slices; the table kernels are compiled with ``nogil=True``, so the main thread gets the
GIL, runs the handler and raises :class:`KeyboardInterrupt` within one slice
(CONVENTIONS 66).

The abandoned worker finishes its kernel in the background (a kernel cannot be stopped from
outside without a flag in its loops); its result is dropped. The CLI exits at once (130), which
ends the thread with the process.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

#: how long the main thread sleeps between checks for a signal [s]
POLL_SECONDS = 0.05
#: work expected to take less than this [s] runs directly: a thread hand-off costs 0.1-5 ms on
#: a loaded machine, more than a small table (h_DP: about 1 ms), and Ctrl-C waits at most this
DIRECT_BELOW_S = 0.25


def run_interruptibly(
    fn: Callable[[], T],
    expected_seconds: float | None = None,
    poll_seconds: float = POLL_SECONDS,
) -> T:
    """``fn()``, computed in a worker thread while the main thread stays responsive to signals.

    Returns what ``fn`` returns and raises what it raises (any exception, re-raised in the
    caller's thread). Called from a thread other than the main one (signals are delivered to
    the main thread only), from inside another :func:`run_interruptibly`, or with an
    ``expected_seconds`` [s] (an upper estimate) below :data:`DIRECT_BELOW_S`, it calls ``fn``
    directly.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn()
    if expected_seconds is not None and expected_seconds < DIRECT_BELOW_S:
        return fn()
    box: dict[str, object] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["value"] = fn()
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e
        finally:
            done.set()

    worker = threading.Thread(target=work, name="sbomp-table", daemon=True)
    worker.start()
    while not done.wait(poll_seconds):
        pass  # a signal handler raising KeyboardInterrupt leaves the loop here
    worker.join()
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["value"]  # type: ignore[return-value]


def table_seconds(sc: Any, name: str) -> float | None:
    """Upper estimate [s] of building heuristic table ``name`` (``dp``, ``mb``, ``st``,
    ``oracle``) of scenario ``sc``; None for other tables (h_ML's: not estimated)."""
    from sbomp.lattice import SECONDS_PER_OP, estimate_table_work

    if name not in ("dp", "mb", "st", "oracle"):
        return None
    return estimate_table_work(sc, (name,)) * SECONDS_PER_OP


__all__ = ["run_interruptibly", "table_seconds", "POLL_SECONDS", "DIRECT_BELOW_S"]

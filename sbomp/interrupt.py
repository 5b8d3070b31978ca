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
from typing import TypeVar

T = TypeVar("T")

#: how long the main thread sleeps between checks for a signal [s]
POLL_SECONDS = 0.05


def run_interruptibly(fn: Callable[[], T], poll_seconds: float = POLL_SECONDS) -> T:
    """``fn()``, computed in a worker thread while the main thread stays responsive to signals.

    Returns what ``fn`` returns and raises what it raises (any exception, re-raised in the
    caller's thread). Called from a thread other than the main one (signals are delivered to
    the main thread only), or from inside another :func:`run_interruptibly`, it calls ``fn``
    directly.
    """
    if threading.current_thread() is not threading.main_thread():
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


__all__ = ["run_interruptibly", "POLL_SECONDS"]

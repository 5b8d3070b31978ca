"""Worker processes that die with their parent (audit and dataset pools; CONVENTIONS 27).

A pool's worker blocks on a pipe from its parent; when the parent is killed (SIGKILL, OOM
killer) nothing closes that pipe's other end for the worker's own children and a spawned
worker can wait forever holding its memory. :func:`worker_init`, the pools' initializer:

* asks Linux to send the worker SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``,
  immediate even while a numba kernel holds the interpreter), and checks that the parent did
  not die before the request was made;
* starts a daemon thread that exits the worker when its parent id changes (re-parented), for
  platforms without prctl (within 0.5 s, once the interpreter runs);
* makes SIGINT end the worker quietly (``os._exit(130)``): on Ctrl-C the whole process group
  receives it, and the parent, which handles the interrupt and keeps finished work, should be
  the only one to report it (no KeyboardInterrupt or BrokenPipe tracebacks from workers).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from types import FrameType

PR_SET_PDEATHSIG = 1
#: seconds between the watch thread's looks at the parent id
WATCH_INTERVAL = 0.5


def _set_parent_death_signal() -> bool:
    """prctl(PR_SET_PDEATHSIG, SIGKILL) on Linux; False where it is unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(WATCH_INTERVAL)
        if os.getppid() != parent:
            os._exit(1)


def _quiet_interrupt(_signum: int, _frame: FrameType | None) -> None:
    os._exit(130)


def worker_init(parent: int) -> None:
    """Pool initializer: the worker dies with process ``parent`` (the pool's owner, whose
    ``os.getpid()`` is passed as the initializer's argument) and exits quietly on SIGINT."""
    _set_parent_death_signal()
    if os.getppid() != parent:  # the parent died before the request: nobody waits for us
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    signal.signal(signal.SIGINT, _quiet_interrupt)

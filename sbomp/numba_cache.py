"""numba's on-disk cache keyed by a hash of the package's sources (run by ``import sbomp``,
before any kernel is defined; see :func:`key_numba_cache`)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

_PACKAGE = Path(__file__).resolve().parent


def sources_hash(root: Path = _PACKAGE) -> str:
    """Hash of every Python source under ``root`` (relative names and contents)."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        try:
            h.update(f.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]


def key_numba_cache() -> None:
    """Cache compiled kernels under ``<base>/numba-<hash of the sources>``.

    numba keys a cached function by its own file's timestamp and its argument types only. A
    kernel compiled with code from another file (a called or inlined kernel: the A* kernel
    calls ``kernels.step_feasible``) keeps that code after the other file changes, so an edit
    of ``kernels.py`` left the cached search running the old rules. A folder per version of
    the sources makes every edit recompile everything. ``<base>`` is ``$NUMBA_CACHE_DIR``
    when set, else the package's ``__pycache__``; older ``numba-*`` folders there are
    removed. If the folder cannot be written numba falls back to its default places.
    """
    import numba

    user_dir = os.environ.get("NUMBA_CACHE_DIR", "")
    base = Path(user_dir) if user_dir else _PACKAGE / "__pycache__"
    target = base / f"numba-{sources_hash()}"
    try:
        target.mkdir(parents=True, exist_ok=True)
        for old in base.glob("numba-*"):
            if old != target and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return
    numba.config.CACHE_DIR = str(target)  # type: ignore[attr-defined]
    serialize_cache_writes()


@contextlib.contextmanager
def _exclusive(lock_path: str) -> Iterator[None]:
    """An exclusive advisory lock (``flock``) on ``lock_path`` across processes."""
    import fcntl

    with open(lock_path, "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def serialize_cache_writes() -> None:
    """Make numba's cache writes safe when several processes compile at once.

    numba (0.68) saves a compiled overload by reading the index, picking the first free data
    file number, writing the index, then the data file, with no lock. Two processes compiling
    two signatures of one kernel at once (xdist workers and Dask workers on a cold cache) can
    both pick ``.1.nbc``: the index then maps one signature to the other's machine code, which
    numba loads without a check (a race of the same family as numba issue 10128, GUFunc
    caching, where the maintainers proposed a file lock). ``astar`` has two signatures (a
    C-contiguous and a broadcast heuristic table): code for one run on the other reads the
    wrong cells. The probable cause of a dataset shard that once differed from the local one
    in CI (not reproduced; a test shows the unlocked race). Holding an ``flock`` on
    ``<index>.lock`` around the whole save keeps every index entry pointing at its own data;
    readers need no lock (each file is replaced atomically, a data file not yet written reads
    as a miss). Installed once, by :func:`key_numba_cache`.
    """
    from numba.core import caching

    cls: Any = caching.IndexDataCacheFile
    if getattr(cls.save, "_sbomp_serialized", False):
        return
    unlocked = cls.save

    def save(self: Any, key: Any, data: Any) -> None:
        with _exclusive(self._index_path + ".lock"):
            unlocked(self, key, data)

    save._sbomp_serialized = True  # type: ignore[attr-defined]
    save.__doc__ = unlocked.__doc__
    cls.save = save

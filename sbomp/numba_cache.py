"""numba's on-disk cache keyed by a hash of the package's sources (run by ``import sbomp``,
before any kernel is defined; see :func:`key_numba_cache`)."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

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

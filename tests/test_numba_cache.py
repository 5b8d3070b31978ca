"""The numba cache is keyed by the package's sources (sbomp/numba_cache.py)."""

from __future__ import annotations

import multiprocessing
import shutil
from pathlib import Path
from typing import Any

import numba

import sbomp
from sbomp.numba_cache import sources_hash


def test_cache_folder_is_keyed_by_the_sources() -> None:
    folder = Path(numba.config.CACHE_DIR)
    assert folder.name == f"numba-{sources_hash()}"
    assert folder.is_dir()


def test_any_source_edit_changes_the_key(tmp_path: Path) -> None:
    root = tmp_path / "pkg"
    shutil.copytree(
        Path(sbomp.__file__).parent, root, ignore=shutil.ignore_patterns("__pycache__", "data")
    )
    before = sources_hash(root)
    assert sources_hash(root) == before
    kernels = root / "kernels.py"
    kernels.write_text(kernels.read_text() + "\n# edited\n")
    edited = sources_hash(root)
    assert edited != before
    kernels.rename(root / "kernels_renamed.py")  # same contents under another name
    assert sources_hash(root) not in (before, edited)


def _save_many(args: tuple[str, int, int, Any]) -> None:
    """One process saving ``count`` signatures of one fake kernel into a shared cache."""
    folder, worker, count, barrier = args
    from numba.core.caching import IndexDataCacheFile

    import sbomp  # noqa: F401  (installs the serialized save)

    cache = IndexDataCacheFile(folder, "kernel.f-1.py311", source_stamp=("stamp", 1))
    barrier.wait()
    for n in range(count):
        cache.save((f"sig-{worker}-{n}", "cpu"), (worker, n))


def test_concurrent_cache_writes_keep_every_entry_on_its_own_data(tmp_path: Path) -> None:
    """Four processes save 40 signatures each into one index at once (numba issue 10128):
    every index entry must load the data saved for it (unlocked, entries share data files)."""
    from numba.core.caching import IndexDataCacheFile

    ctx = multiprocessing.get_context("spawn")
    workers, count = 4, 40
    barrier = ctx.Manager().Barrier(workers)
    with ctx.Pool(workers) as pool:
        pool.map(_save_many, [(str(tmp_path), w, count, barrier) for w in range(workers)])
    cache = IndexDataCacheFile(str(tmp_path), "kernel.f-1.py311", source_stamp=("stamp", 1))
    index = cache._load_index()  # noqa: SLF001 (numba's own index, read to check it)
    assert len(index) == workers * count
    for (sig, _target), _name in index.items():
        _, w, n = sig.split("-")
        assert cache.load((sig, "cpu")) == (int(w), int(n)), sig

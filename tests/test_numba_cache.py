"""The numba cache is keyed by the package's sources (sbomp/numba_cache.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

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

"""The numba cache is keyed by the package's sources (sbomp/__init__.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numba

import sbomp


def test_cache_folder_is_keyed_by_the_sources() -> None:
    folder = Path(numba.config.CACHE_DIR)
    assert folder.name == f"numba-{sbomp._sources_hash()}"
    assert folder.is_dir()


def test_any_source_edit_changes_the_key(tmp_path: Path) -> None:
    root = tmp_path / "pkg"
    shutil.copytree(
        Path(sbomp.__file__).parent, root, ignore=shutil.ignore_patterns("__pycache__", "data")
    )
    before = sbomp._sources_hash(root)
    assert sbomp._sources_hash(root) == before
    kernels = root / "kernels.py"
    kernels.write_text(kernels.read_text() + "\n# edited\n")
    edited = sbomp._sources_hash(root)
    assert edited != before
    kernels.rename(root / "kernels_renamed.py")  # same contents under another name
    assert sbomp._sources_hash(root) not in (before, edited)

"""The CLI's shared helpers, used by every subcommand's module (``sbomp.cli``,
``sbomp.simulate_cli``, ``sbomp.learning.cli``, ``verification.audit_cli``): the heuristic and
anchor names a command line may give, opening the scenarios a positional argument names,
option types for argparse, output paths, broken pipes and interrupts (CONVENTIONS 27).

The option types refuse what no run can mean (negative, NaN or infinite budgets, zero
workers); argparse reports them as ``error: argument --NAME: RULE`` with exit code 2. Output
paths are checked before any work: an existing folder for a file, an existing parent folder,
a folder (not a file) for ``--out`` folders.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: exit code of a run stopped by SIGINT (128 + SIGINT), as a shell reports it
EXIT_INTERRUPTED = 130

#: the heuristics a command line can name: ``sbomp.planner.HEURISTICS`` but ``table`` (a table
#: given in Python); a test compares the two
HEURISTIC_CHOICES = ("zero", "dp", "mb", "st", "oracle", "weighted", "dps", "clamped-oracle", "ml")
#: the anchors of the bounded heuristics' band (``sbomp.planner.ANCHORS``)
ANCHOR_CHOICES = ("dp", "st")


class UsageError(Exception):
    """A user-input problem reported with exit code 2 (by :func:`sbomp.cli.main`)."""


def _number(text: str, kind: type) -> float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def float_at_least(lo: float, *, open_lo: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite float >= lo (> lo when ``open_lo``)."""

    def parse(text: str) -> float:
        value = float(_number(text, float))
        if value < lo or (open_lo and value == lo):
            raise argparse.ArgumentTypeError(
                f"must be {'>' if open_lo else '>='} {lo:g}, got {text}"
            )
        return value

    return parse


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: an integer >= lo."""

    def parse(text: str) -> int:
        value = int(_number(text, int))
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text}")
        return value

    return parse


def output_file(path: str, option: str) -> None:
    """Refuse (ValueError naming ``option``) an output file that is a folder or whose folder
    does not exist; nothing is created."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option}: {path} is a directory (expected a file name)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{option}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{option}: folder {parent} is not writable")


def output_folder(path: str, option: str) -> None:
    """Refuse an output folder that exists as a file, or whose parent folder does not exist
    (the folder itself is created by the command)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option}: {path} is a file (expected a folder)")
    if not p.exists():
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise ValueError(f"{option}: folder {parent} does not exist")


def open_scenarios(spec: str) -> list[Any]:
    """The scenarios ``spec`` names: ``builtin`` (the built-in suite), a folder (its scenario and
    CommonRoad files, :func:`sbomp.batch.folder_scenarios`), or one scenario (a JSON file,
    ``builtin:NAME`` or a CommonRoad XML, :func:`sbomp.api.open_scenario`)."""
    if spec == "builtin":
        from sbomp.suite import builtin_scenarios

        return builtin_scenarios()
    if Path(spec).is_dir():  # a folder of scenario / CommonRoad files (issue 29)
        from sbomp.batch import folder_scenarios

        return folder_scenarios(spec)
    from sbomp.api import open_scenario

    return [open_scenario(spec)]


def silence_broken_stdout() -> None:
    """After EPIPE on stdout (the reader went away, e.g. ``| head -1``): point stdout at
    /dev/null so that the interpreter's final flush does not fail again (Python's documented
    recipe, docs.python.org/3/library/signal.html#note-on-sigpipe)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def is_interrupt(e: BaseException) -> bool:
    """True for a KeyboardInterrupt, also one that numba wrapped into a SystemError when it
    arrived inside a kernel's object-mode block (its clock)."""
    seen = 0
    x: BaseException | None = e
    while x is not None and seen < 10:
        if isinstance(x, KeyboardInterrupt):
            return True
        x = x.__cause__ or x.__context__
        seen += 1
    return False

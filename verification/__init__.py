"""The verification suite: independent checker, properties, audit, users' heuristics.

``verification.check_heuristic`` (:func:`verification.heuristic_check.check_heuristic`) is
imported on first use, so that ``import verification.checker`` stays free of the planner.
"""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    if name in ("check_heuristic", "HeuristicReport"):
        from verification import heuristic_check

        return getattr(heuristic_check, name)
    raise AttributeError(f"module 'verification' has no attribute {name!r}")

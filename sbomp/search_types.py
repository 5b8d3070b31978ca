"""The named types of a search (issue 33): its incumbent rule and what it returns, by name.

The kernel (:func:`sbomp.astar.astar`) returns a plain tuple (numba's);
:meth:`sbomp.planner.PlanningInstance.search` wraps it here at the Python boundary, so that no
caller reads a result by position.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class SearchCounts(NamedTuple):
    """The kernel's counters: nodes expanded, successors generated, closed nodes reopened,
    nodes stored; ``incumbent_walk`` 1 when the goal node's plan continues with a known walk
    (the incumbent rule, CONVENTIONS 20: the caller rebuilds it)."""

    expanded: int
    generated: int
    reopened: int
    nodes: int
    incumbent_walk: int


class SearchResult(NamedTuple):
    """One search: ``status`` (:data:`sbomp.astar.STATUS_FOUND`, ``STATUS_INFEASIBLE``,
    ``STATUS_BUDGET``), the ``goal`` node (-1: none), per node its state ``keys`` (-1: the
    start), path cost ``g`` [J], ``parent``, first-step acceleration ``acc`` [m/s^2], the lane
    change ``lcs`` its step starts, terminal cost ``term`` [J] (-1: not terminal) and expansion
    rank ``order`` (-1: never expanded); the ``counts``, the certified ``lower_bound`` [J] and
    the search's wall time ``seconds``."""

    status: int
    goal: int
    keys: np.ndarray
    g: np.ndarray
    parent: np.ndarray
    acc: np.ndarray
    lcs: np.ndarray
    term: np.ndarray
    order: np.ndarray
    counts: SearchCounts
    lower_bound: float
    seconds: float


def search_result(raw: tuple[Any, ...], seconds: float) -> SearchResult:
    """The :class:`SearchResult` of the kernel's raw tuple and its wall time [s]."""
    status, goal, keys, g, parent, acc, lcs, term, order, counts, lb = raw
    return SearchResult(
        int(status),
        int(goal),
        keys,
        g,
        parent,
        acc,
        lcs,
        term,
        order,
        SearchCounts(*(int(x) for x in counts)),
        float(lb),
        float(seconds),
    )


class IncumbentRule(NamedTuple):
    """The incumbent rule of a search (CONVENTIONS 20; :func:`sbomp.astar.astar`): the known
    plans ``plan_memo`` (U + 1 per state, written by the ordering heuristic as it evaluates),
    the bound ``epsilon``, the ``cleanup`` share in [0, 1] (the focal policy: that share of the
    expansions after the first incumbent take the node of least g + h_bound), the
    ``initial`` incumbent's cost [J] (a plan from the start known before the search; inf:
    none) and the walk probes' ``probe_every`` (0: never)."""

    plan_memo: np.ndarray
    epsilon: float
    cleanup: float = 0.0
    initial: float = np.inf
    probe_every: int = 0

    def checked(self) -> IncumbentRule:
        """The rule, its numbers checked (a ValueError naming the field) and typed."""
        if not 0.0 <= self.cleanup <= 1.0:
            raise ValueError(f"cleanup: must lie in [0, 1], got {self.cleanup}")
        if self.probe_every < 0:
            raise ValueError(f"probe_every: must be >= 0, got {self.probe_every}")
        if not self.epsilon >= 1.0:
            raise ValueError(f"epsilon: must be >= 1, got {self.epsilon}")
        return IncumbentRule(
            self.plan_memo,
            float(self.epsilon),
            float(self.cleanup),
            float(self.initial),
            int(self.probe_every),
        )

"""Best-first search over the exact integer lattice, in numba, made of named parts.

* **open list** (:mod:`sbomp.open_list`): the f-heap, ordered by the policy's key, and with
  the incumbent rule the LB-heap by g + h_bound, whose top is the certified lower bound;
* **expansion** (:func:`_expand`): the successor iterator :func:`sbomp.successors.successors`
  (shared with every other user of successors, the learned rollout included), duplicate
  detection through the state index (:mod:`sbomp.state_index`), reopening or ARA*'s INCONS;
* a **selection policy** (:mod:`sbomp.selection`): a named tuple whose type specialises the
  kernel at compile time (A*, weighted A*, the focal/EES cleanup policy, ...);
* the **termination rule**: the goal (a terminal node on top of OPEN), the incumbent proven
  within eps times the lower bound (CONVENTIONS 20), or a budget (expansions, seconds;
  :func:`sbomp.expansion.budget_spent`).

Tables are read through :func:`sbomp.table_access.lookup`: ``h_order`` (the heuristic that
orders OPEN) and ``h_bound`` (admissible: it prunes dead ends, where it is inf, and yields the
certified lower bound), both indexed ``[i, lane, c, j, k]``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba
import numpy as np

from sbomp.expansion import now, uses_incumbent
from sbomp.kernels import start_safe
from sbomp.node_store import (
    BEST_TERM,
    BEST_TERM_COST,
    EXPANDED,
    GOAL,
    INC_COST,
    LB_SIZE,
    N_COUNTS,
    N_NODES,
    NEXT,
    SIZE,
    STATUS,
    STATUS_BUDGET,
    STATUS_FOUND,
    STATUS_INFEASIBLE,
    WALK,
    grown_workspace,
    new_workspace,
)
from sbomp.search_types import IncumbentRule
from sbomp.selection import BestFirst, Focal, run_policy
from sbomp.state_index import index_with_room
from sbomp.successors import successor_room
from sbomp.table_access import lookup

INF = np.inf

__all__ = [
    "STATUS_BUDGET",
    "STATUS_FOUND",
    "STATUS_INFEASIBLE",
    "SearchSettings",
    "SearchSpec",
    "SearchTables",
    "astar",
    "search_spec",
    "state_index_size",
]


class SearchTables(NamedTuple):
    """The tables a search reads: ``vfree`` the terminal cost [J] (``[j, k]``), ``h_order``
    (an array or another table type, :func:`sbomp.table_access.lookup`) and ``h_bound`` (an
    admissible array), both [J] indexed ``[i, lane, c, j, k]``."""

    vfree: np.ndarray
    h_order: Any
    h_bound: np.ndarray


class KernelRule(NamedTuple):
    """The incumbent rule as the kernel reads it (:class:`sbomp.search_types.IncumbentRule`
    without the focal policy's fields): ``plan_memo`` (U + 1 per state; 0: none), ``epsilon``
    (0: no rule) and the ``initial`` incumbent [J]."""

    plan_memo: np.ndarray
    epsilon: float
    initial: float


class SearchSettings(NamedTuple):
    """``reopen`` closed nodes whose g improves (else ARA*'s INCONS); ``exhaust``: run until
    OPEN is empty (the dataset's Algorithm 1); ``defer`` the reads of h_order to the top of
    OPEN (CONVENTIONS 18; h_order >= h_bound required); the budgets ``max_expansions`` and
    ``max_seconds`` [s]."""

    reopen: bool
    exhaust: bool
    defer: bool
    max_expansions: int
    max_seconds: float


class SearchSpec(NamedTuple):
    """What to search with: the selection ``policy`` (:mod:`sbomp.selection`), the incumbent
    ``rule`` (:class:`KernelRule`) and the ``settings`` (:class:`SearchSettings`)."""

    policy: Any
    rule: KernelRule
    settings: SearchSettings


def state_index_size(L) -> int:  # type: ignore[no-untyped-def]
    """Number of cells of the dense state index (every lattice state, terminal layer included)."""
    return int((L.i_horizon + 1) * L.n_lanes * L.n_lc * L.n_j * L.n_k)


@numba.njit(cache=True)
def _finish(W, use_inc, exhaust):  # type: ignore[no-untyped-def]
    """The search's result tuple, after it stopped (an empty OPEN: the cheapest terminal)."""
    _open_exhausted(W)
    return _result(W, _certified_lower_bound(W, use_inc, exhaust))


@numba.njit(cache=True, inline="always")
def _certified_lower_bound(W, use_inc, exhaust):  # type: ignore[no-untyped-def]
    """min over OPEN and INCONS of g + h_bound, and the plan's own cost (exhaust: the
    cheapest terminal found). With the incumbent rule the LB-heap holds every open node (the
    f-heap may have stopped being filled)."""
    N, O, ints, fl = W.nodes, W.open, W.ints, W.floats
    if exhaust:
        return fl[BEST_TERM_COST]
    lb = INF
    goal = ints[GOAL]
    if ints[STATUS] == STATUS_FOUND:
        lb = N.g[goal] + N.term[goal] if ints[WALK] == 0 else fl[INC_COST]
    n_open = ints[LB_SIZE] if use_inc else ints[SIZE]
    for q in range(n_open):
        n0 = O.lb_node[q] if use_inc else O.node[q]
        if not N.closed[n0] and (O.lb_g[q] if use_inc else O.g[q]) == N.g[n0]:
            val = N.g[n0] + (N.term[n0] if N.term[n0] >= 0.0 else N.hb[n0])
            lb = min(lb, val)
    for n0 in range(ints[N_NODES]):
        if N.incons[n0]:
            lb = min(lb, N.best_g[n0] + (N.term[n0] if N.term[n0] >= 0.0 else N.hb[n0]))
    return lb


@numba.njit(cache=True, inline="always")
def _open_exhausted(W):  # type: ignore[no-untyped-def]
    """A search that emptied OPEN without stopping returns the cheapest terminal found."""
    if W.ints[STATUS] == STATUS_INFEASIBLE and W.ints[BEST_TERM] >= 0:
        W.ints[GOAL] = W.ints[BEST_TERM]
        W.ints[STATUS] = STATUS_FOUND


@numba.njit(cache=True)
def _result(W, lb):  # type: ignore[no-untyped-def]
    N, n = W.nodes, W.ints[N_NODES]
    stats = W.ints[:N_COUNTS].copy()
    return (
        W.ints[STATUS],
        W.ints[GOAL],
        N.keys[:n],
        N.g[:n],
        N.parent[:n],
        N.acc[:n],
        N.lcs[:n],
        N.term[:n],
        N.order[:n],
        stats,
        lb,
    )


_NO_MEMO = np.zeros((1, 1, 1, 1, 1))


def search_spec(
    weight: float,
    options: Any,
    *,
    exhaust: bool = False,
    defer: bool = False,
    rule: IncumbentRule | None = None,
    policy: Any = None,
) -> Any:
    """The kernel's :class:`sbomp.astar.SearchSpec` of a search: the selection ``policy``
    (a policy of :mod:`sbomp.selection`; None: the focal policy where ``rule`` has a cleanup
    share, else best-first with ``weight``), the
    incumbent ``rule`` (None: none) and the settings of ``options``
    (:class:`sbomp.planner.SearchOptions`: reopen, budgets)."""
    settings = SearchSettings(
        bool(options.reopen),
        bool(exhaust),
        bool(defer),
        int(options.max_expansions),
        float(options.max_seconds),
    )
    if rule is None:
        kernel_rule = KernelRule(_NO_MEMO, 0.0, np.inf)
        return SearchSpec(policy or BestFirst(float(weight)), kernel_rule, settings)
    r = rule.checked()
    kernel_rule = KernelRule(r.plan_memo, r.epsilon, r.initial)
    if policy is None:
        policy = Focal(r.cleanup, r.probe_every) if r.cleanup > 0.0 else BestFirst(float(weight))
    return SearchSpec(policy, kernel_rule, settings)


@numba.njit(cache=True)
def _order_view(table):  # type: ignore[no-untyped-def]
    """The view the search reads of an ordering table (:func:`lookup`; a function of its
    own, so that the kernel calls no ``inline="always"`` overload: docs/numba.md)."""
    return lookup(table)


@numba.njit(cache=True)
def _unsafe_start(W):  # type: ignore[no-untyped-def]
    """The result of a search whose start is unsafe: infeasible, nothing expanded."""
    W.ints[EXPANDED] = 0
    return _result(W, INF)


@numba.njit(cache=True)
def astar(L, tables, index, spec):  # type: ignore[no-untyped-def]
    """Search the lattice ``L`` from its exact start with the ``tables``
    (:class:`SearchTables`) and ``spec`` (:class:`SearchSpec`: policy, incumbent rule,
    settings). ``index`` is the state index (a zeroed int32 array with one cell per lattice
    state, :func:`state_index_size`, or a :class:`sbomp.state_index.HashIndex`).

    Returns ``(status, goal, keys, g, parent, acc, lcs, term, order, counts, lower_bound)``
    (:class:`sbomp.search_types.SearchResult` names them): the goal node (-1: none; with the
    incumbent rule possibly a non-terminal node whose plan continues with a known walk,
    ``counts[4]`` = 1, or the start, whose plan is the initial incumbent's), per node its
    state key (-1: the start), path cost g [J], parent, first-step acceleration [m/s^2], the
    lane change its step starts, terminal cost [J] (-1: not terminal), expansion rank (-1:
    never), the counts (:mod:`sbomp.node_store`'s first six slots) and the certified lower
    bound [J]. With ``exhaust`` the search runs until OPEN is empty; ``goal`` is then the
    cheapest terminal found."""
    t_start = now()
    use_inc = uses_incumbent(spec.rule, spec.settings)
    initial = spec.rule.initial if use_inc and spec.rule.initial < INF else INF
    W = new_workspace(L, 1 << 10, use_inc, initial)
    if not start_safe(L):
        return _unsafe_start(W)
    T = SearchTables(tables.vfree, _order_view(tables.h_order), tables.h_bound)
    room = successor_room(L)
    while True:
        # the policy's loop runs until the search stops or the arrays must grow: they never
        # grow inside it (docs/numba.md, reference counts)
        run_policy(spec.policy, L, T, W, index, spec, t_start)
        if W.ints[NEXT] < 0:
            break
        W = grown_workspace(W, room, use_inc)
        index = index_with_room(index, room)
    return _finish(W, use_inc, spec.settings.exhaust)

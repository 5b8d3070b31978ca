"""The start certificate: a plan proven optimal by the anchor's own walk, without a search.

At the exact start state the anchor gives a lower bound on C*,

    LB = min over feasible first steps n1 of  g(n1) + h_A(n1)      (terminal cost if n1 ends),

and the anchor's own-lane greedy walk (:func:`sbomp.learning.features.own_walk`: at each step
the first feasible action in the order of step cost + h_A of the successor, no lane change
started) from a first step n1 is a feasible plan of cost U(n1) = g(n1) + U_own(n1). Where
U(n1) <= LB (1 + :data:`sbomp.learning.features.CERT_TOL`) that plan is optimal, since
LB <= C* <= U(n1). The first steps are tried in the order of g + h_A, among those whose
g + h_A is within the tolerance of LB (at most :data:`MAX_TRIES`).

This is where h_ML starts (CONVENTIONS 19): where the anchor already leads straight to the
goal, the walk is the plan, at the price of one greedy step per layer (A* with the anchor, and
weighted A*, pay a whole expansion per layer: every successor's rules checked and queued).
The walks are :func:`sbomp.learning.features.walk_steps`, memoised as :func:`own_walk`
memoises them, so a search that follows an uncertified start reads them back for free.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba
import numpy as np

from sbomp.kernels import NO_REFCOUNT, start_safe
from sbomp.learning.features import CERT_TOL, anchor_value, walk_steps
from sbomp.learning.unmanaged import unmanaged
from sbomp.successors import successor_buffer, successor_room, successors

INF = np.inf
#: first steps whose own walk is tried (in the order of g + h_A)
MAX_TRIES = 3


class Certificate(NamedTuple):
    """A start certificate (:func:`_start_certificate`): ``certified`` (U <= LB (1 +
    CERT_TOL)), ``lower`` LB and ``upper`` U [J], the ``first`` step (int [4]: action column,
    next lane, next code, lane change started), the walk's states ``path`` (int [n, 5]), its
    accelerations ``acc`` [m/s^2] and step costs ``step_cost`` [J], and the terminal cost
    ``tail`` [J] of its last state."""

    certified: bool
    lower: float
    upper: float
    first: np.ndarray
    path: np.ndarray
    acc: np.ndarray
    step_cost: np.ndarray
    tail: float


def start_certificate(L: Any, A: Any, eps: float = 1.0) -> Certificate:
    """The start certificate of lattice ``L`` with the anchor context ``A``
    (:func:`_start_certificate`), as a :class:`Certificate`."""
    ok, lower, upper, *rest = _certificate_unmanaged(L, A, float(eps))
    return Certificate(bool(ok), float(lower), float(upper), *rest)


@numba.njit(cache=True)
def _certificate_unmanaged(L, A, eps):  # type: ignore[no-untyped-def]
    """:func:`_start_certificate`, its walks reading the lattice and the anchor context
    without reference counts (:mod:`sbomp.learning.unmanaged`; the returned arrays are the
    kernel's own)."""
    return _start_certificate(unmanaged(L), unmanaged(A), eps)


@numba.njit(**NO_REFCOUNT)
def _first_steps(L, A, S, lb, cand, cand_g, cand_tc):  # type: ignore[no-untyped-def]
    """The search's expansion of the start (:mod:`sbomp.astar`), its bound the anchor's
    value: per feasible first step q < n (returned) ``lb`` = g + h_A [J], ``cand`` (column,
    lane, code, started change, j1, k1), ``cand_g`` its cost [J] and ``cand_tc`` its terminal
    cost [J] (-1: none)."""
    n = 0
    for q in range(successors(L, A.vfree, None, True, (0, L.lane0, 0, 0, 0), S)):
        j1, k1, sd, tc = S.j[q], S.k[q], S.starts[q], S.term[q]
        hbv = tc if tc >= 0.0 else anchor_value(A, 1, j1, k1)
        if hbv == INF:
            continue
        g1 = S.cost[q] + (L.lc_cost if sd != 0 else 0.0)
        lb[n] = g1 + hbv
        cand[n, 0] = S.col[q]
        cand[n, 1] = S.lane[q]
        cand[n, 2] = S.code[q]
        cand[n, 3] = sd
        cand[n, 4] = j1
        cand[n, 5] = k1
        cand_g[n] = g1
        cand_tc[n] = tc
        n += 1
    return n


@numba.njit(cache=True)
def _start_certificate(L, A, eps):  # type: ignore[no-untyped-def]
    """The start certificate: (certified, LB [J], U [J], first step, walk).

    ``eps`` > 1 (the incumbent rule, CONVENTIONS 20): where no walk certifies, the walks from
    the other first steps with g + h_A <= eps LB follow, in that order, until one costs
    U <= eps LB (a plan within the bound; the caller checks U against eps LB).

    First step: int64 [4] (first action's column, next lane, next code, lane change started)
    and its state (1, lane, code, j1, k1) as the walk's row 0. Walk: the states reached,
    int64 [n, 5], their accelerations [m/s^2] and step costs [J] (row 0: the first step;
    its cost includes the lane-change cost), and the terminal cost [J] of the last state.
    U is the walk's cost summed from the start, as the search sums g. ``certified``:
    U <= LB (1 + CERT_TOL). LB is inf when no first step is feasible; U is inf when no walk
    tried reaches the horizon.
    """
    n_rows = L.i_horizon
    best_states = np.zeros((n_rows, 5), dtype=np.int64)
    best_acc = np.zeros(n_rows)
    best_cost = np.zeros(n_rows)
    first = np.zeros(4, dtype=np.int64)
    if not start_safe(L):
        return False, INF, INF, first, best_states[:0], best_acc[:0], best_cost[:0], INF
    n_max = successor_room(L)
    lb = np.empty(n_max)
    cand = np.empty((n_max, 6), dtype=np.int64)  # col, lane, code, start dir, j1, k1
    cand_g = np.empty(n_max)
    cand_tc = np.empty(n_max)
    n = _first_steps(L, A, successor_buffer(L), lb, cand, cand_g, cand_tc)
    if n == 0:
        return False, INF, INF, first, best_states[:0], best_acc[:0], best_cost[:0], INF
    lb_min = INF
    for q in range(n):
        lb_min = min(lb_min, lb[q])
    order = np.argsort(lb[:n], kind="mergesort")  # stable: ties keep the kernel's order
    states = np.zeros((n_rows, 5), dtype=np.int64)
    acc = np.zeros(n_rows)
    cost = np.zeros(n_rows)
    best_u = INF
    best_n = 0
    best_tail = INF
    exact = lb_min * (1.0 + CERT_TOL)
    within = max(exact, eps * lb_min)
    tried = 0
    for r in range(n):
        q = order[r]
        if lb[q] > within:
            break
        if lb[q] <= exact:
            if tried == MAX_TRIES:
                continue
            tried += 1
        elif best_u <= within:
            break  # (a walk within the bound is known: no need to look further)
        states[0, 0] = 1
        states[0, 1] = cand[q, 1]
        states[0, 2] = cand[q, 2]
        states[0, 3] = cand[q, 4]
        states[0, 4] = cand[q, 5]
        acc[0] = L.first_a[cand[q, 0]]
        cost[0] = cand_g[q]
        steps = 1
        tail = cand_tc[q]
        if tail < 0.0:
            state1 = (np.int64(1), cand[q, 1], cand[q, 2], cand[q, 4], cand[q, 5])
            m, tail, _ = walk_steps(L, A, state1, False, states[1:], acc[1:], cost[1:])
            steps += m
        if not tail < INF:
            continue
        u = 0.0
        for p in range(steps):
            u += cost[p]
        u += tail
        if u < best_u:
            best_u = u
            best_n = steps
            best_tail = tail
            first[:] = cand[q, :4]
            best_states[:steps] = states[:steps]
            best_acc[:steps] = acc[:steps]
            best_cost[:steps] = cost[:steps]
        if u <= exact:
            break
    ok = best_u <= exact
    return (
        ok,
        lb_min,
        best_u,
        first,
        best_states[:best_n],
        best_acc[:best_n],
        best_cost[:best_n],
        best_tail,
    )

"""The successor iterator: every feasible step from one lattice state, in numba.

One function, :func:`successors`, enumerates the steps of a state (the exact start's first
steps or the lattice's actions, times the lane transitions), drops those that leave the grid,
reach a dead end of the time horizon, meet an infinite ``h_bound`` or break a rule of the step
(:func:`sbomp.kernels.step_feasible`), and writes the others into a :class:`Successors`
buffer in a fixed order (action column, then lane transition). Every search over the lattice
reads it: the A* kernel (:mod:`sbomp.astar`) and the learned rollout
(:mod:`sbomp.learning.rollout`), so their steps, costs and orders of ties are the same.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sbomp.kernels import (
    NO_REFCOUNT,
    LaneMove,
    Motion,
    Origin,
    action_step,
    lane_transitions,
    node_motion,
    step_feasible,
    terminal_cost,
)

INF = np.inf


class Successors(NamedTuple):
    """A buffer of successors (one row per feasible step, :func:`successors` fills the first
    n): the action column ``col`` (of the lattice's actions, or of the start's first steps),
    the next ``lane``, lane-change ``code``, station ``j`` and speed ``k`` indices, the
    step's acceleration ``acc`` [m/s^2] and energy ``cost`` [J] (without the lane-change cost
    ``L.lc_cost``, due where the step ``starts`` a change: -1, 0, +1; callers add it, in
    their own order of the sum), the terminal cost ``term`` [J] (-1: not terminal)
    and ``bound``, h_bound at the successor [J] (its terminal cost when terminal; 0 where no
    h_bound is given). ``tr_*`` are the lane transitions' scratch rows."""

    col: np.ndarray
    lane: np.ndarray
    code: np.ndarray
    j: np.ndarray
    k: np.ndarray
    acc: np.ndarray
    cost: np.ndarray
    starts: np.ndarray
    term: np.ndarray
    bound: np.ndarray
    tr_lane: np.ndarray
    tr_code: np.ndarray
    tr_start: np.ndarray


@numba.njit(cache=True)
def successor_room(L):  # type: ignore[no-untyped-def]
    """The most successors a state can have: action columns times 3 lane transitions."""
    return 3 * max(L.m_hi - L.m_lo + 1, L.first_k.shape[0])


@numba.njit(cache=True)
def successor_buffer(L):  # type: ignore[no-untyped-def]
    """An empty :class:`Successors` buffer with room for any state's successors."""
    n = successor_room(L)
    return Successors(
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.float64),
        np.zeros(n, dtype=np.float64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.float64),
        np.zeros(n, dtype=np.float64),
        np.zeros(3, dtype=np.int64),
        np.zeros(3, dtype=np.int64),
        np.zeros(3, dtype=np.int64),
    )


@numba.njit(**NO_REFCOUNT)
def successors(L, vfree, h_bound, at_start, state, out):  # type: ignore[no-untyped-def]
    """Write the feasible steps from ``state`` = (i, lane, c, j, k) into ``out`` (a
    :class:`Successors`); returns their number. ``at_start``: the state is the exact start
    (its first steps; ``state``'s j and k are then ignored). ``vfree`` is the terminal cost
    table (a horizon state of infinite cost is a dead end); ``h_bound`` an admissible table
    indexed [i, lane, c, j, k] whose infinite cells are dead ends, or None (no pruning)."""
    i, lane, c, j, k = state
    s, v, n_act = node_motion(L, at_start, j, k)
    origin = Origin(i, lane, c, s, v)
    n_tr = lane_transitions(L, lane, c, out.tr_lane, out.tr_code, out.tr_start)
    n = 0
    for col in range(n_act):
        j1, k1, a, step_cost, ok = action_step(L, at_start, j, k, col)
        if not ok:
            continue
        tc = terminal_cost(L, i + 1, j1, k1, vfree)
        if tc == INF:
            continue  # a time-horizon state from which the goal is unreachable: a dead end
        motion = Motion(a, L.s_base + j1 * L.ds, j1, k1)
        for q in range(n_tr):
            nl, nc, sd = out.tr_lane[q], out.tr_code[q], out.tr_start[q]
            hbv = 0.0
            if tc >= 0.0:
                hbv = tc
            elif h_bound is not None:
                hbv = h_bound[i + 1, nl, nc, j1, k1]
                if hbv == INF:
                    continue
            if not step_feasible(L, origin, motion, LaneMove(nl, nc, sd)):
                continue
            out.col[n] = col
            out.lane[n] = nl
            out.code[n] = nc
            out.j[n] = j1
            out.k[n] = k1
            out.acc[n] = a
            out.cost[n] = step_cost
            out.starts[n] = sd
            out.term[n] = tc
            out.bound[n] = hbv
            n += 1
    return n

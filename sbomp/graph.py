"""Whole-graph inspection kernels: consistency of a heuristic over every edge of the search graph
(restricted to the kinematically reachable states), used by tests and the verification suite."""

from __future__ import annotations

import numba
import numpy as np

from sbomp.kernels import (
    LaneMove,
    Motion,
    Origin,
    lane_mask,
    lane_transitions,
    start_safe,
    step_feasible,
    step_target,
    terminal_cost,
)
from sbomp.lattice import Lattice

INF = np.inf


@numba.njit(cache=True, nogil=True)
def reachable_states(L: Lattice) -> np.ndarray:
    """reach[i, lane, c, j, k]: non-terminal states reachable from the start by feasible steps."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    reach = np.zeros((n_i, L.n_lanes, L.n_lc, L.j_goal, L.n_k), dtype=np.bool_)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    if not start_safe(L) or n_i < 2:
        return reach
    n_tr = lane_transitions(L, L.lane0, 0, out_lane, out_c, out_start)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        if k1 >= L.j_goal:
            continue
        motion = Motion(L.first_a[n], L.s_base + k1 * L.ds, k1, k1)
        for q in range(n_tr):
            move = LaneMove(out_lane[q], out_c[q], out_start[q])
            if step_feasible(L, Origin(0, L.lane0, 0, L.s0, L.v0), motion, move):
                reach[1, out_lane[q], out_c[q], k1, k1] = True
    for i in range(1, n_i - 1):
        for lane in range(L.n_lanes):
            for c in range(L.n_lc):
                if c != 0 and not (0 <= lane + (-1 if c < L.lc_steps else 1) < L.n_lanes):
                    continue
                n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
                for j in range(L.j_goal):
                    s = L.s_base + j * L.ds
                    for k in range(L.n_k):
                        if not reach[i, lane, c, j, k]:
                            continue
                        origin = Origin(i, lane, c, s, k * L.dv)
                        for col in range(n_m):
                            j1, k1, ok = step_target(L, j, k, col)
                            if not ok or j1 >= L.j_goal:
                                continue
                            m = L.m_lo + col
                            motion = Motion(m * L.da, L.s_base + j1 * L.ds, j1, k1)
                            for q in range(n_tr):
                                nl, nc = out_lane[q], out_c[q]
                                if reach[i + 1, nl, nc, j1, k1]:
                                    continue
                                if step_feasible(L, origin, motion, LaneMove(nl, nc, out_start[q])):
                                    reach[i + 1, nl, nc, j1, k1] = True
    return reach


@numba.njit(cache=True)
def consistency_violation(L: Lattice, vfree: np.ndarray, h: np.ndarray, h_star: np.ndarray):  # type: ignore[no-untyped-def]
    """Largest ``h(n) - c(n, n') - h(n')`` over feasible edges from states with finite h_*.

    ``h`` and ``h_star`` are [i, lane, c, j, k] tables (h_star decides which states count:
    those from which the horizon can be reached). Returns (violation [J], n_edges, location
    [i, lane, c, j, k, m]); a consistent heuristic gives a violation <= 0 (to rounding).
    """
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    reach = reachable_states(L)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    worst = -INF
    where = np.full(6, -1, dtype=np.int64)
    n_edges = 0
    for i in range(1, n_i):
        for lane in range(L.n_lanes):
            for c in range(L.n_lc):
                if c != 0 and not (0 <= lane + (-1 if c < L.lc_steps else 1) < L.n_lanes):
                    continue
                n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
                mask0 = lane_mask(L, lane, c)
                for j in range(L.j_goal):
                    s = L.s_base + j * L.ds
                    for k in range(L.n_k):
                        if not reach[i, lane, c, j, k] or h_star[i, lane, c, j, k] == INF:
                            continue
                        ok = True
                        for ln in range(L.n_lanes):
                            if mask0 & (np.int64(1) << ln) and k > L.kcap[ln, j]:
                                ok = False
                        if not ok:
                            continue
                        hn = h[i, lane, c, j, k]
                        origin = Origin(i, lane, c, s, k * L.dv)
                        for col in range(n_m):
                            j1, k1, ok = step_target(L, j, k, col)
                            if not ok:
                                continue
                            m = L.m_lo + col
                            tc = terminal_cost(L, i + 1, j1, k1, vfree)
                            motion = Motion(m * L.da, L.s_base + j1 * L.ds, j1, k1)
                            for q in range(n_tr):
                                nl, nc, sd = out_lane[q], out_c[q], out_start[q]
                                if not step_feasible(L, origin, motion, LaneMove(nl, nc, sd)):
                                    continue
                                n_edges += 1
                                h1 = tc if tc >= 0.0 else h[i + 1, nl, nc, j1, k1]
                                cost = L.cost_table[k, col] + (L.lc_cost if sd != 0 else 0.0)
                                viol = hn - cost - h1
                                if viol > worst:
                                    worst = viol
                                    where[0] = i
                                    where[1] = lane
                                    where[2] = c
                                    where[3] = j
                                    where[4] = k
                                    where[5] = m
    return worst, n_edges, where


def admissibility_violation(
    h: np.ndarray, h_star: np.ndarray, reach: np.ndarray
) -> tuple[float, tuple[int, ...]]:
    """Largest relative ``(h - h_*) / max(h_*, 1)`` over reachable states with finite h_*.

    ``reach`` from :func:`reachable_states`. Returns (violation, index); an admissible
    heuristic gives <= 0 (to rounding).
    """
    hs = h_star[1:]
    hh = np.broadcast_to(h, h_star.shape)[1:]
    finite = np.isfinite(hs) & reach[1:]
    if not finite.any():
        return -np.inf, ()
    with np.errstate(invalid="ignore"):
        rel = (hh - np.where(finite, hs, 0.0)) / np.maximum(np.abs(np.where(finite, hs, 1.0)), 1.0)
    diff = np.where(finite, rel, -np.inf)
    idx = np.unravel_index(int(np.argmax(diff)), diff.shape)
    return float(diff[idx]), (int(idx[0]) + 1, *(int(x) for x in idx[1:]))

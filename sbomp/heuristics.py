"""Heuristic tables: h_DP (= V_free), h_MB, h_ST and the exact oracle h_*.

All tables are computed once per planning instance by numba kernels over the lattice arrays:

* ``free_cost_to_go`` -- V_free(j, k): backward DP over the (s, v) lattice, no obstacles, speed
  limits relaxed to their maximum over lanes, no time limit. It is h_DP and the time-horizon
  terminal cost.
* ``model_based_bound`` -- h_MB(j, k): closed form; cheapest dissipated energy per metre times
  the distance left, plus the drive losses on the rolling-resistance work that the kinetic
  energy on hand cannot pay.
* ``spatiotemporal_cost_to_go`` -- h_ST(i, j, k): exact DP over (t, s, v) of the lane-relaxed
  problem (lane changes free and instantaneous; a step is allowed when its interior instants
  are safe in one lane and its end state is safe and within the speed limit in one lane;
  lights count). Only states reachable from the start are evaluated; others are inf.
* ``oracle_cost_to_go`` -- h_*(i, lane, c, j, k): the exact optimal cost-to-horizon with all
  rules, by backward induction over time layers, on every state kinematically reachable from
  the start (inf for dead ends).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np

from sbomp.kernels import (
    NO_REFCOUNT,
    LaneMove,
    Motion,
    Origin,
    lane_mask,
    lane_transitions,
    lights_ok,
    safe_instant,
    start_safe,
    step_feasible,
    step_target,
    terminal_cost,
)
from sbomp.lattice import Lattice
from sbomp.model import VehicleParams, min_energy_per_metre

INF = np.inf


@numba.njit(cache=True, nogil=True)
def free_cost_to_go(L: Lattice) -> np.ndarray:
    """V_free[j, k] [J] for every lattice station and speed (0 at and beyond the goal)."""
    v = np.zeros((L.n_j, L.n_k))
    n_m = L.m_hi - L.m_lo + 1
    for j in range(L.j_goal - 1, -1, -1):
        for k in range(L.n_k):
            if k > L.kcap_relaxed[j]:
                v[j, k] = INF
                continue
            best = INF
            for col in range(n_m):
                j1, k1, ok = step_target(L, j, k, col)
                if not ok or j1 == j:
                    continue
                c = L.cost_table[k, col] + v[j1, k1]
                if c < best:
                    best = c
            v[j, k] = best
    return v


def model_based_bound(L: Lattice, vehicle: VehicleParams) -> np.ndarray:
    """h_MB[j, k] [J]: a closed-form admissible lower bound of the cost-to-horizon.

    Dissipated energy = (P_b - P_w losses) + road-load work + P_aux time. Per metre, road load
    plus P_aux/v is at least ``min_energy_per_metre``; and the positive wheel work is at least
    the rolling work over the distance left minus the kinetic energy on hand, which costs
    (1/eta_drive - 1) extra. Both parts are lower bounds of disjoint non-negative terms.
    """
    s = L.s_base + L.ds * np.arange(L.n_j)
    dist = np.maximum(L.s_goal - s, 0.0)[:, None]
    v = (L.dv * np.arange(L.n_k))[None, :]
    rolling = vehicle.mass * vehicle.gravity * vehicle.rolling_coeff
    kinetic = 0.5 * vehicle.mass * v * v
    extra = (1.0 / vehicle.drive_efficiency - 1.0) * np.maximum(rolling * dist - kinetic, 0.0)
    h = min_energy_per_metre(vehicle) * dist + extra
    # guard against rounding: never above the exact obstacle-free optimum's own lower bound
    return np.ascontiguousarray(h * (1.0 - 1e-12))


#: lanes with at most this many vehicles are scanned, not bisected
_LINEAR_BELOW = 8
#: margin [m] of the sorted-obstacle window (a prefilter: the exact test decides)
_WINDOW_MARGIN = 1e-6


@numba.njit(cache=True)
def lane_obstacles(L: Lattice) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The other vehicles per check instant and lane, sorted by station: ``(order, count,
    s_sorted, reach)`` with ``order[inst, lane, :count[inst, lane]]`` the vehicles in the lane
    at that instant by increasing front-bumper station ``s_sorted`` (same layout), and
    ``reach`` [m] the longest vehicle plus gap_min (how far a vehicle ahead of the ego's front
    or behind it can matter, besides the headway)."""
    n_inst, n_obs = L.obs_s.shape[0], L.obs_len.shape[0]
    order = np.zeros((n_inst, L.n_lanes, max(n_obs, 1)), dtype=np.int64)
    s_sorted = np.zeros((n_inst, L.n_lanes, max(n_obs, 1)))
    count = np.zeros((n_inst, L.n_lanes), dtype=np.int64)
    for inst in range(n_inst):
        by_s = np.argsort(L.obs_s[inst])
        for o in by_s:
            for lane in range(L.n_lanes):
                if L.obs_mask[inst, o] & (np.int64(1) << lane):
                    q = count[inst, lane]
                    order[inst, lane, q] = o
                    s_sorted[inst, lane, q] = L.obs_s[inst, o]
                    count[inst, lane] = q + 1
    longest = 0.0
    for o in range(n_obs):
        longest = max(longest, L.obs_len[o])
    return order, count, s_sorted, max(longest, L.ego_length) + L.gap_min


@numba.njit(**NO_REFCOUNT)
def _safe_in_lane(L, obst, inst, lane, se, ve):  # type: ignore[no-untyped-def]
    """:func:`sbomp.kernels.safe_instant` for one lane, over the vehicles of the lane whose
    station lies in the window where the rule can fail (binary search in ``obst``, from
    :func:`lane_obstacles`); the same test decides for each, so the answer is the same."""
    order, count, s_sorted, reach = obst
    n = count[inst, lane]
    lo = se - reach - _WINDOW_MARGIN
    hi = se + reach + L.headway * max(ve, 0.0) + _WINDOW_MARGIN
    a, b = 0, n
    if n <= _LINEAR_BELOW:
        b = 0  # a short list: scanned from its start
    while a < b:  # first vehicle with station >= lo
        mid = (a + b) >> 1
        if s_sorted[inst, lane, mid] < lo:
            a = mid + 1
        else:
            b = mid
    for q in range(a, n):
        so = s_sorted[inst, lane, q]
        if so < lo:
            continue
        if so > hi:
            break
        o = order[inst, lane, q]
        if (so - L.obs_len[o]) - se >= L.gap_min + L.headway * ve:
            continue
        if (se - L.ego_length) - so >= L.gap_min:
            continue
        return False
    return True


@numba.njit(cache=True)
def _relaxed_end_ok(L, i1, s1, v1, j1, k1):  # type: ignore[no-untyped-def]
    """Lane-relaxed feasibility of a step's end state at layer i1: safe and within the speed
    limit in at least one lane."""
    q_n = L.substeps
    for lane in range(L.n_lanes):
        if k1 <= L.kcap[lane, j1] and safe_instant(L, i1 * q_n, np.int64(1) << lane, s1, v1):
            return True
    return False


@numba.njit(cache=True)
def _relaxed_interior_ok(L, i, s, v, a):  # type: ignore[no-untyped-def]
    """Lane-relaxed safety of a step's interior instants (all of them in one lane)."""
    q_n = L.substeps
    if q_n == 1:
        return True
    for lane in range(L.n_lanes):
        m = np.int64(1) << lane
        ok = True
        for q in range(1, q_n):
            tau = q * L.dt / q_n
            if not safe_instant(L, i * q_n + q, m, s + v * tau + 0.5 * a * tau * tau, v + a * tau):
                ok = False
                break
        if ok:
            return True
    return False


@numba.njit(cache=True)
def _relaxed_step_ok(L, i, s, v, motion):  # type: ignore[no-untyped-def]
    """Lane-relaxed feasibility of one step (see module docstring) from layer i at position s
    [m] and speed v [m/s] with ``motion`` (a :class:`sbomp.kernels.Motion`)."""
    a, s1, j1, k1 = motion
    v1 = k1 * L.dv
    t = L.t0 + i * L.dt
    if not lights_ok(L, t, s, v, a, s1):
        return False
    if not _relaxed_end_ok(L, i + 1, s1, v1, j1, k1):
        return False
    return _relaxed_interior_ok(L, i, s, v, a)


@numba.njit(cache=True)
def _start_value(L, vfree, h, first_ok):  # type: ignore[no-untyped-def]
    """h_ST at the start [J]: the cheapest of its relaxed-feasible first steps
    (``first_ok[n]``, one per first action) plus the terminal cost or h_ST of the step's end
    state at layer 1 (inf when none is feasible). Shared by the cone and the box h_ST."""
    h0 = INF
    for n in range(L.first_k.shape[0]):
        if first_ok[n]:
            k1 = L.first_k[n]
            tc = terminal_cost(L, 1, k1, k1, vfree)
            val = L.first_cost[n] + (tc if tc >= 0.0 else h[1, k1, k1])
            if val < h0:
                h0 = val
    return h0


@numba.njit(cache=True)
def spatiotemporal_cost_to_go_box(L: Lattice, vfree: np.ndarray) -> tuple[np.ndarray, float]:
    """h_ST over the whole box (the implementation before issue 32, kept as the reference of
    :func:`spatiotemporal_cost_to_go`: tests and benchmarks/scale.py): h_ST[i, j, k] for
    1 <= i < i_horizon, j < j_goal (inf where unreachable or dead), and its value at the
    start state."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    h = np.full((n_i, L.j_goal, L.n_k), INF)
    feas = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.uint64)
    reach = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.bool_)
    if not start_safe(L):
        return h, INF
    # the start's first steps
    first_ok = np.zeros(L.first_k.shape[0], dtype=np.bool_)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        j1 = k1
        a = L.first_a[n]
        s1 = L.s_base + j1 * L.ds
        if _relaxed_step_ok(L, 0, L.s0, L.v0, Motion(a, s1, j1, k1)):
            first_ok[n] = True
            if j1 < L.j_goal and n_i > 1:
                reach[1, j1, k1] = True
    # forward: reachability and feasible actions
    j_hi = L.n_k  # reachable stations at layer 1 are < n_k
    for i in range(1, n_i):
        nxt_hi = 0
        for j in range(min(j_hi, L.j_goal)):
            s = L.s_base + j * L.ds
            for k in range(L.n_k):
                if not reach[i, j, k]:
                    continue
                v = k * L.dv
                bits = np.uint64(0)
                for col in range(n_m):
                    j1, k1, ok = step_target(L, j, k, col)
                    if not ok:
                        continue
                    a = (L.m_lo + col) * L.da
                    s1 = L.s_base + j1 * L.ds
                    if not _relaxed_step_ok(L, i, s, v, Motion(a, s1, j1, k1)):
                        continue
                    bits |= np.uint64(1) << np.uint64(col)
                    if j1 < L.j_goal and i + 1 < n_i:
                        reach[i + 1, j1, k1] = True
                        if j1 + 1 > nxt_hi:
                            nxt_hi = j1 + 1
                feas[i, j, k] = bits
        j_hi = nxt_hi
    # backward
    for i in range(n_i - 1, 0, -1):
        for j in range(L.j_goal):
            for k in range(L.n_k):
                if not reach[i, j, k]:
                    continue
                bits = feas[i, j, k]
                best = INF
                for col in range(n_m):
                    if not (bits >> np.uint64(col)) & np.uint64(1):
                        continue
                    # feasible in the forward pass: the target without step_target's checks
                    # (branch-free, so that LLVM vectorises this loop: 12x faster h_ST)
                    m = L.m_lo + col
                    k1 = k + m
                    j1 = j + 2 * k + m
                    tc = terminal_cost(L, i + 1, j1, k1, vfree)
                    val = L.cost_table[k, col] + (tc if tc >= 0.0 else h[i + 1, j1, k1])
                    if val < best:
                        best = val
                h[i, j, k] = best
    return h, _start_value(L, vfree, h, first_ok)


@numba.njit(cache=True)
def _cone_end_ok(L, obst, i1, s1, v1, j1, k1):  # type: ignore[no-untyped-def]
    """:func:`_relaxed_end_ok` with the lane-sorted vehicles."""
    q_n = L.substeps
    for lane in range(L.n_lanes):
        if k1 <= L.kcap[lane, j1] and _safe_in_lane(L, obst, i1 * q_n, lane, s1, v1):
            return True
    return False


@numba.njit(cache=True)
def _cone_interior_ok(L, obst, i, s, v, a):  # type: ignore[no-untyped-def]
    """:func:`_relaxed_interior_ok` with the lane-sorted vehicles."""
    q_n = L.substeps
    if q_n == 1:
        return True
    for lane in range(L.n_lanes):
        ok = True
        for q in range(1, q_n):
            tau = q * L.dt / q_n
            se = s + v * tau + 0.5 * a * tau * tau
            if not _safe_in_lane(L, obst, i * q_n + q, lane, se, v + a * tau):
                ok = False
                break
        if ok:
            return True
    return False


@numba.njit(cache=True, inline="always")
def _mark(reach, band, i1, j1, k1):  # type: ignore[no-untyped-def]
    """Mark (j1, k1) reached at layer i1 and widen that layer's s-v band: ``band[i, 0]`` and
    ``band[i, 1]`` the first and last station reached, ``band[i, 2 + 2 j]`` and ``band[i, 3 +
    2 j]`` the lowest and highest speed index reached at station j (nothing: j_goal / n_k
    and -1)."""
    reach[i1, j1, k1] = True
    if j1 < band[i1, 0]:
        band[i1, 0] = j1
    if j1 > band[i1, 1]:
        band[i1, 1] = j1
    if k1 < band[i1, 2 + 2 * j1]:
        band[i1, 2 + 2 * j1] = k1
    if k1 > band[i1, 3 + 2 * j1]:
        band[i1, 3 + 2 * j1] = k1


@numba.njit(cache=True, nogil=True)
def spatiotemporal_cost_to_go(L: Lattice, vfree: np.ndarray) -> tuple[np.ndarray, float]:
    """h_ST[i, j, k] for 1 <= i < i_horizon, j < j_goal, computed over the reachable cone
    only, and its value at the start state (:func:`spatiotemporal_cone`)."""
    h, h0, _reach = spatiotemporal_cone(L, vfree)
    return h, h0


@numba.njit(cache=True, nogil=True)
def spatiotemporal_cone(L: Lattice, vfree: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(h_ST[i, j, k], h_ST(start), cone[i, j, k]): h_ST computed over the reachable cone
    only, ``cone`` the states of the cone (reached from the start by relaxed-feasible
    steps; CONVENTIONS 58).

    The forward pass visits, per time layer, the s-v band of the states reached from the start
    by relaxed-feasible steps (per layer the station range of the reached states, and per
    station their speed range; nothing outside it); the backward pass evaluates exactly those
    states. Cells outside the cone keep inf and are never read by a search (CONVENTIONS 58).
    A step's end-state check (safe and within the limit in one lane) is computed once per end state
    and shared by the up to n_m steps that reach it. Equal, cell for cell, to
    :func:`spatiotemporal_cost_to_go_box`; the storage stays dense (n_i x j_goal x n_k)."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    h = np.full((n_i, L.j_goal, L.n_k), INF)
    feas = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.uint64)
    reach = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.bool_)
    end_memo = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.int8)  # 0 unknown, 1 ok, 2 not
    band = np.empty((n_i, 2 + 2 * L.j_goal), dtype=np.int64)
    band[:, 0] = L.j_goal
    band[:, 1] = -1
    band[:, 2::2] = L.n_k
    band[:, 3::2] = -1
    if not start_safe(L):
        return h, INF, reach
    obst = lane_obstacles(L)
    first_ok = np.zeros(L.first_k.shape[0], dtype=np.bool_)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        j1 = k1
        s1 = L.s_base + j1 * L.ds
        if _relaxed_step_ok(L, 0, L.s0, L.v0, Motion(L.first_a[n], s1, j1, k1)):
            first_ok[n] = True
            if j1 < L.j_goal and n_i > 1:
                _mark(reach, band, 1, j1, k1)
    # forward: reachability and feasible actions, over each layer's band
    for i in range(1, n_i):
        t = L.t0 + i * L.dt
        inner = i + 1 < n_i
        for j in range(band[i, 0], band[i, 1] + 1):
            s = L.s_base + j * L.ds
            for k in range(band[i, 2 + 2 * j], band[i, 3 + 2 * j] + 1):
                if not reach[i, j, k]:
                    continue
                v = k * L.dv
                bits = np.uint64(0)
                for col in range(n_m):
                    j1, k1, ok = step_target(L, j, k, col)
                    if not ok:
                        continue
                    a = (L.m_lo + col) * L.da
                    s1 = L.s_base + j1 * L.ds
                    if not lights_ok(L, t, s, v, a, s1):
                        continue
                    inside = inner and j1 < L.j_goal
                    if inside:
                        memo = end_memo[i + 1, j1, k1]
                        if memo == 0:
                            memo = 1 if _cone_end_ok(L, obst, i + 1, s1, k1 * L.dv, j1, k1) else 2
                            end_memo[i + 1, j1, k1] = memo
                        if memo == 2:
                            continue
                    elif not _cone_end_ok(L, obst, i + 1, s1, k1 * L.dv, j1, k1):
                        continue
                    if not _cone_interior_ok(L, obst, i, s, v, a):
                        continue
                    bits |= np.uint64(1) << np.uint64(col)
                    if inside:
                        _mark(reach, band, i + 1, j1, k1)
                feas[i, j, k] = bits
    # backward, over the same bands
    for i in range(n_i - 1, 0, -1):
        for j in range(band[i, 0], band[i, 1] + 1):
            for k in range(band[i, 2 + 2 * j], band[i, 3 + 2 * j] + 1):
                if not reach[i, j, k]:
                    continue
                bits = feas[i, j, k]
                best = INF
                for col in range(n_m):
                    if not (bits >> np.uint64(col)) & np.uint64(1):
                        continue
                    # feasible in the forward pass: the target without step_target's checks
                    # (branch-free, so that LLVM vectorises this loop)
                    m = L.m_lo + col
                    k1 = k + m
                    j1 = j + 2 * k + m
                    tc = terminal_cost(L, i + 1, j1, k1, vfree)
                    val = L.cost_table[k, col] + (tc if tc >= 0.0 else h[i + 1, j1, k1])
                    if val < best:
                        best = val
                h[i, j, k] = best
    return h, _start_value(L, vfree, h, first_ok), reach


@numba.njit(cache=True)
def kinematic_reach(L: Lattice) -> np.ndarray:
    """reach[i, j, k]: (j, k) reachable at layer i ignoring obstacles (relaxed speed caps)."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    reach = np.zeros((n_i, L.j_goal, L.n_k), dtype=np.bool_)
    if n_i > 1:
        for n in range(L.first_k.shape[0]):
            k1 = L.first_k[n]
            if k1 < L.j_goal and k1 <= L.kcap_relaxed[k1]:
                reach[1, k1, k1] = True
    for i in range(1, n_i - 1):
        for j in range(L.j_goal):
            for k in range(L.n_k):
                if not reach[i, j, k]:
                    continue
                for col in range(n_m):
                    j1, k1, ok = step_target(L, j, k, col)
                    if ok and j1 < L.j_goal:
                        reach[i + 1, j1, k1] = True
    return reach


@numba.njit(cache=True, nogil=True)
def oracle_cost_to_go_box(L: Lattice, vfree: np.ndarray) -> tuple[np.ndarray, float]:
    """h_*[i, lane, c, j, k] for 1 <= i < i_horizon, j < j_goal, and C* (the start's value),
    over the whole box (the implementation before issue 32 item 5, kept as the reference of
    :func:`oracle_cone`: tests and benchmarks/scale.py).

    Exact optimal cost-to-horizon with every rule; inf for dead ends and for states that are
    not kinematically reachable from the start.
    """
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    h = np.full((n_i, L.n_lanes, L.n_lc, L.j_goal, L.n_k), INF)
    reach = kinematic_reach(L)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    for i in range(n_i - 1, 0, -1):
        for lane in range(L.n_lanes):
            for c in range(L.n_lc):
                n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
                if c != 0 and not (0 <= lane + (-1 if c < L.lc_steps else 1) < L.n_lanes):
                    continue
                mask0 = lane_mask(L, lane, c)
                for j in range(L.j_goal):
                    s = L.s_base + j * L.ds
                    for k in range(L.n_k):
                        if not reach[i, j, k]:
                            continue
                        # a state beyond its own lanes' limits is never entered
                        ok = True
                        for ln in range(L.n_lanes):
                            if mask0 & (np.int64(1) << ln) and k > L.kcap[ln, j]:
                                ok = False
                        if not ok:
                            continue
                        origin = Origin(i, lane, c, s, k * L.dv)
                        best = INF
                        for col in range(n_m):
                            j1, k1, ok = step_target(L, j, k, col)
                            if not ok:
                                continue
                            motion = Motion((L.m_lo + col) * L.da, L.s_base + j1 * L.ds, j1, k1)
                            tc = terminal_cost(L, i + 1, j1, k1, vfree)
                            for n in range(n_tr):
                                nl, nc, sd = out_lane[n], out_c[n], out_start[n]
                                if tc >= 0.0:
                                    rest = tc
                                else:
                                    rest = h[i + 1, nl, nc, j1, k1]
                                base = L.cost_table[k, col] + (L.lc_cost if sd != 0 else 0.0)
                                if base + rest >= best:
                                    continue
                                if step_feasible(L, origin, motion, LaneMove(nl, nc, sd)):
                                    best = base + rest
                        h[i, lane, c, j, k] = best
    c_star = INF
    start = Origin(0, L.lane0, 0, L.s0, L.v0)
    if start_safe(L):
        for n in range(L.first_k.shape[0]):
            k1 = L.first_k[n]
            j1 = k1
            motion = Motion(L.first_a[n], L.s_base + j1 * L.ds, j1, k1)
            tc = terminal_cost(L, 1, j1, k1, vfree)
            n_tr = lane_transitions(L, L.lane0, 0, out_lane, out_c, out_start)
            for q in range(n_tr):
                nl, nc, sd = out_lane[q], out_c[q], out_start[q]
                rest = tc if tc >= 0.0 else h[1, nl, nc, j1, k1]
                base = L.first_cost[n] + (L.lc_cost if sd != 0 else 0.0)
                if base + rest >= c_star:
                    continue
                if step_feasible(L, start, motion, LaneMove(nl, nc, sd)):
                    c_star = base + rest
    return h, c_star


# ---------------------------------------------------------------- the oracle over the cone


@numba.njit(cache=True, inline="always")
def _cone_slot(klo, khi, off, i, j, k):  # type: ignore[no-untyped-def]
    """Slot of (j, k) at layer i in the oracle cone's storage, -1 outside the cone.

    Stored by diagonal: every lattice state has j - k even and >= 0 (the first step lands on
    j = k; a step from (j, k) lands on j1 - k1 = j + k), so d = (j - k) / 2 and k index it.
    Per layer and diagonal the stored speeds klo[i, d]..khi[i, d] are contiguous, and a
    state's successors (diagonal (j + k) / 2, speeds k + m) are neighbours in memory."""
    dj = j - k
    if dj < 0 or dj & 1:
        return -1
    d = dj >> 1
    if d >= klo.shape[1]:
        return -1
    lo = klo[i, d]
    if k < lo or k > khi[i, d]:
        return -1
    return off[i, d] + (k - lo)


class ConeBand(NamedTuple):
    """Where the oracle cone's states are stored (:func:`_cone_slot`): per layer i the
    diagonals ``dlo[i]``..``dhi[i]``, per layer and diagonal d the speeds
    ``klo[i, d]``..``khi[i, d]``, at the slots from ``off[i, d]`` on."""

    dlo: np.ndarray
    dhi: np.ndarray
    klo: np.ndarray
    khi: np.ndarray
    off: np.ndarray


@numba.njit(cache=True)
def _transition_table(L):  # type: ignore[no-untyped-def]
    """:func:`sbomp.kernels.lane_transitions` of every (lane, c): (count, [lane, c, q] ->
    (next lane, next code, start direction))."""
    n_tr = np.zeros((L.n_lanes, L.n_lc), dtype=np.int64)
    tr = np.zeros((L.n_lanes, L.n_lc, 3, 3), dtype=np.int64)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    for lane in range(L.n_lanes):
        for c in range(L.n_lc):
            n = lane_transitions(L, lane, c, out_lane, out_c, out_start)
            n_tr[lane, c] = n
            for q in range(n):
                tr[lane, c, q, 0] = out_lane[q]
                tr[lane, c, q, 1] = out_c[q]
                tr[lane, c, q, 2] = out_start[q]
    return n_tr, tr


# called, not inlined: it writes through the band's arrays, which numba 0.68 may drop in a
# function that reaches them through a named tuple it built (docs/numba.md)
@numba.njit(**NO_REFCOUNT)
def _mark_next(nxt, band, i1, d1, k1, code):  # type: ignore[no-untyped-def]
    """Mark lane code ``code`` of (diagonal d1, speed k1) reached at layer i1 and widen the
    layer's band (a :class:`ConeBand`)."""
    nxt[d1, k1, code] = 1
    band.dlo[i1] = min(band.dlo[i1], d1)
    band.dhi[i1] = max(band.dhi[i1], d1)
    band.klo[i1, d1] = min(band.klo[i1, d1], k1)
    band.khi[i1, d1] = max(band.khi[i1, d1], k1)


@numba.njit(cache=True)
def _store_layer(i, nxt, band, reached, total):  # type: ignore[no-untyped-def]
    """Give layer i's band (a :class:`ConeBand`; its marks in ``nxt`` [d, k, lane code]) its
    slots from ``total`` on, copy the marks into ``reached`` (grown when needed) and clear
    them in ``nxt``. Returns (reached, new total)."""
    dlo, dhi, klo, khi, off = band
    n_codes = nxt.shape[2]
    need = total
    for d in range(dlo[i], dhi[i] + 1):
        if khi[i, d] >= klo[i, d]:
            off[i, d] = need
            need += khi[i, d] - klo[i, d] + 1
    if need * n_codes > reached.shape[0]:
        grown = np.zeros(max(2 * reached.shape[0], need * n_codes), dtype=np.uint8)
        grown[: total * n_codes] = reached[: total * n_codes]
        reached = grown
    for d in range(dlo[i], dhi[i] + 1):
        for k in range(klo[i, d], khi[i, d] + 1):
            base = (off[i, d] + k - klo[i, d]) * n_codes
            for code in range(n_codes):
                reached[base + code] = nxt[d, k, code]
                nxt[d, k, code] = 0
    return reached, need


@numba.njit(cache=True)
def _oracle_forward(L):  # type: ignore[no-untyped-def]
    """The start's forward-reachable cone under every rule (lane-aware: the states a search
    from the start can generate). Per layer i the diagonals dlo[i]..dhi[i], per diagonal d
    the speeds klo[i, d]..khi[i, d] at slots off[i, d]..., and ``reached[slot * n_codes +
    lane * n_lc + c]`` = 1 where that lane code is reached by feasible steps (n_codes =
    n_lanes * n_lc). Returns (dlo, dhi, klo, khi, off, reached)."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    n_codes, n_lc = L.n_lanes * L.n_lc, L.n_lc
    n_d = (L.j_goal + 1) // 2 + 1
    dlo = np.full(n_i, n_d, dtype=np.int64)
    dhi = np.full(n_i, -1, dtype=np.int64)
    klo = np.full((n_i, n_d), L.n_k, dtype=np.int64)
    khi = np.full((n_i, n_d), -1, dtype=np.int64)
    off = np.zeros((n_i, n_d), dtype=np.int64)
    reached = np.zeros(1024 * n_codes, dtype=np.uint8)
    if n_i < 2 or not start_safe(L):
        return dlo, dhi, klo, khi, off, reached[:0].copy()
    band = ConeBand(dlo, dhi, klo, khi, off)
    n_tr, tr = _transition_table(L)
    nxt = np.zeros((n_d, L.n_k, n_codes), dtype=np.uint8)
    l0 = L.lane0
    start = Origin(0, l0, 0, L.s0, L.v0)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        if k1 >= L.j_goal:
            continue  # the first step ends at the goal: terminal
        motion = Motion(L.first_a[n], L.s_base + k1 * L.ds, k1, k1)
        for q in range(n_tr[l0, 0]):
            nl, nc, sd = tr[l0, 0, q, 0], tr[l0, 0, q, 1], tr[l0, 0, q, 2]
            if step_feasible(L, start, motion, LaneMove(nl, nc, sd)):
                _mark_next(nxt, band, 1, 0, k1, nl * n_lc + nc)
    reached, total = _store_layer(1, nxt, band, reached, 0)
    for i in range(1, n_i - 1):  # successors at layer n_i are terminal: nothing to store
        for d in range(dlo[i], dhi[i] + 1):
            for k in range(klo[i, d], khi[i, d] + 1):
                base = (off[i, d] + k - klo[i, d]) * n_codes
                j = 2 * d + k
                s, v, d1 = L.s_base + j * L.ds, k * L.dv, d + k
                for code in range(n_codes):
                    if not reached[base + code]:
                        continue
                    lane, c = code // n_lc, code % n_lc
                    origin = Origin(i, lane, c, s, v)
                    for col in range(n_m):
                        j1, k1, ok = step_target(L, j, k, col)
                        if not ok or j1 >= L.j_goal:
                            continue
                        motion = Motion((L.m_lo + col) * L.da, L.s_base + j1 * L.ds, j1, k1)
                        for q in range(n_tr[lane, c]):
                            nl, nc, sd = tr[lane, c, q, 0], tr[lane, c, q, 1], tr[lane, c, q, 2]
                            if nxt[d1, k1, nl * n_lc + nc]:
                                continue
                            if step_feasible(L, origin, motion, LaneMove(nl, nc, sd)):
                                _mark_next(nxt, band, i + 1, d1, k1, nl * n_lc + nc)
        reached, total = _store_layer(i + 1, nxt, band, reached, total)
    return dlo, dhi, klo, khi, off, reached[: total * n_codes].copy()


@numba.njit(cache=True)
def _oracle_backward(L, vfree, dlo, dhi, klo, khi, off, reached):  # type: ignore[no-untyped-def]
    """h_* on every reached state of the cone (backward induction over the layers; inf
    elsewhere), ``val`` laid out as ``reached``.

    Per state, the candidates (step cost + lane-change cost + the successor's h_* or
    terminal cost) are tried cheapest first, and the first that passes
    :func:`sbomp.kernels.step_feasible` is the minimum: the same float as the box oracle's
    minimum over the feasible candidates, with the fewest feasibility tests. A (j, k)'s
    targets, terminal costs and successor slots are found once for all its lane codes."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    n_codes, n_lc = L.n_lanes * L.n_lc, L.n_lc
    val = np.full(reached.shape[0], INF)
    n_tr, tr = _transition_table(L)
    cand = np.empty(3 * n_m)
    cand_col = np.empty(3 * n_m, dtype=np.int64)
    cand_q = np.empty(3 * n_m, dtype=np.int64)
    # per action: the successor's slot, -1 where it is terminal (cost t_tc), -2 where there
    # is none (off the speed grid, above the relaxed cap, or outside the cone: h_* = inf)
    t_tc = np.empty(n_m)
    t_slot = np.empty(n_m, dtype=np.int64)
    for i in range(n_i - 1, 0, -1):
        for d in range(dlo[i], dhi[i] + 1):
            for k in range(klo[i, d], khi[i, d] + 1):
                base = (off[i, d] + k - klo[i, d]) * n_codes
                j = 2 * d + k
                for col in range(n_m):
                    j1, k1, ok = step_target(L, j, k, col)
                    t_slot[col] = -2
                    if ok:
                        t_tc[col] = terminal_cost(L, i + 1, j1, k1, vfree)
                        t_slot[col] = -1
                        if t_tc[col] < 0.0:
                            slot = _cone_slot(klo, khi, off, i + 1, j1, k1)
                            t_slot[col] = slot if slot >= 0 else -2
                for code in range(n_codes):
                    if not reached[base + code]:
                        continue
                    lane, c = code // n_lc, code % n_lc
                    n = 0
                    for col in range(n_m):
                        nxt = t_slot[col]
                        if nxt == -2:
                            continue
                        for q in range(n_tr[lane, c]):
                            nl, nc, sd = tr[lane, c, q, 0], tr[lane, c, q, 1], tr[lane, c, q, 2]
                            if nxt < 0:
                                rest = t_tc[col]
                            else:
                                rest = val[nxt * n_codes + nl * n_lc + nc]
                            step = L.cost_table[k, col] + (L.lc_cost if sd != 0 else 0.0)
                            if step + rest < INF:
                                cand[n], cand_col[n], cand_q[n] = step + rest, col, q
                                n += 1
                    val[base + code] = _cheapest_feasible(
                        L, (i, lane, c, j, k), cand, cand_col, cand_q, n, tr
                    )
    return val


@numba.njit(cache=True, inline="always")
def _cheapest_feasible(L, state, cand, cand_col, cand_q, n, tr):  # type: ignore[no-untyped-def]
    """The smallest of the n candidates ``cand`` of ``state`` = (i, lane, c, j, k) whose step
    is feasible (inf: none); taken cheapest first (selection), each tested once."""
    i, lane, c, j, k = state
    s, v = L.s_base + j * L.ds, k * L.dv
    while n > 0:
        at = 0
        for q in range(1, n):
            if cand[q] < cand[at]:
                at = q
        col, q = cand_col[at], cand_q[at]
        nl, nc, sd = tr[lane, c, q, 0], tr[lane, c, q, 1], tr[lane, c, q, 2]
        m = L.m_lo + col
        j1, k1 = j + 2 * k + m, k + m
        motion = Motion(m * L.da, L.s_base + j1 * L.ds, j1, k1)
        if step_feasible(L, Origin(i, lane, c, s, v), motion, LaneMove(nl, nc, sd)):
            return cand[at]
        n -= 1  # drop it: the last candidate takes its place
        cand[at], cand_col[at], cand_q[at] = cand[n], cand_col[n], cand_q[n]
    return INF


@numba.njit(cache=True)
def _oracle_start_value(L, vfree, klo, khi, off, val):  # type: ignore[no-untyped-def]
    """C*: the start's optimal cost-to-horizon from the cone's values (inf: no plan)."""
    c_star = INF
    if not start_safe(L):
        return c_star
    n_codes, n_lc, l0 = L.n_lanes * L.n_lc, L.n_lc, L.lane0
    n_tr, tr = _transition_table(L)
    start = Origin(0, l0, 0, L.s0, L.v0)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        j1 = k1
        motion = Motion(L.first_a[n], L.s_base + j1 * L.ds, j1, k1)
        tc = terminal_cost(L, 1, j1, k1, vfree)
        slot = -1 if tc >= 0.0 else _cone_slot(klo, khi, off, 1, j1, k1)
        for q in range(n_tr[l0, 0]):
            nl, nc, sd = tr[l0, 0, q, 0], tr[l0, 0, q, 1], tr[l0, 0, q, 2]
            if tc >= 0.0:
                rest = tc
            elif slot < 0:
                continue
            else:
                rest = val[slot * n_codes + nl * n_lc + nc]
            base = L.first_cost[n] + (L.lc_cost if sd != 0 else 0.0)
            if base + rest >= c_star:
                continue
            if step_feasible(L, start, motion, LaneMove(nl, nc, sd)):
                c_star = base + rest
    return c_star


@numba.njit(cache=True, nogil=True)
def oracle_cone_tables(L: Lattice, vfree: np.ndarray):  # type: ignore[no-untyped-def]
    """The oracle over the start's forward-reachable cone: (dlo, dhi, klo, khi, off,
    reached, values, C*); :func:`oracle_cone` wraps them in an :class:`OracleCone`."""
    dlo, dhi, klo, khi, off, reached = _oracle_forward(L)
    val = _oracle_backward(L, vfree, dlo, dhi, klo, khi, off, reached)
    c_star = _oracle_start_value(L, vfree, klo, khi, off, val)
    return dlo, dhi, klo, khi, off, reached, val, c_star


@numba.njit(cache=True)
def _cone_lookup(klo, khi, off, val, n_lanes, n_lc, states):  # type: ignore[no-untyped-def]
    """``val`` at each state of ``states`` = (i, lane, c, j, k), a tuple of equally long index
    arrays (inf outside the cone)."""
    i, lane, c, j, k = states
    out = np.full(i.shape[0], INF)
    n_i = klo.shape[0]
    for n in range(i.shape[0]):
        if not (1 <= i[n] < n_i and 0 <= lane[n] < n_lanes and 0 <= c[n] < n_lc):
            continue
        slot = _cone_slot(klo, khi, off, i[n], j[n], k[n])
        if slot >= 0:
            out[n] = val[slot * n_lanes * n_lc + lane[n] * n_lc + c[n]]
    return out


@numba.njit(cache=True)
def _cone_dense(dlo, dhi, klo, khi, off, val, out):  # type: ignore[no-untyped-def]
    """Write the cone's ``val`` into the dense [i, lane, c, j, k] table ``out`` (inf
    elsewhere)."""
    out[:] = INF
    n_lanes, n_lc = out.shape[1], out.shape[2]
    for i in range(1, out.shape[0]):
        for d in range(dlo[i], dhi[i] + 1):
            for k in range(klo[i, d], khi[i, d] + 1):
                base = (off[i, d] + k - klo[i, d]) * n_lanes * n_lc
                for lane in range(n_lanes):
                    for c in range(n_lc):
                        out[i, lane, c, 2 * d + k, k] = val[base + lane * n_lc + c]


@dataclass(frozen=True)
class OracleCone:
    """h_* on every state of the start's forward-reachable cone: the states reached from the
    start by steps that meet every rule, i.e. every state a search from the start can
    generate (CONVENTIONS, issue 32 item 5). Stored sparsely, by layer i, diagonal
    d = (j - k) / 2 and speed k (:func:`_cone_slot`), n_lanes x n_lc lane codes per (j, k).

    ``values`` [J] are exact: equal to the whole-box :func:`oracle_cost_to_go_box` on every
    cone state (inf for dead ends); states outside the cone read inf (no search from this
    start reaches them). ``c_star`` [J]: the start's value C* (inf: no plan exists)."""

    dlo: np.ndarray
    dhi: np.ndarray
    klo: np.ndarray
    khi: np.ndarray
    off: np.ndarray
    reached: np.ndarray
    values: np.ndarray
    c_star: float
    #: the dense table's shape (i_horizon, n_lanes, n_lc, j_goal, n_k)
    shape: tuple[int, int, int, int, int]

    @property
    def n_states(self) -> int:
        """States of the cone (lane codes counted separately)."""
        return int(np.count_nonzero(self.reached))

    @property
    def nbytes(self) -> int:
        """Bytes of its arrays."""
        arrays = (self.dlo, self.dhi, self.klo, self.khi, self.off, self.reached, self.values)
        return int(sum(a.nbytes for a in arrays))

    def at(self, i: Any, lane: Any, c: Any, j: Any, k: Any) -> np.ndarray:
        """h_* [J] at the states of index arrays (broadcast together; inf outside the cone)."""
        idx = np.broadcast_arrays(*(np.asarray(x, dtype=np.int64) for x in (i, lane, c, j, k)))
        flat = [np.ascontiguousarray(x).ravel() for x in idx]
        n_lanes, n_lc = self.shape[1], self.shape[2]
        out = _cone_lookup(self.klo, self.khi, self.off, self.values, n_lanes, n_lc, tuple(flat))
        return np.asarray(out).reshape(idx[0].shape)

    def dense(self) -> np.ndarray:
        """The dense h_*[i, lane, c, j, k] table (inf outside the cone; 8 bytes per cell of
        the box)."""
        out = np.empty(self.shape)
        _cone_dense(self.dlo, self.dhi, self.klo, self.khi, self.off, self.values, out)
        return out

    def reached_dense(self) -> np.ndarray:
        """The cone as a dense boolean [i, lane, c, j, k] mask (for tests)."""
        out = np.empty(self.shape)
        mask = np.where(self.reached > 0, 0.0, INF)
        _cone_dense(self.dlo, self.dhi, self.klo, self.khi, self.off, mask, out)
        return np.isfinite(out)


def oracle_cone(L: Lattice, vfree: np.ndarray) -> OracleCone:
    """h_* over the start's forward-reachable cone (:class:`OracleCone`)."""
    dlo, dhi, klo, khi, off, reached, val, c_star = oracle_cone_tables(L, vfree)
    shape = (L.i_horizon, L.n_lanes, L.n_lc, L.j_goal, L.n_k)
    return OracleCone(dlo, dhi, klo, khi, off, reached, val, float(c_star), shape)


def oracle_cost_to_go(L: Lattice, vfree: np.ndarray) -> tuple[np.ndarray, float]:
    """(h_*[i, lane, c, j, k], C*): the dense table of :func:`oracle_cone` (inf outside the
    cone) and the start's value."""
    cone = oracle_cone(L, vfree)
    return cone.dense(), cone.c_star

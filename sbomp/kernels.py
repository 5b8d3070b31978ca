"""Numba kernels shared by the search, the oracle and the relaxed DP: the rules of one step.

Everything here takes the :class:`sbomp.lattice.Lattice` named tuple ``L``, plain scalars and
the three parts of a step (:class:`Origin`, :class:`Motion`, :class:`LaneMove`: named tuples
of scalars, which numba passes as their members, so that they cost nothing over the scalars).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numba
import numpy as np

INF = np.inf


class Origin(NamedTuple):
    """The state a step leaves: time layer ``i``, ``lane``, lane-change code ``c``, and the
    ego's front position ``s`` [m] and speed ``v`` [m/s] (the exact start's at the start,
    else its lattice station's and speed's)."""

    i: int
    lane: int
    c: int
    s: float
    v: float


class Motion(NamedTuple):
    """The longitudinal part of a step: the acceleration ``a`` [m/s^2] held over dt, the
    position reached ``s1`` [m] and its lattice station and speed indices ``j1``, ``k1``."""

    a: float
    s1: float
    j1: int
    k1: int


class LaneMove(NamedTuple):
    """The lateral part of a step (one of :func:`lane_transitions`): the ``lane`` and
    lane-change ``code`` reached, and the direction of a change the step ``starts``
    (-1, 0, +1: the step that starts a change pays its cost)."""

    lane: int
    code: int
    starts: int


#: njit options of the helpers that allocate nothing and take only scalars, arrays and named
#: tuples of arrays: compiled without reference counting (numba's ``_nrt=False``), so that
#: passing and reading their arrays calls nothing (README, Development: in a search loop those
#: calls cost more than the work). A helper that allocates cannot take them (numba refuses).
NO_REFCOUNT: dict[str, Any] = {"cache": True, "_nrt": False}
#: the same for an ``@overload``'s ``jit_options`` (an overload takes no ``cache``)
OVERLOAD_NO_REFCOUNT: Any = {"_nrt": False}


@numba.njit(cache=True, inline="always")
def lc_dir(L, c):  # type: ignore[no-untyped-def]
    """Direction (-1, 0, +1) of lane-change code c."""
    if c == 0:
        return 0
    return -1 if c < L.lc_steps else 1


@numba.njit(cache=True, inline="always")
def lc_progress(L, c):  # type: ignore[no-untyped-def]
    if c == 0:
        return 0
    return c if c < L.lc_steps else c - L.lc_steps + 1


@numba.njit(cache=True, inline="always")
def lc_code(L, d, p):  # type: ignore[no-untyped-def]
    """Code of a change in direction d with progress p in 1..N-1."""
    if d < 0:
        return p
    return L.lc_steps - 1 + p


@numba.njit(cache=True, inline="always")
def step_target(L, j, k, col):  # type: ignore[no-untyped-def]
    """(j1, k1, ok) of action column ``col`` (acceleration index m = m_lo + col) from station
    j and speed k of the lattice: j1 = j + 2k + m, k1 = k + m; ok is False when k1 leaves the
    speed grid or exceeds the relaxed speed cap at j1 (j1, k1 are then not to be indexed)."""
    m = L.m_lo + col
    k1 = k + m
    if k1 < 0 or k1 >= L.n_k:
        return 0, 0, False
    j1 = j + 2 * k + m
    return j1, k1, k1 <= L.kcap_relaxed[j1]


# node_motion and action_step read the lattice's arrays: compiled without reference counting
# and called (not inline="always", which put the reference counting back into the search
# loop: weighted A* ran at half speed in an A/B of the kernel, 475.9 against 239.9 ms)
@numba.njit(**NO_REFCOUNT)
def node_motion(L, at_start, j, k):  # type: ignore[no-untyped-def]
    """(s [m], v [m/s], number of action columns) of the state expanded: the exact start when
    ``at_start`` (its first-step actions), else lattice station j and speed k."""
    if at_start:
        return L.s0, L.v0, L.first_k.shape[0]
    return L.s_base + j * L.ds, k * L.dv, L.m_hi - L.m_lo + 1


@numba.njit(**NO_REFCOUNT)
def action_step(L, at_start, j, k, col):  # type: ignore[no-untyped-def]
    """(j1, k1, a [m/s^2], step cost [J], ok) of action column ``col`` from the state expanded
    (:func:`node_motion`): from the start its exact first step, else :func:`step_target` and
    the lattice's cost table (ok False: the column leaves the grid; nothing else is valid)."""
    if at_start:
        k1 = L.first_k[col]
        return k1, k1, L.first_a[col], L.first_cost[col], True
    j1, k1, ok = step_target(L, j, k, col)
    if not ok:
        return 0, 0, 0.0, 0.0, False
    return j1, k1, (L.m_lo + col) * L.da, L.cost_table[k, col], True


@numba.njit(cache=True, inline="always")
def lane_mask(L, lane, c):  # type: ignore[no-untyped-def]
    """Bitmask of the lanes a state occupies."""
    d = lc_dir(L, c)
    m = np.int64(1) << lane
    if d != 0:
        m |= np.int64(1) << (lane + d)
    return m


@numba.njit(**NO_REFCOUNT)
def safe_instant(L, inst, mask, se, ve):  # type: ignore[no-untyped-def]
    """Ego front at ``se`` [m], speed ``ve`` [m/s], lanes ``mask``: safe at instant ``inst``."""
    for o in range(L.obs_len.shape[0]):
        if L.obs_mask[inst, o] & mask:
            so = L.obs_s[inst, o]
            if (so - L.obs_len[o]) - se >= L.gap_min + L.headway * ve:
                continue
            if (se - L.ego_length) - so >= L.gap_min:
                continue
            return False
    return True


@numba.njit(**NO_REFCOUNT)
def step_safe(L, i, s, v, a, mask0, mask1):  # type: ignore[no-untyped-def]
    """Safety of the step from layer i at (s, v) with acceleration a, at q = 1..Q.

    The instant q = 0 is the previous step's end (or the start, checked once).
    """
    q_n = L.substeps
    both = mask0 | mask1
    for q in range(1, q_n + 1):
        tau = q * L.dt / q_n
        se = s + v * tau + 0.5 * a * tau * tau
        ve = v + a * tau
        m = both if q < q_n else mask1
        if not safe_instant(L, i * q_n + q, m, se, ve):
            return False
    return True


@numba.njit(**NO_REFCOUNT)
def crossing_time(s, v, a, s_light):  # type: ignore[no-untyped-def]
    """Smallest tau >= 0 with s + v tau + a tau^2/2 = s_light (the crossing is known to happen)."""
    d = s_light - s
    if d <= 0.0:
        return 0.0
    disc = v * v + 2.0 * a * d
    if disc < 0.0:
        disc = 0.0
    den = v + math.sqrt(disc)
    if den <= 0.0:
        return 0.0
    return 2.0 * d / den


@numba.njit(**NO_REFCOUNT)
def lights_ok(L, t, s, v, a, s1):  # type: ignore[no-untyped-def]
    """True when no light is crossed outside green during the step from s to s1 at time t."""
    for n in range(L.light_s.shape[0]):
        sl = L.light_s[n]
        if s <= sl and s1 > sl:
            tc = t + crossing_time(s, v, a, sl)
            if L.light_cycle[n] > 0.0:
                phase = (tc + L.light_offset[n]) % L.light_cycle[n]
                if not phase < L.light_green[n]:
                    return False
            for r in range(L.light_ptr[n], L.light_ptr[n + 1]):
                if L.closed_lo[r] <= tc <= L.closed_hi[r]:
                    return False
    return True


@numba.njit(**NO_REFCOUNT)
def ban_ok(L, lane_a, lane_b, s, s1):  # type: ignore[no-untyped-def]
    """True when a lane-change step between lanes a and b over [s, s1] meets no ban zone."""
    pair = (np.int64(1) << lane_a) | (np.int64(1) << lane_b)
    for z in range(L.ban_lo.shape[0]):
        if (L.ban_mask[z] & pair) == pair and s < L.ban_hi[z] and s1 > L.ban_lo[z]:
            return False
    return True


@numba.njit(**NO_REFCOUNT)
def lane_transitions(L, lane, c, out_lane, out_c, out_start):  # type: ignore[no-untyped-def]
    """Lane/lane-change successors of (lane, c); returns their count (at most 3).

    out_start[n] is -1, 0 or +1: the direction of a change the step starts (it pays the cost).
    """
    n = 0
    if c == 0:
        out_lane[n] = lane
        out_c[n] = 0
        out_start[n] = 0
        n += 1
        for d in (-1, 1):
            if 0 <= lane + d < L.n_lanes:
                if L.lc_steps == 1:
                    out_lane[n] = lane + d
                    out_c[n] = 0
                else:
                    out_lane[n] = lane
                    out_c[n] = lc_code(L, d, 1)
                out_start[n] = d
                n += 1
    else:
        d = lc_dir(L, c)
        p = lc_progress(L, c)
        if p + 1 == L.lc_steps:
            out_lane[n] = lane + d
            out_c[n] = 0
        else:
            out_lane[n] = lane
            out_c[n] = lc_code(L, d, p + 1)
        out_start[n] = 0
        n += 1
    return n


@numba.njit(**NO_REFCOUNT)
def speed_ok(L, mask, j1, k1):  # type: ignore[no-untyped-def]
    """Speed index k1 within the limit of every lane of ``mask`` at station j1."""
    for lane in range(L.n_lanes):
        if mask & (np.int64(1) << lane):
            if k1 > L.kcap[lane, j1]:
                return False
    return True


@numba.njit(**NO_REFCOUNT)
def step_feasible(L, origin, motion, move):  # type: ignore[no-untyped-def]
    """All rules of one step (speed limits, ban zones, lights, safety): from ``origin`` (an
    :class:`Origin`) with ``motion`` (a :class:`Motion`) and lane ``move`` (a
    :class:`LaneMove`)."""
    i, lane, c, s, v = origin
    a, s1, j1, k1 = motion
    nlane, nc, start_dir = move
    mask1 = lane_mask(L, nlane, nc)
    if not speed_ok(L, mask1, j1, k1):
        return False
    d = start_dir if start_dir != 0 else lc_dir(L, c)
    if d != 0 and not ban_ok(L, lane, lane + d, s, s1):
        return False
    t = L.t0 + i * L.dt
    if not lights_ok(L, t, s, v, a, s1):
        return False
    return step_safe(L, i, s, v, a, lane_mask(L, lane, c), mask1)


@numba.njit(**NO_REFCOUNT)
def start_safe(L):  # type: ignore[no-untyped-def]
    """The start state is safe at t0 (instant 0)."""
    return safe_instant(L, 0, np.int64(1) << L.lane0, L.s0, L.v0)


@numba.njit(**NO_REFCOUNT)
def terminal_cost(L, i1, j1, k1, vfree):  # type: ignore[no-untyped-def]
    """Terminal cost of a state at layer i1, or -1 when it is not terminal."""
    if j1 >= L.j_goal:
        return 0.0
    if i1 >= L.i_horizon:
        return vfree[j1, k1]
    return -1.0


@numba.njit(**NO_REFCOUNT)
def state_key(L, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    return (((np.int64(i) * L.n_lanes + lane) * L.n_lc + c) * L.n_j + j) * L.n_k + k


@numba.njit(**NO_REFCOUNT)
def decode_key(L, key):  # type: ignore[no-untyped-def]
    k = key % L.n_k
    key //= L.n_k
    j = key % L.n_j
    key //= L.n_j
    c = key % L.n_lc
    key //= L.n_lc
    lane = key % L.n_lanes
    i = key // L.n_lanes
    return i, lane, c, j, k

"""Replanning at any period: the schedule, the executed segments, and the reused tables.

A closed loop (:mod:`sbomp.simulate`) replans every ``period`` seconds from the exact state it
reached (CONVENTIONS, issue 32 item 3). Three parts live here:

* :func:`schedule` -- checks the period (any finite ``period > 0``, also below ``dt``) and
  derives the *strict* check grid: the scenario's safety instants are ``t0 + n dt/Q``
  (``Q = substeps``); a replan at ``t_c`` checks ``t_c + n dt/Q``, which misses them when
  ``t_c - t0`` is not a multiple of ``dt/Q``. ``Q' = r Q`` (the smallest ``r``) makes
  ``dt/Q'`` divide both ``dt/Q`` and the period, so every replan instant lies on the grid of
  ``dt/Q'`` and a plan with ``substeps = Q'`` checks every instant of the scenario.
* :func:`cut_segment` -- what a cycle executes of a plan: its motion (constant acceleration
  within a step) for ``period`` seconds; a lane change, once its step is entered, runs to its
  end (a replan never starts mid-change); a cut that would end on a state above a speed limit
  of its lane is moved to the end of that step (a lattice state, within the limits).
* :class:`CycleTables` -- builds each cycle's :class:`~sbomp.planner.PlanningInstance`, reusing
  what does not depend on the start: the step cost table, the lights' and ban zones' arrays
  (:func:`sbomp.lattice.start_free_arrays`) and V_free (h_DP), which depends on the start only
  through the station offset to the goal whenever the relaxed speed cap is the same at every
  station of the lattice (then V_free[j, k] = F[j_goal - j, k] for one table F, computed once
  by the same kernel: equal, bit for bit, to a fresh V_free). h_ST, the other vehicles'
  positions at the check instants and the first step are rebuilt: they are anchored at the
  exact start (its time and its station grid ``s0 + v0 dt/2 + j ds``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sbomp.plan import PlanAction, PlanState
from sbomp.scenario import Scenario

#: the strict check grid refines the scenario's by at most this factor
MAX_REFINE = 25
#: times closer than this [s] are one instant
TIME_EPS = 1e-9


@dataclass(frozen=True)
class Schedule:
    """When a closed loop replans: every ``period`` [s]; ``whole_steps`` = period / dt when
    that is a whole number (then every replan starts on the first plan's lattice), else 0;
    ``strict_substeps`` = Q' (see the module doc)."""

    period: float
    dt: float
    substeps: int
    strict_substeps: int
    whole_steps: int

    @property
    def check_interval(self) -> float:
        """The scenario's safety-check interval dt / substeps [s]."""
        return self.dt / self.substeps


def _is_multiple(x: float, unit: float) -> int:
    """x / unit when it is a whole number >= 1 (relative 1e-9), else 0."""
    n = round(x / unit)
    return n if n >= 1 and abs(x - n * unit) <= 1e-9 * max(1.0, abs(x)) else 0


def schedule(period: float, dt: float, substeps: int) -> Schedule:
    """The schedule of replanning every ``period`` [s] on a lattice of step ``dt`` [s] with
    ``substeps`` safety checks per step; ValueError naming ``--replan-every`` for a period
    that is not finite and > 0, or whose strict grid would need a refinement above
    :data:`MAX_REFINE`."""
    if not (isinstance(period, int | float) and math.isfinite(period) and period > 0):
        raise ValueError(f"--replan-every: must be a finite number of seconds > 0, got {period}")
    h_q = dt / substeps
    for r in range(1, MAX_REFINE + 1):
        if _is_multiple(period, h_q / r):
            return Schedule(float(period), dt, substeps, substeps * r, _is_multiple(period, dt))
    raise ValueError(
        f"--replan-every: {period:g} s is not a multiple of dt / (substeps r) = "
        f"{h_q:g} s / r for any integer r <= {MAX_REFINE} (planning.dt = {dt:g} s, "
        f"substeps = {substeps}): replans could not check the scenario's safety instants"
    )


# ----------------------------------------------------------------------------- segments


@dataclass(frozen=True)
class Move:
    """One executed piece of motion: constant acceleration ``action.a`` [m/s^2] for
    ``duration`` [s] from the previous state to ``end``; ``action.lane_change`` as in a plan."""

    action: PlanAction
    duration: float
    end: PlanState


def plan_moves(states: tuple[PlanState, ...], actions: tuple[PlanAction, ...]) -> list[Move]:
    """A plan's steps as moves."""
    return [Move(a, b.t - s.t, b) for a, s, b in zip(actions, states[:-1], states[1:], strict=True)]


def _mid_change(st: PlanState) -> bool:
    return st.to_lane != st.lane


def speed_ok(sc: Scenario, st: PlanState, tol: float = 1e-9) -> bool:
    """``st`` within the speed limit of every lane it occupies (zones [from, to), the
    vehicle's v_max) [m/s]."""
    lanes = {st.lane, st.to_lane}
    cap = sc.vehicle.v_max
    for z in sc.road.speed_limits:
        if z.start <= st.s < z.end and lanes & set(z.lanes):
            cap = min(cap, z.v_max)
    return st.v <= cap + tol


def cut_segment(
    sc: Scenario, start: PlanState, moves: list[Move], t_end: float, s_goal: float
) -> tuple[list[Move], list[Move]]:
    """(executed, rest): the moves from ``start`` up to time ``t_end`` [s] (see the module
    doc), stopping early at a state at or past ``s_goal`` [m]; ``rest`` continues from the
    executed end (a move cut in two keeps its acceleration)."""
    out: list[Move] = []
    rest = list(moves)
    cur = start
    while rest:
        mv = rest[0]
        t1 = cur.t + mv.duration
        inside = t1 > t_end + TIME_EPS
        committed = mv.action.lane_change != 0 or _mid_change(cur) or _mid_change(mv.end)
        if inside and not committed:
            tau = t_end - cur.t
            a = mv.action.a
            piece = PlanState(
                t_end,
                cur.s + cur.v * tau + 0.5 * a * tau * tau,
                max(cur.v + a * tau, 0.0),
                cur.lane,
                cur.lane,
            )
            if speed_ok(sc, piece):
                out.append(Move(mv.action, tau, piece))
                rest[0] = Move(PlanAction(a, 0), mv.duration - tau, mv.end)
                return out, rest
            # a replan here would start above a limit: the step runs to its (checked) end
        out.append(mv)
        rest.pop(0)
        cur = mv.end
        if not _mid_change(cur) and (cur.t >= t_end - TIME_EPS or cur.s >= s_goal - 1e-9):
            break
    return out, rest


def brake_move(sc: Scenario, st: PlanState, duration: float) -> Move:
    """The hardest braking the vehicle allows for ``duration`` [s] (stopping at v = 0), in
    the lane ``st`` is heading to (the fallback when no plan is left)."""
    a = sc.vehicle.a_min
    if st.v + a * duration < 0.0:
        a = -st.v / duration
    s = st.s + st.v * duration + 0.5 * a * duration * duration
    v = max(st.v + a * duration, 0.0)
    end = PlanState(st.t + duration, s, v, st.to_lane, st.to_lane)
    return Move(PlanAction(a, 0), duration, end)


# ----------------------------------------------------------------------------- instants


def check_instants(
    states: list[PlanState], moves: list[Move], t0: float, h_q: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The contract's safety instants of a trajectory (``states[0]`` then one state per move):
    every ``t0 + n h_q`` [s] inside a move and every state. Returns (t, s, v, lane bitmask):
    at a state its lanes, strictly inside a move the lanes of both states it joins
    (DESIGN.md "Safety")."""
    one = np.int64(1)

    def mask(st: PlanState) -> int:
        return int((one << st.lane) | (one << st.to_lane))

    ts, ss, vs, ms = [states[0].t], [states[0].s], [states[0].v], [mask(states[0])]
    for a_st, mv in zip(states[:-1], moves, strict=True):
        b_st = mv.end
        n_lo = math.floor((a_st.t - t0) / h_q + TIME_EPS) + 1
        n_hi = math.ceil((b_st.t - t0) / h_q - TIME_EPS) - 1
        if n_hi >= n_lo:
            tau = t0 + h_q * np.arange(n_lo, n_hi + 1) - a_st.t
            tau = tau[(tau > TIME_EPS) & (tau < mv.duration - TIME_EPS)]
            a = mv.action.a
            ts += (a_st.t + tau).tolist()
            ss += (a_st.s + a_st.v * tau + 0.5 * a * tau * tau).tolist()
            vs += (a_st.v + a * tau).tolist()
            ms += [mask(a_st) | mask(b_st)] * tau.size
        ts.append(b_st.t)
        ss.append(b_st.s)
        vs.append(b_st.v)
        ms.append(mask(b_st))
    return np.array(ts), np.array(ss), np.array(vs), np.array(ms, dtype=np.int64)


def min_margin(
    sc: Scenario, t0_others: float, inst: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> tuple[float, float]:
    """(minimum gap [m], minimum safety margin [m]) of the ego at the instants ``inst``
    (:func:`check_instants`) to ``sc``'s other vehicles (their motion anchored at
    ``t0_others``), over the instants where they share a lane; inf when none does. The margin
    is the gap minus the required one (gap_min, plus time_headway v ahead): < 0 is unsafe."""
    from sbomp.prediction import positions

    pl = sc.planning
    t, s_e, v_e, mask_e = inst
    best_gap, best_margin = math.inf, math.inf
    for o in sc.others:
        s_o, mask_o = positions(o, t, t0_others)
        shared = (mask_o & mask_e) != 0
        if not shared.any():
            continue
        ahead = (s_o - o.length) - s_e
        behind = (s_e - sc.vehicle.length) - s_o
        gap = np.maximum(ahead, behind)
        margin = np.maximum(ahead - (pl.gap_min + pl.time_headway * v_e), behind - pl.gap_min)
        best_gap = min(best_gap, float(gap[shared].min()))
        best_margin = min(best_margin, float(margin[shared].min()))
    return best_gap, best_margin


def admitted(sc: Scenario, start: PlanState, moves: list[Move], t0_grid: float, h_q: float) -> bool:
    """The segment is safe, by the planner's prediction ``sc`` (its vehicles anchored at
    ``sc.ego.t``), at every safety instant of the grid ``t0_grid + n h_q`` it spans and at its
    states, and within the speed limits at its states (what the closed loop's checks will
    ask of it)."""
    if not moves:
        return True
    states = [start] + [m.end for m in moves]
    _, margin = min_margin(sc, sc.ego.t, check_instants(states, moves, t0_grid, h_q))
    return margin >= -1e-9 and all(speed_ok(sc, m.end) for m in moves)


# ----------------------------------------------------------------------------- tables


@dataclass
class ReuseCounts:
    """How often each start-free table was reused or built, and the seconds building took."""

    cycles: int = 0
    vfree_reused: int = 0
    vfree_built: int = 0
    shared_built: int = 0
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "vfree_reused": self.vfree_reused,
            "vfree_built": self.vfree_built,
            "shared_built": self.shared_built,
            "seconds": dict(self.seconds),
        }


class CycleTables:
    """Builds the planning instance of each cycle of one closed loop; with ``reuse`` the
    start-free tables are computed once and reused (module doc), without it everything is
    built afresh each cycle (the baseline)."""

    def __init__(self, reuse: bool = True) -> None:
        self.reuse = reuse
        self.counts = ReuseCounts()
        self._shared: dict[tuple[Any, ...], dict[str, np.ndarray]] = {}
        #: F tables by (start-free key, relaxed speed cap): (rows D, F)
        self._free: dict[tuple[Any, ...], np.ndarray] = {}
        #: cycles left that plan with the full h_ST at once (the h_ST window missed lately)
        self.full_st_cycles = 0
        #: the lattice and V_free build time [s] of the current cycle (set by the loop)
        self.base_seconds = 0.0

    def _add(self, name: str, seconds: float) -> None:
        self.counts.seconds[name] = self.counts.seconds.get(name, 0.0) + seconds

    @staticmethod
    def _key(sc: Scenario) -> tuple[Any, ...]:
        """What the start-free arrays depend on (substeps does not enter them)."""
        p = sc.planning
        road = (sc.road.lanes, sc.road.speed_limits, sc.road.no_lane_change)
        return (p.dt, p.da, sc.vehicle, sc.traffic_lights, road)

    def instance(self, sc: Scenario) -> Any:
        """The :class:`~sbomp.planner.PlanningInstance` of ``sc`` (V_free seeded when
        reused)."""
        from sbomp.lattice import build_lattice, lattice_states, start_free_arrays
        from sbomp.memory_limit import resolve_memory_limit
        from sbomp.planner import PlanningInstance
        from sbomp.state_index import choose_index_kind

        self.counts.cycles += 1
        if not self.reuse:
            return PlanningInstance(sc)
        t = time.perf_counter()
        key = self._key(sc)
        shared = self._shared.get(key)
        if shared is None:
            shared = self._shared[key] = start_free_arrays(sc)
            self.counts.shared_built += 1
        limit = resolve_memory_limit(None)
        kind = choose_index_kind("auto", lattice_states(sc), limit)
        L = build_lattice(sc, limit, kind, shared=shared)
        inst = PlanningInstance(sc, lattice=L)
        inst.build_seconds["lattice"] = time.perf_counter() - t
        self._add("lattice", inst.build_seconds["lattice"])
        t = time.perf_counter()
        vfree = self.free_value(key, L)
        if vfree is not None:
            inst.seed_table("dp", vfree, time.perf_counter() - t)
            self._add("dp", time.perf_counter() - t)
        return inst

    def free_value(self, key: tuple[Any, ...], L: Any) -> np.ndarray | None:
        """V_free of lattice ``L`` from the shared table F (None when the relaxed speed cap
        varies over the lattice's stations: then the instance builds its own)."""
        from sbomp.heuristics import free_cost_to_go

        cap = L.kcap_relaxed
        if cap.size == 0 or int(cap.min()) != int(cap.max()):
            self.counts.vfree_built += 1
            return None
        fkey = (*key, int(cap[0]))
        table = self._free.get(fkey)
        if table is None or table.shape[0] - (L.n_j - L.j_goal) < L.j_goal:
            rows = max(2 * L.j_goal, 1)
            tail = L.n_j - L.j_goal  # stations past the goal: fixed by n_k and m_hi
            L_far = L._replace(
                j_goal=rows,
                n_j=rows + tail,
                kcap_relaxed=np.full(rows + tail, int(cap[0]), dtype=cap.dtype),
            )
            table = self._free[fkey] = free_cost_to_go(L_far)
            self.counts.vfree_built += 1
        else:
            self.counts.vfree_reused += 1
        rows = table.shape[0] - (L.n_j - L.j_goal)
        lo = rows - L.j_goal
        return np.ascontiguousarray(table[lo : lo + L.n_j])


# ----------------------------------------------------------------------------- h_ST window

#: expansions the search may take with the windowed h_ST before the loop falls back on the
#: full h_ST (about 10 ms of search; the built-in suite's plans take at most 2 222 with h_ST)
WINDOW_EXPANSIONS = 5000
#: after a cycle that needed the full h_ST, the next cycles use it at once, this many of them
#: (consecutive situations are alike: the obstacle the window missed is still there)
WINDOW_RETRY = 10


def windowed_st(L: Any, vfree: np.ndarray, layers: int) -> tuple[np.ndarray, float]:
    """(h_W[i, j, k], h_W(start)): h_ST over the first ``layers`` time layers with V_free as
    the terminal cost at layer ``layers``, and V_free on the later layers (the full h_ST when
    ``layers`` >= i_horizon).

    Admissible: the relaxed DP of h_ST with V_free standing in for the cost-to-go at layer
    ``layers`` (V_free is a lower bound there: the obstacle-free optimum to the goal, no time
    limit, speed caps relaxed), and V_free beyond. Consistent: within the window as h_ST, at
    its edge h_W(i) <= c + V_free(next) by the DP, beyond it as h_DP. So A* with h_W returns
    the optimum; it only expands more where obstacles beyond the window matter. It costs the
    window's share of h_ST's reachable cone (about a quarter at half the horizon)."""
    from sbomp.heuristics import spatiotemporal_cost_to_go

    if layers >= L.i_horizon:
        return spatiotemporal_cost_to_go(L, vfree)  # type: ignore[no-any-return]
    h, h0 = spatiotemporal_cost_to_go(L._replace(i_horizon=max(int(layers), 1)), vfree)
    out = np.empty((L.i_horizon, L.j_goal, L.n_k))
    out[: h.shape[0]] = h
    out[h.shape[0] :] = vfree[None, : L.j_goal]
    return out, float(h0)


__all__ = [
    "CycleTables",
    "MAX_REFINE",
    "Move",
    "ReuseCounts",
    "Schedule",
    "admitted",
    "brake_move",
    "check_instants",
    "cut_segment",
    "min_margin",
    "plan_moves",
    "schedule",
    "speed_ok",
    "windowed_st",
    "WINDOW_EXPANSIONS",
    "WINDOW_RETRY",
]

"""Why a plan is infeasible, and the single relaxation that makes it feasible (GitHub issue 29).

An ``infeasible`` plan carries ``reason`` = {``code``, ``message``, ``details``}
(DESIGN.md "Files", CONVENTIONS 28-29). The codes, in the order they are decided:

``unsafe_start``
    The start state breaks the safety rule at t0 against one or more vehicles in the ego's
    lane; ``details.conflicts`` lists each: vehicle id, lane, side (ahead/behind), the gap [m],
    the required gap [m] and its terms (gap_min [m], time_headway [s] x v0 [m/s]).
``limit_unreachable``
    The start is safe, but the problem stays infeasible with every vehicle, light and ban zone
    removed: the speed limits alone cannot be met (the ego is too fast to brake below a limit
    before it applies). ``details.limit`` names the zone; ``braking_distance`` [m] =
    (v0^2 - v_max^2) / (2 |a_min|) against ``distance`` [m] from the front bumper to the zone.
``search_exhausted``
    Every reachable state was expanded. ``details.t_blocked`` [s] is the earliest time at which
    no state is reachable: every successor of every state reachable at ``t_last`` [s] =
    t_blocked - dt breaks a rule; ``details.blocked_by`` ranks the rules (vehicles by id and
    lane, lights, speed limits, lane-change bans) by the share of those successors each blocks.

The diagnosis sweeps the lattice forward layer by layer (:func:`reachable_frontier`, the same
step rules as the search's kernels, two layers in memory) and attributes each blocked successor
of the last reachable layer to every rule it breaks (:func:`_attribute`).

:func:`find_relaxation` re-plans relaxed problems (drop one vehicle, one light, one speed-limit
zone or one ban zone, the headway term, halve dt keeping the lane-change duration) within a
time budget, most promising first (the ranked blockers), and returns the first that is
feasible, or None with the list of what was tried.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numba
import numpy as np

from sbomp.kernels import (
    LaneMove,
    Motion,
    Origin,
    lane_mask,
    lane_transitions,
    lc_dir,
    start_safe,
    step_feasible,
    step_target,
)
from sbomp.lattice import Lattice
from sbomp.scenario import Scenario

if TYPE_CHECKING:
    from sbomp.planner import PlanningInstance

REASON_CODES = ("unsafe_start", "limit_unreachable", "search_exhausted")
RELAXATION_KINDS = (
    "drop_vehicle",
    "drop_light",
    "drop_speed_limit",
    "drop_no_lane_change",
    "no_time_headway",
    "halve_dt",
)
#: default wall-time budget of :func:`find_relaxation` [s]
DEFAULT_RELAX_SECONDS = 20.0
#: most frontier states whose successors are attributed (evenly strided beyond)
MAX_ATTRIBUTED_STATES = 20_000


# ============================================================================ kernels


@numba.njit(cache=True)
def reachable_frontier(L: Lattice, vfree: np.ndarray):  # type: ignore[no-untyped-def]
    """Forward sweep of the search graph, one time layer at a time.

    Returns (reached, i_last, frontier, counts): ``reached`` True when a terminal state (goal
    station, or the time horizon with a finite V_free) is reachable (the problem is feasible;
    the sweep stops there); else ``i_last`` the last layer holding a reachable state (0: only
    the start; -1: the start is unsafe), ``frontier[lane, c, j, k]`` its states and
    ``counts[i]`` the number of reachable states per layer."""
    n_i, n_m = L.i_horizon, L.m_hi - L.m_lo + 1
    cur = np.zeros((L.n_lanes, L.n_lc, L.j_goal, L.n_k), dtype=np.bool_)
    nxt = np.zeros_like(cur)
    counts = np.zeros(n_i + 1, dtype=np.int64)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    if not start_safe(L):
        return False, -1, cur, counts
    counts[0] = 1
    n_tr = lane_transitions(L, L.lane0, 0, out_lane, out_c, out_start)
    origin = Origin(0, L.lane0, 0, L.s0, L.v0)
    for n in range(L.first_k.shape[0]):
        k1 = L.first_k[n]
        motion = Motion(L.first_a[n], L.s_base + k1 * L.ds, k1, k1)
        for q in range(n_tr):
            if step_feasible(L, origin, motion, LaneMove(out_lane[q], out_c[q], out_start[q])):
                if k1 >= L.j_goal or (n_i <= 1 and vfree[k1, k1] < np.inf):
                    return True, 0, cur, counts
                if n_i > 1 and not nxt[out_lane[q], out_c[q], k1, k1]:
                    nxt[out_lane[q], out_c[q], k1, k1] = True
                    counts[1] += 1
    if counts[1] == 0:
        return False, 0, cur, counts
    for i in range(1, n_i):
        cur, nxt = nxt, cur
        nxt[:] = False
        for lane in range(L.n_lanes):
            for c in range(L.n_lc):
                n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
                for j in range(L.j_goal):
                    s = L.s_base + j * L.ds
                    for k in range(L.n_k):
                        if not cur[lane, c, j, k]:
                            continue
                        origin = Origin(i, lane, c, s, k * L.dv)
                        for col in range(n_m):
                            j1, k1, ok = step_target(L, j, k, col)
                            if not ok:
                                continue
                            motion = Motion((L.m_lo + col) * L.da, L.s_base + j1 * L.ds, j1, k1)
                            for q in range(n_tr):
                                nl, nc = out_lane[q], out_c[q]
                                terminal = j1 >= L.j_goal or i + 1 >= n_i
                                if not terminal and nxt[nl, nc, j1, k1]:
                                    continue
                                move = LaneMove(nl, nc, out_start[q])
                                if not step_feasible(L, origin, motion, move):
                                    continue
                                if j1 >= L.j_goal or (i + 1 >= n_i and vfree[j1, k1] < np.inf):
                                    return True, i, cur, counts
                                if not terminal:
                                    nxt[nl, nc, j1, k1] = True
                                    counts[i + 1] += 1
        if i + 1 >= n_i or counts[i + 1] == 0:
            return False, i, cur, counts
    return False, n_i - 1, cur, counts


@numba.njit(cache=True)
def _light_blocks(L, n, t, s, v, a, s1):  # type: ignore[no-untyped-def]
    """Light n forbids the step from s to s1 (the kernels' ``lights_ok`` for one light)."""
    sl = L.light_s[n]
    if not (s <= sl and s1 > sl):
        return False
    d = sl - s
    tau = 0.0
    if d > 0.0:
        disc = max(v * v + 2.0 * a * d, 0.0)
        den = v + math.sqrt(disc)
        tau = 2.0 * d / den if den > 0.0 else 0.0
    tc = t + tau
    if L.light_cycle[n] > 0.0:
        if not (tc + L.light_offset[n]) % L.light_cycle[n] < L.light_green[n]:
            return True
    for r in range(L.light_ptr[n], L.light_ptr[n + 1]):
        if L.closed_lo[r] <= tc <= L.closed_hi[r]:
            return True
    return False


class Successor(NamedTuple):
    """One successor edge to attribute: from time layer ``i`` and state (``lane``, lane-change
    code ``c``, station ``s`` [m], speed ``v`` [m/s]) with acceleration ``a`` [m/s^2] to station
    index ``j1``, speed index ``k1``, lane ``nl`` and code ``nc``; ``sd`` the direction of a
    change that starts on this step (0: none)."""

    i: int
    lane: int
    c: int
    s: float
    v: float
    a: float
    j1: int
    k1: int
    nl: int
    nc: int
    sd: int


class RuleCounts(NamedTuple):
    """Successors blocked per rule: ``veh[obs, lane]``, ``light[n]``, ``limit[lane]`` (with
    ``lim_s[lane]`` the least station [m] a limit blocks) and ``ban[zone]``."""

    veh: np.ndarray
    light: np.ndarray
    limit: np.ndarray
    lim_s: np.ndarray
    ban: np.ndarray


@numba.njit(cache=True)
def _attribute_one(L, e, counts):  # type: ignore[no-untyped-def]
    """Add the rules that successor ``e`` (a :class:`Successor`) breaks to ``counts`` (a
    :class:`RuleCounts`); returns True when any is broken."""
    i, lane, c, s, v, a, j1, k1, nl, nc, sd = e
    veh, light, limit, lim_s, ban = counts
    hit = False
    mask0 = lane_mask(L, lane, c)
    mask1 = lane_mask(L, nl, nc)
    s1 = L.s_base + j1 * L.ds
    for ln in range(L.n_lanes):
        if mask1 & (np.int64(1) << ln) and k1 > L.kcap[ln, j1]:
            limit[ln] += 1
            lim_s[ln] = min(lim_s[ln], s1)
            hit = True
    d = sd if sd != 0 else lc_dir(L, c)
    if d != 0:
        pair = (np.int64(1) << lane) | (np.int64(1) << (lane + d))
        for z in range(L.ban_lo.shape[0]):
            if (L.ban_mask[z] & pair) == pair and s < L.ban_hi[z] and s1 > L.ban_lo[z]:
                ban[z] += 1
                hit = True
    t = L.t0 + i * L.dt
    for n in range(L.light_s.shape[0]):
        if _light_blocks(L, n, t, s, v, a, s1):
            light[n] += 1
            hit = True
    q_n = L.substeps
    for o in range(L.obs_len.shape[0]):
        for q in range(1, q_n + 1):
            tau = q * L.dt / q_n
            se = s + v * tau + 0.5 * a * tau * tau
            ve = v + a * tau
            m = (mask0 | mask1) if q < q_n else mask1
            both = L.obs_mask[i * q_n + q, o] & m
            if not both:
                continue
            so = L.obs_s[i * q_n + q, o]
            if (so - L.obs_len[o]) - se >= L.gap_min + L.headway * ve:
                continue
            if (se - L.ego_length) - so >= L.gap_min:
                continue
            ln = 0
            while not both & (np.int64(1) << ln):
                ln += 1
            veh[o, ln] += 1
            hit = True
            break
    return hit


@numba.njit(cache=True)
def _attribute(L, vfree, frontier, i, max_states):  # type: ignore[no-untyped-def]
    """Counters of the rules broken by the successors of the frontier (layer i; i = 0: the
    start): (n_states, n_successors, n_unexplained, veh[obs, lane], light[n], limit[lane],
    lim_s[lane] the least station [m] a limit blocks, ban[z]). Successors leaving the speed
    grid (v < 0, v > v_max) are no actions and not counted; a successor that breaks no rule
    but ends at the time horizon with an infinite V_free (the goal station out of reach even on
    an empty road) counts in ``n_dead`` (returned after ``n_free``). At most ``max_states``
    states, evenly strided, are examined."""
    veh = np.zeros((L.obs_len.shape[0], L.n_lanes), dtype=np.int64)
    light = np.zeros(L.light_s.shape[0], dtype=np.int64)
    limit = np.zeros(L.n_lanes, dtype=np.int64)
    lim_s = np.full(L.n_lanes, np.inf)
    ban = np.zeros(L.ban_lo.shape[0], dtype=np.int64)
    counts = RuleCounts(veh, light, limit, lim_s, ban)
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    n_states = 0
    n_succ = 0
    n_free = 0
    n_dead = 0
    if i == 0:
        n_states = 1
        n_tr = lane_transitions(L, L.lane0, 0, out_lane, out_c, out_start)
        for n in range(L.first_k.shape[0]):
            k1 = L.first_k[n]
            for q in range(n_tr):
                n_succ += 1
                e = Successor(
                    0, L.lane0, 0, L.s0, L.v0, L.first_a[n], k1, k1, out_lane[q], out_c[q],
                    out_start[q],
                )  # fmt: skip
                if not _attribute_one(L, e, counts):
                    if k1 < L.j_goal and L.i_horizon <= 1 and vfree[k1, k1] == np.inf:
                        n_dead += 1
                    else:
                        n_free += 1
        return n_states, n_succ, n_free, n_dead, veh, light, limit, lim_s, ban
    total = 0
    for lane in range(L.n_lanes):
        for c in range(L.n_lc):
            for j in range(L.j_goal):
                for k in range(L.n_k):
                    if frontier[lane, c, j, k]:
                        total += 1
    stride = max(1, (total + max_states - 1) // max_states)
    seen = 0
    n_m = L.m_hi - L.m_lo + 1
    for lane in range(L.n_lanes):
        for c in range(L.n_lc):
            n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
            for j in range(L.j_goal):
                s = L.s_base + j * L.ds
                for k in range(L.n_k):
                    if not frontier[lane, c, j, k]:
                        continue
                    seen += 1
                    if (seen - 1) % stride != 0:
                        continue
                    n_states += 1
                    for col in range(n_m):
                        m = L.m_lo + col
                        k1 = k + m
                        if k1 < 0 or k1 >= L.n_k:
                            continue
                        j1 = j + 2 * k + m
                        for q in range(n_tr):
                            n_succ += 1
                            e = Successor(
                                i, lane, c, s, k * L.dv, m * L.da, j1, k1, out_lane[q],
                                out_c[q], out_start[q],
                            )  # fmt: skip
                            if not _attribute_one(L, e, counts):
                                dead = j1 < L.j_goal and i + 1 >= L.i_horizon
                                if dead and vfree[j1, k1] == np.inf:
                                    n_dead += 1
                                else:
                                    n_free += 1
    return n_states, n_succ, n_free, n_dead, veh, light, limit, lim_s, ban


# ============================================================================ diagnosis


def _reason(code: str, message: str, details: dict[str, Any]) -> dict[str, Any]:
    return {"code": code, "message": message, "details": details}


def start_conflicts(sc: Scenario) -> list[dict[str, Any]]:
    """The vehicles the start state is unsafe against at t0 (DESIGN.md "Safety"), each with
    its lane, side, gap [m], required gap [m] and the gap's terms."""
    from sbomp.prediction import positions

    e, p = sc.ego, sc.planning
    out = []
    for o in sc.others:
        s_arr, mask = positions(o, np.array([e.t]), e.t)
        if not int(mask[0]) >> e.lane & 1:
            continue
        so = float(s_arr[0])
        ahead = (so - o.length) - e.s
        behind = (e.s - sc.vehicle.length) - so
        need_ahead = p.gap_min + p.time_headway * e.v
        if ahead >= need_ahead or behind >= p.gap_min:
            continue
        if ahead >= behind:  # the other vehicle's rear is ahead of the ego's front
            side, gap, need = "ahead", ahead, need_ahead
        else:
            side, gap, need = "behind", behind, p.gap_min
        out.append(
            {
                "vehicle": o.id,
                "lane": e.lane,
                "side": side,
                "gap": round(gap, 6),
                "required_gap": round(need, 6),
                "gap_min": p.gap_min,
                "time_headway": p.time_headway if side == "ahead" else 0.0,
                "v_ego": e.v,
            }
        )
    return out


def _conflict_text(c: dict[str, Any]) -> str:
    if c["side"] == "ahead":
        return (
            f"vehicle {c['vehicle']} in lane {c['lane']} is {c['gap']:.2f} m ahead; the rule"
            f" asks {c['required_gap']:.2f} m = gap_min {c['gap_min']:g} m + time_headway"
            f" {c['time_headway']:g} s x {c['v_ego']:.2f} m/s"
        )
    return (
        f"vehicle {c['vehicle']} in lane {c['lane']} is {c['gap']:.2f} m behind; the rule asks"
        f" gap_min {c['gap_min']:g} m"
    )


def _limit_zone(sc: Scenario, lane: int, s: float) -> dict[str, Any] | None:
    """The lowest speed-limit zone of ``lane`` covering station s, as a JSON object."""
    best = None
    for n, z in enumerate(sc.road.speed_limits):
        if lane in z.lanes and z.start <= s + 1e-9 and s < z.end + 1e-9:
            if best is None or z.v_max < sc.road.speed_limits[best].v_max:
                best = n
    if best is None:
        return None
    z = sc.road.speed_limits[best]
    return {"index": best, "lanes": list(z.lanes), "from": z.start, "to": z.end, "v_max": z.v_max}


def _blockers(
    sc: Scenario, L: Lattice, vfree: np.ndarray, frontier: np.ndarray, i_last: int
) -> dict[str, Any]:
    """The rules that block the frontier's successors, ranked (``blocked_by``)."""
    n_st, n_succ, n_free, n_dead, veh, light, limit, lim_s, ban = _attribute(
        L, vfree, frontier, i_last, MAX_ATTRIBUTED_STATES
    )
    total = max(int(n_succ), 1)
    rows: list[dict[str, Any]] = []
    for o, ln in zip(*np.nonzero(veh), strict=True):
        rows.append(
            {"kind": "vehicle", "id": sc.others[o].id, "lane": int(ln), "n": int(veh[o, ln])}
        )
    for n in np.flatnonzero(light):
        tl = sc.traffic_lights[n]
        rows.append({"kind": "light", "id": tl.id, "s": tl.s, "n": int(light[n])})
    for ln in np.flatnonzero(limit):
        zone = _limit_zone(sc, int(ln), float(lim_s[ln]))
        if zone is None:
            row: dict[str, Any] = {
                "kind": "vehicle_v_max",
                "lane": int(ln),
                "v_max": sc.vehicle.v_max,
            }
        else:
            row = {"kind": "speed_limit", "lane": int(ln), **zone}
        rows.append({**row, "n": int(limit[ln])})
    for z in np.flatnonzero(ban):
        b = sc.road.no_lane_change[z]
        rows.append(
            {
                "kind": "no_lane_change",
                "index": int(z),
                "lanes": list(b.lanes),
                "from": b.start,
                "to": b.end,
                "n": int(ban[z]),
            }
        )
    if n_dead:
        rows.append({"kind": "goal_out_of_reach", "n": int(n_dead)})
    for r in rows:
        r["successors"] = r.pop("n")
        r["share"] = round(r["successors"] / total, 4)
    rows.sort(key=lambda r: (-r["successors"], r["kind"], str(r.get("id", r.get("lane")))))
    return {
        "states_examined": int(n_st),
        "successors": int(n_succ),
        "unexplained": int(n_free),
        "blocked_by": rows,
    }


def _blocker_text(b: dict[str, Any]) -> str:
    pct = f"{100 * b['share']:.0f}%"
    kind = b["kind"]
    if kind == "vehicle":
        return f"vehicle {b['id']} in lane {b['lane']} ({pct})"
    if kind == "light":
        return f"light {b['id']} at s = {b['s']:.1f} m ({pct})"
    if kind == "speed_limit":
        return (
            f"speed limit {b['v_max']:g} m/s in lane {b['lane']} on [{b['from']:.1f},"
            f" {b['to']:.1f}] m ({pct})"
        )
    if kind == "vehicle_v_max":
        return f"the vehicle's v_max {b['v_max']:g} m/s ({pct})"
    if kind == "goal_out_of_reach":
        return f"the goal station out of reach at the time horizon even on an empty road ({pct})"
    return f"no-lane-change zone {b['index']} on [{b['from']:.1f}, {b['to']:.1f}] m ({pct})"


def _sweep(inst: PlanningInstance) -> tuple[bool, int, np.ndarray, np.ndarray]:
    reached, i_last, frontier, counts = reachable_frontier(inst.lattice, inst.free_cost_to_go())
    return bool(reached), int(i_last), frontier, counts


def _limits_only(sc: Scenario) -> Scenario:
    return replace(sc, others=(), traffic_lights=(), road=replace(sc.road, no_lane_change=()))


def diagnose(inst: PlanningInstance) -> dict[str, Any]:
    """The reason {code, message, details} why the instance's problem has no plan (module
    docstring). Decides feasibility itself (an exact forward sweep): a feasible problem gives
    code ``feasible`` (a search that ran out of budget, or a bug)."""
    from sbomp.planner import PlanningInstance

    sc, L = inst.scenario, inst.lattice
    conflicts = start_conflicts(sc)
    if conflicts or not inst.start_is_safe():
        text = "; ".join(_conflict_text(c) for c in conflicts) or "the start is unsafe"
        return _reason(
            "unsafe_start",
            f"the start is unsafe at t = {sc.ego.t:g} s: {text}",
            {"t": sc.ego.t, "conflicts": conflicts},
        )
    reached, i_last, frontier, counts = _sweep(inst)
    if reached:
        return _reason("feasible", "a plan exists (the search stopped early)", {})
    t_last = L.t0 + i_last * L.dt
    details: dict[str, Any] = {
        "t_last": round(t_last, 9),
        "t_blocked": round(t_last + L.dt, 9),
        "states_at_t_last": int(counts[i_last]) if i_last > 0 else 1,
        "reachable_per_step": [int(x) for x in counts[: i_last + 1]],
        **_blockers(sc, L, inst.free_cost_to_go(), frontier, i_last),
    }
    tops = ", ".join(_blocker_text(b) for b in details["blocked_by"][:3]) or "nothing attributed"
    if sc.road.speed_limits:
        relaxed = PlanningInstance(_limits_only(sc), inst.memory_limit)
        r_reached, r_last, r_front, _ = _sweep(relaxed)
        if not r_reached:
            limit = _unreachable_limit(sc, relaxed, r_front, r_last)
            if limit is not None:
                details["limit"] = limit
                return _reason("limit_unreachable", _limit_text(sc, L, limit), details)
    n_states = details["states_at_t_last"]
    msg = (
        f"search exhausted: no state at t = {details['t_blocked']:g} s is reachable; every"
        f" successor of the {n_states} state(s) reachable at t = {t_last:g} s is blocked,"
        f" by {tops}"
    )
    return _reason("search_exhausted", msg, details)


def _limit_text(sc: Scenario, L: Lattice, limit: dict[str, Any]) -> str:
    where = (
        f"the speed limit {limit['v_max']:g} m/s in lane {limit['lane']} from s ="
        f" {limit['from']:.1f} m"
    )
    tail = " (infeasible without any vehicle, light or ban zone)"
    if sc.ego.v > limit["v_max"]:
        return (
            f"the start at {sc.ego.v:.2f} m/s is too fast for {where}: braking at a_min"
            f" {sc.vehicle.a_min:g} m/s^2 needs {limit['braking_distance']:.1f} m,"
            f" {limit['distance']:.1f} m are left{tail}"
        )
    if limit["v_max"] < L.dv:
        return (
            f"{where} is below the lattice's speed step dv = da x dt = {L.dv:g} m/s: only"
            f" standstill meets it, so the ego cannot pass the zone{tail}"
        )
    return f"{where} cannot be met on the lattice{tail}"


def _unreachable_limit(
    sc: Scenario, inst: PlanningInstance, frontier: np.ndarray, i_last: int
) -> dict[str, Any] | None:
    """The limit zone that blocks the limits-only problem, with the braking numbers."""
    info = _blockers(inst.scenario, inst.lattice, inst.free_cost_to_go(), frontier, max(i_last, 0))
    zones = [b for b in info["blocked_by"] if b["kind"] == "speed_limit"]
    if not zones:
        return None
    z = min(zones, key=lambda b: b["from"])
    v0, v_max = sc.ego.v, float(z["v_max"])
    brake = max(v0 * v0 - v_max * v_max, 0.0) / (2.0 * abs(sc.vehicle.a_min))
    out = {k: z[k] for k in ("index", "lanes", "lane", "from", "to", "v_max")}
    out["braking_distance"] = round(brake, 6)
    out["distance"] = round(max(z["from"] - sc.ego.s, 0.0), 6)
    out["v0"] = v0
    return out


# ============================================================================ relaxations


def relaxation_candidates(sc: Scenario, reason: dict[str, Any]) -> list[dict[str, Any]]:
    """The single relaxations worth trying, most promising first: for an unsafe start that
    breaks only the headway term, that term; the reason's culprits (conflicting or blocking
    vehicles, blocking lights, zones), then the headway term, halving dt, and every other
    vehicle (nearest first), light, limit and ban zone."""
    out: list[dict[str, Any]] = []
    seen: set[tuple[str, str]] = set()

    def add(kind: str, target: str | None = None) -> None:
        key = (kind, str(target))
        if key not in seen:
            seen.add(key)
            out.append({"kind": kind, "target": target})

    d = reason.get("details", {})
    conflicts = d.get("conflicts", ())
    headway_only = conflicts and all(
        c["side"] == "ahead" and c["gap"] >= c["gap_min"] for c in conflicts
    )
    if headway_only and sc.planning.time_headway > 0:  # the headway term alone is broken
        add("no_time_headway")
    for c in conflicts:
        add("drop_vehicle", c["vehicle"])
    if "limit" in d:
        add("drop_speed_limit", str(d["limit"]["index"]))
    for b in d.get("blocked_by", ()):
        if b["kind"] == "vehicle":
            add("drop_vehicle", b["id"])
        elif b["kind"] == "light":
            add("drop_light", b["id"])
        elif b["kind"] == "speed_limit":
            add("drop_speed_limit", str(b["index"]))
        elif b["kind"] == "no_lane_change":
            add("drop_no_lane_change", str(b["index"]))
    if sc.planning.time_headway > 0:
        add("no_time_headway")
    add("halve_dt")
    from sbomp.prediction import position_at

    def distance(o: Any) -> float:
        s, _lanes = position_at(o, sc.ego.t, sc.ego.t)
        return abs(s - sc.ego.s)

    for o in sorted(sc.others, key=distance):
        add("drop_vehicle", o.id)
    for tl in sorted(sc.traffic_lights, key=lambda x: x.s):
        add("drop_light", tl.id)
    for n in range(len(sc.road.speed_limits)):
        add("drop_speed_limit", str(n))
    for n in range(len(sc.road.no_lane_change)):
        add("drop_no_lane_change", str(n))
    return out


def apply_relaxation(sc: Scenario, relaxation: dict[str, Any]) -> Scenario:
    """The scenario with one relaxation (``kind``, ``target``) applied (CONVENTIONS 29).
    ``halve_dt`` halves dt and doubles lane_change_steps (the same lane-change duration)."""
    kind, target = relaxation["kind"], relaxation.get("target")
    if kind == "drop_vehicle":
        return replace(sc, others=tuple(o for o in sc.others if o.id != target))
    if kind == "drop_light":
        return replace(sc, traffic_lights=tuple(t for t in sc.traffic_lights if t.id != target))
    if kind == "drop_speed_limit":
        keep = tuple(z for n, z in enumerate(sc.road.speed_limits) if str(n) != target)
        return replace(sc, road=replace(sc.road, speed_limits=keep))
    if kind == "drop_no_lane_change":
        keep_b = tuple(z for n, z in enumerate(sc.road.no_lane_change) if str(n) != target)
        return replace(sc, road=replace(sc.road, no_lane_change=keep_b))
    if kind == "no_time_headway":
        return sc.with_planning(time_headway=0.0)
    if kind == "halve_dt":
        p = sc.planning
        return sc.with_planning(dt=p.dt / 2.0, lane_change_steps=2 * p.lane_change_steps)
    raise ValueError(f"relaxation: unknown kind {kind!r} (one of {', '.join(RELAXATION_KINDS)})")


def describe_relaxation(relaxation: dict[str, Any], sc: Scenario | None = None) -> str:
    """A few words for a relaxation."""
    kind, target = relaxation["kind"], relaxation.get("target")
    if kind == "drop_vehicle":
        return f"without vehicle {target}"
    if kind == "drop_light":
        return f"without light {target}"
    if kind == "drop_speed_limit":
        if sc is not None and target is not None and int(target) < len(sc.road.speed_limits):
            z = sc.road.speed_limits[int(target)]
            return f"without the speed limit {z.v_max:g} m/s on [{z.start:.1f}, {z.end:.1f}] m"
        return f"without speed-limit zone {target}"
    if kind == "drop_no_lane_change":
        return f"without no-lane-change zone {target}"
    if kind == "no_time_headway":
        return "with time_headway 0 s (gap_min only)"
    if sc is not None:
        return f"at dt {sc.planning.dt / 2:g} s (lane changes of the same duration)"
    return "at half the dt"


def find_relaxation(
    sc: Scenario,
    reason: dict[str, Any],
    *,
    budget_s: float = DEFAULT_RELAX_SECONDS,
    heuristic: str = "st",
) -> dict[str, Any]:
    """Re-plan relaxed problems (:func:`relaxation_candidates`, in order) until one is feasible
    or ``budget_s`` [s] is spent. Returns {``found``: the relaxation with ``description``,
    ``status``, ``cost`` [J], ``expanded`` (or None), ``tried``: every candidate re-planned with
    its outcome (status, or ``too_large`` / ``budget``), ``untried``: how many the budget left
    out, ``seconds``}."""
    from sbomp.planner import PlanningInstance, SearchOptions
    from sbomp.scenario import ScenarioError

    t0 = time.perf_counter()
    cands = relaxation_candidates(sc, reason)
    tried: list[dict[str, Any]] = []
    found = None
    for n, cand in enumerate(cands):
        left = budget_s - (time.perf_counter() - t0)
        if left <= 0:
            break
        entry = {**cand, "description": describe_relaxation(cand, sc)}
        try:
            relaxed = apply_relaxation(sc, cand)
            inst = PlanningInstance(relaxed)
            plan = inst.plan(heuristic, options=SearchOptions(max_seconds=left), diagnose=False)
            entry["status"] = plan.status
        except (ScenarioError, MemoryError) as e:
            entry["status"] = "too_large"
            entry["note"] = str(e)
            tried.append(entry)
            continue
        tried.append(entry)
        if plan.status in ("optimal", "bounded"):
            found = {
                **entry,
                "cost": plan.cost,
                "expanded": int(plan.stats.get("expanded", 0)),
            }
            cands = cands[: n + 1]
            break
    return {
        "found": found,
        "tried": [{k: v for k, v in e.items() if k != "note"} for e in tried],
        "untried": len(cands) - len(tried),
        "seconds": round(time.perf_counter() - t0, 4),
    }


def explain(
    sc: Scenario, reason: dict[str, Any], *, budget_s: float = DEFAULT_RELAX_SECONDS
) -> dict[str, Any]:
    """The reason with its relaxation search added under ``details.relaxation`` and a sentence
    appended to the message ("feasible without vehicle 7", or that none was found)."""
    if reason.get("code") not in REASON_CODES:
        return reason
    rel = find_relaxation(sc, reason, budget_s=budget_s)
    out = {**reason, "details": {**reason.get("details", {}), "relaxation": rel}}
    if rel["found"] is not None:
        f = rel["found"]
        out["message"] += f"; feasible {f['description']} (cost {f['cost'] / 1e3:.3f} kJ)"
    elif rel["untried"]:
        out["message"] += (
            f"; no single relaxation found within {budget_s:g} s ({len(rel['tried'])} tried,"
            f" {rel['untried']} not)"
        )
    else:
        out["message"] += "; no single relaxation makes it feasible"
    return out

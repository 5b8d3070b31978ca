"""Hypothesis strategies for valid `sbomp.scenario/1` scenarios small enough for the oracle.

Small composable strategies, as in hypothesis itself: each part of a scenario (planning
settings, vehicle parameters, start state, other vehicles, lights, speed limits, lane-change
bans) has its own strategy, and :func:`scenario_dicts` / :func:`scenarios` put them together.

The scenarios are drawn to *matter*: other vehicles, lights and zones are placed where the ego
can meet them within the horizon, light stations sometimes sit exactly on a lattice station (the
"stop at the line" boundary), the start speed is sometimes on the speed grid and sometimes not,
the start time is sometimes not 0, and the drive and regeneration efficiencies differ, so that a
planner defect has a chance to show in the optimal plan. Every lattice is small enough for the
exact oracle h_* (a few million states at most, see :data:`MAX_STATIONS` and ``max_layers``).

Every drawn scenario is valid: vehicles that would overlap the ego or an earlier vehicle at t0
are left out (the scenario loader is the judge), so shrinking stays inside the valid set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st

from sbomp.scenario import SCHEMA, Scenario, ScenarioError, scenario_from_dict

#: most station indices up to the goal a drawn lattice may have
MAX_STATIONS = 480
#: most states (layers x lanes x lane-change codes x stations x speeds) of a drawn lattice
MAX_STATES = 1_500_000
#: lattice steps [s] and acceleration quanta [m/s^2] drawn
DTS = (1.0, 0.5, 1.5, 2.0)
DAS = (1.0, 0.5, 1.5, 2.0)


def decimals(lo: float, hi: float, places: int = 2) -> st.SearchStrategy[float]:
    """Floats in [lo, hi] with ``places`` decimals (shrink towards ``lo``'s end nearest 0)."""
    scale = 10**places
    n_lo, n_hi = math.ceil(lo * scale), math.floor(hi * scale)
    # lo * scale and hi * scale may round onto an integer that is outside [lo, hi] as n / scale
    while n_lo / scale < lo:
        n_lo += 1
    while n_hi / scale > hi:
        n_hi -= 1
    return st.integers(n_lo, n_hi).map(lambda n: n / scale)


@dataclass(frozen=True)
class Room:
    """Where another vehicle may start: clear ``ahead`` [m] (the ego's gap and headway) and
    ``behind`` [m] (the ego's length and gap), ``reach`` [m] of the horizon, its ``length``."""

    ahead: float
    behind: float
    reach: float
    length: float


@st.composite
def planning_settings(
    draw: st.DrawFn, *, max_layers: int = 8, max_horizon_s: float = 100.0
) -> dict[str, Any]:
    """The `planning` object: lattice (dt, da), horizons, substeps, lane-change rules, gaps.

    ``horizon_t`` spans 1..``max_layers`` time layers (sometimes not a whole number of steps);
    ``horizon_s`` is cut so that the lattice has at most :data:`MAX_STATIONS` stations.
    """
    dt = draw(st.sampled_from(DTS))
    da = draw(st.sampled_from(DAS))
    ds = 0.5 * da * dt * dt
    layers = draw(
        st.sampled_from((1, *range(2, max_layers + 1), *range(max_layers // 2, max_layers + 1)))
    )
    fraction = draw(st.sampled_from((0.0, 0.0, 0.4)))
    horizon_t = round(layers * dt - fraction * dt, 6)
    horizon_s = draw(decimals(4.0, max_horizon_s, 1))
    horizon_s = min(horizon_s, math.floor(MAX_STATIONS * ds * 10) / 10)
    return {
        "dt": dt,
        "da": da,
        "horizon_s": horizon_s,
        "horizon_t": horizon_t,
        "substeps": draw(st.integers(1, 4)),
        "lane_change_steps": draw(st.integers(1, 3)),
        "lane_change_cost": draw(st.sampled_from((0.0, 300.0, 2000.0, 5000.0))),
        "gap_min": draw(decimals(0.0, 3.0, 1)),
        "time_headway": draw(st.sampled_from((0.0, 0.5, 1.0, 1.4))),
    }


def accelerations(da: float, sign: int) -> st.SearchStrategy[float]:
    """An acceleration bound [m/s^2] of the given sign: mostly 1-4 quanta ``da`` plus a
    fraction of one (so the lattice's bound is not the vehicle's), rarely under one quantum
    (the lattice cannot accelerate, or brake, after the first step)."""
    quanta = st.sampled_from((1.0, 1.0, 2.0, 1.0, 2.0, 3.0, 4.0, 1.0, 2.0, 3.0, 0.5))
    fraction = st.sampled_from((0.0, 0.0, 0.3, 0.75))
    return st.tuples(quanta, fraction).map(lambda qf: sign * round((qf[0] + qf[1]) * da, 6))


@st.composite
def vehicle_params(draw: st.DrawFn, *, da: float = 1.0) -> dict[str, Any]:
    """The ego's `vehicle` object; efficiencies, road load and aux power vary independently,
    acceleration bounds relative to the lattice's quantum ``da``."""
    return {
        "mass": draw(decimals(800.0, 3000.0, 0)),
        "rolling_coeff": draw(decimals(0.0, 0.02, 3)),
        "drag_area": draw(decimals(0.0, 1.0, 2)),
        "air_density": 1.2,
        "drive_efficiency": draw(decimals(0.6, 1.0, 2)),
        "regen_efficiency": draw(decimals(0.0, 1.0, 2)),
        "aux_power": draw(st.sampled_from((4500.0, 0.0, 1500.0, 8000.0))),
        "length": draw(decimals(3.0, 6.0, 1)),
        "a_min": max(-6.0, draw(accelerations(da, -1))),
        "a_max": min(4.0, draw(accelerations(da, 1))),
        "v_max": draw(decimals(5.0, 25.0, 1)),
        "gravity": 9.81,
    }


@st.composite
def ego_states(draw: st.DrawFn, *, lanes: int, v_max: float, dv: float) -> dict[str, Any]:
    """The `ego` start state: any lane, station, time; speed on or off the speed grid."""
    on_grid = draw(st.booleans())
    if on_grid:
        v = draw(st.integers(0, math.floor(v_max / dv + 1e-9))) * dv
    else:
        v = draw(decimals(0.0, v_max, 2))
    return {
        "lane": draw(st.integers(0, lanes - 1)),
        "s": draw(st.sampled_from((0.0, 0.0, 13.7, -250.0))),
        "v": min(v, v_max),
        "t": draw(st.sampled_from((0.0, 0.0, 2.5, 31.0))),
    }


@st.composite
def placements(
    draw: st.DrawFn, *, lanes: int, ego: dict[str, Any], room: Room
) -> tuple[int, float, float]:
    """(lane, front-bumper station, top speed) of another vehicle at t0.

    Mostly clear of the start's safety gaps: ahead (its rear ``margin`` beyond the gap the ego
    needs, any speed up to 20 m/s) or behind (the ego's rear ``margin`` beyond the gap, no
    faster than the ego, or it would run into it); often in the ego's lane; sometimes anywhere.
    """
    lane = draw(st.sampled_from((ego["lane"], ego["lane"], None)))
    if lane is None:
        lane = draw(st.integers(0, lanes - 1))
    side = draw(st.sampled_from(("ahead", "ahead", "behind", "anywhere")))
    margin = draw(decimals(0.0, room.reach, 1))
    if side == "ahead":
        return lane, round(ego["s"] + room.ahead + margin + room.length, 6), 20.0
    if side == "behind":
        return lane, round(ego["s"] - room.behind - min(margin, 40.0), 6), max(ego["v"], 1.0)
    return lane, round(ego["s"] + draw(decimals(-40.0, room.reach, 1)), 6), 20.0


@st.composite
def constant_acceleration_vehicles(
    draw: st.DrawFn, *, ident: str, lanes: int, ego: dict[str, Any], room: Room
) -> dict[str, Any]:
    """Another vehicle with a constant-acceleration prediction, ahead of or behind the ego."""
    lane, s, v_top = draw(placements(lanes=lanes, ego=ego, room=room))
    return {
        "id": ident,
        "lane": lane,
        "s": s,
        "v": draw(decimals(0.0, v_top, 1)),
        "a": draw(st.sampled_from((0.0, 0.0, -1.0, 0.5, -3.0))),
        "length": room.length,
    }


@st.composite
def sampled_vehicles(
    draw: st.DrawFn, *, ident: str, lanes: int, ego: dict[str, Any], room: Room
) -> dict[str, Any]:
    """Another vehicle given by 1-4 samples (t, s, lane) in absolute time; it may change lanes
    (occupying both lanes between samples of different lanes) and stop. The first sample is at
    t0 (its placement) or up to 2 s before or after it."""
    n = draw(st.integers(1, 4))
    lane, s, v_top = draw(placements(lanes=lanes, ego=ego, room=room))
    t = ego["t"] + draw(st.sampled_from((0.0, 0.0, -1.5, 2.0)))
    samples = [{"t": t, "s": s, "lane": lane}]
    for _ in range(n - 1):
        dt = draw(decimals(0.5, 6.0, 1))
        v = draw(decimals(0.0, v_top, 1))
        lane = min(lanes - 1, max(0, lane + draw(st.sampled_from((0, 0, 1, -1)))))
        t, s = round(t + dt, 6), round(s + v * dt, 6)
        samples.append({"t": t, "s": s, "lane": lane})
    return {"id": ident, "length": room.length, "trajectory": samples}


@st.composite
def other_vehicles(
    draw: st.DrawFn,
    *,
    ident: str,
    lanes: int,
    ego: dict[str, Any],
    planning: dict[str, Any],
    ego_length: float,
) -> dict[str, Any]:
    """Constant-acceleration or sampled vehicles placed where the ego meets them."""
    length = draw(st.sampled_from((4.5, 4.5, 3.0, 12.0)))
    room = Room(
        ahead=planning["gap_min"] + planning["time_headway"] * ego["v"],
        behind=ego_length + planning["gap_min"],
        reach=planning["horizon_s"] + 20.0,
        length=length,
    )
    kw: dict[str, Any] = {"ident": ident, "lanes": lanes, "ego": ego, "room": room}
    return draw(st.one_of(constant_acceleration_vehicles(**kw), sampled_vehicles(**kw)))


@st.composite
def cyclic_lights(
    draw: st.DrawFn, *, ident: str, station: float, horizon_t: float
) -> dict[str, Any]:
    """A light with a cycle (green, yellow, red) and any offset; sometimes closed intervals too."""
    cycle = draw(decimals(1.0, 3.0 * max(horizon_t, 2.0), 1))
    green = draw(decimals(0.0, cycle, 1))
    yellow = draw(decimals(0.0, cycle - green, 1))
    light: dict[str, Any] = {
        "id": ident,
        "s": station,
        "cycle": cycle,
        "green": green,
        "yellow": yellow,
        "offset": draw(decimals(-cycle, 2.0 * cycle, 1)),
    }
    if draw(st.integers(0, 4)) == 0:
        light["closed"] = [[0.0, draw(decimals(0.0, horizon_t, 1))]]
    return light


@st.composite
def closed_lights(
    draw: st.DrawFn, *, ident: str, station: float, t0: float, horizon_t: float
) -> dict[str, Any]:
    """A light given by 1-3 closed intervals [start, end] of absolute time (end >= start)."""
    closed = []
    for _ in range(draw(st.integers(1, 3))):
        a = round(t0 + draw(decimals(-2.0, horizon_t, 1)), 6)
        closed.append([a, round(a + draw(decimals(0.0, 6.0, 1)), 6)])
    return {"id": ident, "s": station, "closed": closed}


@st.composite
def light_stations(
    draw: st.DrawFn, *, ego: dict[str, Any], planning: dict[str, Any], a_min: float = -3.0
) -> float:
    """A stop-line station ahead of the ego, mostly beyond its braking distance: anywhere, or
    exactly on a lattice station (where stopping at the line is the boundary case)."""
    dt, da = planning["dt"], planning["da"]
    base = ego["s"] + 0.5 * ego["v"] * dt
    ds = 0.5 * da * dt * dt
    near = 0.0 if draw(st.integers(0, 3)) == 0 else ego["v"] ** 2 / (2.0 * -a_min) + ego["v"] * dt
    near = min(near, planning["horizon_s"])
    if draw(st.booleans()):
        j_lo = max(0, math.ceil((ego["s"] + near - base) / ds))
        j_hi = max(j_lo, math.floor((ego["s"] + planning["horizon_s"] - base) / ds))
        return base + draw(st.integers(j_lo, j_hi)) * ds
    return ego["s"] + draw(decimals(near, planning["horizon_s"], 1))


@st.composite
def traffic_lights(
    draw: st.DrawFn,
    *,
    ident: str,
    ego: dict[str, Any],
    planning: dict[str, Any],
    a_min: float = -3.0,
) -> dict[str, Any]:
    """A cyclic or closed-interval light ahead of the ego."""
    station = draw(light_stations(ego=ego, planning=planning, a_min=a_min))
    if draw(st.booleans()):
        return draw(cyclic_lights(ident=ident, station=station, horizon_t=planning["horizon_t"]))
    return draw(
        closed_lights(ident=ident, station=station, t0=ego["t"], horizon_t=planning["horizon_t"])
    )


def lane_sets(lanes: int, min_size: int = 1) -> st.SearchStrategy[list[int] | None]:
    """A non-empty sorted subset of the lanes, or None (the field omitted: every lane)."""
    subsets = st.lists(
        st.integers(0, lanes - 1), min_size=min_size, max_size=lanes, unique=True
    ).map(sorted)
    return st.one_of(st.none(), subsets)


@st.composite
def speed_limits(
    draw: st.DrawFn,
    *,
    lanes: int,
    ego: dict[str, Any],
    horizon_s: float,
    v_max: float,
    dv: float = 0.5,
    a_min: float = -3.0,
    dt: float = 1.0,
) -> dict[str, Any]:
    """A speed-limit zone [from, to) in some lanes, mostly starting beyond the ego's braking
    distance to it; the limit is mostly at least one speed quantum ``dv`` (a lower one makes
    the zone impassable on the lattice), and half the time below the ego's speed (so that it
    binds)."""
    lo = 0.5 if draw(st.integers(0, 5)) == 0 else dv
    lo = math.ceil(lo * 10) / 10
    below = max(lo, math.floor(min(v_max, ego["v"] - 0.5 * dv) * 10) / 10)
    v_lim = draw(st.one_of(decimals(lo, v_max, 1), decimals(lo, below, 1)))
    v_excess = max(0.0, ego["v"] - v_lim)
    near = v_excess * (v_excess / (2.0 * -a_min) + dt) if draw(st.integers(0, 3)) else -20.0
    start = ego["s"] + draw(decimals(min(near, horizon_s), horizon_s, 1))
    zone: dict[str, Any] = {
        "from": start,
        "to": round(start + draw(decimals(1.0, horizon_s + 20.0, 1)), 6),
        "v_max": v_lim,
    }
    chosen = draw(lane_sets(lanes))
    if chosen is not None:
        zone["lanes"] = chosen
    return zone


@st.composite
def lane_change_bans(
    draw: st.DrawFn, *, lanes: int, ego: dict[str, Any], horizon_s: float
) -> dict[str, Any]:
    """A no-lane-change zone (from, to) between some lanes."""
    start = ego["s"] + draw(decimals(-20.0, horizon_s, 1))
    zone: dict[str, Any] = {
        "from": start,
        "to": round(start + draw(decimals(0.5, horizon_s, 1)), 6),
    }
    chosen = draw(lane_sets(lanes, min_size=2 if lanes > 1 else 1))
    if chosen is not None:
        zone["lanes"] = chosen
    return zone


def _fit(planning: dict[str, Any], lanes: int, v_max: float) -> None:
    """Shorten ``horizon_s`` (in place) so that the lattice has at most :data:`MAX_STATES`."""
    dt, da = planning["dt"], planning["da"]
    ds = 0.5 * da * dt * dt
    layers = math.ceil(planning["horizon_t"] / dt - 1e-9)
    per_station = layers * lanes * (2 * planning["lane_change_steps"] - 1)
    per_station *= math.floor(v_max / (da * dt) + 1e-9) + 1
    stations = max(2, MAX_STATES // per_station)
    planning["horizon_s"] = max(1.0, min(planning["horizon_s"], math.floor(stations * ds)))


def _valid(d: dict[str, Any]) -> bool:
    try:
        scenario_from_dict(d)
    except ScenarioError:
        return False
    return True


@st.composite
def scenario_dicts(
    draw: st.DrawFn,
    *,
    min_lanes: int = 1,
    max_lanes: int = 4,
    max_vehicles: int = 8,
    max_lights: int = 2,
    max_layers: int = 8,
    max_horizon_s: float = 100.0,
    name: str = "hypothesis",
) -> dict[str, Any]:
    """A valid `sbomp.scenario/1` object (1-4 lanes, 0-8 vehicles, lights, limits, bans)."""
    lanes = draw(st.integers(min_lanes, max_lanes))
    planning = draw(planning_settings(max_layers=max_layers, max_horizon_s=max_horizon_s))
    vehicle = draw(vehicle_params(da=planning["da"]))
    dv = planning["da"] * planning["dt"]
    _fit(planning, lanes, vehicle["v_max"])
    ego = draw(ego_states(lanes=lanes, v_max=vehicle["v_max"], dv=dv))
    road: dict[str, Any] = {"lanes": lanes}
    limits = draw(
        st.lists(
            speed_limits(
                lanes=lanes,
                ego=ego,
                horizon_s=planning["horizon_s"],
                v_max=vehicle["v_max"],
                dv=dv,
                a_min=vehicle["a_min"],
                dt=planning["dt"],
            ),
            max_size=2,
        )
    )
    if limits:
        road["speed_limits"] = limits
    if lanes > 1:
        bans = draw(
            st.lists(
                lane_change_bans(lanes=lanes, ego=ego, horizon_s=planning["horizon_s"]),
                max_size=2,
            )
        )
        if bans:
            road["no_lane_change"] = bans
    lights = [
        draw(traffic_lights(ident=f"tl{n}", ego=ego, planning=planning, a_min=vehicle["a_min"]))
        for n in range(draw(st.integers(0, max_lights)))
    ]
    d: dict[str, Any] = {
        "schema": SCHEMA,
        "name": name,
        "road": road,
        "ego": ego,
        "vehicle": vehicle,
        "others": [],
        "traffic_lights": lights,
        "planning": planning,
    }
    # vehicles one at a time; one overlapping the ego or an earlier one at t0 is left out
    for n in range(draw(st.integers(0, max_vehicles))):
        cand = draw(
            other_vehicles(
                ident=f"v{n}", lanes=lanes, ego=ego, planning=planning, ego_length=vehicle["length"]
            )
        )
        trial = dict(d, others=[*d["others"], cand])
        if _valid(trial):
            d = trial
    return d


def scenarios(**kw: Any) -> st.SearchStrategy[Scenario]:
    """Valid scenarios (see :func:`scenario_dicts` for the keyword arguments)."""
    return scenario_dicts(**kw).map(scenario_from_dict)


def epsilons(lo: float = 1.0, hi: float = 3.0) -> st.SearchStrategy[float]:
    """Suboptimality factors epsilon >= 1 (with the usual 1.1, 1.5 and 2 often)."""
    return st.one_of(st.sampled_from((1.1, 1.5, 2.0)), decimals(lo, hi, 3))


__all__ = [
    "Room",
    "accelerations",
    "placements",
    "MAX_STATES",
    "MAX_STATIONS",
    "closed_lights",
    "constant_acceleration_vehicles",
    "cyclic_lights",
    "decimals",
    "ego_states",
    "epsilons",
    "lane_change_bans",
    "lane_sets",
    "light_stations",
    "other_vehicles",
    "planning_settings",
    "sampled_vehicles",
    "scenario_dicts",
    "scenarios",
    "speed_limits",
    "traffic_lights",
    "vehicle_params",
]

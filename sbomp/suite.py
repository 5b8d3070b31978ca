"""The built-in scenario suite and a seeded generator of valid random scenarios.

Every built-in scenario is a plain ``sbomp.scenario/1`` object written here in full, so that
``sbomp scenarios export NAME`` gives a file a user can edit. Together they exercise every
element of the problem: free road, a receding (slower) lead as in the paper, a red light on
arrival, a green wave, overtaking on 2 and 3 lanes, a lane-change ban, a speed-limit drop,
dense 3-lane traffic, a stop-and-go lead, a queue at a light, a braking lead, a lane-changing
truck given by samples, and a scenario with no collision-free plan.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sbomp.scenario import SCHEMA, Scenario, ScenarioError, scenario_from_dict


def _sc(name: str, description: str, **parts: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"schema": SCHEMA, "name": name, "description": description}
    d.update(parts)
    d.setdefault("road", {"lanes": 1})
    return d


_BUILTIN: list[dict[str, Any]] = [
    _sc(
        "free_road",
        "Empty single-lane road: the plan accelerates towards the energy-optimal cruise speed.",
        ego={"lane": 0, "s": 0.0, "v": 10.0, "t": 0.0},
    ),
    _sc(
        "receding_vehicle",
        "The paper's receding (slower) lead vehicle on one lane: follow it with the headway.",
        ego={"lane": 0, "s": 0.0, "v": 12.0, "t": 0.0},
        others=[{"id": "purple", "lane": 0, "s": 35.0, "v": 8.0, "a": 0.0, "length": 4.5}],
    ),
    _sc(
        "red_light_arrival",
        "A light 120 m ahead is red until t = 16 s: stop or crawl, then go.",
        ego={"lane": 0, "s": 0.0, "v": 13.0, "t": 0.0},
        traffic_lights=[
            {"id": "tl1", "s": 120.0, "cycle": 40.0, "green": 20.0, "yellow": 3.0, "offset": 24.0}
        ],
    ),
    _sc(
        "green_wave",
        "Two lights whose green windows suit cruising near the optimal speed.",
        ego={"lane": 0, "s": 0.0, "v": 14.0, "t": 0.0},
        traffic_lights=[
            {"id": "tl1", "s": 70.0, "cycle": 30.0, "green": 12.0, "yellow": 3.0, "offset": 27.0},
            {"id": "tl2", "s": 150.0, "cycle": 30.0, "green": 12.0, "yellow": 3.0, "offset": 22.0},
        ],
    ),
    _sc(
        "overtake_2_lanes",
        "A slow car ahead in lane 0, lane 1 free: overtake or follow.",
        road={"lanes": 2},
        ego={"lane": 0, "s": 0.0, "v": 14.0, "t": 0.0},
        others=[{"id": "slow", "lane": 0, "s": 40.0, "v": 7.0, "a": 0.0, "length": 4.5}],
    ),
    _sc(
        "overtake_3_lanes",
        "Slow cars in lanes 0 and 1, a faster one in lane 2 ahead.",
        road={"lanes": 3},
        ego={"lane": 1, "s": 0.0, "v": 14.0, "t": 0.0},
        others=[
            {"id": "slow0", "lane": 0, "s": 30.0, "v": 8.0, "a": 0.0, "length": 4.5},
            {"id": "slow1", "lane": 1, "s": 45.0, "v": 7.0, "a": 0.0, "length": 4.5},
            {"id": "fast2", "lane": 2, "s": 60.0, "v": 17.0, "a": 0.0, "length": 4.5},
        ],
    ),
    _sc(
        "lane_change_ban",
        "Overtaking a slow truck is banned between 20 m and 110 m.",
        road={"lanes": 2, "no_lane_change": [{"lanes": [0, 1], "from": 20.0, "to": 110.0}]},
        ego={"lane": 0, "s": 0.0, "v": 12.0, "t": 0.0},
        others=[{"id": "truck", "lane": 0, "s": 45.0, "v": 8.0, "a": 0.0, "length": 12.0}],
    ),
    _sc(
        "speed_limit_drop",
        "The limit drops to 10 m/s between 80 m and 150 m (a work zone).",
        road={
            "lanes": 1,
            "speed_limits": [{"lanes": [0], "from": 80.0, "to": 150.0, "v_max": 10.0}],
        },
        ego={"lane": 0, "s": 0.0, "v": 15.0, "t": 0.0},
    ),
    _sc(
        "dense_3_lane",
        "Dense traffic on three lanes at different speeds.",
        road={"lanes": 3},
        ego={"lane": 1, "s": 0.0, "v": 12.0, "t": 0.0},
        others=[
            {"id": "a0", "lane": 0, "s": 25.0, "v": 10.0, "a": 0.0},
            {"id": "b0", "lane": 0, "s": -20.0, "v": 11.0, "a": 0.0},
            {"id": "a1", "lane": 1, "s": 30.0, "v": 11.0, "a": 0.0},
            {"id": "b1", "lane": 1, "s": -25.0, "v": 12.0, "a": 0.0},
            {"id": "a2", "lane": 2, "s": 15.0, "v": 14.0, "a": 0.0},
            {"id": "b2", "lane": 2, "s": -30.0, "v": 15.0, "a": 0.0},
            {"id": "c2", "lane": 2, "s": 70.0, "v": 13.0, "a": 0.0},
        ],
    ),
    _sc(
        "stop_and_go",
        "A lead vehicle given by samples stops and goes twice.",
        ego={"lane": 0, "s": 0.0, "v": 10.0, "t": 0.0},
        others=[
            {
                "id": "lead",
                "length": 4.5,
                "trajectory": [
                    {"t": 0.0, "s": 30.0, "lane": 0},
                    {"t": 4.0, "s": 50.0, "lane": 0},
                    {"t": 7.0, "s": 54.0, "lane": 0},
                    {"t": 10.0, "s": 54.0, "lane": 0},
                    {"t": 14.0, "s": 80.0, "lane": 0},
                    {"t": 17.0, "s": 86.0, "lane": 0},
                    {"t": 20.0, "s": 86.0, "lane": 0},
                    {"t": 30.0, "s": 180.0, "lane": 0},
                ],
            }
        ],
    ),
    _sc(
        "queue_at_light",
        "A queue waits at a red light on both lanes; it clears when the light turns green.",
        road={"lanes": 2},
        ego={"lane": 0, "s": 0.0, "v": 12.0, "t": 0.0},
        others=[
            {
                "id": "q0",
                "length": 4.5,
                "trajectory": [
                    {"t": 0.0, "s": 99.0, "lane": 0},
                    {"t": 12.0, "s": 99.0, "lane": 0},
                    {"t": 14.0, "s": 102.0, "lane": 0},
                    {"t": 17.0, "s": 115.0, "lane": 0},
                    {"t": 20.0, "s": 140.0, "lane": 0},
                    {"t": 30.0, "s": 260.0, "lane": 0},
                ],
            },
            {
                "id": "q1",
                "length": 4.5,
                "trajectory": [
                    {"t": 0.0, "s": 99.0, "lane": 1},
                    {"t": 13.0, "s": 99.0, "lane": 1},
                    {"t": 15.0, "s": 101.0, "lane": 1},
                    {"t": 18.0, "s": 112.0, "lane": 1},
                    {"t": 21.0, "s": 135.0, "lane": 1},
                    {"t": 30.0, "s": 245.0, "lane": 1},
                ],
            },
            {
                "id": "q2",
                "length": 4.5,
                "trajectory": [
                    {"t": 0.0, "s": 91.0, "lane": 1},
                    {"t": 14.0, "s": 91.0, "lane": 1},
                    {"t": 16.0, "s": 93.0, "lane": 1},
                    {"t": 19.0, "s": 104.0, "lane": 1},
                    {"t": 22.0, "s": 127.0, "lane": 1},
                    {"t": 30.0, "s": 225.0, "lane": 1},
                ],
            },
        ],
        traffic_lights=[{"id": "tl1", "s": 100.0, "closed": [[0.0, 12.0]]}],
    ),
    _sc(
        "braking_lead",
        "The lead vehicle brakes at 1.5 m/s^2 to a stop; the neighbouring lane is free.",
        road={"lanes": 2},
        ego={"lane": 0, "s": 0.0, "v": 14.0, "t": 0.0},
        others=[{"id": "lead", "lane": 0, "s": 45.0, "v": 14.0, "a": -1.5}],
    ),
    _sc(
        "merging_truck",
        "A truck given by samples changes into the ego's lane ahead of it.",
        road={"lanes": 2},
        ego={"lane": 0, "s": 0.0, "v": 13.0, "t": 0.0},
        others=[
            {
                "id": "truck",
                "length": 12.0,
                "trajectory": [
                    {"t": 0.0, "s": 40.0, "lane": 1},
                    {"t": 3.0, "s": 67.0, "lane": 1},
                    {"t": 5.0, "s": 85.0, "lane": 0},
                    {"t": 20.0, "s": 220.0, "lane": 0},
                ],
            }
        ],
    ),
    _sc(
        "no_collision_free_plan",
        "A stopped car 25 m ahead at 16 m/s on one lane: no braking within a_min avoids it.",
        ego={"lane": 0, "s": 0.0, "v": 16.0, "t": 0.0},
        others=[{"id": "wall", "lane": 0, "s": 30.0, "v": 0.0, "a": 0.0}],
    ),
]


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, in suite order."""
    return [d["name"] for d in _BUILTIN]


def builtin_dict(name: str) -> dict[str, Any]:
    """The JSON object of one built-in scenario (a deep copy)."""
    import copy

    for d in _BUILTIN:
        if d["name"] == name:
            return copy.deepcopy(d)
    raise KeyError(f"no built-in scenario named {name!r} (see `sbomp scenarios list`)")


def builtin_scenario(name: str) -> Scenario:
    """One built-in scenario."""
    return scenario_from_dict(builtin_dict(name))


def builtin_scenarios() -> list[Scenario]:
    """The whole built-in suite."""
    return [scenario_from_dict(d) for d in _BUILTIN]


# ----------------------------------------------------------------------- random scenarios


def random_scenario_dict(
    rng: np.random.Generator,
    *,
    name: str = "random",
    small: bool = True,
    max_lanes: int = 3,
    max_vehicles: int = 6,
) -> dict[str, Any]:
    """A random (not yet validated) scenario object; see :func:`random_scenario`."""
    lanes = int(rng.integers(1, max_lanes + 1))
    if small:
        planning = {
            "dt": 1.0,
            "da": float(rng.choice([1.0, 1.0, 0.5])),
            "horizon_s": float(rng.choice([50.0, 70.0, 90.0])),
            "horizon_t": float(rng.choice([6.0, 8.0, 10.0])),
            "substeps": int(rng.choice([2, 4])),
            "lane_change_steps": int(rng.choice([1, 2])),
            "lane_change_cost": float(rng.choice([0.0, 2000.0, 5000.0])),
            "gap_min": 2.0,
            "time_headway": float(rng.choice([0.5, 1.0])),
        }
        vehicle = {"v_max": 20.0}
    else:
        planning = {"horizon_s": 200.0, "horizon_t": 20.0}
        vehicle = {}
    horizon_s = planning["horizon_s"]
    v_top = vehicle.get("v_max", 30.0)
    ego_v = float(np.round(rng.uniform(0.0, 0.8 * v_top), 2))
    ego_lane = int(rng.integers(0, lanes))
    others = []
    for n in range(int(rng.integers(0, max_vehicles + 1))):
        lane = int(rng.integers(0, lanes))
        s = float(np.round(rng.uniform(-0.3, 1.0) * horizon_s, 1))
        v = float(np.round(rng.uniform(0.0, 0.9 * v_top), 1))
        length = float(rng.choice([4.5, 4.5, 4.5, 12.0]))
        if rng.random() < 0.25:
            t1 = float(rng.uniform(2.0, 8.0))
            lane1 = int(np.clip(lane + rng.choice([-1, 0, 1]), 0, lanes - 1))
            s1 = s + v * t1
            traj = [
                {"t": 0.0, "s": s, "lane": lane},
                {"t": round(t1, 2), "s": round(s1, 2), "lane": lane1},
                {"t": round(t1 + 10.0, 2), "s": round(s1 + v * 10.0, 2), "lane": lane1},
            ]
            others.append({"id": f"v{n}", "length": length, "trajectory": traj})
        else:
            a = float(np.round(rng.choice([0.0, 0.0, rng.uniform(-2.0, 1.0)]), 2))
            others.append({"id": f"v{n}", "lane": lane, "s": s, "v": v, "a": a, "length": length})
    lights = []
    for n in range(int(rng.integers(0, 3))):
        s = float(np.round(rng.uniform(0.15, 0.9) * horizon_s, 1))
        if rng.random() < 0.5:
            cycle = float(rng.choice([10.0, 20.0, 30.0]))
            green = float(np.round(rng.uniform(0.3, 0.7) * cycle, 1))
            lights.append(
                {
                    "id": f"tl{n}",
                    "s": s,
                    "cycle": cycle,
                    "green": green,
                    "yellow": min(2.0, cycle - green),
                    "offset": float(np.round(rng.uniform(0, cycle), 1)),
                }
            )
        else:
            a = float(np.round(rng.uniform(0.0, 8.0), 1))
            lights.append({"id": f"tl{n}", "s": s, "closed": [[a, a + float(rng.uniform(1, 6))]]})
    road: dict[str, Any] = {"lanes": lanes}
    if rng.random() < 0.3:
        a = float(np.round(rng.uniform(0.1, 0.7) * horizon_s, 1))
        road["speed_limits"] = [
            {"from": a, "to": a + 0.3 * horizon_s, "v_max": float(np.round(rng.uniform(5, 15), 1))}
        ]
    if lanes > 1 and rng.random() < 0.3:
        a = float(np.round(rng.uniform(0.0, 0.6) * horizon_s, 1))
        road["no_lane_change"] = [{"from": a, "to": a + 0.3 * horizon_s}]
    return {
        "schema": SCHEMA,
        "name": name,
        "road": road,
        "ego": {"lane": ego_lane, "s": 0.0, "v": ego_v, "t": 0.0},
        "vehicle": vehicle,
        "others": others,
        "traffic_lights": lights,
        "planning": planning,
    }


def random_scenario(
    seed: int, *, small: bool = True, feasible: bool = False, **kw: Any
) -> Scenario:
    """A valid random scenario, deterministic in ``seed`` (invalid draws are redrawn).

    ``feasible=False`` (the default) gives the draws that datasets, benchmarks and tests were
    built on (the shipped checkpoint's ``dataset generate --scenarios 1500 --seed 1``
    included): about a third of them have no plan, most of those already unsafe at the start.
    ``feasible=True`` keeps drawing from the same generator until the draw has a plan
    (:func:`plausibly_feasible`): the ``random:N:SEED`` audit suite's draws, all feasible
    (CONVENTIONS 27).
    """
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        d = random_scenario_dict(rng, name=f"random_{seed}", small=small, **kw)
        # drop vehicles that overlap the ego or each other at t0
        try:
            sc = scenario_from_dict(d)
        except ScenarioError:
            continue
        if not feasible or plausibly_feasible(sc):
            return sc
    raise RuntimeError(f"could not draw a valid scenario for seed {seed}")


#: expansions the feasibility test of a random draw may spend (no wall-time limit: the test,
#: and so the draw, is the same on every machine)
FEASIBILITY_EXPANSIONS = 200_000


def plausibly_feasible(sc: Scenario) -> bool:
    """True when A* with h_ST finds a plan within :data:`FEASIBILITY_EXPANSIONS` expansions
    (a safe start, a reachable horizon); deterministic."""
    import math

    from sbomp.planner import PlanningInstance, SearchOptions

    inst = PlanningInstance(sc)
    if not inst.start_is_safe():
        return False
    options = SearchOptions(max_expansions=FEASIBILITY_EXPANSIONS, max_seconds=math.inf)
    return bool(inst.plan("st", options=options).states)


def random_scenarios(n: int, seed: int, **kw: Any) -> list[Scenario]:
    """``n`` random scenarios with seeds derived from ``seed`` (``kw``: see
    :func:`random_scenario`, e.g. ``feasible=True``)."""
    return [random_scenario(int(seed) * 100_003 + i, **kw) for i in range(n)]


__all__ = [
    "builtin_names",
    "builtin_dict",
    "builtin_scenario",
    "builtin_scenarios",
    "random_scenario",
    "random_scenarios",
    "random_scenario_dict",
    "plausibly_feasible",
]

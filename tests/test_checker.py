"""Tests of the independent plan checker (verification/checker.py).

Plans are built here with the test's own arithmetic (kinematics by hand, step energies by
``scipy.integrate.quad``), then corrupted minimally; each rule must flag its own kind.
"""

from __future__ import annotations

import copy
import heapq
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.integrate import quad

from verification import checker
from verification.checker import (
    CheckerInputError,
    Vehicle,
    check_files,
    check_plan,
    free_value_start,
    free_value_table,
    parse_scenario,
)

FIXTURES = Path(__file__).parent / "fixtures" / "checker"
ROOT = Path(__file__).resolve().parents[1]
VEH = Vehicle()


# ----------------------------------------------------------------------------- helpers


def quad_battery(v: float, a: float, dt: float, veh: Vehicle) -> float:
    """int_0^dt P_b dtau [J] by adaptive quadrature, split at the real roots of P_w."""
    k = veh.mass * (a + veh.gravity * veh.rolling_coeff)
    vt = np.polynomial.Polynomial([v, a])
    p_w = (k + veh.f_air * vt**2) * vt
    roots = [float(r.real) for r in np.asarray(p_w.roots(), dtype=complex) if abs(r.imag) < 1e-12]
    roots = [r for r in roots if 0 < r < dt]

    def p_b(tau: float) -> float:
        x = float(p_w(tau))
        return x / veh.drive_efficiency if x >= 0 else veh.regen_efficiency * x

    val, _ = quad(p_b, 0.0, dt, points=roots or None, epsabs=1e-10, epsrel=1e-12, limit=200)
    return float(val)


def quad_step(v: float, a: float, dt: float, veh: Vehicle = VEH) -> float:
    """Dissipated energy [J] of one step, by quadrature."""
    v1 = v + a * dt
    return quad_battery(v, a, dt, veh) + veh.aux_power * dt - 0.5 * veh.mass * (v1 * v1 - v * v)


def cruise_step(v: float, dt: float = 1.0, veh: Vehicle = VEH) -> float:
    """Closed-form dissipated energy [J] of one step at constant speed v."""
    road = veh.mass * veh.gravity * veh.rolling_coeff * v + veh.f_air * v**3
    return road / veh.drive_efficiency * dt + veh.aux_power * dt


def scenario(lanes: int = 1, v0: float = 10.0, s0: float = 0.0, **planning: Any) -> dict[str, Any]:
    plan = {"horizon_s": 100.0, "horizon_t": 20.0}
    plan.update(planning)
    return {
        "schema": "sbomp.scenario/1",
        "name": "test",
        "road": {"lanes": lanes},
        "ego": {"lane": 0, "s": s0, "v": v0, "t": 0.0},
        "planning": plan,
    }


def rollout(
    sc: dict[str, Any],
    accels: list[float] | None = None,
    changes: dict[int, int] | None = None,
    dt: float | None = None,
) -> dict[str, Any]:
    """A plan from the ego start with the given accelerations (then 0) and lane changes
    {step: +-1}, until a terminal state; its cost by quadrature (terminal: V_free)."""
    accels = accels or []
    changes = changes or {}
    pl = {"dt": 1.0, "lane_change_steps": 2, "lane_change_cost": 5000.0}
    pl.update(sc["planning"])
    h = dt if dt is not None else pl["dt"]
    n_lc = round(pl["lane_change_steps"] * pl["dt"] / h)
    ego = sc["ego"]
    t, s, v, lane, to_lane, progress = ego["t"], ego["s"], ego["v"], ego["lane"], ego["lane"], 0
    goal_s, goal_t = ego["s"] + pl["horizon_s"] - 1e-9, ego["t"] + pl["horizon_t"] - 1e-9
    states = [dict(t=t, s=s, v=v, lane=lane, to_lane=to_lane)]
    actions = []
    cost = 0.0
    i = 0
    while s < goal_s and t < goal_t:
        a = accels[i] if i < len(accels) else 0.0
        c = changes.get(i, 0)
        cost += quad_step(v, a, h) + (pl["lane_change_cost"] if c else 0.0)
        t, s, v = t + h, s + v * h + 0.5 * a * h * h, v + a * h
        if c:
            to_lane, progress = lane + c, 1
        elif progress:
            progress += 1
        if progress >= n_lc:
            lane, progress = to_lane, 0
        actions.append(dict(a=a, lane_change=c))
        states.append(dict(t=t, s=s, v=v, lane=lane, to_lane=to_lane))
        i += 1
    if s < goal_s:
        cost += terminal_value(sc, s, v)
    return {
        "schema": "sbomp.plan/1",
        "status": "optimal",
        "cost": cost,
        "lower_bound": cost,
        "heuristic": "h_dp",
        "epsilon": 1.0,
        "states": states,
        "actions": actions,
        "stats": {"expanded": 0, "generated": 0, "reopened": 0, "seconds": 0.0},
    }


def terminal_value(sc: dict[str, Any], s: float, v: float) -> float:
    """V_free of a lattice state from the checker's DP (the DP is tested against Dijkstra)."""
    table = free_value_table(parse_scenario(sc))
    return table.at(round((s - table.base) / table.ds), round(v / table.dv))


def kinds(sc: dict[str, Any], plan: dict[str, Any], **kw: Any) -> set[str]:
    return check_plan(sc, plan, **kw).kinds()


def assert_valid(sc: dict[str, Any], plan: dict[str, Any], **kw: Any) -> checker.CheckReport:
    report = check_plan(sc, plan, **kw)
    assert report.ok, "\n".join(map(str, report.violations))
    return report


# ----------------------------------------------------------------------------- energy


def test_energy_matches_quad_on_random_steps() -> None:
    rng = np.random.default_rng(1)
    n = 0
    while n < 300:
        v, a, dt = rng.uniform(0, 30), rng.uniform(-3, 2), rng.uniform(0.1, 2.0)
        if v + a * dt < 0:
            continue
        n += 1
        ref = quad_step(v, a, dt)
        assert checker.step_energy(v, a, dt, VEH) == pytest.approx(ref, rel=1e-9)


def test_energy_matches_quad_across_sign_changes() -> None:
    """Random vehicles and steps whose wheel force changes sign inside the step."""
    rng = np.random.default_rng(2)
    n = 0
    while n < 300:
        veh = Vehicle(
            mass=rng.uniform(300, 3000),
            rolling_coeff=rng.uniform(0, 0.03),
            drag_area=rng.uniform(0.3, 3.0),
            air_density=1.2,
            drive_efficiency=rng.uniform(0.5, 1.0),
            regen_efficiency=rng.uniform(0.0, 1.0),
            aux_power=rng.uniform(0, 8000),
        )
        a, dt = rng.uniform(-3, -0.4), rng.uniform(0.2, 2.0)
        v_star_sq = -veh.mass * (a + veh.gravity * veh.rolling_coeff) / veh.f_air
        v_star = math.sqrt(v_star_sq)
        lo, hi = max(v_star, -a * dt), v_star - a * dt
        if lo >= hi:
            continue
        v = rng.uniform(lo, hi)
        assert v > v_star > v + a * dt >= 0  # F_w > 0 at the start, < 0 at the end
        n += 1
        ref_bat = quad_battery(v, a, dt, veh)
        scale = abs(quad(lambda tau, v=v, a=a: abs(v + a * tau), 0, dt)[0]) * 1e4 + 1.0
        got_bat = float(checker.battery_energy(v, a, dt, veh))
        assert abs(got_bat - ref_bat) <= 1e-9 * max(abs(ref_bat), scale)
        ref = quad_step(v, a, dt, veh)
        assert checker.step_energy(v, a, dt, veh) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_energy_cruise_closed_form_and_vectorised() -> None:
    for v in (0.0, 5.0, 13.9, 30.0):
        assert checker.step_energy(v, 0.0, 1.0, VEH) == pytest.approx(cruise_step(v), rel=1e-12)
    speeds = np.linspace(0, 30, 7)[:, None]
    accels = np.array([-3.0, -0.2, 0.0, 2.0])[None, :]
    table = checker.dissipated_energy(speeds, accels, 1.0, VEH)
    assert table.shape == (7, 4)
    assert table[3, 1] == pytest.approx(checker.step_energy(15.0, -0.2, 1.0, VEH), rel=1e-14)


# ----------------------------------------------------------------------------- V_free


def _relaxed_limit(sc: dict[str, Any], s: float) -> float:
    lanes = sc["road"]["lanes"]
    best = 0.0
    for lane in range(lanes):
        lim = sc.get("vehicle", {}).get("v_max", 30.0)
        for z in sc["road"].get("speed_limits", []):
            if lane in z.get("lanes", range(lanes)) and z["from"] <= s < z["to"]:
                lim = min(lim, z["v_max"])
        best = max(best, lim)
    return best


def _dijkstra(sc: dict[str, Any], start: tuple[float, float], first_step: bool) -> float:
    """Obstacle-free optimal cost to the goal on the lattice, by forward Dijkstra."""
    pl = sc["planning"]
    dt, da = pl.get("dt", 1.0), pl.get("da", 0.5)
    dv, ds = da * dt, da * dt * dt / 2
    ego = sc["ego"]
    base = ego["s"] + ego["v"] * dt / 2
    goal = ego["s"] + pl["horizon_s"] - 1e-9
    ms = range(-6, 5)  # a in [-3, 2] with da = 0.5
    cost_cache: dict[tuple[int, int], float] = {}

    def step(k: int, m: int) -> float:
        if (k, m) not in cost_cache:
            cost_cache[(k, m)] = quad_step(k * dv, m * da, dt)
        return cost_cache[(k, m)]

    heap: list[tuple[float, int, int]] = []
    if first_step:
        s0, v0 = start
        for k in range(200):
            a = (k * dv - v0) / dt
            if -3 - 1e-9 <= a <= 2 + 1e-9 and k * dv <= _relaxed_limit(sc, base + k * ds) + 1e-9:
                heapq.heappush(heap, (quad_step(v0, a, dt), k, k))
    else:
        s, v = start
        heapq.heappush(heap, (0.0, round((s - base) / ds), round(v / dv)))
    done = set()
    while heap:
        c, j, k = heapq.heappop(heap)
        if base + j * ds >= goal:
            return c
        if (j, k) in done:
            continue
        done.add((j, k))
        for m in ms:
            k2 = k + m
            if k2 < 0 or (k == 0 and m == 0):
                continue
            j2 = j + 2 * k + m
            if k2 * dv > _relaxed_limit(sc, base + j2 * ds) + 1e-9:
                continue
            heapq.heappush(heap, (c + step(k, m), j2, k2))
    return math.inf


def _dp_scenario() -> dict[str, Any]:
    sc = scenario(lanes=2, v0=3.3, horizon_s=30.0)
    sc["planning"]["da"] = 0.5
    sc["vehicle"] = {"v_max": 8.0}
    sc["road"]["speed_limits"] = [
        {"from": 5.0, "to": 15.0, "v_max": 4.0},
        {"lanes": [0], "from": 15.0, "to": 25.0, "v_max": 2.0},
        {"lanes": [1], "from": 15.0, "to": 25.0, "v_max": 3.0},
    ]
    return sc


def test_free_value_matches_dijkstra() -> None:
    sc = _dp_scenario()
    p = parse_scenario(sc)
    table = free_value_table(p)
    assert table.values.shape[1] == 17  # 0..8 m/s by 0.5
    rng = np.random.default_rng(3)
    for _ in range(12):
        j, k = int(rng.integers(0, table.j_goal)), int(rng.integers(0, 17))
        ref = _dijkstra(sc, (table.base + j * table.ds, k * table.dv), first_step=False)
        got = table.at(j, k)
        if math.isinf(ref):
            assert math.isinf(got)
        else:
            assert got == pytest.approx(ref, rel=1e-12)
    ref0 = _dijkstra(sc, (0.0, 3.3), first_step=True)
    assert free_value_start(p, table) == pytest.approx(ref0, rel=1e-12)


def test_free_value_relaxed_limits_and_speed() -> None:
    sc = scenario(lanes=2, v0=0.0, horizon_s=250.0)  # j_goal = 1000, 61 speeds, 11 accelerations
    p = parse_scenario(sc)
    t0 = time.perf_counter()
    table = free_value_table(p)
    elapsed = time.perf_counter() - t0
    assert table.j_goal == 1000 and table.values.shape == (1000, 61)
    assert elapsed < 1.0
    assert np.all(table.values[:, 1:] > 0) and np.isfinite(table.values).all()
    # a limit in one lane only is relaxed away; in both lanes it binds
    one = copy.deepcopy(sc)
    one["road"]["speed_limits"] = [{"lanes": [0], "from": 0, "to": 1000, "v_max": 5.0}]
    assert np.allclose(free_value_table(parse_scenario(one)).values, table.values)
    both = copy.deepcopy(sc)
    both["road"]["speed_limits"] = [{"from": 0, "to": 1000, "v_max": 5.0}]
    slow = free_value_table(parse_scenario(both))
    assert slow.at(0, 10) > table.at(0, 10) and math.isinf(slow.at(0, 30))


# ----------------------------------------------------------------------------- valid plans


def test_free_road_constant_speed_is_valid() -> None:
    sc = scenario()
    plan = rollout(sc)
    assert len(plan["actions"]) == 10
    assert plan["cost"] == pytest.approx(10 * cruise_step(10.0), rel=1e-12)
    report = assert_valid(sc, plan)
    assert report.terminal_cost == 0.0
    assert report.recomputed_cost == pytest.approx(10 * cruise_step(10.0), rel=1e-12)
    # V_free of the start is a lower bound of every lattice plan (here: cruising is optimal)
    assert free_value_start(parse_scenario(sc)) <= report.recomputed_cost * (1 + 1e-12)


@pytest.mark.parametrize("n_steps", [1, 2, 3])
def test_lane_change_plan_is_valid(n_steps: int) -> None:
    sc = scenario(lanes=2, lane_change_steps=n_steps)
    plan = rollout(sc, changes={2: +1})
    assert plan["states"][-1]["lane"] == 1
    assert plan["states"][3]["to_lane"] == 1
    report = assert_valid(sc, plan)
    assert report.recomputed_cost == pytest.approx(10 * cruise_step(10.0) + 5000, rel=1e-12)


def test_stop_at_red_light_is_valid_and_crossing_is_not() -> None:
    sc = scenario(horizon_t=10.0)
    sc["traffic_lights"] = [{"id": "red", "s": 25.0, "closed": [[0.0, 100.0]]}]
    plan = rollout(sc, accels=[-2.0] * 5)
    assert [st["s"] for st in plan["states"][:7]] == [0, 9, 16, 21, 24, 25, 25]
    assert plan["states"][-1]["t"] == 10.0 and plan["states"][-1]["v"] == 0.0
    report = assert_valid(sc, plan)
    assert report.terminal_cost > 0
    sc["traffic_lights"][0]["s"] = 24.9  # the stop is now past the line
    assert kinds(sc, plan) == {"traffic_light"}


def test_cyclic_light_green_and_yellow() -> None:
    sc = scenario()
    plan = rollout(sc)  # crosses s = 55 at t = 5.5
    sc["traffic_lights"] = [{"s": 55.0, "cycle": 10.0, "green": 5.0, "yellow": 2.0}]
    report = check_plan(sc, plan)
    assert report.kinds() == {"traffic_light"}
    assert report.violations[0].t == pytest.approx(5.5, abs=1e-12)
    sc["traffic_lights"][0]["offset"] = 5.0  # phase 0.5 s: green
    assert_valid(sc, plan)
    sc["traffic_lights"][0]["s"] = 50.0  # a state exactly on the line: crossing at t = 5 + 0
    sc["traffic_lights"][0]["offset"] = 0.0  # phase 5.0 = start of yellow
    assert kinds(sc, plan) == {"traffic_light"}


def test_continuous_plan_with_finer_control_steps() -> None:
    sc = scenario(lanes=2)
    plan = rollout(sc, accels=[0.13] * 4 + [-0.07] * 6, changes={3: +1}, dt=0.5)
    plan["control_dt"] = 0.5
    assert plan["states"][7]["lane"] == 1  # 2 planner steps = 4 control steps
    report = assert_valid(sc, plan, continuous=True)
    assert report.terminal_cost == 0.0
    assert {"dynamics", "lattice"} <= kinds(sc, plan)


def test_continuous_terminal_cost_from_plan() -> None:
    sc = scenario(horizon_s=300.0, horizon_t=5.0)
    plan = rollout(sc, accels=[0.11] * 5)
    plan["terminal_cost"] = 1234.5
    plan["lower_bound"] = None
    steps = sum(quad_step(10.0 + 0.11 * i, 0.11, 1.0) for i in range(5))
    plan["cost"] = steps + 1234.5
    assert_valid(sc, plan, continuous=True)
    plan["terminal_cost"] = -1.0
    plan["cost"] = steps - 1.0
    assert kinds(sc, plan, continuous=True) == {"cost"}


def test_infeasible_plan_without_states_is_valid() -> None:
    plan: dict[str, Any] = {"schema": "sbomp.plan/1", "status": "infeasible", "states": []}
    report = assert_valid(scenario(), plan)
    # a well-formed claim without a trajectory breaks no rule, but is no VALID plan (issue 28)
    assert report.verdict == "NO PLAN" and math.isnan(report.recomputed_cost)
    plan["status"] = "optimal"
    assert kinds(scenario(), plan) == {"format"}


# ----------------------------------------------------------------------------- corruptions


def test_wrong_dynamics() -> None:
    sc = scenario()
    plan = rollout(sc)
    plan["states"][4]["s"] += 0.01
    report = check_plan(sc, plan)
    assert "dynamics" in report.kinds()
    assert {v.step for v in report.violations if v.kind == "dynamics"} == {3, 4}
    plan = rollout(sc, accels=[0.0] * 5 + [-3.5])  # below a_min, states consistent
    report = check_plan(sc, plan)
    assert report.kinds() == {"dynamics"} and report.violations[0].limit == -3.0


def test_collision_only_between_step_ends() -> None:
    """A fast vehicle passes the ego inside step 0: safe at t = 0 and t = 1, not at t = 0.5."""
    sc = scenario(s0=50.0)
    sc["others"] = [{"id": "fast", "lane": 0, "s": 23.5, "v": 60.0, "a": 0.0, "length": 4.5}]
    plan = rollout(sc)
    report = check_plan(sc, plan)
    assert report.kinds() == {"safety"}
    (v,) = report.violations
    assert v.step == 0 and v.t is not None and 0 < v.t < 1 and "'fast'" in v.message
    assert v.value is not None and v.limit is not None and v.value < v.limit
    sc["planning"]["substeps"] = 1  # only the step ends: nothing to see
    assert_valid(sc, plan)


def test_sampled_vehicle_weaving_through_the_lane() -> None:
    """Samples in lane 1 at t = 2 and 3, lane 0 at 2.5: the ego's lane only strictly inside."""
    sc = scenario(lanes=2)
    traj = [{"t": t, "s": 10.0 * t + 3.0, "lane": lane} for t, lane in ((2, 1), (2.5, 0), (3, 1))]
    sc["others"] = [{"id": "weaver", "length": 4.5, "trajectory": traj}]
    plan = rollout(sc)
    report = check_plan(sc, plan)
    assert report.kinds() == {"safety"}
    assert {v.step for v in report.violations} == {2}
    sc["planning"]["substeps"] = 1
    assert_valid(sc, plan)


def test_lane_change_occupies_both_lanes() -> None:
    sc = scenario(lanes=2)
    sc["others"] = [{"id": "side", "lane": 1, "s": 3.0, "v": 10.0}]  # alongside in lane 1
    assert_valid(sc, rollout(sc))
    report = check_plan(sc, rollout(sc, changes={2: +1}))
    assert report.kinds() == {"safety"}
    assert min(v.t for v in report.violations if v.t is not None) == pytest.approx(2.25)


def test_red_light_crossing() -> None:
    sc = scenario()
    sc["traffic_lights"] = [{"id": "tl", "s": 55.0, "closed": [[5.0, 6.0]]}]
    report = check_plan(sc, rollout(sc))
    assert report.kinds() == {"traffic_light"}
    assert report.violations[0].step == 5
    sc["traffic_lights"][0]["closed"] = [[5.6, 9.0]]
    assert_valid(sc, rollout(sc))


def test_speed_limit() -> None:
    sc = scenario()
    sc["road"]["speed_limits"] = [{"from": 30.0, "to": 60.0, "v_max": 8.0}]
    report = check_plan(sc, rollout(sc))
    assert report.kinds() == {"speed_limit"}
    assert [v.step for v in report.violations] == [3, 4, 5]
    assert report.violations[0].value == 10.0 and report.violations[0].limit == 8.0
    # the start state is not judged
    sc["road"]["speed_limits"] = [{"from": 0.0, "to": 5.0, "v_max": 8.0}]
    assert_valid(sc, rollout(sc))


def test_speed_limit_in_target_lane_during_change() -> None:
    sc = scenario(lanes=2)
    sc["road"]["speed_limits"] = [{"lanes": [1], "from": 30.0, "to": 31.0, "v_max": 8.0}]
    assert_valid(sc, rollout(sc))
    report = check_plan(sc, rollout(sc, changes={2: +1}))  # state 3 at s = 30, mid-change
    assert report.kinds() == {"speed_limit"} and report.violations[0].step == 3


def test_lane_change_in_ban_zone() -> None:
    sc = scenario(lanes=2)
    plan = rollout(sc, changes={2: +1})  # the change covers s in [20, 40]
    sc["road"]["no_lane_change"] = [{"lanes": [0, 1], "from": 25.0, "to": 45.0}]
    report = check_plan(sc, plan)
    assert report.kinds() == {"ban_zone"}
    sc["road"]["no_lane_change"] = [{"from": 40.0, "to": 60.0}]  # touching the zone is fine
    assert_valid(sc, plan)
    sc["road"]["no_lane_change"] = [{"from": 0.0, "to": 20.0}]
    assert_valid(sc, plan)
    sc["road"]["no_lane_change"] = [{"from": 39.0, "to": 60.0}]
    assert kinds(sc, plan) == {"ban_zone"}


def test_lane_change_progress() -> None:
    sc = scenario(lanes=2)
    plan = rollout(sc, changes={2: +1})
    bad = copy.deepcopy(plan)
    bad["states"][3]["lane"] = 1  # the change ends after 1 of 2 steps
    assert kinds(sc, bad) == {"lane_change"}
    bad = copy.deepcopy(plan)
    bad["actions"][3]["lane_change"] = 1  # a new change while one is under way
    bad["cost"] += 5000
    bad["lower_bound"] = bad["cost"]  # the optimal claim's certificate stays consistent
    assert kinds(sc, bad) == {"lane_change"}
    bad = rollout(sc, changes={2: -1})  # off the road (lanes 0..1)
    bad["states"] = plan["states"]
    assert "lane_change" in kinds(sc, bad)


def test_cost_off_by_one_joule() -> None:
    sc = scenario()
    plan = rollout(sc)
    plan["cost"] += 1.0
    plan["lower_bound"] = plan["cost"]  # only the cost is wrong, not the claim's certificate
    report = check_plan(sc, plan)
    assert report.kinds() == {"cost"}
    (v,) = report.violations
    assert v.value is not None and v.limit is not None and v.value - v.limit == pytest.approx(1.0)
    plan = rollout(sc)
    plan["lower_bound"] = plan["cost"] + 1.0
    assert kinds(sc, plan) == {"cost"}


def test_off_lattice_acceleration() -> None:
    sc = scenario()
    plan = rollout(sc, accels=[0.0, 0.0, 0.3])
    report = check_plan(sc, plan)
    assert "lattice" in report.kinds() and report.kinds() <= {"lattice", "cost"}
    assert 2 in {v.step for v in report.violations if v.kind == "lattice"}
    assert_valid(sc, plan, continuous=True)


def test_first_step_may_take_any_acceleration_onto_the_grid() -> None:
    sc = scenario(v0=10.3)
    assert_valid(sc, rollout(sc, accels=[-0.3]))  # lands on v = 10
    plan = rollout(sc, accels=[-0.2])  # lands on 10.1: off the speed grid
    assert "lattice" in kinds(sc, plan)


def test_non_terminal_end_and_overrun() -> None:
    sc = scenario()
    plan = rollout(sc)
    short = copy.deepcopy(plan)
    del short["states"][-2:], short["actions"][-2:]
    short["cost"] = 8 * cruise_step(10.0) + terminal_value(sc, 80.0, 10.0)
    assert kinds(sc, short) == {"horizon"}
    long = copy.deepcopy(plan)
    long["states"].append(dict(t=11.0, s=110.0, v=10.0, lane=0, to_lane=0))
    long["actions"].append(dict(a=0.0, lane_change=0))
    long["cost"] = long["lower_bound"] = 11 * cruise_step(10.0)
    assert kinds(sc, long) == {"horizon"}


def test_time_horizon_terminal_cost() -> None:
    sc = scenario(horizon_t=4.0)
    plan = rollout(sc)
    assert plan["states"][-1]["t"] == 4.0
    report = assert_valid(sc, plan)
    assert report.terminal_cost == pytest.approx(terminal_value(sc, 40.0, 10.0))
    assert report.terminal_cost > 5 * cruise_step(10.0)  # 60 m left at >= min cost per metre


def test_wrong_start() -> None:
    sc = scenario()
    plan = rollout(sc)
    plan["states"][0]["v"] = 10.5
    assert "start" in kinds(sc, plan)
    plan = rollout(sc)
    sc2 = copy.deepcopy(sc)
    sc2["ego"]["lane"] = 1
    sc2["road"]["lanes"] = 2
    assert kinds(sc2, plan) == {"start"}


def test_format_violations() -> None:
    sc = scenario()
    plan = rollout(sc)
    for corrupt in (
        lambda p: p.update(schema="sbomp.plan/0"),
        lambda p: p.update(status="done"),
        lambda p: p["actions"].pop(),
        lambda p: p["states"][2].update(lane=3),
        lambda p: p["states"][2].update(v=float("nan")),
        lambda p: p["actions"][1].update(lane_change=2),
        lambda p: p.update(cost="a lot"),
    ):
        bad = copy.deepcopy(plan)
        corrupt(bad)
        assert "format" in kinds(sc, bad)


def test_invalid_scenario_raises_naming_the_field() -> None:
    plan = rollout(scenario())
    for path, value, field in (
        ("schema", "foo", "scenario.schema"),
        ("planning.dt", -1.0, "scenario.planning.dt"),
        ("ego.lane", 4, "scenario.ego.lane"),
        ("vehicle.mass", "heavy", "scenario.vehicle.mass"),
    ):
        sc = scenario()
        obj = sc
        *head, last = path.split(".")
        for key in head:
            obj = obj.setdefault(key, {})
        obj[last] = value
        with pytest.raises(CheckerInputError, match=field.replace(".", r"\.")):
            check_plan(sc, plan)


def test_checker_does_not_import_the_planner() -> None:
    code = (
        "import sys, verification.checker; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sbomp', 'ocp_reference')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)


def test_report_to_dict_is_json() -> None:
    sc = scenario()
    plan = rollout(sc)
    plan["cost"] += 1.0
    plan["lower_bound"] = plan["cost"]
    d = check_plan(sc, plan).to_dict()
    assert d["ok"] is False and d["violations"][0]["kind"] == "cost"
    json.dumps(d, allow_nan=False)


# ----------------------------------------------------------------------------- CLI


def test_cli_valid_and_violations(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn, pln = FIXTURES / "free_road.scenario.json", FIXTURES / "free_road.plan.json"
    out = tmp_path / "report.json"
    assert check_files(scn, pln).ok
    assert checker.main([str(scn), str(pln), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["ok"] is True
    assert "VALID" in capsys.readouterr().out
    plan = json.loads(pln.read_text())
    plan["cost"] += 1.0
    bad = tmp_path / "bad.plan.json"
    bad.write_text(json.dumps(plan))
    assert checker.main([str(scn), str(bad)]) == 1
    assert "[cost]" in capsys.readouterr().out


def test_cli_invalid_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn, pln = FIXTURES / "free_road.scenario.json", FIXTURES / "free_road.plan.json"
    not_json = tmp_path / "x.json"
    not_json.write_text("{not json")
    assert checker.main([str(scn), str(not_json)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert checker.main([str(tmp_path / "missing.json"), str(pln)]) == 2
    assert checker.main([]) == 2
    capsys.readouterr()
    sc = json.loads(scn.read_text())
    sc["schema"] = "foo"
    foo = tmp_path / "foo.scenario.json"
    foo.write_text(json.dumps(sc))
    proc = subprocess.run(
        [sys.executable, "-m", "verification.checker", str(foo), str(pln)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "scenario.schema" in proc.stderr and "'foo'" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


# ----------------------------------------------------------------------------- refined plans

OCP_FIXTURES = Path(__file__).parent / "fixtures" / "ocp"


def refined_rollout(
    sc: dict[str, Any],
    k: int,
    accels: list[float] | None = None,
    changes: dict[int, int] | None = None,
    extra_steps: int = 0,
) -> dict[str, Any]:
    """A continuous plan with ``k`` control steps of ``dt / k`` per planner step: the given
    accelerations per control step (then 0) and lane changes {control step: +-1}, until a
    problem state ``states[k i]`` reaches the goal (then ``extra_steps`` more planner steps);
    its cost by quadrature."""
    accels = accels or []
    changes = changes or {}
    pl = {"dt": 1.0, "lane_change_steps": 2, "lane_change_cost": 5000.0}
    pl.update(sc["planning"])
    h = pl["dt"] / k
    n_lc = pl["lane_change_steps"] * k
    ego = sc["ego"]
    t, s, v, lane, to_lane, progress = ego["t"], ego["s"], ego["v"], ego["lane"], ego["lane"], 0
    goal_s = ego["s"] + pl["horizon_s"] - 1e-9
    states = [dict(t=t, s=s, v=v, lane=lane, to_lane=to_lane)]
    actions: list[dict[str, Any]] = []
    cost = 0.0
    i, n_steps = 0, -1  # n_steps: the number of control steps, once the goal is reached
    while i != n_steps:
        if n_steps < 0 and not i % k and s >= goal_s:
            n_steps = i + k * extra_steps
            continue
        a = accels[i] if i < len(accels) else 0.0
        c = changes.get(i, 0)
        cost += quad_step(v, a, h) + (pl["lane_change_cost"] if c else 0.0)
        t, s, v = t + h, s + v * h + 0.5 * a * h * h, v + a * h
        if c:
            to_lane, progress = lane + c, 1
        elif progress:
            progress += 1
        if progress >= n_lc:
            lane, progress = to_lane, 0
        actions.append(dict(a=a, lane_change=c))
        states.append(dict(t=t, s=s, v=v, lane=lane, to_lane=to_lane))
        i += 1
    assert t < ego["t"] + pl["horizon_t"] - 1e-9  # the goal, not the time horizon: no V_free
    return {
        "schema": "sbomp.plan/1",
        "status": "optimal",
        "cost": cost,
        "lower_bound": None,
        "heuristic": "ocp",
        "epsilon": 1.0,
        "control_dt": h,
        "dt": pl["dt"],
        "refine": k,
        "terminal_cost": 0.0,
        "states": states,
        "actions": actions,
        "stats": {"iterations": 0, "seconds": 0.0},
    }


def test_continuous_k1_keeps_the_old_behaviour_on_an_ocp_fixture() -> None:
    """k = 1 (control_dt = dt): the report of a corrupted OCP fixture is the one the checker
    gave before refined plans were judged on the planner's grid (pinned)."""
    from sbomp.suite import builtin_dict

    plan = json.loads((OCP_FIXTURES / "overtake_2_lanes.reference.json").read_text())
    assert plan["refine"] == 1 and plan["control_dt"] == 1.0
    sc = builtin_dict(plan["scenario"])
    for o in sc["others"]:
        o["s"] -= 6.0
    sc["road"].setdefault("speed_limits", []).append({"from": 40.0, "to": 70.0, "v_max": 13.0})
    report = check_plan(sc, plan, continuous=True)
    got = [(v.kind, v.step) for v in report.violations]
    assert got == [("safety", 1), ("safety", 2), ("speed_limit", 3), ("speed_limit", 4)]
    assert [v.t for v in report.violations] == pytest.approx([2.0, 2.75, 3.0, 4.0], abs=1e-12)
    # the same rules, the same code in lattice mode (which uses k = 1 always)
    lattice = check_plan(sc, plan)
    same = [v.to_dict() for v in lattice.violations if v.kind in ("safety", "speed_limit")]
    assert same == [v.to_dict() for v in report.violations]
    # control_dt absent means dt: the same report
    bare = {key: val for key, val in plan.items() if key not in ("control_dt", "refine")}
    assert check_plan(sc, bare, continuous=True).to_dict() == report.to_dict()


def test_refined_k2_plan_is_valid() -> None:
    """k = 2: a lane change starting mid-step (control step 3), a green light, a vehicle,
    and the goal first reached at control node 19 (not a problem state: no horizon rule)."""
    sc = scenario(lanes=2, horizon_s=95.0)
    sc["others"] = [{"id": "lead", "lane": 0, "s": 60.0, "v": 10.0}]
    sc["traffic_lights"] = [{"id": "tl", "s": 50.0, "cycle": 10.0, "green": 6.0}]
    plan = refined_rollout(sc, 2, accels=[0.4, -0.4] * 10, changes={3: +1})
    states = plan["states"]
    assert len(plan["actions"]) == 20 and plan["control_dt"] == 0.5
    assert states[2]["s"] == pytest.approx(10.1) and states[1]["v"] == pytest.approx(10.2)
    assert [(st["lane"], st["to_lane"]) for st in states[3:8]] == [(0, 0)] + [(0, 1)] * 3 + [(1, 1)]
    assert states[19]["s"] >= 95.0 > states[18]["s"]  # node 19 is terminal, state 10 is node 20
    report = assert_valid(sc, plan, continuous=True)
    assert report.terminal_cost == 0.0
    steps = sum(quad_step(10.0 + 0.2 * (i % 2), 0.4 - 0.8 * (i % 2), 0.5) for i in range(20))
    assert report.recomputed_cost == pytest.approx(steps + 5000.0, rel=1e-9)
    # going on past a terminal problem state breaks the horizon rule at that state
    longer = refined_rollout(sc, 2, accels=[0.4, -0.4] * 10, changes={3: +1}, extra_steps=1)
    assert len(longer["actions"]) == 22
    bad = check_plan(sc, longer, continuous=True)
    assert bad.kinds() == {"horizon"} and [v.step for v in bad.violations] == [20]


def test_refined_speed_limit_only_at_problem_states() -> None:
    sc = scenario()
    sc["road"]["speed_limits"] = [{"from": 0.0, "to": 1000.0, "v_max": 10.0}]
    between = refined_rollout(sc, 2, accels=[1.0, -1.0])  # 10.5 m/s at control node 1
    assert between["states"][1]["v"] == 10.5 and between["states"][2]["v"] == 10.0
    assert_valid(sc, between, continuous=True)
    at_state = refined_rollout(sc, 2, accels=[0.0, 1.0, -1.0])  # 10.5 m/s at states[2]
    assert at_state["states"][2]["v"] == 10.5
    report = check_plan(sc, at_state, continuous=True)
    assert report.kinds() == {"speed_limit"}
    (v,) = report.violations
    assert (v.step, v.t, v.value, v.limit) == (2, 1.0, 10.5, 10.0)


def test_refined_collision_at_a_global_instant_inside_a_control_step() -> None:
    """k = 3, substeps = 4: the check instant t = 0.75 lies inside control step 2 (of
    [2/3, 1]); a fast vehicle makes it unsafe, and only it, of 0, 0.25, 0.5, 0.75, 1."""
    sc = scenario(s0=50.0, substeps=4)
    sc["others"] = [{"id": "fast", "lane": 0, "s": -11.5, "v": 110.0, "length": 4.5}]
    accels = [0.3, -0.6, 0.9]
    plan = refined_rollout(sc, 3, accels=accels)
    h = 1.0 / 3.0

    def ego(t: float) -> tuple[float, float]:
        """Ego (s, v) at t by hand: the control step containing t (earlier one at nodes)."""
        c = max(0, math.ceil(t / h - 1e-9) - 1)
        st = plan["states"][c]
        a, tau = plan["actions"][c]["a"], t - c * h
        return st["s"] + st["v"] * tau + 0.5 * a * tau * tau, st["v"] + a * tau

    def shortfall(t: float) -> float:
        s_e, v_e = ego(t)
        s_o = -11.5 + 110.0 * t
        return min((2.0 + v_e) - (s_o - 4.5 - s_e), 2.0 - (s_e - 4.5 - s_o))

    assert [shortfall(t) > 0 for t in (0.0, 0.25, 0.5, 0.75, 1.0)] == [0, 0, 0, 1, 0]
    assert shortfall(2 / 3) > 0  # control node 2 is unsafe too, but is no check instant
    report = check_plan(sc, plan, continuous=True)
    assert report.kinds() == {"safety"}
    (v,) = report.violations
    s_e, v_e = ego(0.75)
    assert v.step == 2 and v.t == pytest.approx(0.75, abs=1e-12)
    assert v.value == pytest.approx(-11.5 + 110.0 * 0.75 - 4.5 - s_e, abs=1e-9)  # gap ahead
    assert v.limit == pytest.approx(2.0 + v_e, abs=1e-12)
    # the check instants are the planner's, t0 + n dt / substeps: at 0, 0.5, 1 it is safe
    sc["planning"]["substeps"] = 2
    assert_valid(sc, plan, continuous=True)


def test_refined_plan_format() -> None:
    sc = scenario(lanes=2)
    # control_dt = 0.4 divides the 2 s lane change but not dt = 1 s: k = 2.5
    plan = rollout(sc, dt=0.4)
    plan["control_dt"] = 0.4
    report = check_plan(sc, plan, continuous=True)
    assert report.kinds() == {"format"} and "integer k" in report.violations[0].message
    # a whole number of planner steps is required
    plan = refined_rollout(sc, 2)
    assert_valid(sc, plan, continuous=True)
    odd = copy.deepcopy(plan)
    del odd["states"][-1], odd["actions"][-1]
    odd["cost"] -= quad_step(10.0, 0.0, 0.5)
    assert kinds(sc, odd, continuous=True) == {"format"}
    # the file's refine must be dt / control_dt
    wrong = copy.deepcopy(plan)
    wrong["refine"] = 1
    assert kinds(sc, wrong, continuous=True) == {"format"}


@pytest.mark.parametrize(
    "path", sorted(OCP_FIXTURES.glob("*.reference.json")), ids=lambda p: p.name.split(".")[0]
)
def test_ocp_fixtures_pass_continuous_mode(path: Path) -> None:
    from sbomp.suite import builtin_dict

    plan = json.loads(path.read_text())
    assert_valid(builtin_dict(plan["scenario"]), plan, continuous=True)


@pytest.mark.parametrize("name", ["speed_limit_drop", "overtake_2_lanes", "merging_truck"])
def test_refined_ocp_references_pass_continuous_mode(name: str) -> None:
    """refine = 2 references: their control nodes between problem states exceed limits or
    are checked against vehicles at other instants, which is not a violation."""
    pytest.importorskip("casadi")
    from ocp_reference.reference import compute_reference
    from sbomp.suite import builtin_dict, builtin_scenario

    ref = compute_reference(builtin_scenario(name), refine=2).to_dict()
    assert ref["status"] == "optimal" and ref["refine"] == 2
    assert len(ref["actions"]) % 2 == 0 and ref["control_dt"] == pytest.approx(ref["dt"] / 2)
    sc = builtin_dict(name)
    assert_valid(sc, ref, continuous=True)
    if name == "speed_limit_drop":  # an intermediate node above its limit (not a state)
        s = np.array([st["s"] for st in ref["states"]])
        v = np.array([st["v"] for st in ref["states"]])
        lim = checker.lane_speed_limits(parse_scenario(sc), s)[np.arange(s.size), 0]
        assert np.any((v > lim + 1e-3)[1::2]) and not np.any((v > lim + 1e-6)[2::2])

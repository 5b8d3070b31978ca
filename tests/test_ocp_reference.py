"""CasADi OCP references (ocp_reference/): lower bounds of plans, exact energy, refinement,
an analytic optimum, enumeration, failures as results, the CLI and the committed fixtures.

Tolerances: a reference's exact cost may exceed the plan's only by ``Reference.tolerance``
(the a priori bound of the drive/regen relaxation on sub-intervals where the wheel force
changes sign, plus 1e-7 relative for IPOPT); the OCP's own optimum (``relaxed_cost``) is
below the plan's cost outright.
"""

from __future__ import annotations

import copy
import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ocp_reference.cli import ReferenceConfig, run_reference
from ocp_reference.ocp import (
    LongitudinalOCP,
    OCPOptions,
    exact_step_function,
    relaxed_step_energy,
    terminal_bound,
)
from ocp_reference.reference import (
    NO_SEED,
    compute_reference,
    free_path,
    refinement_series,
)
from ocp_reference.structure import LIGHT_MARGIN, build_structure, light_windows
from ocp_reference.trajectory import simulate, trajectory_from_plan
from sbomp.plan import Plan, save_plan
from sbomp.planner import PlanningInstance
from sbomp.scenario import Scenario, scenario_from_dict, scenario_to_dict
from sbomp.suite import builtin_dict, builtin_names, builtin_scenario
from verification.checker import check_plan

FIXTURES = Path(__file__).parent / "fixtures" / "ocp"
WITH_PLAN = [n for n in builtin_names() if n != "no_collision_free_plan"]
TIME_HORIZON = ["receding_vehicle", "red_light_arrival", "stop_and_go", "queue_at_light"]


@functools.cache
def _instance(name: str) -> tuple[PlanningInstance, Plan]:
    inst = PlanningInstance(builtin_scenario(name))
    return inst, inst.plan("dp")


def _check_continuous(sc: Scenario, ref_dict: dict[str, object]) -> None:
    report = check_plan(scenario_to_dict(sc), ref_dict, continuous=True)
    assert report.ok, [str(v) for v in report.violations[:3]]
    assert report.recomputed_cost == pytest.approx(ref_dict["cost"], rel=1e-9)


# ------------------------------------------------------------------------------ energy


def test_step_energy_of_the_ocp_equals_the_planners_step_costs() -> None:
    """Every lattice step: the model's CasADi expression (used for the reported cost) and the
    OCP's relaxed expression (its objective) equal the planner's cost table to 1e-9."""
    inst, _ = _instance("free_road")
    L, veh = inst.lattice, inst.scenario.vehicle
    k, col = np.nonzero(np.isfinite(L.cost_table))
    v, a = k * L.dv, (L.m_lo + col) * L.da
    table = L.cost_table[k, col]
    exact = np.asarray(exact_step_function(veh, L.dt).map(v.size)(v, a)).ravel()
    np.testing.assert_allclose(exact, table, rtol=1e-9, atol=1e-9)
    # lattice accelerations (multiples of 0.5) never make the wheel force change sign inside
    # a step at these parameters, so the relaxation is exact on them
    for quadrature in (1, 2, 4):
        relaxed = relaxed_step_energy(v, a, L.dt, veh, quadrature)
        np.testing.assert_allclose(relaxed, table, rtol=1e-9, atol=1e-9)
    # inside the sign-change band the relaxation is below the exact cost, and tightens
    v_band = np.linspace(5.0, 25.0, 9)
    a_band = np.zeros(9)
    for _ in range(50):  # F_w = 0 at mid-step: m (a + g c_r) + f_air (v + a/2)^2 = 0
        a_band = (
            -veh.gravity * veh.rolling_coeff - veh.f_air * (v_band + 0.5 * a_band) ** 2 / veh.mass
        )
    exact_band = np.asarray(exact_step_function(veh, 1.0).map(9)(v_band, a_band)).ravel()
    gaps = [exact_band - relaxed_step_energy(v_band, a_band, 1.0, veh, q) for q in (1, 2, 4)]
    assert np.all(gaps[0] >= -1e-9) and np.all(gaps[0] > 0.0)
    assert np.all(gaps[1] <= gaps[0] + 1e-12) and np.all(gaps[2] <= gaps[1] + 1e-12)


@pytest.mark.parametrize("name", WITH_PLAN)
def test_ocp_objective_at_the_plan_is_the_plans_cost(name: str) -> None:
    """The plan, as a point of the OCP (its controls, the V_free path as the tail), has the
    plan's cost to 1e-9 and satisfies every constraint: it is feasible, so J_OCP <= J_plan."""
    inst, plan = _instance(name)
    sc = inst.scenario
    seed = trajectory_from_plan(plan)
    goal = seed.s[-1] >= inst.lattice.s_goal - 1e-9
    tail = None if goal else free_path(inst, seed.s[-1], seed.v[-1], seed.t[-1], 0)
    for refine in (1, 2):
        st, shortfall = build_structure(sc, seed, refine=refine, tail=tail)
        assert shortfall == 0.0
        ocp = LongitudinalOCP(sc, st)
        assert ocp.objective_at(st.seed, tail) == pytest.approx(plan.cost, rel=1e-9)
        # only the light margin may cut the plan off (a crossing right at a window's end)
        assert ocp.constraint_violation(st.seed, tail) <= sc.vehicle.v_max * LIGHT_MARGIN
    if not goal:  # the closed-form terminal bound is below V_free at the plan's end
        st, _ = build_structure(sc, seed, tail=None)
        ocp = LongitudinalOCP(sc, st, OCPOptions(terminal="bound"))
        assert ocp.objective_at(st.seed) <= plan.cost


# ------------------------------------------------------------------------ lower bounds


@pytest.mark.parametrize("name", WITH_PLAN)
def test_reference_is_a_lower_bound_and_passes_the_checker(name: str) -> None:
    inst, plan = _instance(name)
    sc = inst.scenario
    ref = compute_reference(sc, plan, instance=inst)
    assert ref.ok, ref.message
    assert ref.relaxed_cost <= ref.plan_cost * (1 + 1e-9)
    assert ref.reference_cost <= ref.plan_cost + ref.tolerance
    assert 0.0 <= ref.relaxation_gap <= ref.relaxation_bound
    assert ref.seed_objective == pytest.approx(plan.cost, rel=1e-9)
    assert 0.0 < ref.gap < 0.1  # the discretization gap at the default lattice
    d = ref.to_dict()
    json.dumps(d, allow_nan=False)
    for field in (
        "reference_cost",
        "plan_cost",
        "gap",
        "status",
        "iterations",
        "solve_seconds",
        "casadi_version",
        "tolerance",
        "states",
        "actions",
    ):
        assert field in d
    assert len(d["states"]) == len(d["actions"]) + 1 == len(plan.states)
    _check_continuous(sc, d)


@pytest.mark.parametrize("name", TIME_HORIZON)
def test_closed_form_terminal_bound(name: str) -> None:
    inst, plan = _instance(name)
    sc = inst.scenario
    ref = compute_reference(sc, plan, instance=inst, options=OCPOptions(terminal="bound"))
    assert ref.ok and ref.terminal == "bound"
    assert ref.reference_cost <= ref.plan_cost + ref.tolerance
    _check_continuous(sc, ref.to_dict())
    # admissible: below V_free on (a sample of) the lattice
    L, vfree = inst.lattice, inst.free_cost_to_go()
    rng = np.random.default_rng(7)
    for _ in range(200):
        j, k = int(rng.integers(0, L.j_goal)), int(rng.integers(0, L.n_k))
        if not math.isfinite(vfree[j, k]):
            continue
        s = L.s_base + j * L.ds
        bound, _ = terminal_bound(L.s_goal - s, k * L.dv, sc.vehicle)
        assert bound <= vfree[j, k] * (1 + 1e-12) + 1e-9, (j, k)


# -------------------------------------------------------------------------- refinement


@pytest.mark.parametrize("name", WITH_PLAN)
def test_refinement_converges_monotonically(name: str) -> None:
    """k = 1, 2, 4 control intervals per step: nested control spaces (the same rules), so
    J_OCP(k) does not increase, stays below the plan, and its increments shrink: the gap to
    the continuous-time optimum decreases monotonically."""
    inst, plan = _instance(name)
    refs = refinement_series(inst.scenario, plan)
    assert all(r.ok for r in refs), [r.message for r in refs]
    j = [r.reference_cost for r in refs]
    tol = [r.tolerance for r in refs]
    assert j[0] <= plan.cost + tol[0]
    assert j[1] <= j[0] + tol[1] and j[2] <= j[1] + tol[2]
    assert j[1] - j[2] <= j[0] - j[1] + tol[2]
    assert [r.refine for r in refs] == [1, 2, 4]
    assert refs[2].trajectory is not None and refs[2].trajectory.n == 4 * (len(plan.states) - 1)


@pytest.mark.parametrize("name", ["overtake_2_lanes", "speed_limit_drop"])
def test_control_checks_pass_the_checker_when_refined(name: str) -> None:
    """With ``checks="control"`` the rules apply per control interval, as in the checker's
    continuous mode, so refined references pass it too."""
    inst, plan = _instance(name)
    ref = compute_reference(inst.scenario, plan, refine=2, options=OCPOptions(checks="control"))
    assert ref.ok
    _check_continuous(inst.scenario, ref.to_dict())


# ---------------------------------------------------------------------------- analytic


def test_analytic_optimum_is_reproduced() -> None:
    """No drag, no rolling resistance, no regeneration: the cost of N steps that reach the
    goal is (1/eta_drive - 1) m (v_N^2 - v_0^2) / 2 + P_aux N dt (braking only loses), so the
    optimum accelerates at a_max as early as possible up to the least final speed v_f that
    covers the distance: d = dt (k v0 + a dt k^2/2 + v_k/2 + v_f (N - k - 1/2)) with
    v_k = v0 + k a dt <= v_f <= v_k + a dt."""
    d = {
        "schema": "sbomp.scenario/1",
        "name": "analytic",
        "ego": {"lane": 0, "s": 0.0, "v": 5.0, "t": 0.0},
        "road": {"lanes": 1},
        "vehicle": {
            "mass": 1000.0,
            "rolling_coeff": 0.0,
            "drag_area": 0.0,
            "drive_efficiency": 0.8,
            "regen_efficiency": 0.0,
            "aux_power": 2000.0,
        },
        "planning": {"dt": 1.0, "da": 0.5, "horizon_s": 100.0, "horizon_t": 30.0},
    }
    sc = scenario_from_dict(d)
    ref = compute_reference(sc)
    assert ref.ok and ref.trajectory is not None
    veh, dt, v0, dist = sc.vehicle, 1.0, 5.0, 100.0
    n, a = ref.trajectory.n, veh.a_max
    for k in range(n):
        v_k = v0 + k * a * dt
        v_f = (dist / dt - k * v0 - a * dt * k * k / 2 - v_k / 2) / (n - k - 0.5)
        if v_k <= v_f <= v_k + a * dt:
            break
    j_star = (1 / veh.drive_efficiency - 1) * 0.5 * veh.mass * (v_f**2 - v0**2)
    j_star += veh.aux_power * n * dt
    assert ref.reference_cost == pytest.approx(j_star, rel=1e-6, abs=1e-6)
    assert ref.relaxed_cost == pytest.approx(j_star, rel=1e-6, abs=1e-6)
    assert ref.trajectory.v[-1] == pytest.approx(v_f, abs=1e-6)
    assert ref.plan_cost >= j_star


# ------------------------------------------------------------------------- enumeration


def test_enumeration_beats_the_seeds_combinatorial_choice() -> None:
    """A seed that waits for the second green window (planned with the first one closed):
    the enumeration finds the first window and its step count, as cheap as the reference of
    the optimal plan; without it, the reference keeps the seed's window."""
    base: dict[str, Any] = {
        "schema": "sbomp.scenario/1",
        "name": "two_windows",
        "road": {"lanes": 1},
        "ego": {"lane": 0, "s": 0.0, "v": 14.0, "t": 0.0},
        "traffic_lights": [
            {"id": "tl", "s": 100.0, "cycle": 20.0, "green": 8.0, "yellow": 2.0, "offset": 0.0}
        ],
        "planning": {"horizon_s": 150.0, "horizon_t": 30.0},
    }
    sc = scenario_from_dict(base)
    late = copy.deepcopy(base)
    late["traffic_lights"][0]["closed"] = [[0.0, 12.0]]
    late_plan = PlanningInstance(scenario_from_dict(late)).plan("dp")
    assert late_plan.states[0].t == 0.0 and late_plan.states[-1].t > 20.0
    plain = compute_reference(sc, late_plan)
    best = compute_reference(sc, late_plan, enumerate_combinations=True)
    optimal = compute_reference(sc)
    assert plain.ok and best.ok and optimal.ok
    assert best.reference_cost < 0.6 * plain.reference_cost
    assert best.reference_cost <= optimal.reference_cost * (1 + 1e-6)
    assert best.choice.startswith("light tl [0, 8]")
    assert len(best.candidates) <= 1 + 8 * (1 + 12)
    _check_continuous(sc, best.to_dict())
    windows = light_windows(sc.traffic_lights[0], 0.0, 30.0)
    assert windows == [(0.0, 8.0), (20.0, 28.0), (40.0, 48.0)][: len(windows)]


# ---------------------------------------------------------------------------- failures


def test_failures_are_results_not_crashes() -> None:
    _, plan = _instance("free_road")
    wall = builtin_dict("free_road")
    wall["name"] = "wall_ahead"
    wall["others"] = [{"id": "wall", "lane": 0, "s": 60.0, "v": 0.0, "a": 0.0}]
    ref = compute_reference(scenario_from_dict(wall), plan)  # the seed drives through it
    assert ref.status == "infeasible"
    assert ref.solver_status == "Infeasible_Problem_Detected"
    assert "wall_ahead" in ref.message
    d = ref.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["states"] == [] and d["cost"] is None and d["solver_status"] in d["message"]

    ref = compute_reference(builtin_scenario("free_road"), plan, options=OCPOptions(max_iter=2))
    assert ref.status == "budget" and ref.solver_status == "Maximum_Iterations_Exceeded"
    assert "free_road" in ref.message

    ref = compute_reference(builtin_scenario("no_collision_free_plan"))
    assert ref.status == "infeasible" and ref.solver_status == NO_SEED
    assert "no_collision_free_plan" in ref.message


# ---------------------------------------------------------------------------------- CLI


def test_cli_writes_one_reference_per_scenario(tmp_path: Path) -> None:
    _, plan = _instance("receding_vehicle")
    plan_file = tmp_path / "plan.json"
    save_plan(plan, plan_file)
    out = tmp_path / "out"
    code = run_reference(
        ReferenceConfig(scenario="builtin:receding_vehicle", plan_path=str(plan_file)),
        out_dir=str(out),
    )
    assert code == 0
    d = json.loads((out / "receding_vehicle.reference.json").read_text())
    assert d["status"] == "optimal" and d["plan_cost"] == pytest.approx(plan.cost, rel=1e-12)
    scenario_file = tmp_path / "sc.json"
    scenario_file.write_text(json.dumps(builtin_dict("green_wave")))
    assert run_reference(ReferenceConfig(scenario=str(scenario_file), refine=2), str(out)) == 0
    d = json.loads((out / "green_wave.reference.json").read_text())
    assert d["refine"] == 2 and d["control_dt"] == 0.5
    with pytest.raises(ValueError):
        run_reference(ReferenceConfig(), out_dir=str(out))
    with pytest.raises(ValueError):
        run_reference(ReferenceConfig(scenario="builtin:nope"), out_dir=str(out))
    with pytest.raises(ValueError):
        run_reference(ReferenceConfig(suite="builtin", plan_path=str(plan_file)), str(out))


# ----------------------------------------------------------------------------- fixtures


def test_fixtures_cover_the_builtin_suite() -> None:
    names = sorted(p.name.removesuffix(".reference.json") for p in FIXTURES.glob("*.json"))
    assert names == sorted(builtin_names())


@pytest.mark.parametrize("name", builtin_names())
def test_fixture_rechecked(name: str) -> None:
    """The committed reference (``python -m ocp_reference.fixtures``) passes the independent
    checker, stays below today's plan and matches a fresh solve."""
    d = json.loads((FIXTURES / f"{name}.reference.json").read_text())
    sc = builtin_scenario(name)
    assert d["scenario"] == name and d["casadi_version"]
    if name == "no_collision_free_plan":
        assert d["status"] == "infeasible" and d["solver_status"] == NO_SEED
        return
    assert d["status"] == "optimal", d["message"]
    _check_continuous(sc, d)
    inst, plan = _instance(name)
    assert d["plan_cost"] == pytest.approx(plan.cost, rel=1e-9)
    assert d["reference_cost"] <= plan.cost + d["tolerance"]
    fresh = compute_reference(sc, plan, instance=inst)
    assert fresh.reference_cost == pytest.approx(d["reference_cost"], rel=1e-6)


def test_refined_trajectory_keeps_motion_and_lanes() -> None:
    _, plan = _instance("overtake_2_lanes")
    seed = trajectory_from_plan(plan)
    fine = seed.refined(4)
    assert fine.n == 4 * seed.n and fine.h == seed.h / 4
    np.testing.assert_array_equal(fine.s[::4], seed.s)
    s, v = simulate(seed.s[0], seed.v[0], fine.a, fine.h)
    np.testing.assert_allclose(s, fine.s, atol=1e-9)
    np.testing.assert_allclose(v, fine.v, atol=1e-12)
    assert np.count_nonzero(fine.lane_change) == np.count_nonzero(seed.lane_change)
    i = int(np.flatnonzero(seed.lane_change)[0])
    n_change = builtin_scenario("overtake_2_lanes").planning.lane_change_steps
    change = slice(4 * i + 1, 4 * (i + n_change))  # the nodes strictly inside the change
    assert np.all(fine.to_lane[change] != fine.lane[change])

"""Stronger tests of our own (issue 30 item 4): each planted defect outside the planner's
search, and each one that was caught only by accident, has a test of its own here, and every
tolerance is pinned from both sides (rejected just above it, accepted just below).

The mutants of :mod:`verification.mutation` name these tests as their catchers.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sbomp.planner import PlanningInstance
from sbomp.scenario import Scenario, ScenarioError, scenario_from_dict, scenario_to_dict
from sbomp.suite import builtin_dict, builtin_scenario
from verification.checker import check_plan

#: the checker's tolerances as the contract states them (CONVENTIONS 13), written out here so
#: that a loosened default is caught rather than followed
POSITION_TOL = 1e-6
COST_REL, COST_REL_CONTINUOUS = 1e-9, 1e-6
#: the audit's gates (relative, absolute [J])
AUDIT_REL, AUDIT_ABS = 1e-9, 1e-6


# ----------------------------------------------------------------------------- helpers


def road(**planning: Any) -> dict[str, Any]:
    """One free lane, the ego at s = 0 and 10 m/s; the default lattice (dt 1 s, da 0.5)."""
    pl = {"horizon_s": 1000.0, "horizon_t": 3.0, "gap_min": 2.0, "time_headway": 1.0}
    pl.update(planning)
    return {
        "schema": "sbomp.scenario/1",
        "name": "pinned",
        "road": {"lanes": 1},
        "ego": {"lane": 0, "s": 0.0, "v": 10.0, "t": 0.0},
        "vehicle": {"length": 4.5},
        "planning": pl,
    }


def cruise_plan(sc: dict[str, Any]) -> dict[str, Any]:
    """The ego holding its speed (a = 0) to the time horizon, priced by the checker itself."""
    ego, pl = sc["ego"], sc["planning"]
    n = round(pl["horizon_t"])
    states = [
        {"t": float(i), "s": ego["s"] + ego["v"] * i, "v": ego["v"], "lane": 0, "to_lane": 0}
        for i in range(n + 1)
    ]
    plan = {
        "schema": "sbomp.plan/1",
        "status": "bounded",
        "cost": 0.0,
        "lower_bound": 0.0,  # a bounded claim carries a finite bound (CONVENTIONS 27)
        "heuristic": "test",
        "epsilon": 1.0,
        "states": states,
        "actions": [{"a": 0.0, "lane_change": 0}] * n,
        "stats": {"expanded": 0, "generated": 0, "reopened": 0, "seconds": 0.0},
    }
    plan["cost"] = check_plan(sc, plan).recomputed_cost
    return plan


def with_other(sc: dict[str, Any], s: float, length: float) -> dict[str, Any]:
    """``sc`` with another vehicle in the ego's lane at front-bumper station ``s`` [m], at the
    ego's speed (the gap stays what it is at t0)."""
    out = copy.deepcopy(sc)
    out["others"] = [{"id": "o", "lane": 0, "s": s, "v": 10.0, "a": 0.0, "length": length}]
    return out


def kinds(sc: dict[str, Any], plan: dict[str, Any], **kw: Any) -> set[str]:
    return check_plan(sc, plan, **kw).kinds()


# ----------------------------------------------------------------------------- the audit's gates


def audit_row(ratio: float, c_star: float = 1e5, lb: float | None = None) -> dict[str, Any]:
    from verification.audit import _blank_row_fields

    row = _blank_row_fields(c_star, None)
    row.update(
        status="bounded",
        cost=ratio * c_star,
        ratio=ratio,
        lower_bound=c_star if lb is None else lb,
        checker={"ok": True, "violations": []},
    )
    return row


def row_kinds(spec: Any, row: dict[str, Any], c_star: float = 1e5) -> list[str]:
    from verification.audit import AuditConfig, _Context, _row_violations

    ctx = _Context({}, "s", Path("."), AuditConfig(), None, h_star=object(), c_star=c_star)
    return [v["kind"] for v in _row_violations(ctx, spec, row)]


def test_audit_suboptimality_gate_uses_the_claimed_epsilon() -> None:
    """The planted row (weighted A* with weight eps + 0.5 while eps is claimed) is judged by
    its claim: a cost of 1.3 C* breaks eps = 1.1 though its weight 1.6 would allow it."""
    from verification.audit import PLANT_EXCESS, RowSpec

    planted = RowSpec("planted", "dp", 1.1, 1.1 + PLANT_EXCESS)
    assert row_kinds(planted, audit_row(1.3)) == ["suboptimality"]
    assert row_kinds(RowSpec("weighted", "dp", 1.1), audit_row(1.3)) == ["suboptimality"]
    # the gate: ratio > eps (1 + 1e-9) + 1e-9, pinned from both sides
    edge = 1.1 * (1 + AUDIT_REL) + AUDIT_REL
    assert row_kinds(planted, audit_row(edge - 1e-10)) == []
    assert row_kinds(planted, audit_row(edge + 1e-9)) == ["suboptimality"]
    # an admissible row claims eps = 1
    assert row_kinds(RowSpec("st"), audit_row(1.0 + 5e-10)) == []
    assert row_kinds(RowSpec("st"), audit_row(1.0 + 3e-9)) == ["suboptimality"]


def test_audit_certificate_and_guarantee_gates_pinned() -> None:
    from verification.audit import RowSpec

    spec = RowSpec("weighted", "dp", 1.5)
    c = 1e5
    edge = c * (1 + AUDIT_REL) + AUDIT_ABS
    assert row_kinds(spec, audit_row(1.2, c, lb=edge - 5e-7)) == []
    assert row_kinds(spec, audit_row(1.2, c, lb=edge + 2e-6)) == ["certificate"]
    for key, kind in (("band", "band"), ("admissibility", "admissibility")):
        for value, flagged in ((0.5 * AUDIT_REL, False), (2.0 * AUDIT_REL, True)):
            row = audit_row(1.2, c)
            row["guarantee"] = dict(row["guarantee"], **{key: value, f"{key}_at": [1, 0, 0, 0, 0]})
            assert row_kinds(spec, row) == ([kind] if flagged else []), (key, value)


# ----------------------------------------------------------------------------- scenario validation


def bad(d: dict[str, Any]) -> str:
    try:
        scenario_from_dict(d)
    except ScenarioError as e:
        return str(e)
    return ""


def test_yellow_must_fit_in_the_cycle() -> None:
    d = builtin_dict("green_wave")
    light = next(x for x in d["traffic_lights"] if x.get("cycle"))
    light["yellow"] = light["cycle"] - light["green"]
    assert bad(d) == ""
    light["yellow"] += 0.1
    assert "yellow: must be in [0, cycle - green]" in bad(d)


def test_overlap_at_t0_pinned() -> None:
    """Another vehicle's rear touching the ego's front is valid; 1e-6 m of overlap is not
    (tolerance 1e-9 m)."""
    d = road()
    for overlap, ok in ((0.0, True), (1e-10, True), (1e-6, False), (0.4, False)):
        d["others"] = [{"id": "o", "lane": 0, "s": 4.5 - overlap, "v": 10.0, "length": 4.5}]
        assert (bad(d) == "") == ok, overlap
        if not ok:
            assert "overlaps ego" in bad(d)


def test_sample_times_strictly_increasing() -> None:
    d = road()
    traj = [{"t": 0.0, "s": 50.0, "lane": 0}, {"t": 1.0, "s": 60.0, "lane": 0}]
    d["others"] = [{"id": "o", "length": 4.5, "trajectory": traj}]
    assert bad(d) == ""
    traj[1]["t"] = 0.0
    assert "t: must be strictly increasing" in bad(d)


def test_ego_speed_within_v_max() -> None:
    d = road()
    d["vehicle"]["v_max"] = 10.0
    assert bad(d) == ""
    d["ego"]["v"] = 10.0 + 1e-6
    assert "ego.v: must be <= vehicle.v_max" in bad(d)


def test_audit_guarantee_scales_bounded_rows_by_their_epsilon() -> None:
    """A bounded row's admissibility is eps-admissibility (h / eps <= h_*), its band
    [h_A, eps h_A]; an admissible row's is h <= h_* itself."""
    from sbomp.graph import reachable_states
    from verification.audit import AuditConfig, RowSpec, _Context, _guarantee

    sc = builtin_scenario("queue_at_light")
    inst = PlanningInstance(sc)
    h_star, c_star = inst.oracle()
    ctx = _Context(
        scenario_to_dict(sc),
        "q",
        Path("."),
        AuditConfig(),
        inst,
        h_star=h_star,
        c_star=c_star,
        reach=reachable_states(inst.lattice),
    )
    h_dp = np.asarray(inst.table("dp"))
    g = _guarantee(ctx, RowSpec("weighted", "dp", 1.5), 1.5 * h_dp)
    assert g["checked"] and g["admissibility"] <= 1e-9 and g["band"] <= 1e-9
    assert _guarantee(ctx, RowSpec("weighted", "dp", 1.5), 1.6 * h_dp)["band"] > 0.05
    assert _guarantee(ctx, RowSpec("weighted", "dp", 1.5), 1.01 * 1.5 * h_star)["admissibility"] > 0
    assert _guarantee(ctx, RowSpec("st"), np.asarray(inst.table("st")))["admissibility"] <= 1e-9
    assert _guarantee(ctx, RowSpec("dp"), 1.5 * h_dp)["admissibility"] > 0.01


# ----------------------------------------------------------------------------- checker: gaps


@pytest.mark.parametrize("other_length", [12.0, 3.0, 4.5])
def test_behind_rule_uses_the_egos_length(other_length: float) -> None:
    """Behind: (s_e - L_e) - s_o >= gap_min, with L_e the *ego's* length, whatever the other
    vehicle's (longer or shorter); pinned at the position tolerance 1e-6 m."""
    sc = road()
    plan = cruise_plan(sc)
    edge = sc["ego"]["s"] - 4.5 - sc["planning"]["gap_min"]  # the other's front at the limit
    for intrude, ok in ((0.0, True), (0.5 * POSITION_TOL, True), (2.0 * POSITION_TOL, False)):
        got = kinds(with_other(sc, edge + intrude, other_length), plan)
        assert got == (set() if ok else {"safety"}), (other_length, intrude, got)
    # a metre clear behind is safe, a metre into the gap is not
    assert not kinds(with_other(sc, edge - 1.0, other_length), plan)
    report = check_plan(with_other(sc, edge + 1.0, other_length), plan)
    assert report.kinds() == {"safety"} and "gap behind" in report.violations[0].message
    assert report.violations[0].value == pytest.approx(sc["planning"]["gap_min"] - 1.0)


@pytest.mark.parametrize("other_length", [12.0, 3.0])
def test_ahead_rule_uses_the_others_length(other_length: float) -> None:
    """Ahead: (s_o - L_o) - s_e >= gap_min + time_headway v_e, L_o the other's length."""
    sc = road()
    plan = cruise_plan(sc)
    need = sc["planning"]["gap_min"] + sc["planning"]["time_headway"] * 10.0
    edge = sc["ego"]["s"] + need + other_length  # the other's front at the limit
    for intrude, ok in ((0.0, True), (0.5 * POSITION_TOL, True), (2.0 * POSITION_TOL, False)):
        got = kinds(with_other(sc, edge - intrude, other_length), plan)
        assert got == (set() if ok else {"safety"}), (other_length, intrude, got)


# ----------------------------------------------------------------------------- lights


def yellow_light(green: float, yellow: float, cycle: float = 30.0) -> dict[str, Any]:
    sc = road(horizon_s=150.0, horizon_t=15.0)
    sc["traffic_lights"] = [
        {"id": "y", "s": 55.0, "cycle": cycle, "green": green, "yellow": yellow, "offset": 0.0}
    ]
    return sc


@pytest.mark.parametrize("heuristic", ["st", "dp", "oracle"])
def test_planner_never_crosses_in_yellow(heuristic: str) -> None:
    """Green on [0, 2) s, yellow on [2, 8), red on [8, 30): the stop line at 55 m cannot be
    reached in green, so every plan stops before it; a planner that let yellow through would
    cruise across at t = 5.5 s (cheaper), which the checker rejects."""
    d = yellow_light(2.0, 6.0)
    sc = scenario_from_dict(d)
    inst = PlanningInstance(sc)
    plan = inst.plan(heuristic)
    assert plan.status == "optimal"
    assert max(x.s for x in plan.states) <= 55.0
    assert check_plan(d, plan.to_dict()).ok
    # the same plan is optimal without the yellow phase (red from 2 s): yellow is red
    assert PlanningInstance(scenario_from_dict(yellow_light(2.0, 0.0))).oracle()[1] == (
        pytest.approx(plan.cost, rel=1e-12)
    )
    # and with the light green throughout the plan crosses (the light was what stopped it)
    free = PlanningInstance(scenario_from_dict(yellow_light(30.0, 0.0))).plan(heuristic)
    assert max(x.s for x in free.states) > 55.0 and free.cost < plan.cost


def test_checker_yellow_boundary_pinned() -> None:
    """A state on the stop line at t = 5 s crosses at t = 5 exactly: rejected when green ends
    at 5 s (yellow from 5), accepted when it ends a hair later."""
    sc = road(horizon_s=150.0, horizon_t=8.0)
    plan = cruise_plan(sc)  # s = 50 at t = 5
    for green, ok in ((5.0, False), (5.0 + 1e-9, True), (4.0, False)):
        d = copy.deepcopy(sc)
        d["traffic_lights"] = [{"s": 50.0, "cycle": 20.0, "green": green, "yellow": 3.0}]
        assert kinds(d, plan) == (set() if ok else {"traffic_light"}), green
    d = copy.deepcopy(sc)
    d["traffic_lights"] = [{"s": 50.0, "cycle": 20.0, "green": 4.0, "yellow": 3.0}]
    (v,) = check_plan(d, plan).violations
    assert v.t == 5.0 and v.value == pytest.approx(5.0) and v.limit == 4.0  # in yellow


# ----------------------------------------------------------------------------- checker: cost


@pytest.mark.parametrize("continuous", [False, True])
def test_checker_cost_tolerance_pinned_from_both_sides(continuous: bool) -> None:
    """Lattice mode: relative 1e-9 (a loosening to 1e-6 accepts a cost off by 2e-9);
    continuous mode: relative 1e-6."""
    sc = scenario_to_dict(builtin_scenario("receding_vehicle"))
    plan = PlanningInstance(scenario_from_dict(sc)).plan("st").to_dict()
    report = check_plan(sc, plan, continuous=continuous)
    assert report.ok, report.violations
    total = report.recomputed_cost
    rel = COST_REL_CONTINUOUS if continuous else COST_REL
    for factor, ok in ((0.5, True), (2.0, False), (-0.5, True), (-2.0, False)):
        # a bounded claim with bound 0: only the cost rule is at stake
        bad = dict(plan, status="bounded", cost=total * (1.0 + factor * rel), lower_bound=0.0)
        got = kinds(sc, bad, continuous=continuous)
        assert got == (set() if ok else {"cost"}), (factor, got)


def test_lower_bound_above_the_cost_pinned() -> None:
    """lower_bound <= cost (1 + 1e-9): accepted at 0.5e-9 above, rejected at 2e-9."""
    sc = road()
    plan = cruise_plan(sc)
    cost = plan["cost"]
    for factor, ok in ((0.0, True), (0.5, True), (2.0, False)):
        got = kinds(sc, dict(plan, lower_bound=cost * (1.0 + factor * COST_REL)))
        assert got == (set() if ok else {"cost"}), (factor, got)


def test_lower_bound_reported_as_the_cost_is_caught() -> None:
    """A bounded plan's cost is its own cost, never its certified lower bound: the planner's
    plans price exactly (checker, 1e-9), their lower bound is strictly below on some, and a
    plan whose cost is its lower bound is rejected by the checker."""
    strict = 0
    for name in ("queue_at_light", "braking_lead", "stop_and_go", "receding_vehicle"):
        sc = builtin_scenario(name)
        inst = PlanningInstance(sc)
        for eps in (1.5, 2.0):
            plan = inst.plan("weighted", epsilon=eps, anchor="dp")
            d, p = scenario_to_dict(sc), plan.to_dict()
            report = check_plan(d, p)
            assert report.ok, (name, eps, report.violations[:2])
            assert abs(plan.cost - report.recomputed_cost) <= 1e-9 * report.recomputed_cost
            assert plan.lower_bound <= plan.cost
            if plan.lower_bound < plan.cost * (1 - 1e-6):
                strict += 1
                swapped = dict(p, cost=plan.lower_bound)
                got = check_plan(d, swapped)
                assert "cost" in got.kinds() and "recomputed" in got.violations[-1].message
    assert strict >= 2


# ----------------------------------------------------------------------------- h_MB


@pytest.mark.parametrize("dt", [0.5, 1.0, 1.5])
def test_h_mb_speeds_are_speed_indices_times_dv(dt: float) -> None:
    """h_MB(j, k) is its closed form (DESIGN.md, sbomp.heuristics.model_based_bound) at the
    speed v = k dv: where the kinetic energy on hand pays all the rolling work still to do,
    the bound is the cheapest energy per metre times the distance, with no drive losses
    added; elsewhere the losses on the rest. (dt = 2 s makes ds = dv, so other steps.)"""
    from sbomp.model import min_energy_per_metre

    sc = builtin_scenario("receding_vehicle").with_planning(dt=dt)
    inst = PlanningInstance(sc)
    L, veh = inst.lattice, sc.vehicle
    assert not math.isclose(L.ds, L.dv)
    h = inst.model_based()
    s = L.s_base + L.ds * np.arange(L.n_j)
    dist = np.maximum(L.s_goal - s, 0.0)[:, None]
    v = L.dv * np.arange(L.n_k)[None, :]
    rolling_work = veh.mass * veh.gravity * veh.rolling_coeff * dist
    kinetic = 0.5 * veh.mass * v * v
    base = min_energy_per_metre(veh) * dist
    losses = (1.0 / veh.drive_efficiency - 1.0) * np.maximum(rolling_work - kinetic, 0.0)
    assert np.allclose(h, (base + losses) * (1 - 1e-12), rtol=1e-12, atol=0.0)
    paid = (kinetic >= rolling_work) & (dist > 0)
    assert paid.any() and (~paid & (dist > 0)).any()
    assert np.allclose(h[paid], (base * (1 - 1e-12) + 0 * v)[paid], rtol=1e-12, atol=0.0)


# ----------------------------------------------------------------------------- OCP reference


def test_ocp_objective_prices_regeneration_with_its_own_efficiency() -> None:
    """With drive and regen efficiencies that differ (the built-in suite has them equal), the
    OCP's objective at a braking plan is the plan's cost to 1e-9, and its step energy is the
    planner's on every lattice step."""
    from dataclasses import replace

    from ocp_reference.ocp import LongitudinalOCP, relaxed_step_energy
    from ocp_reference.reference import free_path
    from ocp_reference.structure import build_structure
    from ocp_reference.trajectory import trajectory_from_plan

    base = builtin_scenario("stop_and_go")
    sc = replace(base, vehicle=replace(base.vehicle, drive_efficiency=0.9, regen_efficiency=0.5))
    inst = PlanningInstance(sc)
    plan = inst.plan("dp")
    assert any(a.a < 0 for a in plan.actions)  # it brakes: regeneration is priced
    seed = trajectory_from_plan(plan)
    goal = seed.s[-1] >= inst.lattice.s_goal - 1e-9
    tail = None if goal else free_path(inst, seed.s[-1], seed.v[-1], seed.t[-1], 0)
    st, shortfall = build_structure(sc, seed, refine=1, tail=tail)
    assert shortfall == 0.0
    assert LongitudinalOCP(sc, st).objective_at(st.seed, tail) == pytest.approx(plan.cost, rel=1e-9)
    L = inst.lattice
    k, col = np.nonzero(np.isfinite(L.cost_table))
    relaxed = relaxed_step_energy(k * L.dv, (L.m_lo + col) * L.da, L.dt, sc.vehicle, 2)
    np.testing.assert_allclose(relaxed, L.cost_table[k, col], rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- h_ML's band


def learned_values(anchor: str, epsilon: float) -> Any:
    """h_ML (the shipped checkpoint) as a callable over states: its clamped field's value on
    every state (:func:`sbomp.learning.heuristic.dense_field`)."""
    from sbomp.graph import reachable_states
    from sbomp.learning.heuristic import dense_field, load_checkpoint, make_field

    def h(scenario: Scenario, x: Any) -> np.ndarray:
        inst = x.instance
        field = make_field(inst, load_checkpoint(), anchor, epsilon)
        table = dense_field(field.field, reachable_states(inst.lattice))
        return np.asarray(table[x.i, x.lane, x.c, x.j, x.k])

    return h


@pytest.mark.parametrize("anchor", ["dp", "st"])
def test_h_ml_stays_in_its_band_on_every_reachable_state(anchor: str) -> None:
    """h_A <= h_ML <= eps h_A and h_ML <= eps h_* on every reachable state, on scenarios
    where h_* leaves the band (so that an unclamped model would show)."""
    from verification.heuristic_check import check_heuristic

    names = ("queue_at_light", "stop_and_go", "braking_lead", "red_light_arrival")
    scs = [builtin_scenario(n) for n in names]
    for eps in (1.1, 1.5):
        report = check_heuristic(
            learned_values(anchor, eps),
            scs,
            epsilon=eps,
            anchor=anchor,
            properties=["band", "admissibility"],
        )
        assert report.ok, str(report)
        assert report.outcome("band").largest > -1.0  # the values were compared

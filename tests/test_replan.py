"""Replanning at any period (issue 32 item 3): the 10 Hz closed loop, the reused tables, the
windowed h_ST and the checks of ``--replan-every``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sbomp.replan as replan
from sbomp.cli import main
from sbomp.heuristics import free_cost_to_go, spatiotemporal_cost_to_go
from sbomp.lattice import build_lattice
from sbomp.planner import PlanningInstance
from sbomp.replan import CycleTables, schedule, windowed_st
from sbomp.scenario import EgoState, Scenario, scenario_from_dict
from sbomp.simulate import SimulationOptions, SimulationResult, simulate, situation
from sbomp.suite import builtin_dict, builtin_scenario
from verification.checker import check_plan, check_timed_plan

TEN_HZ = SimulationOptions(replan_every=0.1, duration=30.0, hindsight=False)


def _run(name: str, opt: SimulationOptions = TEN_HZ) -> SimulationResult:
    return simulate(builtin_scenario(name), opt, check=check_plan, check_timed=check_timed_plan)


@pytest.mark.parametrize(
    ("name", "window"),
    [("overtake_2_lanes", 10.0), ("speed_limit_drop", None), ("merging_truck", 10.0)],
)
def test_ten_hz_closed_loop_is_safe_and_reaches_the_goal(name: str, window: float | None) -> None:
    opt = SimulationOptions(replan_every=0.1, duration=30.0, hindsight=False, st_window=window)
    r = _run(name, opt)
    assert r.timed and r.violations == [], (name, r.violations[:3])
    assert r.status == "goal", (name, r.status, r.notes)
    assert r.min_margin is None or r.min_margin >= -1e-6
    assert not any(c.fallback for c in r.cycles), r.notes
    # replans every 0.1 s from off-lattice states; never mid-change
    assert len(r.cycles) > 5 * r.travel_time
    assert all(c.duration <= 0.1 + 1e-9 or c.steps_executed >= 1 for c in r.cycles)
    starts = {round(c.t, 9) for c in r.cycles}
    for s in r.executed.states:
        if round(s.t, 9) in starts:
            assert s.to_lane == s.lane
    ms = r.cycle_ms()
    assert ms["cycles"] == len(r.cycles) and ms["p50"] <= ms["p95"] <= ms["max"]
    assert sum(c.executed_energy for c in r.cycles) == pytest.approx(r.energy, rel=1e-12)


def test_overtake_commits_its_lane_change() -> None:
    r = _run("overtake_2_lanes", replace_window(TEN_HZ, 10.0))
    changes = [i for i, a in enumerate(r.executed.actions) if a.lane_change]
    assert changes, "the overtake changes lanes"
    pl = r.truth.planning
    for i in changes:  # a change runs whole lattice steps to its end
        st0 = r.executed.states[i]
        end = r.executed.states[i + pl.lane_change_steps]
        assert end.t == pytest.approx(st0.t + pl.lane_change_steps * pl.dt)
        assert end.lane == end.to_lane != st0.lane


def replace_window(opt: SimulationOptions, window: float | None) -> SimulationOptions:
    from dataclasses import replace

    return replace(opt, st_window=window)


def test_reuse_changes_nothing_but_the_time() -> None:
    opt = SimulationOptions(replan_every=0.1, duration=3.0, hindsight=False)
    a = simulate(builtin_scenario("braking_lead"), opt)
    b = simulate(builtin_scenario("braking_lead"), replace_reuse(opt))
    assert a.executed.states == b.executed.states and a.energy == b.energy
    assert a.reuse["vfree_reused"] >= len(a.cycles) - 1
    assert b.reuse["vfree_reused"] == 0 and b.reuse["cycles"] == len(b.cycles)


def replace_reuse(opt: SimulationOptions) -> SimulationOptions:
    from dataclasses import replace

    return replace(opt, reuse=False)


def test_strict_replan_when_a_segment_is_not_admitted(monkeypatch: pytest.MonkeyPatch) -> None:
    """A plan whose first segment is not admitted is replaced by one on the strict check grid
    (substeps x5 at 10 Hz with dt 1 s, substeps 4), whose segment then is."""
    real = replan.admitted
    calls = {"n": 0}

    def reject_first(*args: object, **kw: object) -> bool:
        calls["n"] += 1
        return False if calls["n"] % 2 else real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(replan, "admitted", reject_first)
    opt = SimulationOptions(replan_every=0.1, duration=2.0, hindsight=False, st_window=10.0)
    r = _run("receding_vehicle", opt)
    assert r.cycles and all(c.strict for c in r.cycles)
    assert r.violations == [] and r.status == "duration"


def test_admission_rejects_an_unsafe_segment() -> None:
    sc = builtin_scenario("no_collision_free_plan")  # a stopped car 25 m ahead, v 16 m/s
    start = replan.PlanState(0.0, 0.0, 16.0, 0, 0)
    moves = [replan.Move(replan.PlanAction(0.0, 0), 1.0, replan.PlanState(1.0, 16.0, 16.0, 0, 0))]
    assert not replan.admitted(sc, start, moves, 0.0, 0.25)
    slow = [replan.Move(replan.PlanAction(0.0, 0), 0.1, replan.PlanState(0.1, 1.6, 16.0, 0, 0))]
    assert replan.admitted(sc, start, slow, 0.0, 0.25)


# ----------------------------------------------------------------------------- reused tables


def _shifted(name: str, s: float, v: float, t: float) -> Scenario:
    sc = builtin_scenario(name)
    return situation(sc, replan.PlanState(t, s, v, sc.ego.lane, sc.ego.lane), None, 0.0)


def _assert_same_lattice(a: object, b: object) -> None:
    for f in a._fields:  # type: ignore[attr-defined]
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f
            assert np.array_equal(x, y), f
        else:
            assert x == y, f


@settings(max_examples=10)
@given(
    name=st.sampled_from(["free_road", "dense_3_lane", "red_light_arrival", "lane_change_ban"]),
    s=st.floats(0.0, 120.0),
    v=st.floats(0.0, 20.0),
    t=st.floats(0.0, 15.0),
)
def test_reused_tables_equal_fresh_ones(name: str, s: float, v: float, t: float) -> None:
    tables = CycleTables()
    tables.instance(_shifted(name, 0.0, 12.0, 0.0))  # primes the shared arrays and F
    sc = _shifted(name, s, v, t)
    inst = tables.instance(sc)
    fresh = build_lattice(sc)
    _assert_same_lattice(inst.lattice, fresh)
    vfree = inst.free_cost_to_go()
    assert np.array_equal(vfree, free_cost_to_go(fresh))
    assert tables.counts.vfree_reused >= 1  # no speed limit: V_free is a shift of F


def test_vfree_reuse_with_a_uniform_limit_and_rebuild_with_a_varying_one() -> None:
    d = builtin_dict("free_road")
    d["road"] = {
        "lanes": 1,
        "speed_limits": [{"lanes": [0], "from": -1e4, "to": 1e4, "v_max": 11.0}],
    }
    uniform = scenario_from_dict(d)
    tables = CycleTables()
    for s, v in ((0.0, 10.0), (33.3, 10.7), (71.9, 3.2)):
        sc = dataclasses.replace(uniform, ego=EgoState(0, s, v, 0.0))
        inst = tables.instance(sc)
        assert np.array_equal(inst.free_cost_to_go(), free_cost_to_go(build_lattice(sc)))
    assert tables.counts.vfree_reused == 2
    varying = _shifted("speed_limit_drop", 10.0, 14.0, 1.0)
    inst = tables.instance(varying)
    assert np.array_equal(inst.free_cost_to_go(), free_cost_to_go(build_lattice(varying)))
    assert tables.counts.vfree_built == 2  # F of the uniform cap, then the varying one


# ----------------------------------------------------------------------------- h_ST window


@pytest.mark.parametrize("name", ["receding_vehicle", "dense_3_lane", "red_light_arrival"])
def test_windowed_st_is_between_vfree_and_st_and_plans_optimally(name: str) -> None:
    sc = _shifted(name, 3.0, 11.3, 0.4)
    full = PlanningInstance(sc)
    want = full.plan("st")
    L = full.lattice
    vfree = full.free_cost_to_go()
    h_st, _ = spatiotemporal_cost_to_go(L, vfree)
    for layers in (1, 4, 9):
        h_w, h0 = windowed_st(L, vfree, layers)
        cone = np.isfinite(h_st)
        assert np.all(h_w[cone] <= h_st[cone] * (1 + 1e-12) + 1e-9)
        lower = np.broadcast_to(vfree[None, : L.j_goal], h_w.shape)
        assert np.all(h_w[cone] >= lower[cone] * (1 - 1e-12) - 1e-9)
        inst = PlanningInstance(sc)
        inst.seed_table("st", (h_w, h0))
        got = inst.plan("st")
        assert got.status == want.status == "optimal"
        assert got.cost == pytest.approx(want.cost, rel=1e-12)


# ----------------------------------------------------------------------------- periods


@pytest.mark.parametrize(
    ("period", "strict", "whole"),
    [(0.1, 20, 0), (0.25, 4, 0), (0.5, 4, 0), (1.0, 4, 1), (3.0, 4, 3), (0.13, 100, 0)],
)
def test_schedule(period: float, strict: int, whole: int) -> None:
    sched = schedule(period, 1.0, 4)
    assert sched.strict_substeps == strict and sched.whole_steps == whole


@pytest.mark.parametrize("period", [0.0, -0.1, math.nan, math.inf, 0.123, 1e-4])
def test_bad_periods_name_replan_every(period: float) -> None:
    with pytest.raises(ValueError, match="--replan-every"):
        SimulationOptions(replan_every=period).validate()
        schedule(period, 1.0, 4)
    with pytest.raises(ValueError, match="--replan-every"):
        simulate(builtin_scenario("free_road"), SimulationOptions(replan_every=period))


def test_cli_bad_period_is_error_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for bad in ("0.123", "0", "-1", "nan"):
        assert (
            main(["simulate", "builtin:free_road", "--replan-every", bad, "--out", str(tmp_path)])
            == 2
        )
        assert "--replan-every" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing half-written


def test_cli_ten_hz_writes_a_checkable_trajectory_and_cycle_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["simulate", "builtin:receding_vehicle", "--replan-every", "0.1", "--duration", "2"]
    assert main([*args, "--st-window", "10", "--no-plots", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "planning ms: p50" in out and "p95" in out and "max" in out
    d = tmp_path / "receding_vehicle"
    log = json.loads((d / "simulation.json").read_text())
    assert log["safe"] and log["cycle_ms"]["cycles"] == len(log["cycles"]) == 20
    assert log["cycle_ms"]["p50"] <= log["cycle_ms"]["p95"] <= log["cycle_ms"]["max"]
    assert (d / "executed_trajectory.json").exists() and not (d / "executed_plan.json").exists()
    assert main(["check", str(d / "truth.json"), str(d / "executed_trajectory.json")]) == 0


def test_st_window_auto_and_bad_values() -> None:
    pl = builtin_scenario("free_road").planning
    assert SimulationOptions(replan_every=0.1).window(pl) == pytest.approx(pl.horizon_t / 2)
    assert SimulationOptions(replan_every=1.0).window(pl) is None
    assert SimulationOptions(replan_every=0.1, heuristic="dp").window(pl) is None
    assert SimulationOptions(replan_every=0.1, st_window=None).window(pl) is None
    assert SimulationOptions(replan_every=0.1, st_window=4.0).window(pl) == 4.0
    for bad in (0.0, -1.0, math.nan, "wide"):
        with pytest.raises(ValueError, match="--st-window"):
            SimulationOptions(st_window=bad).validate()
    with pytest.raises(ValueError, match="--st-window"):
        SimulationOptions(st_window=5.0, heuristic="dp").validate()


def test_without_a_plan_the_previous_plan_is_followed_off_the_lattice(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Cycles whose replan finds nothing execute the previous plan's rest (cut at the period,
    admitted), then brake; the executed trajectory stays valid."""
    import sbomp.simulate as simulate_module
    from sbomp.plan import Plan

    real = simulate_module._plan
    calls = {"n": 0}

    def fail_after_three(*args: object, **kw: object) -> object:
        calls["n"] += 1
        plan, build = real(*args, **kw)  # type: ignore[arg-type]
        if calls["n"] <= 3:
            return plan, build
        return Plan("infeasible", math.inf, math.inf, "st", 1.0, (), (), plan.stats), build

    monkeypatch.setattr(simulate_module, "_plan", fail_after_three)
    opt = SimulationOptions(replan_every=0.1, duration=3.0, hindsight=False, st_window=10.0)
    r = _run("receding_vehicle", opt)
    kinds = [c.fallback for c in r.cycles]
    assert kinds[:3] == ["", "", ""] and set(kinds[3:]) == {"previous plan"}
    assert r.violations == [] and r.status == "duration"
    assert r.travel_time == pytest.approx(3.0)


def test_noisy_predictions_at_ten_hz_run() -> None:
    opt = SimulationOptions(
        replan_every=0.1, duration=2.0, hindsight=False, prediction_noise=0.5, seed=1
    )
    a = _run("dense_3_lane", opt)
    b = _run("dense_3_lane", opt)
    assert a.energy == b.energy and len(a.cycles) == len(b.cycles) == 20


@pytest.mark.parametrize("period", [0.25, 1.5])
def test_other_periods(period: float) -> None:
    opt = SimulationOptions(replan_every=period, duration=6.0, hindsight=False)
    r = _run("overtake_2_lanes", opt)
    assert r.timed and r.violations == [] and r.status == "duration"
    assert all(c.t == pytest.approx(round(c.t / 0.25) * 0.25) for c in r.cycles)
    assert r.travel_time == pytest.approx(6.0)

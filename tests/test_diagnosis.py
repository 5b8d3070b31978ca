"""Why infeasible (GitHub issue 29): each kind of infeasible problem gives its reason code with
the right culprit and numbers, and the relaxation found does make the problem feasible (checked
by the independent checker)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import event, given

from sbomp.cli import main
from sbomp.diagnosis import REASON_CODES, apply_relaxation, diagnose, explain, find_relaxation
from sbomp.plan import load_plan, plan_from_dict
from sbomp.planner import PlanningInstance
from sbomp.scenario import (
    Scenario,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from verification.checker import check_plan
from verification.strategies import scenarios

REGRESSIONS = Path(__file__).resolve().parent / "regressions"


def _scenario(**kw: Any) -> Scenario:
    d: dict[str, Any] = {
        "schema": "sbomp.scenario/1",
        "name": kw.pop("name", "diag"),
        "road": {"lanes": kw.pop("lanes", 1), **kw.pop("road", {})},
        "ego": {"lane": 0, "s": 0.0, "v": kw.pop("v", 20.0), "t": 0.0},
        "others": kw.pop("others", []),
        "traffic_lights": kw.pop("lights", []),
        "planning": {"horizon_s": 150.0, "horizon_t": 12.0, **kw.pop("planning", {})},
    }
    assert not kw
    return scenario_from_dict(d)


def _infeasible(sc: Scenario) -> dict[str, Any]:
    plan = PlanningInstance(sc).plan("st")
    assert plan.status == "infeasible"
    assert plan.reason is not None
    # the reason survives the plan's JSON
    again = plan_from_dict(json.loads(json.dumps(plan.to_dict())))
    assert again.reason == plan.reason
    return plan.reason


def _feasible_after(sc: Scenario, reason: dict[str, Any]) -> dict[str, Any]:
    """The relaxation found; re-planned by hand, it is feasible and passes the checker."""
    rel = find_relaxation(sc, reason, budget_s=60.0)
    found = rel["found"]
    assert found is not None, rel
    relaxed = apply_relaxation(sc, found)
    plan = PlanningInstance(relaxed).plan("st")
    assert plan.status == "optimal"
    assert plan.cost == pytest.approx(found["cost"], rel=1e-12)
    assert check_plan(scenario_to_dict(relaxed), plan.to_dict()).ok
    # the original problem has no plan: the checker rejects the relaxed one there
    assert not check_plan(scenario_to_dict(sc), plan.to_dict()).ok
    return found


def test_unsafe_start_names_the_vehicle_the_gap_and_its_terms() -> None:
    # leader's rear 7.5 m ahead at 10 m/s: the rule asks 2 m + 1 s x 10 m/s = 12 m
    sc = _scenario(v=10.0, others=[{"id": "lead", "lane": 0, "s": 12.0, "v": 10.0}])
    reason = _infeasible(sc)
    assert reason["code"] == "unsafe_start"
    (c,) = reason["details"]["conflicts"]
    assert c["vehicle"] == "lead" and c["side"] == "ahead" and c["lane"] == 0
    assert c["gap"] == pytest.approx(7.5)
    assert c["required_gap"] == pytest.approx(12.0)
    assert (c["gap_min"], c["time_headway"], c["v_ego"]) == (2.0, 1.0, 10.0)
    assert "lead" in reason["message"] and "12.00 m" in reason["message"]
    # only the headway term is broken (7.5 m >= gap_min): that is the relaxation
    found = _feasible_after(sc, reason)
    assert found["kind"] == "no_time_headway"


def test_unsafe_start_behind_asks_gap_min_only() -> None:
    sc = _scenario(v=10.0, others=[{"id": "tail", "lane": 0, "s": -5.0, "v": 10.0}])
    reason = _infeasible(sc)
    assert reason["code"] == "unsafe_start"
    (c,) = reason["details"]["conflicts"]
    # the ego's rear at -4.5 m, the follower's front at -5 m
    assert c["side"] == "behind" and c["gap"] == pytest.approx(0.5)
    assert c["required_gap"] == 2.0 and c["time_headway"] == 0.0
    found = _feasible_after(sc, reason)  # gap_min is broken: the headway term does not help
    assert (found["kind"], found["target"]) == ("drop_vehicle", "tail")


def test_dropping_the_conflicting_vehicle_also_works() -> None:
    sc = _scenario(v=10.0, others=[{"id": "lead", "lane": 0, "s": 12.0, "v": 10.0}])
    reason = _infeasible(sc)
    kinds = [(c["kind"], c["target"]) for c in _candidates(sc, reason)]
    assert kinds[:2] == [("no_time_headway", None), ("drop_vehicle", "lead")]
    relaxed = apply_relaxation(sc, {"kind": "drop_vehicle", "target": "lead"})
    plan = PlanningInstance(relaxed).plan("st")
    assert plan.status == "optimal" and check_plan(scenario_to_dict(relaxed), plan.to_dict()).ok


def _candidates(sc: Scenario, reason: dict[str, Any]) -> list[dict[str, Any]]:
    from sbomp.diagnosis import relaxation_candidates

    return relaxation_candidates(sc, reason)


def test_exhausted_search_behind_a_stopped_vehicle_names_it() -> None:
    # 20 m/s needs 66.7 m to stop at -3 m/s^2; the stopped car's rear is 35.5 m ahead
    # (a safe start: 35.5 >= 2 + 1 x 20), and there is no other lane
    sc = _scenario(others=[{"id": "stopped", "lane": 0, "s": 40.0, "v": 0.0}])
    reason = _infeasible(sc)
    assert reason["code"] == "search_exhausted"
    d = reason["details"]
    top = d["blocked_by"][0]
    assert (top["kind"], top["id"], top["lane"]) == ("vehicle", "stopped", 0)
    assert top["share"] == 1.0 and d["unexplained"] == 0
    # the earliest time with no reachable state: the car cannot stop within 35.5 m - gap
    assert 1.0 <= d["t_blocked"] <= 4.0
    assert d["t_blocked"] == pytest.approx(d["t_last"] + 1.0)
    assert len(d["reachable_per_step"]) == round(d["t_last"]) + 1
    found = _feasible_after(sc, reason)
    assert (found["kind"], found["target"]) == ("drop_vehicle", "stopped")


def test_exhausted_search_at_a_red_light_names_the_light() -> None:
    sc = _scenario(lights=[{"id": "red", "s": 30.0, "closed": [[0.0, 100.0]]}])
    reason = _infeasible(sc)
    assert reason["code"] == "search_exhausted"
    top = reason["details"]["blocked_by"][0]
    assert (top["kind"], top["id"]) == ("light", "red")
    assert "light red" in reason["message"]
    found = _feasible_after(sc, reason)
    assert (found["kind"], found["target"]) == ("drop_light", "red")


def test_limit_that_cannot_be_met_in_time() -> None:
    # 20 m/s to 10 m/s at -3 m/s^2 takes 50 m; the limit starts 20 m ahead
    road = {"speed_limits": [{"lanes": [0], "from": 20.0, "to": 1000.0, "v_max": 10.0}]}
    sc = _scenario(road=road)
    reason = _infeasible(sc)
    assert reason["code"] == "limit_unreachable"
    lim = reason["details"]["limit"]
    assert lim["v_max"] == 10.0 and lim["from"] == 20.0 and lim["lane"] == 0
    assert lim["braking_distance"] == pytest.approx(50.0)
    assert lim["distance"] == pytest.approx(20.0)
    found = _feasible_after(sc, reason)
    assert (found["kind"], found["target"]) == ("drop_speed_limit", "0")


def test_reachable_limit_with_a_blocking_vehicle_is_not_a_limit_reason() -> None:
    road = {"speed_limits": [{"lanes": [0], "from": 200.0, "to": 1000.0, "v_max": 10.0}]}
    sc = _scenario(road=road, others=[{"id": "stopped", "lane": 0, "s": 40.0, "v": 0.0}])
    assert _infeasible(sc)["code"] == "search_exhausted"


def test_no_single_relaxation() -> None:
    # two rows of two stopped cars on a 2-lane road: dropping any one car leaves both lanes
    # blocked, and no other rule is involved
    others = [
        {"id": "a", "lane": 0, "s": 40.0, "v": 0.0},
        {"id": "b", "lane": 1, "s": 40.0, "v": 0.0},
        {"id": "c", "lane": 0, "s": 50.0, "v": 0.0},
        {"id": "d", "lane": 1, "s": 50.0, "v": 0.0},
    ]
    sc = _scenario(lanes=2, others=others, planning={"time_headway": 0.0})
    reason = _infeasible(sc)
    assert reason["code"] == "search_exhausted"
    ids = {b["id"] for b in reason["details"]["blocked_by"] if b["kind"] == "vehicle"}
    assert {"a", "b"} <= ids
    out = explain(sc, reason, budget_s=60.0)
    rel = out["details"]["relaxation"]
    assert rel["found"] is None and rel["untried"] == 0
    kinds = {t["kind"] for t in rel["tried"]}
    assert {"drop_vehicle", "halve_dt"} <= kinds
    assert "no single relaxation" in out["message"]


def test_halve_dt_keeps_the_lane_change_duration() -> None:
    sc = _scenario(planning={"dt": 1.0, "lane_change_steps": 2})
    h = apply_relaxation(sc, {"kind": "halve_dt"})
    assert h.planning.dt == 0.5 and h.planning.lane_change_steps == 4


def test_diagnose_on_a_feasible_problem_says_so() -> None:
    sc = _scenario(v=10.0)
    assert diagnose(PlanningInstance(sc))["code"] == "feasible"


def test_cli_plan_prints_and_writes_the_reason(tmp_path: Any, capsys: Any) -> None:
    sc = _scenario(others=[{"id": "stopped", "lane": 0, "s": 40.0, "v": 0.0}])
    save_scenario(sc, tmp_path / "s.json")
    rc = main(["plan", str(tmp_path / "s.json"), "--json", str(tmp_path / "p.json")])
    out = capsys.readouterr().out
    assert rc == 1
    assert "reason: search_exhausted" in out and "vehicle stopped" in out
    assert "feasible without vehicle stopped" in out
    plan = load_plan(tmp_path / "p.json")
    assert plan.reason is not None and plan.reason["code"] == "search_exhausted"
    assert plan.reason["details"]["relaxation"]["found"]["target"] == "stopped"


@given(sc=scenarios())
def test_the_sweep_agrees_with_the_search_and_explains_every_blocked_successor(
    sc: Scenario,
) -> None:
    """Property: the diagnosis decides feasibility as the exact search does, and every blocked
    successor of an exhausted search is attributed to a rule it breaks."""
    inst = PlanningInstance(sc)
    plan = inst.plan("dp")
    if plan.status == "budget":
        return
    if plan.status != "infeasible":
        assert plan.reason is None
        assert diagnose(inst)["code"] == "feasible"
        return
    reason = plan.reason
    assert reason is not None and reason["code"] in REASON_CODES
    event(reason["code"])
    d = reason["details"]
    if reason["code"] == "unsafe_start":
        assert d["conflicts"] and not inst.start_is_safe()
        return
    assert inst.start_is_safe()
    assert d["unexplained"] == 0
    assert d["t_blocked"] == pytest.approx(d["t_last"] + sc.planning.dt)
    assert (d["successors"] == 0) == (not d["blocked_by"])
    assert all(0 < b["share"] <= 1 for b in d["blocked_by"])
    if reason["code"] == "limit_unreachable":  # too fast, or a limit below the speed step
        dv = sc.planning.da * sc.planning.dt
        assert sc.road.speed_limits
        assert d["limit"]["v_max"] < sc.ego.v or d["limit"]["v_max"] < dv


def test_regression_limit_below_the_speed_step() -> None:
    sc = load_scenario(REGRESSIONS / "diag_limit_below_speed_step.json")
    reason = _infeasible(sc)
    assert reason["code"] == "limit_unreachable"
    assert "below the lattice's speed step" in reason["message"]
    found = find_relaxation(sc, reason, budget_s=60.0)["found"]
    assert found is not None and found["kind"] in ("drop_speed_limit", "halve_dt")


def test_regression_goal_out_of_reach_is_explained() -> None:
    sc = load_scenario(REGRESSIONS / "diag_goal_out_of_reach.json")
    reason = _infeasible(sc)
    d = reason["details"]
    assert reason["code"] == "search_exhausted" and d["unexplained"] == 0
    assert [b["kind"] for b in d["blocked_by"]] == ["goal_out_of_reach"]

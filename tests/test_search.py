"""Search features: budgets, certified lower bounds, reopening, weighted A*, plan files, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from sbomp.cli import main
from sbomp.plan import load_plan, plan_from_dict, save_plan
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.scenario import scenario_to_dict
from sbomp.suite import builtin_scenario
from verification.checker import check_plan


@pytest.fixture(scope="module")
def queue() -> PlanningInstance:
    return PlanningInstance(builtin_scenario("queue_at_light"))


def test_expansion_budget_gives_status_budget_and_a_valid_bound(queue: PlanningInstance) -> None:
    c_star = queue.oracle()[1]
    for budget in (5, 2000, 20000):
        plan = queue.plan("dp", options=SearchOptions(max_expansions=budget))
        assert plan.status == "budget"
        assert plan.stats["expanded"] <= budget
        assert plan.lower_bound <= c_star * (1 + 1e-12)
        if plan.states:  # the best plan so far is a real plan, no better than the optimum
            assert plan.cost >= c_star * (1 - 1e-12)
            assert check_plan(scenario_to_dict(queue.scenario), plan.to_dict()).ok


def test_time_budget(queue: PlanningInstance) -> None:
    plan = queue.plan("zero", options=SearchOptions(max_seconds=0.0))
    assert plan.status == "budget"


@pytest.mark.parametrize("reopen", [True, False])
@pytest.mark.parametrize("name", ["receding_vehicle", "merging_truck", "dense_3_lane"])
def test_weighted_astar_within_weight_and_bound_certified(name: str, reopen: bool) -> None:
    inst = PlanningInstance(builtin_scenario(name))
    c_star = inst.oracle()[1]
    for w in (1.05, 1.5, 3.0):
        plan = inst.plan("weighted", epsilon=w, anchor="dp", options=SearchOptions(reopen=reopen))
        assert plan.status == "bounded"
        assert plan.cost <= w * c_star * (1 + 1e-12)
        assert plan.lower_bound <= c_star * (1 + 1e-12)
        assert plan.cost / plan.lower_bound >= plan.cost / c_star * (1 - 1e-12)


def test_no_reopen_admissible_consistent_still_optimal() -> None:
    inst = PlanningInstance(builtin_scenario("merging_truck"))
    c_star = inst.oracle()[1]
    for h in ("dp", "st"):  # consistent: never needs a reopening
        plan = inst.plan(h, options=SearchOptions(reopen=False))
        assert plan.cost == pytest.approx(c_star, rel=1e-12)
        assert plan.stats["reopened"] == 0


def test_infeasible_is_quick_with_h_st() -> None:
    inst = PlanningInstance(builtin_scenario("no_collision_free_plan"))
    plan = inst.plan("st")
    assert plan.status == "infeasible" and not plan.states
    assert plan.stats["expanded"] <= 1
    assert math.isinf(inst.oracle()[1])


def test_unsafe_start_is_infeasible() -> None:
    from sbomp.scenario import scenario_from_dict
    from sbomp.suite import builtin_dict

    d = builtin_dict("receding_vehicle")
    d["others"][0]["s"] = 12.0  # 7.5 m gap < 2 m + 1 s * 12 m/s
    inst = PlanningInstance(scenario_from_dict(d))
    assert not inst.start_is_safe()
    assert inst.plan("dp").status == "infeasible"


def test_plan_json_round_trip(tmp_path: Path) -> None:
    inst = PlanningInstance(builtin_scenario("overtake_2_lanes"))
    plan = inst.plan("st")
    assert any(a.lane_change for a in plan.actions)
    assert plan_from_dict(json.loads(json.dumps(plan.to_dict()))) == plan
    save_plan(plan, tmp_path / "p.json")
    assert load_plan(tmp_path / "p.json") == plan
    infeasible = PlanningInstance(builtin_scenario("no_collision_free_plan")).plan("dp")
    assert plan_from_dict(json.loads(json.dumps(infeasible.to_dict()))).status == "infeasible"


def test_cli_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen = tmp_path / "q.json"
    assert main(["scenarios", "export", "merging_truck", "--out", str(scen)]) == 0
    plan_path, png = tmp_path / "plan.json", tmp_path / "plan.png"
    rc = main(
        ["plan", str(scen), "--heuristic", "st", "--json", str(plan_path), "--plot", str(png)]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "optimal" in out and "kJ" in out and "expanded" in out
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["check", str(scen), str(plan_path)]) == 0
    # a corrupted plan is caught by the independent checker
    bad = json.loads(plan_path.read_text())
    bad["states"][3]["v"] += 0.5
    bad_path = tmp_path / "bad.json"
    bad_path.write_text(json.dumps(bad))
    assert main(["check", str(scen), str(bad_path)]) == 1
    assert main(["scenarios", "show", "nope"]) == 2

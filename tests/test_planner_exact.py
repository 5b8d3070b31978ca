"""Exact optimality: A* with h_0, h_DP, h_MB and h_ST returns the oracle's cost; the admissible
heuristics are <= h_* on every state; h_DP and h_ST are consistent on every edge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sbomp.graph import admissibility_violation, consistency_violation, reachable_states
from sbomp.planner import PlanningInstance
from sbomp.scenario import Scenario, scenario_to_dict
from sbomp.suite import builtin_scenarios, random_scenario
from verification.checker import check_plan

ADMISSIBLE = ("zero", "dp", "mb", "st")
N_RANDOM = 200


def assert_exact(sc: Scenario, check_consistency: bool = True) -> dict[str, int]:
    inst = PlanningInstance(sc)
    L = inst.lattice
    assert np.all(L.cost_table[np.isfinite(L.cost_table)] >= 0.0), "negative step cost"
    assert np.all(L.first_cost >= 0.0), "negative first-step cost"
    h_star, c_star = inst.oracle()
    _, st_start = inst.spatiotemporal()
    reach = reachable_states(L)
    expansions = {}
    scenario_dict = scenario_to_dict(sc)
    for name in ADMISSIBLE:
        plan = inst.plan(name)
        expansions[name] = int(plan.stats["expanded"])
        if math.isinf(c_star):
            assert plan.status == "infeasible", (sc.name, name)
            continue
        assert plan.status == "optimal", (sc.name, name, plan.status)
        assert plan.cost == pytest.approx(c_star, rel=1e-9, abs=1e-6), (sc.name, name)
        assert plan.lower_bound <= c_star * (1 + 1e-9) + 1e-6
        report = check_plan(scenario_dict, plan.to_dict())
        assert report.ok, (sc.name, name, report.violations[:3])
        viol, where = admissibility_violation(inst.table(name), h_star, reach)
        assert viol <= 1e-9, f"{sc.name}: {name} exceeds h_* by {viol:.3g} (rel) at {where}"
    if not math.isinf(c_star):
        assert st_start <= c_star * (1 + 1e-9)
        oracle_plan = inst.plan("oracle")
        assert oracle_plan.cost == pytest.approx(c_star, rel=1e-9)
        # the oracle expands (close to) only the optimal path
        assert oracle_plan.stats["expanded"] <= 2 * len(oracle_plan.states) + 2
    if check_consistency:
        vfree = inst.free_cost_to_go()
        for name in ("dp", "st"):
            viol, n_edges, where = consistency_violation(L, vfree, inst.table(name), h_star)
            assert viol <= 1e-6, f"{sc.name}: {name} inconsistent by {viol} J at {where}"
    return expansions


@pytest.mark.parametrize("sc", builtin_scenarios(), ids=lambda s: s.name)
def test_builtin_exact(sc: Scenario) -> None:
    assert_exact(sc)


def test_generated_small_scenarios_exact() -> None:
    n_feasible = 0
    for seed in range(N_RANDOM):
        sc = random_scenario(seed)
        exp = assert_exact(sc)
        n_feasible += exp["zero"] > 1
    assert n_feasible > N_RANDOM // 2

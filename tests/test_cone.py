"""h_ST over the reachable cone (issue 32 item 2, CONVENTIONS 58): equal to the box
implementation cell for cell, and what lies outside the cone never changes a search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from sbomp.heuristics import spatiotemporal_cone, spatiotemporal_cost_to_go_box
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.scenario import Scenario
from sbomp.suite import builtin_scenarios, random_scenario
from verification.strategies import scenarios


def _garbled(h: np.ndarray, cone: np.ndarray, seed: int) -> np.ndarray:
    """``h`` with every cell outside the cone replaced by garbage (0, -1e9, NaN, 1e300)."""
    rng = np.random.default_rng(seed)
    junk = rng.choice(np.array([0.0, -1e9, np.nan, 1e300]), size=h.shape)
    return np.ascontiguousarray(np.where(cone, h, junk))


def _check(sc: Scenario, seed: int = 0) -> None:
    inst = PlanningInstance(sc)
    L = inst.lattice
    vfree = inst.free_cost_to_go()
    h, h0, cone = spatiotemporal_cone(L, vfree)
    ref, ref0 = spatiotemporal_cost_to_go_box(L, vfree)
    assert np.array_equal(h, ref) and (h0 == ref0 or (np.isinf(h0) and np.isinf(ref0)))
    # the cone holds every finite value (dead states inside it are inf too)
    assert not np.isfinite(h[~cone]).any()
    options = SearchOptions(max_expansions=200_000)
    for table in (h, _garbled(h, cone, seed)):
        view = np.broadcast_to(table[:, None, None], inst.shape)
        res = inst.search(view, view, 1.0, options)[:-1]  # all but the wall time
        if table is h:
            first = res
            continue
        for a, b in zip(first, res, strict=True):
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b)
            else:
                assert a == b or (a != a and b != b)


@pytest.mark.parametrize("sc", builtin_scenarios(), ids=lambda sc: sc.name)
def test_cone_builtin(sc: Scenario) -> None:
    _check(sc)


def test_cone_random() -> None:
    for seed in range(60):
        _check(random_scenario(seed), seed)


@given(sc=scenarios())
@settings(max_examples=40)
def test_property_cone(sc: Scenario) -> None:
    _check(sc)


def test_long_row_plan_passes_the_checker() -> None:
    """A plan on the 1 000 m / 100 s row (3 lanes, 20 vehicles, 3 lights; hash index, cone
    h_ST) is optimal and passes the independent checker at its cost."""
    from sbomp.scenario import scenario_to_dict
    from sbomp.traffic import ROWS, traffic_scenario
    from verification.checker import check_plan

    sc = traffic_scenario(ROWS["long-1000"], 2)
    inst = PlanningInstance(sc)
    assert inst.index_kind == "hash"
    plan = inst.plan("st", options=SearchOptions(max_seconds=float("inf")))  # any machine
    assert plan.status == "optimal" and len(plan.states) > 30
    report = check_plan(scenario_to_dict(sc), plan.to_dict())
    assert report.ok, report.violations
    assert abs(report.recomputed_cost - plan.cost) <= 1e-6 * plan.cost

"""Dynamic Potential Search (``--heuristic dps``, sbomp.selection.DPS): cost <= eps C*, a
certified lower bound <= C*, and a plan the independent checker accepts."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings

from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.scenario import scenario_to_dict
from sbomp.suite import builtin_scenarios
from verification.checker import check_plan
from verification.strategies import epsilons, scenarios

REL = 1e-9


def _check_bound(sc, eps: float, anchor: str) -> None:  # type: ignore[no-untyped-def]
    inst = PlanningInstance(sc)
    c_star = inst.oracle()[1]
    p = inst.plan("dps", anchor=anchor, epsilon=eps, diagnose=False)
    if not math.isfinite(c_star):
        assert p.status == "infeasible"
        return
    assert p.status == "bounded"
    assert p.cost <= eps * c_star * (1 + REL) + 1e-6
    assert p.lower_bound <= c_star * (1 + REL) + 1e-6
    assert p.cost >= c_star * (1 - REL) - 1e-6
    assert check_plan(scenario_to_dict(sc), p.to_dict()).ok


@pytest.mark.parametrize("sc", builtin_scenarios(), ids=lambda sc: sc.name)
@pytest.mark.parametrize("eps", [1.0, 1.1, 1.5])
def test_dps_within_the_bound_builtin(sc, eps: float) -> None:  # type: ignore[no-untyped-def]
    _check_bound(sc, eps, "st")


@given(sc=scenarios(), eps=epsilons(1.0, 2.0))
@settings(max_examples=40, deadline=None)
def test_dps_within_the_bound_generated(sc, eps: float) -> None:  # type: ignore[no-untyped-def]
    _check_bound(sc, eps, "dp")


def test_dps_needs_reopening() -> None:
    inst = PlanningInstance(builtin_scenarios()[0])
    with pytest.raises(ValueError, match="dps"):
        inst.plan("dps", epsilon=1.1, options=SearchOptions(reopen=False))

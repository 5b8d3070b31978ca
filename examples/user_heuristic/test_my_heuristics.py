"""The user's tests of their heuristics, with the SBOMP pytest plugin (fixture ``sbomp_check``)."""

from __future__ import annotations

import pytest
from my_heuristics import cruise_bound, inflated_cruise_bound, learned_band


def test_cruise_bound_is_admissible_and_consistent(sbomp_check):
    report = sbomp_check(cruise_bound)
    assert report.ok


def test_inflated_bound_keeps_its_epsilon(sbomp_check):
    sbomp_check(inflated_cruise_bound, epsilon=1.2)


@pytest.mark.sbomp(epsilon=1.2, anchor="dp", properties=("admissibility", "band", "search"))
def test_learned_heuristic_stays_in_its_band(sbomp_check):
    sbomp_check(learned_band)


def test_cruise_bound_on_my_own_scenarios(sbomp_check, sbomp_strategies):
    two_lanes_and_a_light = sbomp_strategies.scenario_dicts(
        min_lanes=2, max_lanes=2, max_vehicles=2, max_lights=1, max_layers=5, max_horizon_s=40.0
    )
    sbomp_check(cruise_bound, two_lanes_and_a_light, properties=("admissibility", "search"))

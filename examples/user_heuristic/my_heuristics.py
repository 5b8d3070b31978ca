"""A user's own heuristics for the SBOMP problem (an example project).

Each heuristic is a vectorised function ``h(scenario, states) -> array``: one estimate [J] of
the cost-to-horizon per lattice state (``states``: :class:`verification.heuristic_check.States`,
arrays of t, s, v, lane, ... and the distance left to the goal).
"""

from __future__ import annotations

import numpy as np

from sbomp.model import min_energy_per_metre
from sbomp.scenario import Scenario
from verification.heuristic_check import States


def cruise_bound(scenario: Scenario, states: States) -> np.ndarray:
    """The cheapest energy per metre (road load and auxiliary power at the best speed) times
    the distance left: admissible and consistent (every step dissipates at least that much
    per metre it covers)."""
    return min_energy_per_metre(scenario.vehicle) * states.distance


def inflated_cruise_bound(scenario: Scenario, states: States) -> np.ndarray:
    """1.2 times the cruise bound: a weighted heuristic, 1.2-admissible and 1.2-consistent."""
    return 1.2 * cruise_bound(scenario, states)


def learned_band(scenario: Scenario, states: States) -> np.ndarray:
    """A stand-in for a learned model, clamped to the band [h_DP, 1.2 h_DP] of the project's
    anchor h_DP (as the paper's h_ML is): the "model" guesses more cost when slow and in a
    lane change."""
    guess = cruise_bound(scenario, states) * (1.3 - 0.02 * states.v) + 500.0 * states.progress
    h_dp = states.instance.table("dp")[states.i, states.lane, states.c, states.j, states.k]
    return np.clip(guess, h_dp, 1.2 * h_dp)

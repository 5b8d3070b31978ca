"""Property-based tests of the planner's guarantees (issue 4 items 3-4).

Each test draws scenarios from :mod:`verification.strategies` and checks one property of
:mod:`verification.properties` on them; ``target()`` steers hypothesis towards the largest
suboptimality ratio cost/C* (relative to the allowed one) and the largest admissibility
violation. Examples per test scale with the hypothesis profile (``dev``, ``ci``, ``thorough``;
see ``tests/conftest.py``): :func:`scaled` multiplies the profile's ``max_examples``.

A failing example is written, as a scenario file with a ``.replay.json`` beside it naming the
property and its parameters, to ``tests/regressions/found_<test>.json`` (the last write is the
shrunk example, which hypothesis replays last); ``tests/test_regressions.py`` replays every file
there. Set ``SBOMP_RECORD_REGRESSIONS=0`` to turn the writing off.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings, target
from hypothesis import strategies as st

from sbomp.planner import SearchOptions
from sbomp.scenario import Scenario
from verification import properties as P
from verification.properties import save_regression
from verification.strategies import epsilons, scenarios

REGRESSIONS = Path(__file__).resolve().parent / "regressions"

#: max_examples of the loaded profile (dev 25, ci 150, thorough 2000)
BASE_EXAMPLES = settings.default.max_examples


def scaled(factor: float) -> settings:
    """The loaded profile with ``factor`` times its max_examples (at least 1)."""
    return settings(max_examples=max(1, round(BASE_EXAMPLES * factor)))


def _record(test: str, sc: Scenario, result: P.PropertyResult) -> None:
    if os.environ.get("SBOMP_RECORD_REGRESSIONS", "1") != "0":
        save_regression(REGRESSIONS, f"found_{test}", sc, result, found_by=f"{__name__}::{test}")


def _check(test: str, sc: Scenario, result: P.PropertyResult) -> None:
    if not result.ok:
        _record(test, sc, result)
    assert result.ok, str(result)


def _slack(result: P.PropertyResult) -> float:
    """Share of the allowed suboptimality used: (ratio - 1) / (bound - 1); > 1 breaks it."""
    if not math.isfinite(result.value) or not math.isfinite(result.c_star):
        return 0.0
    if result.bound <= 1.0:
        return result.value - 1.0
    return (result.value - 1.0) / (result.bound - 1.0)


anchors = st.sampled_from(P.ANCHORS)
seeds = st.integers(0, 2**16 - 1)
splits = st.sampled_from((0.25, 0.5, 0.75, 1.0)) | st.floats(0.0, 1.0)


# ---------------------------------------------------------------- heuristic tables


@scaled(1.0)
@given(sc=scenarios())
def test_property_admissibility(sc: Scenario) -> None:
    """h_DP, h_MB and h_ST never exceed h_* on any reachable state."""
    inst = P.instance(sc)
    for name in P.ADMISSIBLE:
        res = P.admissibility(inst, name)
        if math.isfinite(res.value):
            target(res.value, label=f"admissibility violation {name}")
        _check("test_property_admissibility", sc, res)


@scaled(0.5)
@given(sc=scenarios())
def test_property_consistency(sc: Scenario) -> None:
    """h_DP and h_ST are consistent on every feasible edge (and h_DP = V_free is exact)."""
    inst = P.instance(sc)
    for name in P.CONSISTENT:
        res = P.consistency(inst, name)
        if math.isfinite(res.value):
            target(res.value, label=f"consistency violation {name}")
        _check("test_property_consistency", sc, res)
    _check("test_property_consistency", sc, P.free_value(inst))


# ---------------------------------------------------------------- searches


@scaled(1.0)
@given(sc=scenarios())
def test_property_optimality(sc: Scenario) -> None:
    """A* with h_0, h_DP, h_MB, h_ST (and h_*) returns C*, a valid plan and a lower bound
    <= C*; ``infeasible`` exactly when C* is infinite."""
    inst = P.instance(sc)
    for name in P.OPTIMAL:
        _check("test_property_optimality", sc, P.optimality(inst, name))


@scaled(1.5)
@given(
    sc=scenarios(),
    anchor=anchors,
    epsilon=epsilons(),
    kind=st.sampled_from(P.BAND_KINDS),
    seed=seeds,
    split=splits,
)
def test_property_band_reopening(
    sc: Scenario, anchor: str, epsilon: float, kind: str, seed: int, split: float
) -> None:
    """Any table clamped to [h_A, eps h_A], adversarial ones included, costs <= eps C* when
    closed nodes are reopened (the default)."""
    res = P.band(sc, anchor, epsilon, kind, reopen=True, seed=seed, split=split)
    target(_slack(res), label="band slack used (reopening)")
    _check("test_property_band_reopening", sc, res)


@scaled(1.5)
@given(
    sc=scenarios(),
    anchor=anchors,
    epsilon=epsilons() | epsilons(1.5, 5.0),
    kind=st.sampled_from(P.BAND_KINDS),
    seed=seeds,
    split=splits,
)
def test_property_band_no_reopening(
    sc: Scenario, anchor: str, epsilon: float, kind: str, seed: int, split: float
) -> None:
    """The same without reopening: not guaranteed by the band alone (the table is generally
    inconsistent). This searches, with target(), for a plan above eps C*; the lower bound must
    stay certified (INCONS) and the plan valid either way."""
    res = P.band(sc, anchor, epsilon, kind, reopen=False, seed=seed, split=split)
    target(_slack(res), label="band slack used (no reopening)")
    _check("test_property_band_no_reopening", sc, res)


@scaled(1.0)
@given(sc=scenarios(), kind=st.sampled_from(P.MIX_KINDS), seed=seeds, split=splits)
def test_property_admissible_mix_reopening(
    sc: Scenario, kind: str, seed: int, split: float
) -> None:
    """An admissible but inconsistent table (between h_DP and h_*) gives C* with reopening."""
    res = P.admissible_mix(sc, kind, reopen=True, seed=seed, split=split)
    target(res.value if math.isfinite(res.value) else 0.0, label="mix ratio (reopening)")
    _check("test_property_admissible_mix_reopening", sc, res)


@scaled(0.5)
@given(sc=scenarios(), kind=st.sampled_from(P.MIX_KINDS), seed=seeds, split=splits)
def test_property_admissible_mix_no_reopening(
    sc: Scenario, kind: str, seed: int, split: float
) -> None:
    """Without reopening the same tables may cost more than C* (A* needs consistency for
    that): only validity and the certified lower bound are required here; target() searches
    for the largest ratio."""
    res = P.admissible_mix(sc, kind, reopen=False, seed=seed, split=split, bound=math.inf)
    target(res.value if math.isfinite(res.value) else 0.0, label="mix ratio (no reopening)")
    _check("test_property_admissible_mix_no_reopening", sc, res)


@scaled(1.0)
@given(
    sc=scenarios(),
    weight=epsilons() | epsilons(1.5, 5.0),
    anchor=anchors,
    reopen=st.booleans(),
)
def test_property_weighted(sc: Scenario, weight: float, anchor: str, reopen: bool) -> None:
    """Weighted A* (w h_A, h_A consistent) costs <= w C*, with or without reopening."""
    res = P.weighted(sc, weight, anchor=anchor, reopen=reopen)
    target(_slack(res), label="weighted slack used")
    _check("test_property_weighted", sc, res)


@scaled(0.5)
@given(
    sc=scenarios(),
    heuristic=st.sampled_from(("zero", "dp", "st")),
    budget=st.integers(1, 60),
    reopen=st.booleans(),
)
def test_property_budgeted(sc: Scenario, heuristic: str, budget: int, reopen: bool) -> None:
    """A search stopped by its expansion budget returns a valid plan (or none), and its lower
    bound is still <= C*, with or without reopening."""
    res = P.budgeted(sc, heuristic, budget, reopen=reopen)
    _check("test_property_budgeted", sc, res)


@scaled(0.5)
@given(
    sc=scenarios(),
    budget=st.integers(1, 300),
    anchor=st.sampled_from(("dp", "st")),
    epsilon=st.sampled_from((1.05, 1.25)),
)
def test_property_budgeted_learned(sc: Scenario, budget: int, anchor: str, epsilon: float) -> None:
    """h_ML stopped by its budget returns the cheapest plan it knows (its incumbent: a path
    and its walk, or the learned rollout's plan, CONVENTIONS 23), which the independent
    checker accepts, with a lower bound <= C*; finished, it costs <= eps C*."""
    res = P.budgeted(sc, "ml", budget, epsilon=epsilon, anchor=anchor)
    _check("test_property_budgeted_learned", sc, res)


@scaled(1.5)
@given(sc=scenarios(), kind=st.sampled_from(P.WANDER_KINDS), seed=seeds, reopen=st.booleans())
def test_property_wander(sc: Scenario, kind: str, seed: int, reopen: bool) -> None:
    """Plans of uninformed, greedy searches (lane changes at speed, stops, detours) pass the
    independent checker: the planner's transition rules are the checker's."""
    _check("test_property_wander", sc, P.wander(sc, kind, seed=seed, reopen=reopen))


@scaled(1.0)
@given(
    sc=scenarios(),
    anchor=st.sampled_from(("dp", "st")),
    epsilon=st.sampled_from((1.0, 1.05, 1.25, 1.5)),
)
def test_property_start_certificate(sc: Scenario, anchor: str, epsilon: float) -> None:
    """h_ML's start certificate: LB <= C* <= U, a certified walk is an optimal plan and one
    settled by U <= eps LB costs <= eps C*, and both pass the independent checker
    (CONVENTIONS 19, 20)."""
    _check("test_property_start_certificate", sc, P.start_certificate(sc, anchor, epsilon))


@scaled(1.0)
@given(
    sc=scenarios(),
    anchor=st.sampled_from(("dp", "st")),
    epsilon=st.sampled_from((1.05, 1.1, 1.25, 1.5, 2.0)),
    certify_start=st.booleans(),
    cleanup=st.sampled_from((None, 0.0, 1.0)) | st.floats(0.0, 1.0),
    rollout=st.sampled_from((None, True, False)),
)
def test_property_learned(
    sc: Scenario,
    anchor: str,
    epsilon: float,
    certify_start: bool,
    cleanup: float | None,
    rollout: bool | None,
) -> None:
    """The h_ML planner with the incumbent rule (CONVENTIONS 20) returns cost <= eps C*, with
    any share of cleanup expansions, with or without the learned rollout (CONVENTIONS 23),
    and its plans, which may end with a walk or be the rollout's, pass the independent
    checker."""
    res = P.learned(
        sc,
        anchor,
        epsilon,
        certify_start=certify_start,
        cleanup=cleanup,
        rollout=rollout,
    )
    _check("test_property_learned", sc, res)


@scaled(1.0)
@given(sc=scenarios(), anchor=st.sampled_from(("dp", "st")))
def test_property_learned_rollout(sc: Scenario, anchor: str) -> None:
    """h_ML's learned rollout (CONVENTIONS 23) is a real plan: the independent checker accepts
    it and it costs >= C*; it finds none where no plan exists."""
    _check("test_property_learned_rollout", sc, P.learned_rollout(sc, anchor))


def test_default_search_options_reopen() -> None:
    """The guaranteed variant is the default."""
    assert SearchOptions().reopen is True


@pytest.mark.parametrize("kind", P.BAND_KINDS)
def test_band_tables_inside_the_band(kind: str) -> None:
    """Every adversarial table lies in [h_A, eps h_A] (so the bound applies to it)."""
    from sbomp.suite import builtin_scenario

    inst = P.instance(builtin_scenario("overtake_2_lanes").with_planning(horizon_t=6.0))
    for anchor in P.ANCHORS:
        h_a = inst.table(anchor)
        table = P.band_table(inst, anchor, 1.5, kind, seed=3)
        finite = _finite_mask(h_a)
        assert (table[finite] >= h_a[finite] * (1 - 1e-12)).all()
        assert (table[finite] <= 1.5 * h_a[finite] * (1 + 1e-12)).all()


def _finite_mask(a: Any) -> Any:
    import numpy as np

    return np.isfinite(np.asarray(a))

"""The oracle over the start's reachable cone (issue 32 item 5): exact values, equal to the
whole-box oracle float for float on every cone state; the cone is exactly the set of states
reachable by feasible steps (an independent kernel, sbomp.graph.reachable_states); what lies
outside it never changes a search; C* unchanged; memory refusals name the right table."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings

from sbomp.graph import reachable_states
from sbomp.heuristics import oracle_cone, oracle_cost_to_go_box
from sbomp.lattice import check_size, estimate_memory
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.scenario import Scenario, ScenarioError
from sbomp.suite import builtin_scenario, builtin_scenarios, random_scenario
from verification.strategies import scenarios


def _same(a: float, b: float) -> bool:
    return a == b or (math.isinf(a) and math.isinf(b))


def _check(sc: Scenario, seed: int = 0, search: bool = False) -> None:
    inst = PlanningInstance(sc)
    L = inst.lattice
    vfree = inst.free_cost_to_go()
    cone = oracle_cone(L, vfree)
    box, c_box = oracle_cost_to_go_box(L, vfree)
    reach = reachable_states(L)
    mask = cone.reached_dense()
    assert np.array_equal(mask, reach)  # the cone is exactly the reachable set
    dense = cone.dense()
    assert np.array_equal(dense[reach], box[reach])  # float for float (inf included)
    assert np.isinf(dense[~reach]).all()
    assert _same(cone.c_star, c_box)
    assert cone.n_states == int(reach.sum())
    # point look-ups, inside, outside and off the table
    rng = np.random.default_rng(seed)
    idx = [rng.integers(-1, n + 1, size=300) for n in cone.shape]
    inside = np.all([(x >= 0) & (x < n) for x, n in zip(idx, cone.shape, strict=True)], axis=0)
    got = cone.at(*idx)
    if min(cone.shape) > 0:  # (an empty box: the first step passes the goal; nothing inside)
        clipped = tuple(np.clip(x, 0, n - 1) for x, n in zip(idx, cone.shape, strict=True))
        assert np.array_equal(got[inside], dense[clipped][inside])
    assert np.isinf(got[~inside]).all()
    if search:  # garbage outside the cone changes nothing in a search with h_*
        junk = rng.choice(np.array([0.0, -1e9, np.nan, 1e300]), size=dense.shape)
        garbled = np.ascontiguousarray(np.where(reach, dense, junk))
        options = SearchOptions(max_expansions=200_000)
        first = inst.search(dense, dense, 1.0, options)[:-1]  # all but the wall time
        for a, b in zip(first, inst.search(garbled, garbled, 1.0, options)[:-1], strict=True):
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b)
            else:
                assert a == b or (a != a and b != b)


@pytest.mark.parametrize("sc", builtin_scenarios(), ids=lambda sc: sc.name)
def test_oracle_cone_builtin(sc: Scenario) -> None:
    _check(sc, search=True)


def test_oracle_cone_random() -> None:
    for seed in range(30):
        _check(random_scenario(seed), seed)


@given(sc=scenarios())
@settings(max_examples=40)
def test_property_oracle_cone(sc: Scenario) -> None:
    _check(sc)


def test_c_star_of_the_instance_is_the_cone_oracle() -> None:
    """``c_star()`` needs no dense table; ``oracle()`` is the cone's dense view; both agree
    with A* under an admissible heuristic."""
    sc = builtin_scenario("dense_3_lane")
    inst = PlanningInstance(sc)
    c = inst.c_star()
    assert "oracle_dense" not in inst.build_seconds
    h, c2 = inst.oracle()
    assert c == c2 and np.array_equal(h, inst.oracle_cone().dense())
    assert inst.plan("st").cost == pytest.approx(c, rel=1e-12)


def test_refusals_name_the_oracle_table() -> None:
    sc = builtin_scenario("dense_3_lane")
    cone_only = estimate_memory(sc, True, "hash")
    with_dense = estimate_memory(sc, True, "hash", oracle_dense=True)
    assert estimate_memory(sc, False, "hash") < cone_only < with_dense
    with pytest.raises(ScenarioError, match=r"mostly the oracle's dense h_\* table \(\d+ MiB\)"):
        check_size(sc, cone_only + 2**20, oracle=True, index_kind="hash", oracle_dense=True)
    with pytest.raises(ScenarioError, match=r"the oracle's h_\* table over the reachable cone"):
        check_size(sc, 2**20, oracle=True, index_kind="hash")
    # a limit between the two: C* from the cone; the dense table refused, naming itself
    inst = PlanningInstance(sc, memory_limit=cone_only + 2**20, state_index="hash")
    assert math.isfinite(inst.c_star())
    with pytest.raises(ScenarioError, match="the oracle's dense h_"):
        inst.oracle()


def test_cone_estimate_bounds_the_storage() -> None:
    """The memory estimate of the cone storage is an upper bound of what it takes."""
    for sc in [*builtin_scenarios(), *(random_scenario(s) for s in range(10))]:
        inst = PlanningInstance(sc, state_index="hash")
        cone = inst.oracle_cone()
        parts = estimate_memory(sc, True, "hash") - estimate_memory(sc, False, "hash")
        assert cone.nbytes <= parts, sc.name


def test_audit_certifies_with_the_cone_oracle_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Under a memory limit that admits the cone oracle but not the dense h_* table, the
    audit still certifies optimality: C* from the cone, ratio 1 for h_ST, no violation."""
    from sbomp.memory_limit import ENV_VAR
    from sbomp.scenario import write_json_atomic
    from sbomp.suite import builtin_dict
    from verification.audit import AuditConfig, run_audit

    name = "overtake_2_lanes"
    sc = builtin_scenario(name)
    limit = estimate_memory(sc, True, "hash") + 2**20
    assert estimate_memory(sc, True, "hash", oracle_dense=True) > limit
    inst = PlanningInstance(sc, memory_limit=limit)
    assert inst.steady_index_kind == "hash"
    vfree = inst.free_cost_to_go()
    c_box = oracle_cost_to_go_box(inst.lattice, vfree)[1]
    write_json_atomic(tmp_path / f"{name}.json", builtin_dict(name))
    monkeypatch.setenv(ENV_VAR, str(limit))
    cfg = AuditConfig(
        suite=str(tmp_path / f"{name}.json"),
        heuristics=("st", "dp"),
        epsilons=(1.1,),
        anchors=("st",),
        jobs=1,
        plots=False,
    )
    audit = run_audit(cfg, tmp_path / "out", progress=None)
    assert audit["summary"]["ok"], audit["violations"]
    rows = {r["heuristic"]: r for r in audit["rows"]}
    assert rows["st"]["ratio"] == pytest.approx(1.0, abs=1e-12)
    assert rows["dp"]["ratio"] == pytest.approx(1.0, abs=1e-12)
    assert rows["st"]["cost"] == pytest.approx(c_box, rel=1e-12)
    assert any("reachable cone" in n for n in json.dumps(audit).split('"'))


@pytest.mark.parametrize("sc", builtin_scenarios()[:6], ids=lambda sc: sc.name)
def test_st_start_value_recomputed(sc: Scenario) -> None:
    """h_ST(start) of both h_ST kernels (one shared ``_start_value``) equals the cheapest
    relaxed-feasible first step plus its end state's value, recomputed here, and is <= C*."""
    from sbomp.heuristics import (
        _relaxed_step_ok,
        spatiotemporal_cone,
        spatiotemporal_cost_to_go_box,
    )
    from sbomp.kernels import Motion, start_safe, terminal_cost

    inst = PlanningInstance(sc)
    L = inst.lattice
    vfree = inst.free_cost_to_go()
    h, h0, _ = spatiotemporal_cone(L, vfree)
    _, h0_box = spatiotemporal_cost_to_go_box(L, vfree)
    want = math.inf
    for n in range(L.first_k.shape[0]):
        k1 = int(L.first_k[n])
        s1 = L.s_base + k1 * L.ds
        if start_safe(L) and _relaxed_step_ok(L, 0, L.s0, L.v0, Motion(L.first_a[n], s1, k1, k1)):
            tc = terminal_cost(L, 1, k1, k1, vfree)
            want = min(want, L.first_cost[n] + (tc if tc >= 0.0 else h[1, k1, k1]))
    assert _same(h0, want) and _same(h0_box, want)
    assert h0 <= inst.c_star() * (1 + 1e-12) or math.isinf(inst.c_star())

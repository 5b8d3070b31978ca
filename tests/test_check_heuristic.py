"""Users' heuristics under test (issue 30 item 2): :func:`verification.check_heuristic`, the
pytest plugin and the example project.

Planted defects must be found and shrunk to small counterexamples whose verdict is re-derived
here from the oracle; the project's own heuristics must pass their claims.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import verification
from sbomp.graph import reachable_states
from sbomp.model import min_energy_per_metre
from sbomp.planner import PlanningInstance
from sbomp.scenario import Scenario, scenario_from_dict
from sbomp.suite import builtin_scenario
from verification import strategies
from verification.heuristic_check import (
    PROPERTIES,
    HeuristicError,
    HeuristicReport,
    States,
    check_heuristic,
    check_scenario,
    lattice_states,
)

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "user_heuristic"


def project(name: str) -> Any:
    """The project's own table ``name`` as a user's callable over states."""

    def h(scenario: Scenario, x: States) -> np.ndarray:
        return x.instance.table(name)[x.i, x.lane, x.c, x.j, x.k]

    return h


def kinetic_guess(scenario: Scenario, x: States) -> np.ndarray:
    """A user's planted mistake: the energy to accelerate to 10 m/s added on top of the
    cruise bound, forgetting that the cost credits the kinetic energy stored."""
    veh = scenario.vehicle
    need = 0.5 * veh.mass * np.maximum(10.0**2 - x.v**2, 0.0) / veh.drive_efficiency
    return min_energy_per_metre(veh) * x.distance + need


def over_band(scenario: Scenario, x: States) -> np.ndarray:
    """A planted band violation: h_* clamped to [h_DP, 1.3 h_DP] (admissible), claimed to lie
    in [h_DP, 1.2 h_DP]."""
    idx = (x.i, x.lane, x.c, x.j, x.k)
    h_dp = x.instance.table("dp")[idx]
    return np.clip(x.instance.oracle()[0][idx], h_dp, 1.3 * h_dp)


def small(sc: Scenario) -> int:
    """A size of a scenario: lanes, vehicles and lights beyond the first of each."""
    return (sc.road.lanes - 1) + len(sc.others) + len(sc.traffic_lights)


# ----------------------------------------------------------------------------- planted defects


def test_planted_inadmissible_heuristic_is_found_and_shrunk() -> None:
    report = check_heuristic(kinetic_guess, max_examples=15, properties=["admissibility"])
    assert not report.ok
    out = report.outcome("admissibility")
    cx = out.counterexample
    assert cx is not None and cx.shrunk
    # shrunk: one lane, nothing on the road, a tiny lattice
    assert small(cx.scenario) == 0, cx.scenario
    assert cx.scenario.planning.horizon_s <= 10.0
    # the verdict, re-derived from the oracle at the reported state
    inst = PlanningInstance(cx.scenario)
    s = cx.finding.state
    assert s is not None
    idx = (s.i, s.lane, s.c, s.j, s.k)
    mask = np.zeros(inst.shape, dtype=bool)
    mask[idx] = True
    h = float(kinetic_guess(cx.scenario, lattice_states(inst, mask))[0])
    h_star = float(inst.oracle()[0][idx])
    assert np.isfinite(h_star) and h > h_star * (1 + 1e-6)
    assert cx.finding.details["h"] == pytest.approx(h) and cx.finding.value > 0
    assert "h_*" in str(report) and "FAILED" in str(report)
    assert report.worst is cx
    d = json.loads(json.dumps(report.to_dict()))
    assert d["ok"] is False and d["outcomes"][0]["counterexample"]["finding"]["state"]["i"] == s.i
    assert scenario_from_dict(d["outcomes"][0]["counterexample"]["scenario"]) == cx.scenario


def test_planted_band_violation_is_found_and_shrunk() -> None:
    report = check_heuristic(
        over_band,
        epsilon=1.2,
        anchor="dp",
        max_examples=40,
        properties=["admissibility", "band"],
    )
    assert report.outcome("admissibility").ok  # it is admissible: only the band is broken
    out = report.outcome("band")
    assert not out.ok
    cx = out.counterexample
    assert cx is not None and cx.shrunk
    # shrunk: at most one lane, vehicle or light more than the least scenario, short horizons
    # (h_* > 1.2 h_DP needs something V_free ignores: an obstacle, or the time horizon)
    assert small(cx.scenario) <= 1, cx.scenario
    assert cx.scenario.planning.horizon_s <= 10.0 and cx.scenario.planning.horizon_t <= 3.0
    inst = PlanningInstance(cx.scenario)
    s = cx.finding.state
    assert s is not None
    idx = (s.i, s.lane, s.c, s.j, s.k)
    h_dp = float(inst.table("dp")[idx])
    assert float(inst.oracle()[0][idx]) > 1.2 * h_dp * (1 + 1e-9)
    assert cx.finding.details["h"] > 1.2 * h_dp and cx.finding.details["anchor"] == h_dp


def test_band_violation_below_the_anchor() -> None:
    def under(scenario: Scenario, x: States) -> np.ndarray:
        return 0.99 * project("dp")(scenario, x)

    report = check_heuristic(under, epsilon=1.5, anchor="dp", max_examples=5)
    band = report.outcome("band")
    assert not band.ok and "below its band" in band.counterexample.finding.message  # type: ignore[union-attr]
    assert report.outcome("admissibility").ok and report.outcome("search").ok


def test_admissible_inconsistent_heuristic_breaks_consistency_only() -> None:
    """h_* on odd time layers, h_DP on even ones: admissible, but not consistent."""

    def mix(scenario: Scenario, x: States) -> np.ndarray:
        idx = (x.i, x.lane, x.c, x.j, x.k)
        return np.where(x.i % 2 == 1, x.instance.oracle()[0][idx], x.instance.table("dp")[idx])

    sc = builtin_scenario("queue_at_light")
    report = check_heuristic(mix, sc, properties=["admissibility", "consistency", "search"])
    assert report.outcome("admissibility").ok and report.outcome("search").ok
    cons = report.outcome("consistency")
    assert not cons.ok and cons.largest > 1.0  # J
    assert cons.counterexample is not None and not cons.counterexample.shrunk
    assert cons.counterexample.finding.state is not None


def test_search_beyond_epsilon_is_caught() -> None:
    """Three times h_DP claimed as an admissible heuristic: weighted A* returns a plan dearer
    than C*, which the search properties report with its ratio."""

    def triple(scenario: Scenario, x: States) -> np.ndarray:
        return 3.0 * project("dp")(scenario, x)

    sc = builtin_scenario("queue_at_light")
    report = check_heuristic(triple, sc, properties=["search", "search_no_reopen"])
    for name in ("search", "search_no_reopen"):
        out = report.outcome(name)
        assert not out.ok
        d = out.counterexample.finding.details  # type: ignore[union-attr]
        assert d["cost"] > d["c_star"] * (1 + 1e-9) and out.largest == d["cost"] / d["c_star"]
    # and within 3 C*, as weighted A* promises, when 3 is the claim
    assert check_heuristic(triple, sc, epsilon=3.0).ok


# ----------------------------------------------------------------------------- the project's own


@pytest.mark.parametrize("name", ["dp", "st", "mb"])
def test_project_heuristics_pass_their_claims(name: str) -> None:
    props = None if name != "mb" else ["admissibility", "search", "search_no_reopen"]
    report = check_heuristic(project(name), max_examples=6, properties=props)
    assert report.ok, str(report)
    assert all(o.scenarios >= 6 for o in report.outcomes)


def test_weighted_and_clamped_oracle_keep_epsilon() -> None:
    def weighted(scenario: Scenario, x: States) -> np.ndarray:
        return 1.5 * project("st")(scenario, x)

    assert check_heuristic(weighted, epsilon=1.5, max_examples=6).ok
    # the band heuristic of the planner (h_* clamped to [h_ST, 1.2 h_ST]): in its band, within
    # 1.2 C* with reopening
    from sbomp.planner import clamp_to_band

    def clamped(scenario: Scenario, x: States) -> np.ndarray:
        inst = x.instance
        t = clamp_to_band(inst.oracle()[0], np.asarray(inst.table("st")), 1.2)
        return t[x.i, x.lane, x.c, x.j, x.k]

    r = check_heuristic(
        clamped, epsilon=1.2, anchor="st", max_examples=6, properties=["band", "search"]
    )
    assert r.ok, str(r)


def test_table_heuristic_on_one_scenario() -> None:
    inst = PlanningInstance(builtin_scenario("free_road"))
    table = np.ascontiguousarray(inst.table("dp"), dtype=np.float64)
    report = check_heuristic(table, inst)
    assert report.ok and {o.name for o in report.outcomes} == set(PROPERTIES) - {"band"}
    bad = table.copy()
    reach = reachable_states(inst.lattice)
    i, lane, c, j, k = (int(v[0]) for v in np.nonzero(reach))
    bad[i, lane, c, j, k] = 2.0 * inst.oracle()[0][i, lane, c, j, k] + 1.0
    found = check_heuristic(bad, inst, properties=["admissibility"]).outcome("admissibility")
    assert not found.ok
    s = found.counterexample.finding.state  # type: ignore[union-attr]
    assert s is not None and (s.i, s.lane, s.c, s.j, s.k) == (i, lane, c, j, k)


def test_fixed_scenarios_report_the_worst_one() -> None:
    scs = [builtin_scenario(n) for n in ("free_road", "queue_at_light", "braking_lead")]
    report = check_heuristic(kinetic_guess, scs, properties=["admissibility"])
    out = report.outcome("admissibility")
    assert not out.ok and out.scenarios == 3
    cx = out.counterexample
    assert cx is not None and not cx.shrunk and cx.finding.value == out.largest
    worst = [
        f for sc in scs for f in check_scenario(kinetic_guess, sc, properties=["admissibility"])
    ]
    assert max(f.value for f in worst) == out.largest


def test_states_interface() -> None:
    sc = builtin_scenario("lane_change_ban")
    inst = PlanningInstance(sc)
    seen: dict[str, Any] = {}

    def spy(scenario: Scenario, x: States) -> np.ndarray:
        seen["x"] = x
        return np.zeros(len(x))

    check_scenario(spy, inst, properties=["admissibility"])
    x = seen["x"]
    L = inst.lattice
    assert len(x) == int(reachable_states(L).sum()) > 0
    assert np.allclose(x.t, sc.ego.t + x.i * L.dt) and np.allclose(x.v, x.k * L.dv)
    assert np.allclose(x.s, L.s_base + x.j * L.ds)
    assert np.allclose(x.distance, np.maximum(sc.ego.s + sc.planning.horizon_s - x.s, 0))
    changing = x.c != 0
    assert changing.any() and (x.to_lane[changing] != x.lane[changing]).all()
    assert (x.to_lane[~changing] == x.lane[~changing]).all()
    assert ((x.progress >= 1) == changing).all() and x.progress.max() < L.lc_steps


def test_bad_input_is_refused_naming_the_field() -> None:
    sc = builtin_scenario("free_road")
    h = project("dp")
    cases: list[tuple[dict[str, Any], str]] = [
        ({"epsilon": 0.9}, "epsilon"),
        ({"epsilon": float("nan")}, "epsilon"),
        ({"anchor": "mb"}, "anchor"),
        ({"properties": ["speed"]}, "properties"),
        ({"properties": ["band"]}, "properties"),
        ({"max_examples": 0}, "max_examples"),
    ]
    for kw, fld in cases:
        with pytest.raises(HeuristicError, match=f"^{fld}: "):
            check_heuristic(h, sc, **kw)
    with pytest.raises(HeuristicError, match="^h: must return one value per state"):
        check_heuristic(lambda s, x: np.zeros(3), sc)
    with pytest.raises(HeuristicError, match="^h: a table must have the lattice's shape"):
        check_heuristic(np.zeros((1, 2, 3)), sc)
    with pytest.raises(HeuristicError, match="^scenarios: a table heuristic"):
        check_heuristic(np.zeros((1, 2, 3)))
    with pytest.raises(HeuristicError, match="^h: must be a callable"):
        check_heuristic("dp", sc)  # type: ignore[arg-type]


def test_nan_counts_as_infinite() -> None:
    def nan_h(scenario: Scenario, x: States) -> np.ndarray:
        return np.full(len(x), np.nan)

    report = check_heuristic(nan_h, builtin_scenario("free_road"), properties=["admissibility"])
    assert not report.ok and report.outcome("admissibility").largest == np.inf


def test_public_api_and_strategies_are_documented() -> None:
    assert verification.check_heuristic is check_heuristic
    assert verification.HeuristicReport is HeuristicReport
    for name in strategies.__all__:
        obj = getattr(strategies, name)
        assert isinstance(obj, int) or (obj.__doc__ or "").strip(), name
    # a user's own strategy, of Scenario objects here, works too
    one_lane = strategies.scenarios(max_lanes=1, max_vehicles=1, max_layers=3)
    report = check_heuristic(project("dp"), one_lane, max_examples=3, properties=["search"])
    assert report.ok and report.outcomes[0].scenarios >= 1


# ----------------------------------------------------------------------------- the plugin


def _pytest(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """pytest in a subprocess, the plugin loaded (explicitly where the entry point is not
    installed in this environment yet)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("PYTEST_XDIST_WORKER", None)
    eps = importlib.metadata.entry_points(group="pytest11")
    plugin = (
        []
        if any(e.value == "verification.pytest_plugin" for e in eps)
        else [
            "-p",
            "verification.pytest_plugin",
        ]
    )
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *plugin, *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


def test_example_project_passes_under_the_plugin() -> None:
    out = _pytest(["--sbomp-examples", "8", "-p", "no:xdist"], EXAMPLE)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "4 passed" in out.stdout


def test_plugin_fails_a_users_test_with_the_counterexample(tmp_path: Path) -> None:
    (tmp_path / "test_user.py").write_text(
        textwrap.dedent(
            """
            import numpy as np
            import pytest

            def bad(scenario, states):
                return 1e6 + 0.0 * states.s

            @pytest.mark.sbomp(properties=["admissibility"], max_examples=5)
            def test_bad(sbomp_check, tmp_path):
                sbomp_check(bad)

            def test_marker_free(sbomp_check):
                report = sbomp_check(lambda sc, x: 0.0 * x.s, properties=["admissibility"])
                assert report.ok and report.outcomes[0].scenarios >= 1

            def test_fixtures(sbomp_scenarios, sbomp_strategies):
                assert hasattr(sbomp_strategies, "scenario_dicts")
                assert sbomp_scenarios.example()["schema"] == "sbomp.scenario/1"
            """
        )
    )
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    out = _pytest(
        ["--sbomp-examples", "3", "-p", "no:xdist", "--basetemp", str(tmp_path / "t")], tmp_path
    )
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "1 failed, 2 passed" in text
    assert "admissibility: FAILED" in text and "counterexample scenario:" in text
    saved = list((tmp_path / "t").rglob("admissibility.scenario.json"))
    assert len(saved) == 1
    from sbomp.scenario import load_scenario

    assert load_scenario(saved[0]).road.lanes == 1  # shrunk


def test_entry_point_is_declared() -> None:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert meta["project"]["entry-points"]["pytest11"] == {"sbomp": "verification.pytest_plugin"}


@pytest.mark.parametrize("prop", ["admissibility", "band"])
def test_tolerances_pinned_from_both_sides(prop: str) -> None:
    """h_* itself (admissibility) or eps h_DP (the band's top), raised at one reachable state
    by 0.5 / 2 times the relative tolerance 1e-9: accepted / rejected there."""
    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    h_star = inst.oracle()[0]
    if prop == "admissibility":
        base, kw = np.array(h_star), {}
    else:
        base, kw = 1.5 * np.asarray(inst.table("dp")), {"epsilon": 1.5, "anchor": "dp"}
    reach = reachable_states(inst.lattice) & np.isfinite(h_star) & np.isfinite(base)
    cell = tuple(int(v[len(v) // 2]) for v in np.nonzero(reach))
    for factor, ok in ((0.0, True), (0.5, True), (2.0, False)):
        table = base.copy()
        table[cell] += factor * 1e-9 * max(abs(base[cell]), 1.0)
        out = check_heuristic(table, inst, properties=[prop], **kw).outcome(prop)
        assert out.ok == ok, (factor, out.largest)
        if not ok:
            s = out.counterexample.finding.state  # type: ignore[union-attr]
            assert s is not None and (s.i, s.lane, s.c, s.j, s.k) == cell

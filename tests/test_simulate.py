"""The receding-horizon closed loop (`sbomp simulate`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from sbomp.cli import main
from sbomp.simulate import SimulationOptions, SimulationResult, simulate, situation
from sbomp.suite import builtin_names, builtin_scenario
from verification.checker import check_plan

SHORT = SimulationOptions(duration=10.0, heuristic="st")


@pytest.fixture(scope="module")
def suite_results() -> dict[str, SimulationResult]:
    return {n: simulate(builtin_scenario(n), SHORT, check=check_plan) for n in builtin_names()}


def test_builtin_suite_never_violates_safety(suite_results: dict[str, SimulationResult]) -> None:
    for name, r in suite_results.items():
        assert r.violations == [], (name, r.violations)
        assert r.min_margin is None or r.min_margin >= -1e-6, name
        if r.status == "infeasible":  # no safe plan exists at all: nothing is executed
            assert name == "no_collision_free_plan"
            assert not r.executed.actions and r.energy == 0.0
            continue
        assert r.status in ("goal", "duration")
        assert r.travel_time <= SHORT.duration + 2 * r.truth.planning.dt  # lane changes finish
        assert not any(c.fallback for c in r.cycles), name


def test_closed_loop_is_no_better_than_hindsight(
    suite_results: dict[str, SimulationResult],
) -> None:
    for name, r in suite_results.items():
        if not r.executed.actions:
            continue
        assert r.hindsight is not None and r.hindsight.status == "optimal", name
        hc = r.hindsight_cost
        assert hc is not None and hc <= r.energy * (1 + 1e-9) + 1e-6, name
        assert r.ratio is not None and r.ratio >= 1 - 1e-9
        assert sum(c.executed_energy for c in r.cycles) == pytest.approx(r.energy, rel=1e-12)


def test_replans_never_start_mid_lane_change(suite_results: dict[str, SimulationResult]) -> None:
    r = suite_results["overtake_2_lanes"]
    assert any(a.lane_change for a in r.executed.actions), "the overtake changes lanes"
    starts = {round(c.t, 9) for c in r.cycles}
    for st in r.executed.states:
        if round(st.t, 9) in starts:
            assert st.to_lane == st.lane


def test_replan_every_two_steps() -> None:
    opt = SimulationOptions(duration=6.0, replan_every=2.0, hindsight=False)
    r = simulate(builtin_scenario("receding_vehicle"), opt)
    assert [c.steps_executed for c in r.cycles] == [2, 2, 2]
    assert r.status == "duration" and r.travel_time == pytest.approx(6.0)


def test_situation_reanchors_constant_acceleration_vehicles() -> None:
    sc = builtin_scenario("braking_lead")
    r = simulate(sc, SimulationOptions(duration=3.0, hindsight=False))
    st = r.executed.states[-1]
    now = situation(sc, st, None, 0.0)
    lead, lead0 = now.others[0], sc.others[0]
    tau = st.t - sc.ego.t
    assert now.ego.t == st.t and now.ego.s == st.s
    assert lead.v == pytest.approx(lead0.v + lead0.a * tau)
    assert lead.s == pytest.approx(lead0.s + lead0.v * tau + 0.5 * lead0.a * tau**2)


def test_prediction_noise_is_seeded() -> None:
    opt = SimulationOptions(duration=5.0, prediction_noise=0.5, seed=3, hindsight=False)
    a = simulate(builtin_scenario("dense_3_lane"), opt)
    b = simulate(builtin_scenario("dense_3_lane"), opt)
    assert a.energy == b.energy and len(a.cycles) == len(b.cycles)
    assert math.isfinite(a.energy)


def test_cli_writes_log_plots_and_animation(tmp_path: Path) -> None:
    rc = main(
        [
            "simulate",
            "builtin:overtake_2_lanes",
            "--duration",
            "4",
            "--quiet",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    d = tmp_path / "overtake_2_lanes"
    log = json.loads((d / "simulation.json").read_text())
    assert log["schema"] == "sbomp.simulation/1" and log["safe"]
    assert log["cycles"] and all("expanded" in c and "search_seconds" in c for c in log["cycles"])
    assert log["hindsight"]["cost"] <= log["energy"] * (1 + 1e-9)
    for f in ("closed_loop.png", "cycles.png", "executed_plan.json", "truth.json"):
        assert (d / f).stat().st_size > 0
    try:
        import PIL  # noqa: F401
    except ImportError:
        return
    assert (d / "closed_loop.gif").read_bytes()[:4] == b"GIF8"
    # the executed trajectory re-checks against the truth from the two files alone
    assert main(["check", str(d / "truth.json"), str(d / "executed_plan.json")]) == 0


def test_cli_rejects_bad_options(tmp_path: Path) -> None:
    assert (
        main(["simulate", "builtin:free_road", "--replan-every", "0", "--out", str(tmp_path)]) == 2
    )
    assert main(["simulate", "builtin:nope", "--out", str(tmp_path)]) == 2

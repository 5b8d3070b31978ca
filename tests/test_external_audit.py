"""Plans produced elsewhere (issue 30): sbomp.trajectory/1, the timed checker, `audit --plans`.

External plans of every kind are audited with the right verdict and ratios: a valid lattice
plan (cost / C* = 1, J_OCP below it), invalid ones (a false cost claim, a red light crossed,
an inconsistent sample, a lane change shorter than the contract's), an off-lattice continuous
trajectory (its energy recomputed exactly, cost / C* and cost / J_OCP), a user's IDM
car-follower (examples/external_planner/idm.py) and a CommonRoad solution.
"""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from sbomp.cli import main
from sbomp.planner import PlanningInstance
from sbomp.scenario import scenario_from_dict
from sbomp.suite import builtin_dict
from verification import checker
from verification.audit import SCHEMA_PATH
from verification.external import find_pairs, seed_plan
from verification.strategies import scenario_dicts
from verification.trajectory import (
    SCHEMA_PATH as TRAJECTORY_SCHEMA_PATH,
)
from verification.trajectory import (
    check_trajectory,
    timed_plan,
    trajectory_from_states,
)

REPO = Path(__file__).resolve().parents[1]
jsonschema = pytest.importorskip("jsonschema")


def _write(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1))


def _plan(name: str, heuristic: str = "st") -> tuple[dict[str, Any], dict[str, Any], float]:
    d = builtin_dict(name)
    inst = PlanningInstance(scenario_from_dict(d))
    _, c_star = inst.oracle()
    return d, inst.plan(heuristic).to_dict(), float(c_star)


def _accel_form(plan: dict[str, Any], split: int = 1, scale: float = 1.0) -> dict[str, Any]:
    """A plan's motion as the accelerations form, each step split in ``split`` segments."""
    st0 = plan["states"][0]
    dt = plan["states"][1]["t"] - st0["t"]
    return {
        "schema": "sbomp.trajectory/1",
        "planner": "test",
        "start": {k: st0[k] for k in ("t", "s", "v", "lane")},
        "segments": [
            {"duration": dt / split, "a": a["a"] * scale}
            for a in plan["actions"]
            for _ in range(split)
        ],
        "lane_changes": [
            {"t": plan["states"][i]["t"], "direction": a["lane_change"]}
            for i, a in enumerate(plan["actions"])
            if a["lane_change"]
        ],
    }


def _constant_speed(d: dict[str, Any], h: float = 0.5) -> dict[str, Any]:
    """The simplest other planner: keep the start speed until the goal (samples form)."""
    sc = scenario_from_dict(d)
    ego, pl = sc.ego, sc.planning
    n = math.ceil(pl.horizon_s / (ego.v * h) - 1e-9)
    samples = [
        {"t": ego.t + i * h, "s": ego.s + ego.v * i * h, "v": ego.v, "lane": ego.lane}
        for i in range(n + 1)
    ]
    return {"schema": "sbomp.trajectory/1", "planner": "constant-speed", "samples": samples}


# ----------------------------------------------------------------------- the format


def test_trajectory_schema_is_valid_and_matches_the_reader() -> None:
    schema = json.loads(TRAJECTORY_SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    val = jsonschema.Draft202012Validator(schema)
    d, plan, _ = _plan("overtake_2_lanes")
    good = [_accel_form(plan), trajectory_from_states(plan["states"], planner="x", cost=1.0)]
    for tr in good:
        val.validate(tr)
        timed_plan(tr, d)  # the reader accepts what the schema accepts
    both = dict(good[1], segments=good[0]["segments"], start=good[0]["start"])
    bad = [
        {"schema": "sbomp.trajectory/1"},  # neither form
        both,  # both forms
        dict(good[0], extra=1),  # unknown field
        dict(good[0], lane_changes=[{"t": 1.0, "direction": 2}]),
    ]
    for tr in bad:
        assert list(val.iter_errors(tr)), tr
        with pytest.raises(checker.CheckerInputError):
            timed_plan(tr, d)


def test_reader_names_the_field() -> None:
    d, plan, _ = _plan("free_road")
    tr = _accel_form(plan)
    del tr["segments"][3]["a"]
    with pytest.raises(checker.CheckerInputError, match=r"trajectory\.segments\[3\]\.a"):
        timed_plan(tr, d)
    tr = trajectory_from_states(plan["states"])
    tr["samples"][2]["t"] = tr["samples"][1]["t"]
    with pytest.raises(checker.CheckerInputError, match=r"samples\[2\]\.t: must be strictly"):
        timed_plan(tr, d)


@pytest.mark.parametrize("name", ["overtake_2_lanes", "lane_change_ban", "queue_at_light"])
def test_a_lattice_plan_as_a_trajectory_is_valid_in_both_forms(name: str) -> None:
    d, plan, _ = _plan(name)
    want = checker.check_plan(d, plan).recomputed_cost
    for tr in (trajectory_from_states(plan["states"]), _accel_form(plan), _accel_form(plan, 4)):
        rep = check_trajectory(d, tr)
        assert rep.ok, [str(v) for v in rep.violations]
        assert rep.recomputed_cost == pytest.approx(want, rel=1e-12)
        assert rep.recomputed_cost == pytest.approx(plan["cost"], rel=1e-9)


def test_lane_change_instant_off_the_grid_inserts_its_states() -> None:
    """A change that starts at t0 + 0.3 s (no sample there) lasts exactly 2 dt and occupies
    both lanes meanwhile; one that starts where a sample is needs nothing inserted."""
    d = builtin_dict("free_road")
    d["road"]["lanes"] = 2
    d.setdefault("planning", {})["lane_change_cost"] = 1000.0
    sc = scenario_from_dict(d)
    ego = sc.ego
    tr = {
        "schema": "sbomp.trajectory/1",
        "start": {"t": ego.t, "s": ego.s, "v": ego.v, "lane": 0},
        "segments": [{"duration": 1.0, "a": 0.0}] * math.ceil(200.0 / ego.v),
        "lane_changes": [{"t": ego.t + 0.3, "direction": 1}],
        "cost": None,
    }
    timed = timed_plan(tr, d)
    ts = [x["t"] for x in timed["states"]]
    assert ego.t + 0.3 in ts and ego.t + 2.3 in ts
    i0, i1 = ts.index(ego.t + 0.3), ts.index(ego.t + 2.3)
    assert timed["actions"][i0]["lane_change"] == 1
    assert all((x["lane"], x["to_lane"]) == (0, 1) for x in timed["states"][i0 + 1 : i1])
    assert (timed["states"][i1]["lane"], timed["states"][i1]["to_lane"]) == (1, 1)
    rep = check_trajectory(d, tr)
    assert rep.ok, [str(v) for v in rep.violations]
    free = check_trajectory(d, dict(tr, lane_changes=[]))
    assert rep.recomputed_cost - free.recomputed_cost == pytest.approx(1000.0, abs=1e-6)


def test_timed_checker_finds_what_breaks_the_contract() -> None:
    d, plan, _ = _plan("overtake_2_lanes")
    base = trajectory_from_states(plan["states"])
    # a lane jump without to_lane: the change lasts one sample spacing, not 2 dt
    jump = copy.deepcopy(base)
    for smp in jump["samples"]:
        smp["to_lane"] = smp["lane"] = smp["to_lane"]
    assert "lane_change" in check_trajectory(d, jump).kinds()
    # a sample off the constant-acceleration motion
    off = copy.deepcopy(base)
    off["samples"][3]["s"] += 0.01
    rep = check_trajectory(d, off)
    assert "dynamics" in rep.kinds()
    for delta, bad in ((2e-6, True), (5e-7, False)):  # the position tolerance, 1e-6 m
        near = copy.deepcopy(base)
        near["samples"][3]["s"] += delta
        assert ("dynamics" in check_trajectory(d, near).kinds()) is bad
    # a false cost claim
    claim = dict(base, cost=plan["cost"] * (1 - 1e-5))
    assert check_trajectory(d, claim).kinds() == {"cost"}
    assert check_trajectory(d, dict(base, cost=plan["cost"] * (1 + 1e-8))).ok
    # going on past the goal
    past = copy.deepcopy(base)
    last = past["samples"][-1]
    past["samples"].append(dict(last, t=last["t"] + 1.0, s=last["s"] + last["v"]))
    assert "horizon" in check_trajectory(d, past).kinds()


def test_timed_safety_is_checked_between_the_samples() -> None:
    """Constant speed into a slower lead vehicle: unsafe at the planner's instants even where
    the trajectory has only two samples (start and end)."""
    d = builtin_dict("braking_lead")
    tr = _constant_speed(d, h=0.5)
    sparse = dict(tr, samples=[tr["samples"][0], tr["samples"][-1]])
    for t in (tr, sparse):
        rep = check_trajectory(d, t)
        assert "safety" in rep.kinds()


# ----------------------------------------------------------------------- the audit


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Pairs of every kind."""
    sys.path.insert(0, str(REPO / "examples" / "external_planner"))
    import idm

    sys.path.pop(0)
    p = tmp_path_factory.mktemp("plans")
    d, plan, _ = _plan("overtake_2_lanes")
    _write(p / "valid.scenario.json", d)
    _write(p / "valid.plan.json", plan)
    lie = copy.deepcopy(plan)
    lie["cost"] *= 0.9
    lie["lower_bound"] = lie["cost"]
    _write(p / "false_claim.scenario.json", d)
    _write(p / "false_claim.plan.json", lie)
    _write(p / "smooth.scenario.json", d)
    _write(p / "smooth.trajectory.json", _accel_form(plan, split=4, scale=0.97))
    red = builtin_dict("red_light_arrival")
    _write(p / "red.scenario.json", red)
    _write(p / "red.trajectory.json", _constant_speed(red))
    lead = builtin_dict("braking_lead")
    _write(p / "idm.scenario.json", lead)
    _write(p / "idm.trajectory.json", idm.idm_trajectory(scenario_from_dict(lead)))
    _write(p / "idm_red.scenario.json", red)
    _write(p / "idm_red.trajectory.json", idm.idm_trajectory(scenario_from_dict(red)))
    return p


@pytest.fixture(scope="module")
def audited(folder: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[int, dict[str, Any]]:
    out = tmp_path_factory.mktemp("audit-plans")
    rc = main(["audit", "--plans", str(folder), "--out", str(out), "--jobs", "1", "--quiet"])
    return rc, json.loads((out / "audit.json").read_text())


def _row(audit: dict[str, Any], sid: str) -> dict[str, Any]:
    return next(r for r in audit["rows"] if r["scenario"] == sid)


def test_audit_plans_verdicts(audited: tuple[int, dict[str, Any]]) -> None:
    rc, audit = audited
    assert rc == 1 and not audit["summary"]["ok"]
    bad = {r["scenario"] for r in audit["rows"] if r["violations"]}
    assert bad == {"false_claim", "red.trajectory"}
    red = _row(audit, "red.trajectory")
    assert {v["kind"] for v in red["checker"]["violations"]} == {"traffic_light"}
    lie = _row(audit, "false_claim")
    assert {v["kind"] for v in lie["checker"]["violations"]} == {"cost"}
    assert audit["violations"][0]["kind"] == "checker"  # violations first
    assert audit["rows"][0]["violations"]  # rows with violations first
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator(schema).validate(audit)


def test_audit_plans_ratios(audited: tuple[int, dict[str, Any]]) -> None:
    _, audit = audited
    valid = _row(audit, "valid")
    c_star = valid["c_star"]
    assert valid["cost"] == pytest.approx(c_star, rel=1e-9)  # the st plan is optimal
    assert valid["ratio"] == pytest.approx(1.0, abs=1e-9)
    ocp = valid["ocp"]
    assert ocp["status"] == "optimal" and ocp["checker_ok"]
    assert ocp["reference_cost"] <= valid["cost"] + ocp["tolerance"]  # J_OCP below the plan
    assert ocp["ratio"] == pytest.approx(valid["cost"] / ocp["reference_cost"], rel=1e-12)
    # the false claim is audited at its recomputed energy, and its claims are broken
    lie = _row(audit, "false_claim")
    assert lie["cost"] == pytest.approx(valid["cost"], rel=1e-12)
    assert lie["external"]["claimed_cost"] == pytest.approx(0.9 * valid["cost"])
    # off the lattice: the energy recomputed exactly, independently of the audit
    smooth = _row(audit, "smooth.trajectory")
    assert not smooth["violations"] and smooth["external"]["mode"] == "timed"
    d = json.loads((Path(smooth["external"]["file"])).read_text())
    p = checker.parse_scenario(builtin_dict("overtake_2_lanes"))
    t = d["start"]["v"] + np.cumsum([0.0] + [s["a"] * s["duration"] for s in d["segments"]])
    e = checker.dissipated_energy(
        t[:-1], [s["a"] for s in d["segments"]], [s["duration"] for s in d["segments"]], p.vehicle
    )
    want = float(np.sum(e)) + p.planning.lane_change_cost * len(d["lane_changes"])
    assert smooth["external"]["running_energy"] + smooth["external"]["lane_change_cost"] == (
        pytest.approx(want, rel=1e-12)
    )
    assert smooth["ratio"] == pytest.approx(smooth["cost"] / c_star, rel=1e-12)
    assert smooth["ocp"]["ratio"] == pytest.approx(
        smooth["cost"] / smooth["ocp"]["reference_cost"], rel=1e-12
    )
    # the IDM follower: valid, and the lattice optimum and the continuous one are below it
    follower = _row(audit, "idm.trajectory")
    assert not follower["violations"], follower["checker"]["violations"]
    assert follower["label"] == "idm"
    assert follower["ratio"] > 1.0 and follower["ocp"]["ratio"] > 1.0
    # through a light late in its green: the speed-matching seed crosses it at red, the
    # station-matching one keeps its window
    at_light = _row(audit, "idm_red.trajectory")
    assert not at_light["violations"]
    assert at_light["ocp"]["status"] == "optimal" and at_light["ocp"]["seed"] == "position"
    assert valid["ocp"]["seed"] == "plan" and smooth["ocp"]["seed"] == "speed"


def test_check_report_and_exit_codes(folder: Path, tmp_path: Path) -> None:
    sf, tf = folder / "smooth.scenario.json", folder / "smooth.trajectory.json"
    assert main(["check", str(sf), str(tf)]) == 0
    assert (
        main(["check", str(folder / "red.scenario.json"), str(folder / "red.trajectory.json")]) == 1
    )
    out = tmp_path / "rep"
    assert main(["check", str(sf), str(tf), "--report", str(out), "--no-ocp", "--quiet"]) == 0
    for f in ("report.html", "audit.json", "summary.md"):
        assert (out / f).is_file()
    audit = json.loads((out / "audit.json").read_text())
    assert audit["config"]["plans"] == str(tf) and audit["rows"][0]["ocp"] is None
    bad = tmp_path / "bad.trajectory.json"
    tr = json.loads(tf.read_text())
    del tr["segments"][0]["duration"]
    _write(bad, tr)
    assert main(["check", str(sf), str(bad), "--report", str(tmp_path / "r2"), "--quiet"]) == 2


def test_folder_pairs_are_complete(tmp_path: Path, folder: Path) -> None:
    (tmp_path / "a.scenario.json").write_text((folder / "valid.scenario.json").read_text())
    with pytest.raises(ValueError, match="has no a.plan.json or a.trajectory.json"):
        find_pairs(tmp_path)
    assert main(["audit", "--plans", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    (tmp_path / "b.trajectory.json").write_text("{}")
    with pytest.raises(ValueError, match="has no scenario b.scenario.json"):
        find_pairs(tmp_path)


def test_seed_keeps_the_discrete_choices() -> None:
    """The OCP's seed of a trajectory: on the planner's grid, the same lane change step, the
    goal reached, speeds those of the trajectory at the grid instants."""
    d, plan, _ = _plan("overtake_2_lanes")
    sc = scenario_from_dict(d)
    timed = timed_plan(_accel_form(plan, split=4, scale=0.97), d)
    seed = seed_plan(sc, timed, 0.0)
    assert [a.lane_change for a in seed.actions] == [a["lane_change"] for a in plan["actions"]]
    assert seed.states[-1].s >= sc.ego.s + sc.planning.horizon_s - 1e-9
    assert all(
        abs(x.t - (sc.ego.t + i * sc.planning.dt)) < 1e-12 for i, x in enumerate(seed.states)
    )


# ----------------------------------------------------------------------- CommonRoad solutions

ZAM = REPO.parent / "shared" / "scenarios" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml"


def _solution(
    xml: Path,
    out: Path,
    *,
    change_at: float | None = None,
    until: float | None = None,
    point_mass: bool = False,
) -> tuple[Any, float]:
    """A CommonRoad solution written with commonroad-io's own classes: the sbomp optimal plan's
    longitudinal motion at the scenario's time step, on the lane centrelines (with a lane change
    0 -> 1 starting at ``change_at``, lateral motion linear over lane_change_steps dt), states
    up to ``until``. Returns the sbomp scenario and the plan's cost."""
    pytest.importorskip("commonroad")
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.scenario.state import KSState, PMState
    from commonroad.scenario.trajectory import Trajectory

    from sbomp.commonroad import convert_commonroad
    from sbomp.commonroad_solution import _lane_geometry

    cr, pps = CommonRoadFileReader(str(xml)).open()
    sc, report = convert_commonroad(cr, pps, source=str(xml))
    plan = PlanningInstance(sc).plan("st")
    ref, lane_d = _lane_geometry(cr, report)
    duration = sc.planning.lane_change_steps * sc.planning.dt
    t_last = plan.states[-1].t if until is None else until
    states = []
    for k in range(round((t_last - sc.ego.t) / cr.dt) + 1):
        t = sc.ego.t + k * cr.dt
        i = min(int((t - sc.ego.t) / sc.planning.dt + 1e-9), len(plan.actions) - 1)
        x, a = plan.states[i], plan.actions[i].a
        tau = t - x.t
        s, v = x.s + x.v * tau + 0.5 * a * tau * tau, x.v + a * tau
        f = 0.0 if change_at is None else min(max((t - change_at) / duration, 0.0), 1.0)
        lat = (1 - f) * lane_d[0] + f * lane_d[1]
        sc_ = s - 0.5 * sc.vehicle.length
        m = max(min(int(np.searchsorted(ref.cum, sc_, side="right")) - 1, len(ref.heading) - 1), 0)
        h = float(ref.heading[m])
        px = np.interp(sc_, ref.cum, ref.xy[:, 0]) - math.sin(h) * lat
        py = np.interp(sc_, ref.cum, ref.xy[:, 1]) + math.cos(h) * lat
        if point_mass:
            st = PMState(
                position=np.array([px, py]),
                velocity=v * math.cos(h),
                velocity_y=v * math.sin(h),
                time_step=k,
            )
        else:
            st = KSState(
                position=np.array([px, py]),
                steering_angle=0.0,
                velocity=v,
                orientation=h,
                time_step=k,
            )
        states.append(st)
    model = VehicleModel.PM if point_mass else VehicleModel.KS
    pps_sol = PlanningProblemSolution(
        report.planning_problem_id,
        model,
        VehicleType.BMW_320i,
        CostFunction.JB1 if point_mass else CostFunction.SM1,
        Trajectory(0, states),
    )
    sol = Solution(cr.scenario_id, [pps_sol])
    CommonRoadSolutionWriter(sol).write_to_file(
        output_path=str(out.parent), filename=out.name, overwrite=True
    )
    return sc, float(plan.cost)


needs_zam = pytest.mark.skipif(not ZAM.is_file(), reason=f"{ZAM} is not available")


@needs_zam
@pytest.mark.parametrize("point_mass", [False, True])
def test_commonroad_solution_converts_onto_the_corridor(tmp_path: Path, point_mass: bool) -> None:
    from sbomp.commonroad_solution import import_solution
    from sbomp.scenario import scenario_to_dict

    sol = tmp_path / "zam.solution.xml"
    sc, cost = _solution(ZAM, sol, point_mass=point_mass)
    sc2, traj, info = import_solution(ZAM, sol)
    assert sc2 == sc and not info["horizon_fitted"] and info["lane_crossings"] == []
    assert info["station_error_max"] < 1e-9 and info["lateral_offset_max"] < 1e-9
    assert info["vehicle_model"] == ("PM" if point_mass else "KS")
    rep = check_trajectory(scenario_to_dict(sc2), traj)
    assert rep.ok, [str(v) for v in rep.violations]
    assert rep.recomputed_cost == pytest.approx(cost, rel=1e-9)  # the plan's own energy


@needs_zam
def test_commonroad_lane_change_and_early_end(tmp_path: Path) -> None:
    from sbomp.commonroad_solution import import_solution
    from sbomp.scenario import scenario_to_dict

    sol = tmp_path / "change.solution.xml"
    sc, cost = _solution(ZAM, sol, change_at=1.0)
    sc2, traj, info = import_solution(ZAM, sol)
    assert info["lane_crossings"] == pytest.approx([2.0])  # mid-change: the line is crossed
    assert traj["lane_changes"] == [{"t": pytest.approx(1.0), "direction": 1}]
    rep = check_trajectory(scenario_to_dict(sc2), traj)
    assert rep.ok, [str(v) for v in rep.violations]
    assert rep.recomputed_cost == pytest.approx(cost + sc.planning.lane_change_cost, rel=1e-9)
    # into the standing vehicle of lane 1 at once: unsafe
    bad = tmp_path / "unsafe.solution.xml"
    _solution(ZAM, bad, change_at=0.0)
    sc3, traj3, _ = import_solution(ZAM, bad)
    assert "safety" in check_trajectory(scenario_to_dict(sc3), traj3).kinds()
    # a solution that ends at 2.5 s: the problem ends there (terminal cost V_free)
    short = tmp_path / "short.solution.xml"
    _solution(ZAM, short, until=2.5)
    sc4, traj4, info4 = import_solution(ZAM, short)
    assert info4["horizon_fitted"] and sc4.planning.horizon_t == pytest.approx(2.5)
    rep4 = check_trajectory(scenario_to_dict(sc4), traj4)
    assert rep4.ok and rep4.terminal_cost > 0


@needs_zam
def test_commonroad_solutions_audited_from_a_folder(tmp_path: Path) -> None:
    d = tmp_path / "plans"
    d.mkdir()
    for name, change in (("good", 1.0), ("unsafe", 0.0)):
        (d / f"{name}.xml").write_bytes(ZAM.read_bytes())
        _solution(ZAM, d / f"{name}.solution.xml", change_at=change)
    out = tmp_path / "audit"
    assert main(["audit", "--plans", str(d), "--out", str(out), "--jobs", "1", "--quiet"]) == 1
    audit = json.loads((out / "audit.json").read_text())
    good = _row(audit, "good.commonroad")
    unsafe = _row(audit, "unsafe.commonroad")
    assert not good["violations"] and unsafe["violations"][0]["kind"] == "checker"
    assert good["external"]["converted_from"]["format"] == "commonroad-solution"
    assert good["label"] == "commonroad:KS"
    assert good["ratio"] == pytest.approx(good["cost"] / good["c_star"], rel=1e-12)
    assert good["ratio"] >= 1.0 - 1e-9  # a lattice-step motion: the lattice optimum is below
    assert good["ocp"]["ratio"] >= 1.0 - 1e-6
    assert (out / "converted" / "good.trajectory.json").is_file()
    rc = main(
        [
            "import-commonroad-solution",
            str(d / "good.xml"),
            str(d / "good.solution.xml"),
            "--out",
            str(tmp_path / "pair"),
        ]
    )
    assert rc == 0 and (tmp_path / "pair.trajectory.json").is_file()
    assert main(["import-commonroad-solution", str(ZAM), str(d / "nope.xml"), "--out", "x"]) == 2


# ----------------------------------------------------------------------- a property


@st.composite
def _walks(draw: st.DrawFn) -> tuple[dict[str, Any], dict[str, Any]]:
    """A scenario and a random walk on its lattice (random accelerations and lane changes,
    valid or not), up to its first terminal state: a sbomp.plan/1 with its recomputed cost."""
    d = draw(scenario_dicts(max_vehicles=4, max_layers=6, max_horizon_s=60.0))
    p = checker.parse_scenario(d)
    pl, veh = p.planning, p.vehicle
    m_lo, m_hi = checker.accel_range(p)
    dv = pl.da * pl.dt
    ks = [
        k for k in range(0, 200) if veh.a_min - 1e-9 <= (k * dv - p.v0) / pl.dt <= veh.a_max + 1e-9
    ]
    t, s, v, lane, to_lane, progress = p.t0, p.s0, p.v0, p.ego_lane, p.ego_lane, 0
    states = [{"t": t, "s": s, "v": v, "lane": lane, "to_lane": lane}]
    actions = []
    for i in range(60):
        if s >= p.s0 + pl.horizon_s - 1e-9 or t >= p.t0 + pl.horizon_t - 1e-9:
            break
        if i == 0:
            a = (draw(st.sampled_from(ks)) * dv - p.v0) / pl.dt
        else:
            a = draw(st.integers(m_lo, m_hi)) * pl.da
        if v + a * pl.dt < 0:
            a = -v / pl.dt  # keep v >= 0: stop (a lattice speed, k = 0)
        lc = 0
        if progress == 0 and p.lanes > 1:
            lc = draw(st.sampled_from((0, 0, 0, -1, 1)))
            if not 0 <= lane + lc < p.lanes:
                lc = 0
        if lc:
            to_lane, progress = lane + lc, 1
        elif progress:
            progress += 1
        if progress >= pl.lane_change_steps:
            lane, progress = to_lane, 0
        s, v, t = s + v * pl.dt + 0.5 * a * pl.dt**2, v + a * pl.dt, t + pl.dt
        actions.append({"a": a, "lane_change": lc})
        states.append({"t": t, "s": s, "v": v, "lane": lane, "to_lane": to_lane})
    plan = {
        "schema": "sbomp.plan/1",
        "status": "bounded",
        "cost": 0.0,
        "lower_bound": None,
        "heuristic": "walk",
        "epsilon": 1.0,
        "states": states,
        "actions": actions,
    }
    plan["cost"] = checker.check_plan(d, plan).recomputed_cost
    return d, plan


@settings(max_examples=max(10, settings.default.max_examples // 2), deadline=None)
@given(walk=_walks(), split=st.sampled_from((1, 2, 4)))
def test_property_timed_mode_is_the_lattice_mode_off_the_grid(
    walk: tuple[dict[str, Any], dict[str, Any]], split: int
) -> None:
    """The timed continuous mode implements the contract's rules as the lattice mode does: on
    any lattice walk (most of them break some rule) it finds the same kinds of violations
    (but ``lattice``, which it does not judge) and the same cost, whether the walk is given as
    samples or as accelerations split into ``split`` segments per step (whose inner states
    are states too: a speed limit is judged there as well, and a goal reached inside a step
    must end the finer trajectory)."""
    d, plan = walk
    lattice = checker.check_plan(d, plan)
    if not math.isfinite(lattice.recomputed_cost):
        return
    # a step ending within 1e-9 m past a stop line: the lattice mode (exact stations, as the
    # planner) counts a crossing, the timed mode (integrated stations) calls it stopping there
    lights = [float(lt["s"]) for lt in d.get("traffic_lights", [])]
    assume(
        not any(
            0.0 < x["s"] - s_l <= checker.CONTRACT_EPS for x in plan["states"] for s_l in lights
        )
    )
    # a trajectory carries no claim (status, bound): only the plan file is judged on that
    want = lattice.kinds() - {"lattice", "claim"}
    event("violations: " + (", ".join(sorted(want)) or "none"))
    forms = [trajectory_from_states(plan["states"], cost=plan["cost"])]
    forms.append(dict(_accel_form(plan, split), cost=plan["cost"]))
    p = checker.parse_scenario(d)
    for tr in forms:
        inner = timed_plan(tr, d)["states"][:-1]
        if any(
            x["s"] >= p.s0 + p.planning.horizon_s - 1e-9
            or x["t"] >= p.t0 + p.planning.horizon_t - 1e-9
            for x in inner
        ):
            # the goal (or the time horizon) falls inside a lattice step: the finer trajectory
            # would have to stop there (the horizon rule), so it is another motion
            assert "horizon" in check_trajectory(d, tr).kinds()
            continue
        timed = check_trajectory(d, tr)
        # speed limits are judged at every state of a trajectory: a finer one also at the
        # states between the lattice's (where the speed is above a limit inside its zone)
        extra = [v for v in timed.violations if v.kind == "speed_limit"]
        inner_t = {round(x["t"], 9) for x in inner} - {round(x["t"], 9) for x in plan["states"]}
        if "speed_limit" not in want and all(round(v.t or 0.0, 9) in inner_t for v in extra):
            want = want | ({"speed_limit"} if extra else set())
        assert timed.kinds() == want, (
            tr.get("samples") is None,
            [str(v) for v in timed.violations],
            [str(v) for v in lattice.violations],
        )
        assert timed.recomputed_cost == pytest.approx(lattice.recomputed_cost, rel=1e-9, abs=1e-6)

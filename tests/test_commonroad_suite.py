"""Real recorded traffic at scale (GitHub issue 29): CommonRoad solutions out (round trip through
commonroad-io's solution reader), ``audit --suite commonroad:DIR``, the importer's refusals and
left-out lanelets."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("commonroad")

from sbomp.cli import main  # noqa: E402
from sbomp.commonroad import (  # noqa: E402
    _choose_planning_problem,
    _ego_and_corridor,
    _Net,
    import_commonroad,
    read_commonroad,
)
from sbomp.plan import load_plan  # noqa: E402
from sbomp.planner import PlanningInstance  # noqa: E402

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "scenarios" / "commonroad"
FIXTURES = Path(__file__).resolve().parent / "fixtures" / "commonroad"


def _synthetic_xml(tmp: Path) -> Path:
    """The synthetic 3-lane road of tests/test_commonroad.py, written as XML."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "tcr", Path(__file__).resolve().parent / "test_commonroad.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sc, pps = mod.synthetic_scenario()
    return mod._write(sc, pps, tmp / "synthetic.xml")  # type: ignore[no-any-return]


def _corridor(path: Path) -> Any:
    cr, pps = read_commonroad(path)
    _id, pp = _choose_planning_problem(pps, None, str(path))
    ego, cor, _ = _ego_and_corridor(cr, pp, _Net(cr.lanelet_network, str(path)), cr.dt, [])
    return cr, ego, cor


def _round_trip(xml: Path, tmp: Path, plan_file: Path, path: str = "centreline") -> None:
    """Export, read back with commonroad-io, compare with the plan at its states' times:
    exactly on the centreline (``--path centreline``); the tracked path (the default) has the
    plan's speeds exactly and stays within 0.5 m of its stations (CONVENTIONS 69)."""
    from commonroad.common.solution import CommonRoadSolutionReader
    from shapely import Point

    out = tmp / "solution.xml"
    argv = ["export-commonroad", str(xml), str(plan_file), "--out", str(out), "--path", path]
    assert main(argv) == 0
    plan = load_plan(plan_file)
    sol = CommonRoadSolutionReader.open(str(out))
    (pps,) = sol.planning_problem_solutions
    cr, ego, cor = _corridor(xml)
    assert pps.planning_problem_id == min(read_commonroad(xml)[1].planning_problem_dict)
    assert pps.vehicle_model.name == "KS" and pps.trajectory_type.name == "KS"
    states = pps.trajectory.state_list
    steps = [int(s.time_step) for s in states]
    assert steps == list(range(steps[0], steps[-1] + 1))  # every recorded time step
    by_step = {int(s.time_step): s for s in states}
    half = 0.5 * ego.vehicle.length
    checked = 0
    for st in plan.states:
        k = int(round(st.t / cr.dt))
        if abs(k * cr.dt - st.t) > 1e-9 or k not in by_step:
            continue
        x = by_step[k]
        s_ref, _d, _h = cor.ref.project(np.asarray(x.position, dtype=float))
        # positions: the plan's station (front bumper = centre + L/2) along the corridor ...
        tol = 1e-6 if path == "centreline" else 0.5
        assert float(s_ref[0]) + half == pytest.approx(st.s, abs=tol)
        assert float(x.velocity) == pytest.approx(st.v, abs=1e-9)
        # ... on the plan's lane (inside its lanelets) when not mid-change
        if st.lane == st.to_lane and path == "centreline":
            assert cor.lane_polys[st.lane].buffer(1e-6).contains(Point(*x.position))
        checked += 1
    assert checked == len(plan.states) or checked >= 2


def test_solution_round_trip_synthetic(tmp_path: Path) -> None:
    xml = _synthetic_xml(tmp_path)
    assert main(["plan", str(xml), "--json", str(tmp_path / "plan.json")]) == 0
    _round_trip(xml, tmp_path, tmp_path / "plan.json")
    _round_trip(xml, tmp_path, tmp_path / "plan.json", path="tracked")


def test_solution_round_trip_with_a_lane_change(tmp_path: Path) -> None:
    """A plan with a lane change, made by hand on the synthetic scenario's lattice."""
    xml = _synthetic_xml(tmp_path)
    sc, _rep = import_commonroad(xml)
    plan = PlanningInstance(sc).plan("st")
    assert plan.states
    # a lane change towards lane ego+1 from the first state: the search's own plan if it changes
    # lanes, else the checker-free geometric round trip still holds for a synthetic one
    from dataclasses import replace

    from sbomp.plan import PlanAction, PlanState, save_plan

    st = list(plan.states)
    acts = list(plan.actions)
    lane0 = st[0].lane
    target = lane0 + 1 if lane0 + 1 < sc.road.lanes else lane0 - 1
    d = target - lane0
    n_lc = sc.planning.lane_change_steps
    acts[0] = PlanAction(acts[0].a, d)
    for m in range(1, len(st)):
        lane = lane0 if m < n_lc else target
        st[m] = PlanState(st[m].t, st[m].s, st[m].v, lane, target)
    hand = replace(plan, states=tuple(st), actions=tuple(acts))
    save_plan(hand, tmp_path / "lc.json")
    _round_trip(xml, tmp_path, tmp_path / "lc.json", path="tracked")
    _round_trip(xml, tmp_path, tmp_path / "lc.json")
    # mid-change the exported point lies between the two lane centrelines
    from commonroad.common.solution import CommonRoadSolutionReader

    sol = CommonRoadSolutionReader.open(str(tmp_path / "solution.xml"))
    cr, _ego, cor = _corridor(xml)
    k_mid = int(round(st[1].t / cr.dt))
    x = next(
        s for s in sol.planning_problem_solutions[0].trajectory.state_list if s.time_step == k_mid
    )
    _s, lat, _h = cor.ref.project(np.asarray(x.position, dtype=float))
    d_lo = cor.ref.project(np.asarray(cor.lane_centers[min(lane0, target)].coords)[:1])[1][0]
    d_hi = cor.ref.project(np.asarray(cor.lane_centers[max(lane0, target)].coords)[:1])[1][0]
    assert min(d_lo, d_hi) + 0.1 < float(lat[0]) < max(d_lo, d_hi) - 0.1


def test_export_refuses_a_plan_of_another_scenario(tmp_path: Path, capsys: Any) -> None:
    xml = _synthetic_xml(tmp_path)
    assert main(["plan", "builtin:overtake_2_lanes", "--json", str(tmp_path / "p.json")]) == 0
    rc = main(
        ["export-commonroad", str(xml), str(tmp_path / "p.json"), "--out", str(tmp_path / "o.xml")]
    )
    assert rc == 2
    assert "not made for this scenario" in capsys.readouterr().err
    assert not (tmp_path / "o.xml").exists()


@pytest.mark.skipif(not (REAL / "ZAM_Tutorial-1_2_T-1.xml").is_file(), reason="no shared files")
def test_solution_round_trip_real(tmp_path: Path) -> None:
    xml = REAL / "ZAM_Tutorial-1_2_T-1.xml"
    assert main(["plan", str(xml), "--json", str(tmp_path / "plan.json")]) == 0
    _round_trip(xml, tmp_path, tmp_path / "plan.json")


# ----------------------------------------------------------------------------- importer robustness

EXPECTED = {  # file -> (imported?, refusal code or a left-out lanelet that must be reported)
    "XML_commonRoad_minimalExample_2020a.xml": (True, (66, "opposite direction")),
    "test_reading_ks_state.xml": (True, None),
    "test_reading_pm_state.xml": (True, None),  # the zip again, the leader in PM states
    "test_3d_points.xml": (False, "no_planning_problem"),
    "test_reading_obstacles.xml": (False, "no_planning_problem"),
    "test_reading_planning_problem.xml": (False, "empty_network"),
    # road networks of commonroad-dataset-converter 2025.1.0 (maps/README.md): no ego
    **{f.name: (False, "no_planning_problem") for f in (FIXTURES / "maps").glob("*.xml")},
}


def _all_public_files() -> list[Path]:
    files = sorted(FIXTURES.glob("*.xml")) + sorted((FIXTURES / "maps").glob("*.xml"))
    if REAL.is_dir():
        files += sorted(REAL.glob("*.xml"))
    return files


@pytest.mark.parametrize("path", _all_public_files(), ids=lambda p: p.name)
def test_every_public_file_is_imported_or_refused_with_a_reason(path: Path) -> None:
    from sbomp.commonroad import REFUSAL_CODES
    from verification.commonroad_suite import import_one

    res = import_one(str(path), {})
    if not res["ok"]:
        assert res["code"] in REFUSAL_CODES, res  # never an importer bug
        assert res["message"].startswith(str(path))
    want = EXPECTED.get(path.name)
    if want is None:
        return
    assert res["ok"] is want[0], res
    if not want[0]:
        assert res["code"] == want[1]
    elif want[1] is not None:
        assert list(want[1]) in res["left_out"]
        assert any("opposite direction" in w for w in res["warnings"])


def test_refusals_name_the_file_and_the_rule(tmp_path: Path, capsys: Any) -> None:
    from verification.commonroad_suite import import_one

    bad = tmp_path / "broken.xml"
    bad.write_text("<commonRoad><lanelet id='1'>")
    res = import_one(str(bad), {})
    assert (res["ok"], res["code"]) == (False, "unreadable")
    assert main(["import-commonroad", str(bad), "--out", str(tmp_path / "o.json")]) == 2
    assert "broken.xml: not a readable CommonRoad file" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()
    res = import_one(str(FIXTURES / "test_reading_ks_state.xml"), {"bogus": 1.0})
    assert (res["ok"], res["code"]) == (False, "bad_option")


def test_import_options_reach_the_scenario(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    args = [
        "--dt",
        "0.5",
        "--da",
        "0.25",
        "--time-headway",
        "0.8",
        "--gap-min",
        "3",
        "--horizon-s",
        "60",
    ]
    xml = FIXTURES / "test_reading_ks_state.xml"
    assert main(["import-commonroad", str(xml), "--out", str(out), *args]) == 0
    p = json.loads(out.read_text())["planning"]
    assert (p["dt"], p["da"], p["time_headway"], p["gap_min"], p["horizon_s"]) == (
        0.5,
        0.25,
        0.8,
        3.0,
        60.0,
    )


def test_suite_spec_parsing(tmp_path: Path) -> None:
    from verification.commonroad_suite import parse_spec

    folder, opts = parse_spec(f"commonroad:{FIXTURES}:dt=0.5,time-headway=0")
    assert folder == FIXTURES and opts == {"dt": 0.5, "time_headway": 0.0}
    with pytest.raises(ValueError, match="unknown import option"):
        parse_spec(f"commonroad:{FIXTURES}:speed=3")
    with pytest.raises(ValueError, match="not a folder"):
        parse_spec(f"commonroad:{tmp_path / 'nope'}")


# ----------------------------------------------------------------------------- audit of a folder


def _audit(folder: Path, out: Path) -> dict[str, Any]:
    argv = ["audit", "--suite", f"commonroad:{folder}", "--heuristics", "st", "--no-plots",
            "--jobs", "1", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "audit.json").read_text())  # type: ignore[no-any-return]


def test_audit_suite_of_the_fixtures(tmp_path: Path) -> None:
    folder = tmp_path / "cr"
    shutil.copytree(FIXTURES, folder)
    (folder / "broken.xml").write_text("not xml")
    audit = _audit(folder, tmp_path / "out")
    c = audit["commonroad"]["counts"]
    assert c["files"] == 7 and c["imported"] == 3
    assert c["refused"] == {"no_planning_problem": 2, "empty_network": 1, "unreadable": 1}
    assert c["planned"] + sum(c["infeasible"].values()) + sum(c["other"].values()) == 3
    files = {f["file"]: f for f in audit["commonroad"]["files"]}
    assert files["broken.xml"]["code"] == "unreadable"
    assert any(
        "opposite direction" in w
        for w in files["XML_commonRoad_minimalExample_2020a.xml"]["warnings"]
    )
    for f in files.values():
        if f["ok"] and f["plan"]["status"] == "infeasible":
            assert f["plan"]["reason"] in ("unsafe_start", "limit_unreachable", "search_exhausted")
    # the intersection: the ego (15 m/s, 27 m before a red stop line) cannot stop in time;
    # the zip merge: the leader's recorded orientations after t0 are its speeds (10.97 rad), so
    # only its first state is kept (warned): a standing car 10.25 m ahead, 0.02 m inside the
    # headway rule, too close to stop behind even without the headway term
    mini = files["XML_commonRoad_minimalExample_2020a.xml"]["plan"]
    assert (mini["status"], mini["reason"]) == ("infeasible", "search_exhausted")
    assert mini["relaxation"]["found"]["kind"] == "drop_light"
    # the same start with the leader's PM states: it drives on (11 m/s), so headway 0 is enough
    for name, fix in (("test_reading_ks_state.xml", "drop_vehicle"),
                      ("test_reading_pm_state.xml", "no_time_headway")):  # fmt: skip
        zip_ = files[name]["plan"]
        assert (zip_["status"], zip_["reason"]) == ("infeasible", "unsafe_start")
        assert zip_["relaxation"]["found"]["kind"] == fix
    assert any("turned more than" in w for w in files["test_reading_ks_state.xml"]["warnings"])
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "## CommonRoad files" in summary and "refused (unreadable)" in summary
    page = (tmp_path / "out" / "report.html").read_text()
    section = page[page.index('<h2 id="commonroad">') : page.index("<h2>Summary table</h2>")]
    assert "<b>7</b> files, <b>3</b> imported" in section
    assert "no_planning_problem <b>2</b>" in section and "unreadable <b>1</b>" in section
    assert section.count('<tr class="bad">') == 4 + sum(c["infeasible"].values())
    assert "lanelets left out (opposite direction): 66" in section
    assert "feasible without light 87" in section and "refused (unreadable)" in section
    assert "feasible without light 87" in summary
    # resumable: a second run reuses every finished scenario
    again = _audit(folder, tmp_path / "out")
    assert again["commonroad"]["counts"] == c
    assert again["summary"]["reused_scenarios"] == audit["summary"]["scenarios"]


@pytest.mark.skipif(not REAL.is_dir(), reason="the shared CommonRoad folder is absent")
def test_audit_suite_of_the_shared_folder(tmp_path: Path) -> None:
    audit = _audit(REAL, tmp_path / "out")
    c = audit["commonroad"]["counts"]
    n = len(list(REAL.glob("*.xml")))
    assert c["files"] == n and c["imported"] + sum(c["refused"].values()) == n
    files = {f["file"]: f for f in audit["commonroad"]["files"]}
    us101 = files.get("USA_US101-4_1_T-1.xml")
    if us101 is not None:  # infeasible at the default lattice, with its reason
        assert us101["plan"]["status"] == "infeasible"
        assert us101["plan"]["reason"] == "search_exhausted"
        assert c["infeasible"].get("search_exhausted", 0) >= 1
    for f in files.values():
        if f["ok"] and f["plan"]["status"] in ("optimal", "bounded"):
            assert f["plan"]["checker_ok"] is True


# ----------------------------------------------------------------------------- plan / simulate DIR


def test_plan_a_folder_is_resumable(tmp_path: Path, capsys: Any) -> None:
    folder = tmp_path / "in"
    shutil.copytree(FIXTURES, folder)
    assert main(["scenarios", "export", "overtake_2_lanes", "--out", str(folder / "ot.json")]) == 0
    out = tmp_path / "plans"
    argv = ["plan", str(folder), "--json", str(out), "--explain-seconds", "5"]
    assert main(argv) == 1  # three files are infeasible
    text = capsys.readouterr().out
    assert "test_3d_points.xml: refused (no_planning_problem)" in text
    assert "reason: search_exhausted" in text and "feasible without light 87" in text
    assert "counts: infeasible:search_exhausted 1, infeasible:unsafe_start 2, optimal 1" in text
    index = json.loads((out / "index.json").read_text())
    assert index["ot.json"]["status"] == "optimal"
    assert index["test_reading_planning_problem.xml"]["code"] == "empty_network"
    plan = load_plan(out / "XML_commonRoad_minimalExample_2020a.plan.json")
    assert plan.reason is not None and plan.reason["details"]["relaxation"]["found"]
    # the plan checks against the scenario written beside it
    assert main(["check", str(out / "ot.scenario.json"), str(out / "ot.plan.json")]) == 0
    capsys.readouterr()
    assert main(argv) == 1
    assert capsys.readouterr().out.count("(reused)") == 4


def test_simulate_a_folder(tmp_path: Path, capsys: Any) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    shutil.copy(FIXTURES / "test_3d_points.xml", folder)
    assert main(["scenarios", "export", "overtake_2_lanes", "--out", str(folder / "ot.json")]) == 0
    argv = ["simulate", str(folder), "--duration", "3", "--no-plots", "--quiet",
            "--out", str(tmp_path / "sim")]  # fmt: skip
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "test_3d_points.xml: refused (no_planning_problem)" in captured.err
    assert (tmp_path / "sim" / "overtake_2_lanes" / "simulation.json").is_file()


# --------------------------------------- exported solutions judged by the drivability checker


def _drivability_python() -> str:
    """An interpreter that runs commonroad-drivability-checker (``SBOMP_DRIVABILITY_PYTHON``,
    else this one), or a skip saying why none does."""
    import os
    import subprocess
    import sys

    py = os.environ.get("SBOMP_DRIVABILITY_PYTHON", sys.executable)
    probe = "import commonroad_dc.feasibility.feasibility_checker"
    r = subprocess.run([py, "-c", probe], capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["?"])[-1]
        pytest.skip(f"commonroad-drivability-checker not usable with {py}: {last}")
    return py


def _drivability(py: str, xml: Path, solution: Path) -> tuple[int, dict[str, Any]]:
    import subprocess

    script = Path(__file__).resolve().parents[1] / "verification" / "drivability.py"
    r = subprocess.run([py, str(script), str(xml), str(solution)], capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr
    return r.returncode, json.loads(r.stdout)


def _planted(solution: Path, out: Path) -> Path:
    """The solution with its sixth state moved 3 m sideways (no vehicle jumps so)."""
    import xml.etree.ElementTree as ET

    tree = ET.parse(solution)
    y = tree.getroot().findall(".//ksState")[5].find("y")
    assert y is not None and y.text is not None
    y.text = str(float(y.text) + 3.0)
    tree.write(out)
    return out


@pytest.mark.skipif(not REAL.is_dir(), reason="shared CommonRoad scenarios absent")
@pytest.mark.parametrize(
    "name",
    ["ZAM_Tutorial-1_2_T-1", "DEU_A9-3_1_T-1", "USA_Peach-4_8_T-1"],
)
def test_exported_real_plans_are_drivable(tmp_path: Path, name: str) -> None:
    """Plans of real files, exported (KS model, BMW 320i), pass the drivability checker's
    trajectory feasibility; one state moved 3 m sideways does not (CONVENTIONS 68)."""
    py = _drivability_python()
    xml = REAL / f"{name}.xml"
    plan, sol = tmp_path / f"{name}.plan.json", tmp_path / f"{name}.solution.xml"
    assert main(["plan", str(xml), "--json", str(plan)]) == 0
    assert main(["export-commonroad", str(xml), str(plan), "--out", str(sol)]) == 0
    code, verdict = _drivability(py, xml, sol)
    assert code == 0 and verdict["ok"], (name, verdict)
    # on the centreline the polyline's corners (USA_Peach) are not drivable, and the start is
    # the lane centre, not the recorded position (DEU_A9: 0.916 m off; CONVENTIONS 69)
    argv = ["export-commonroad", str(xml), str(plan), "--out", str(sol), "--path", "centreline"]
    assert main(argv) == 0
    code, verdict = _drivability(py, xml, sol)
    assert (code == 0) is (name == "ZAM_Tutorial-1_2_T-1"), (name, verdict)
    code, verdict = _drivability(py, xml, _planted(sol, tmp_path / "planted.xml"))
    assert code == 1 and not verdict["problems"][0]["feasible"], (name, verdict)


def test_exported_synthetic_plan_is_drivable(tmp_path: Path) -> None:
    py = _drivability_python()
    xml = _synthetic_xml(tmp_path)
    assert main(["plan", str(xml), "--json", str(tmp_path / "plan.json")]) == 0
    _round_trip(xml, tmp_path, tmp_path / "plan.json", path="tracked")
    code, verdict = _drivability(py, xml, tmp_path / "solution.xml")
    assert code == 0 and verdict["ok"], verdict
    code, verdict = _drivability(py, xml, _planted(tmp_path / "solution.xml", tmp_path / "p.xml"))
    assert code == 1 and not verdict["problems"][0]["feasible"], verdict


def test_exported_lane_change_is_drivable_when_tracked(tmp_path: Path) -> None:
    """The hand-made lane change: on the centreline (a linear blend; the heading jumps at its
    ends, and the road's corner) not drivable; tracked drivable (CONVENTIONS 69)."""
    py = _drivability_python()
    xml = _synthetic_xml(tmp_path)
    test_solution_round_trip_with_a_lane_change(tmp_path)  # writes lc.json, solution.xml
    code, verdict = _drivability(py, xml, tmp_path / "solution.xml")  # --path centreline
    assert code == 1 and not verdict["problems"][0]["feasible"], verdict
    sol = tmp_path / "tracked.xml"
    assert main(["export-commonroad", str(xml), str(tmp_path / "lc.json"), "--out", str(sol)]) == 0
    code, verdict = _drivability(py, xml, sol)
    assert code == 0 and verdict["ok"], verdict

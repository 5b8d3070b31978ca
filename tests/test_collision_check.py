"""verification/collision.py (issue 29): the separating-axis test agrees with shapely on random
rectangles; a constructed collision with an exported trajectory is found at the right time
steps, an obstacle under the start is reported apart; tracked exports of real plans (the shared
files, where present, and a synthetic roundabout whose plan yields) collide with nothing."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from verification.collision import (
    _convex_hull,
    polygon_circle_overlap,
    polygons_overlap,
    rectangle,
)

HERE = Path(__file__).resolve().parent
REAL = HERE.parents[0].parent / "shared" / "scenarios" / "commonroad"
PLANNED_REAL = ("DEU_A9-3_1_T-1.xml", "USA_Peach-4_8_T-1.xml", "ZAM_Tutorial-1_2_T-1.xml")

coord = st.floats(-20.0, 20.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
size = st.floats(0.2, 10.0, allow_nan=False)


rect = st.tuples(coord, coord, angle, size, size)


@given(rect, rect)
def test_rectangles_agree_with_shapely(ra: tuple[float, ...], rb: tuple[float, ...]) -> None:
    shapely = pytest.importorskip("shapely")
    a, b = rectangle(*ra), rectangle(*rb)
    pa, pb = shapely.Polygon(a), shapely.Polygon(b)
    if abs(pa.distance(pb)) < 1e-7 and not pa.intersects(pb):
        return  # touching within rounding: either answer is right
    assert polygons_overlap(a, b) == pa.intersects(pb)


def test_separating_axis_cases() -> None:
    a = rectangle(0.0, 0.0, 0.0, 4.0, 2.0)
    assert polygons_overlap(a, rectangle(3.9, 0.0, 0.0, 4.0, 2.0))
    assert not polygons_overlap(a, rectangle(4.1, 0.0, 0.0, 4.0, 2.0))
    # a diamond beside a corner: the bounding boxes overlap, an edge normal separates them
    diamond = rectangle(2.5, 1.5, math.pi / 4, 1.0, 1.0)
    assert not polygons_overlap(a, diamond)
    assert polygons_overlap(a, rectangle(2.3, 1.3, math.pi / 4, 1.0, 1.0))
    assert polygon_circle_overlap(a, np.array([2.5, 0.0]), 0.6)
    assert not polygon_circle_overlap(a, np.array([2.5, 1.5]), 0.6)  # off the corner (0.71 m)
    assert polygon_circle_overlap(a, np.array([2.4, 1.4]), 0.6)


def test_convex_hull_of_a_non_convex_polygon() -> None:
    l_shape = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4], [0, 0]], dtype=float)
    hull = _convex_hull(l_shape)
    assert len(hull) == 5 and {tuple(p) for p in hull} == {(0, 0), (4, 0), (4, 1), (1, 4), (0, 4)}
    # conservative: a box in the L's notch touches the hull, not the L
    assert polygons_overlap(hull, rectangle(2.5, 2.5, 0.0, 0.5, 0.5))


def _roundabout_builder() -> Any:
    spec = importlib.util.spec_from_file_location("_rb", HERE / "test_commonroad_roundabout.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._roundabout


def _plan_and_export(xml: Path, out: Path) -> Path:
    from sbomp.commonroad import import_commonroad
    from sbomp.commonroad_export import export_solution
    from sbomp.planner import PlanningInstance

    sc, _rep = import_commonroad(xml)
    plan = PlanningInstance(sc).plan("st")
    assert plan.status == "optimal"
    export_solution(xml, plan, out)
    return out


def _with_parked_car(xml: Path, out: Path, x: float, y: float, psi: float) -> Path:
    """The scenario with one more obstacle: a parked car (4.5 m x 1.8 m) at (x, y)."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import InitialState

    sc, pps = CommonRoadFileReader(str(xml)).open()
    parked = InitialState(time_step=0, position=np.array([x, y]), orientation=psi, velocity=0.0,
                          acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    shape = RectObstacleShape(width=1.8, length=4.5)
    sc.add_objects(StaticObstacle(99, ObstacleType.PARKED_VEHICLE, shape, parked))
    CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                         tags=set(), file_format=FileFormat.XML).write_to_file(
        str(out), OverwriteExistingFile.ALWAYS, check_validity=False
    )  # fmt: skip
    return out


def test_constructed_collision_is_found(tmp_path: Path) -> None:
    pytest.importorskip("commonroad")
    from commonroad.common.solution import CommonRoadSolutionReader

    from verification.collision import check, main

    xml = _roundabout_builder()(tmp_path / "ZAM_Ring-2.xml", True)
    sol = _plan_and_export(xml, tmp_path / "solution.xml")
    clean = check(str(xml), str(sol))
    assert clean["ok"] and clean["problems"][0]["collisions"] == []
    states = CommonRoadSolutionReader.open(str(sol)).planning_problem_solutions[0].trajectory
    sl = list(states.state_list)
    k = len(sl) // 2
    p, psi = np.asarray(sl[k].position, dtype=float), float(sl[k].orientation)
    hit = check(str(_with_parked_car(xml, tmp_path / "hit.xml", p[0], p[1], psi)), str(sol))
    steps = [c["time_step"] for c in hit["problems"][0]["collisions"]]
    assert not hit["ok"] and int(sl[k].time_step) in steps
    assert main([str(tmp_path / "hit.xml"), str(sol), "--json", str(tmp_path / "v.json")]) == 1
    assert json.loads((tmp_path / "v.json").read_text())["problems"][0]["collisions"]
    assert {c["obstacle"] for c in hit["problems"][0]["collisions"]} == {99}
    # the same car 3 m to the side of the path (the ego is 1.61 m wide, the car 1.8 m): clear
    side = np.array([-math.sin(psi), math.cos(psi)]) * 3.0
    miss = _with_parked_car(xml, tmp_path / "miss.xml", p[0] + side[0], p[1] + side[1], psi)
    assert check(str(miss), str(sol))["ok"]
    assert main([str(miss), str(sol)]) == 0
    # under the start: reported apart, not a collision of the plan
    p0 = np.asarray(sl[0].position, dtype=float)
    start = _with_parked_car(xml, tmp_path / "start.xml", p0[0], p0[1], float(sl[0].orientation))
    res = check(str(start), str(sol))
    assert res["ok"] and res["problems"][0]["start_overlaps"] == [99]


@pytest.mark.parametrize("name", PLANNED_REAL)
def test_tracked_exports_of_real_plans_collide_with_nothing(tmp_path: Path, name: str) -> None:
    pytest.importorskip("commonroad")
    if not (REAL / name).is_file():
        pytest.skip("the shared CommonRoad folder is absent")
    from verification.collision import check

    sol = _plan_and_export(REAL / name, tmp_path / "solution.xml")
    res = check(str(REAL / name), str(sol))
    assert res["ok"], res["problems"][0]["collisions"][:5]

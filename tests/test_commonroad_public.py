"""Public CommonRoad files that once broke the importer (issue 29, item 4): regression tests.

The files are in tests/fixtures/commonroad/public/ (PROVENANCE.md names each one's source and
licence); each test pins the behaviour the fix gave.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("commonroad")

PUBLIC = Path(__file__).resolve().parent / "fixtures" / "commonroad" / "public"


@pytest.mark.parametrize("path", sorted(PUBLIC.glob("*.xml")), ids=lambda p: p.name)
def test_public_regression_files_import_or_refuse_with_a_reason(path: Path) -> None:
    from sbomp.commonroad import REFUSAL_CODES
    from verification.commonroad_suite import import_one

    res = import_one(str(path), {})
    if not res["ok"]:
        assert res["code"] in REFUSAL_CODES, res
        assert res["message"].startswith(str(path))


def test_states_without_a_position_are_left_out_with_a_warning() -> None:
    """CommonRoad lateral states (distance, curvature; no position) cannot be placed on the map:
    they are left out and counted; the leader keeps its positioned initial state (a single
    state with a speed: extrapolated one second at that speed)."""
    from sbomp.commonroad import import_commonroad

    sc, rep = import_commonroad(PUBLIC / "test_reading_lateral_state.xml")
    unplaced = [w for w in rep.warnings if "3 recorded state(s) have no position" in w]
    assert unplaced and unplaced[0].startswith("obstacle 1:"), rep.warnings
    (leader,) = sc.others
    assert leader.id == "1"
    a, b = leader.trajectory
    assert b.t - a.t == pytest.approx(1.0)
    assert b.s - a.s == pytest.approx(10.966316, abs=1e-6)  # its recorded speed [m/s] x 1 s


def test_an_obstacle_with_no_positioned_state_is_an_error() -> None:
    """An obstacle none of whose states has a position cannot be placed: a ValueError, which
    the importer turns into the refusal ``bad_obstacle`` naming the obstacle (it is not planned
    as if the obstacle were absent)."""
    from sbomp.commonroad import _obstacle_states

    class _State:
        time_step = 0
        velocity = 3.0

    class _Obstacle:
        initial_state = _State()
        prediction = None

    with pytest.raises(ValueError, match="none of its 1 recorded state"):
        _obstacle_states(_Obstacle())


def test_the_egos_own_recording_is_recognised(tmp_path: Path) -> None:
    """A file that keeps the ego's recording among its obstacles (commonroad-crime's
    OSC_CutIn-1_2_T-1: planning problem 3 and obstacle 3, same start): that obstacle is the ego,
    skipped with a warning, and its length is the ego's; an obstacle of another id at the same
    place stays an obstacle (dropped as overlapping the ego, warned)."""
    import numpy as np
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import InitialState

    from sbomp.commonroad import import_commonroad

    def with_recording(oid: int, name: str) -> Path:
        sc, pps = CommonRoadFileReader(str(PUBLIC / "test_reading_lateral_state.xml")).open()
        st0 = pps.planning_problem_dict[29].initial_state
        rec = InitialState(time_step=0, position=np.array(st0.position), velocity=0.0,
                           orientation=float(st0.orientation), acceleration=0.0,
                           yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
        shape = RectObstacleShape(width=1.9, length=4.9)
        sc.add_objects(StaticObstacle(oid, ObstacleType.CAR, shape, rec))
        out = tmp_path / name
        CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                             tags=set(), file_format=FileFormat.XML).write_to_file(
            str(out), OverwriteExistingFile.ALWAYS, check_validity=False
        )  # fmt: skip
        return out

    sc, rep = import_commonroad(with_recording(29, "own.xml"))
    assert any(w.startswith("obstacle 29 is the ego's own recording") for w in rep.warnings)
    assert sc.vehicle.length == pytest.approx(4.9)
    assert "29" not in {o.id for o in sc.others} and "29" not in rep.vehicles_overlapping
    sc2, rep2 = import_commonroad(with_recording(77, "other.xml"))
    assert "77" in rep2.vehicles_overlapping
    assert not any("own recording" in w for w in rep2.warnings)


def test_polygon_obstacle_in_map_coordinates_is_placed_at_its_centroid(tmp_path: Path) -> None:
    """A static obstacle whose polygon is given in the map's coordinates with its state at the
    origin (the convention of the road-boundary polygons of commonroad-io's
    ZAM_Loading_Bay-1_1_T-1, here for a parked car): its centre is the polygon's area
    centroid, in both coordinates. It used to take the mean x of the (closed, first vertex
    repeated) vertex list and y of the state: a car in the left lane put in the right one."""
    import numpy as np
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )
    from commonroad.common.util import Interval
    from commonroad.geometry.obstacle_shapes.polygon_obstacle_shape import PolygonObstacleShape
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState

    from sbomp.commonroad import import_commonroad

    w = 3.5

    def lane(lid: int, y: float, **kw: object) -> Lanelet:
        x = np.linspace(0.0, 300.0, 31)
        c = np.stack([x, np.full_like(x, y)], axis=1)
        return Lanelet(c + [0, w / 2], c, c - [0, w / 2], lid,
                       lanelet_type={LaneletType.HIGHWAY}, **kw)  # fmt: skip

    net = LaneletNetwork.create_from_lanelet_list([
        lane(1, 0.0, adjacent_left=2, adjacent_left_same_direction=True),
        lane(2, w, adjacent_right=1, adjacent_right_same_direction=True),
    ])  # fmt: skip
    sc = Scenario(0.1)
    sc.add_objects(net)
    verts = np.array([[98.0, 2.6], [102.0, 2.6], [102.0, 4.4], [98.0, 4.4], [98.0, 2.6]])
    origin = InitialState(time_step=0, position=np.array([0.0, 0.0]), orientation=0.0,
                          velocity=0.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    sc.add_objects(
        StaticObstacle(5, ObstacleType.PARKED_VEHICLE, PolygonObstacleShape(verts), origin)
    )
    ego = InitialState(time_step=0, position=np.array([20.0, 0.0]), orientation=0.0,
                       velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    pps = PlanningProblemSet(
        [PlanningProblem(1, ego, GoalRegion([CustomState(time_step=Interval(0, 50))]))]
    )
    path = tmp_path / "ZAM_Polygon-1_1_T-1.xml"
    CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                         tags=set(), file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS, check_validity=False
    )  # fmt: skip
    result, _rep = import_commonroad(path)
    (car,) = result.others
    (sample,) = car.trajectory
    assert (sample.lane, sample.s, car.length) == (1, pytest.approx(102.0), pytest.approx(4.0))

"""Set-based predictions (CommonRoad's *_S-* scenarios; issue 29, item 4): an obstacle whose
future is a set of occupancies per time step cannot be one sbomp trajectory. On the corridor the
file is refused ``unsupported_prediction`` (it used to be planned with the obstacle at its
initial speed, inside a set that also holds slower futures); off the corridor it is dropped."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")

W = 3.5  # m, lane width


def _set_based(path: Path, y_obstacle: float) -> Path:
    """Two lanes (x 0..300 m); the ego at x = 20 m, 10 m/s; obstacle 5 at x = 60 m, y =
    ``y_obstacle``, 10 m/s now, later anywhere between 6 and 14 m/s (occupancy sets, 5 s)."""
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )
    from commonroad.common.util import Interval
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import SetBasedPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState
    from shapely import Point

    def lane(lid: int, y: float, **kw: object) -> Lanelet:
        x = np.linspace(0.0, 300.0, 31)
        c = np.stack([x, np.full_like(x, y)], axis=1)
        return Lanelet(c + [0, W / 2], c, c - [0, W / 2], lid,
                       lanelet_type={LaneletType.HIGHWAY}, **kw)  # fmt: skip

    net = LaneletNetwork.create_from_lanelet_list([
        lane(1, 0.0, adjacent_left=2, adjacent_left_same_direction=True),
        lane(2, W, adjacent_right=1, adjacent_right_same_direction=True),
    ])  # fmt: skip
    sc = Scenario(0.1)
    sc.add_objects(net)
    occ = {}
    for k in range(1, 51):
        lo, hi = 60.0 + 0.6 * k, 60.0 + 1.4 * k  # centre between 6 and 14 m/s
        occ[k] = RectOccupancy(rect_center=Point(0.5 * (lo + hi), y_obstacle), width=1.8,
                               length=hi - lo + 4.5, orientation=0.0)  # fmt: skip
    init = InitialState(time_step=0, position=np.array([60.0, y_obstacle]), orientation=0.0,
                        velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    shape = RectObstacleShape(width=1.8, length=4.5)
    sc.add_objects(DynamicObstacle(5, ObstacleType.CAR, shape, init, SetBasedPrediction(1, occ)))
    ego = InitialState(time_step=0, position=np.array([20.0, 0.0]), orientation=0.0,
                       velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    pps = PlanningProblemSet(
        [PlanningProblem(1, ego, GoalRegion([CustomState(time_step=Interval(0, 50))]))]
    )
    CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                         tags=set(), file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS, check_validity=False
    )  # fmt: skip
    return path


def test_set_based_prediction_on_the_corridor_is_refused(tmp_path: Path) -> None:
    from sbomp.commonroad import REFUSAL_CODES, CommonRoadImportError, import_commonroad

    with pytest.raises(CommonRoadImportError, match="obstacle 5 has a set-based prediction") as e:
        import_commonroad(_set_based(tmp_path / "ZAM_Set-1_1_S-1.xml", 0.0))
    assert e.value.code == "unsupported_prediction" and e.value.code in REFUSAL_CODES


def test_set_based_prediction_off_the_corridor_is_dropped(tmp_path: Path) -> None:
    from sbomp.commonroad import import_commonroad

    sc, rep = import_commonroad(_set_based(tmp_path / "ZAM_Set-1_2_S-1.xml", 40.0))
    assert not sc.others and "5" in rep.vehicles_dropped

"""A roundabout (issue 29, item 3): the corridor runs entry -> ring -> exit, and a car that
circulates (on the corridor near the exit, off it on the far side of the ring, on it again at
the entry) becomes one vehicle per stay; the later stay waits at its entry point until it enters,
so the ego yields to it. One track would have interpolated a car driving backwards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("commonroad")

W, R, DT = 3.5, 20.0, 0.1  # lane width [m], ring radius [m], recording step [s]


def _along(lid: int, c: np.ndarray, **kw: Any) -> Any:
    from commonroad.scenario.lanelet import Lanelet, LaneletType

    tangent = np.gradient(c, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    left, right = c + normal * W / 2, c - normal * W / 2
    return Lanelet(left, c, right, lid, lanelet_type={LaneletType.URBAN}, **kw)


def _roundabout(path: Path, circulating: bool) -> Path:
    """Ring of 4 quarter lanelets 11-14 (counter-clockwise from the south point), entry 20 from
    the west along y = -R into 11, exit 30 to the west along y = +R out of 12; the ego on the
    entry at x = -60 m, 8 m/s, goal: the exit. The circulating car starts at 100 deg (on 13,
    beside the exit's start), 6 m/s, for 12 s."""
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )
    from commonroad.common.util import Interval
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import LaneletNetwork
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    q = np.pi / 2
    succ = {11: [12], 12: [13, 30], 13: [14], 14: [11]}
    pred = {11: [14, 20], 12: [11], 13: [12], 14: [13]}
    lls = []
    for k, lid in enumerate((11, 12, 13, 14)):
        a = np.linspace(-q + k * q, k * q, 19)
        ring = np.stack([R * np.cos(a), R * np.sin(a)], axis=1)
        lls.append(_along(lid, ring, successor=succ[lid], predecessor=pred[lid]))
    x = np.linspace(-150.0, 0.0, 16)
    lls.append(_along(20, np.stack([x, np.full_like(x, -R)], axis=1), successor=[11]))
    x = np.linspace(0.0, -150.0, 16)
    lls.append(_along(30, np.stack([x, np.full_like(x, R)], axis=1), predecessor=[12]))
    net = LaneletNetwork.create_from_lanelet_list(lls)
    sc = Scenario(DT)
    sc.add_objects(net)
    if circulating:
        ang = np.radians(100.0) + 6.0 / R * np.arange(121) * DT
        st = [
            CustomState(time_step=k, position=np.array([R * np.cos(a), R * np.sin(a)]),
                        orientation=float(a + q), velocity=6.0)
            for k, a in enumerate(ang)
        ]  # fmt: skip
        init = InitialState(time_step=0, position=st[0].position, velocity=6.0,
                            orientation=st[0].orientation, acceleration=0.0, yaw_rate=0.0,
                            slip_angle=0.0)  # fmt: skip
        shape = RectObstacleShape(width=1.8, length=4.0)
        pred_ = TrajectoryPrediction(Trajectory(1, st[1:]), shape)
        sc.add_objects(DynamicObstacle(5, ObstacleType.CAR, shape, init, pred_))
    ego = InitialState(time_step=0, position=np.array([-60.0, -R]), orientation=0.0,
                       velocity=8.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    area = net.find_lanelet_by_id(30).polygon
    goal = GoalRegion([CustomState(time_step=Interval(0, 150), position=area)], {0: [30]})
    pps = PlanningProblemSet([PlanningProblem(1, ego, goal)])
    CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                         tags=set(), file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS, check_validity=False
    )  # fmt: skip
    return path


def test_roundabout_corridor_runs_entry_ring_exit(tmp_path: Path) -> None:
    from sbomp.commonroad import import_commonroad

    sc, rep = import_commonroad(_roundabout(tmp_path / "ZAM_Ring-1.xml", False))
    assert rep.lanelets == ((20, 11, 12, 30),)
    assert sc.road.lanes == 1 and not sc.others
    assert any("lanelet 11 also continues lanelet(s) [14]" in w for w in rep.warnings)
    assert (14, "crossing") in rep.left_out and (13, "not adjacent") in rep.left_out


def test_circulating_car_is_one_vehicle_per_stay_and_the_ego_yields(tmp_path: Path) -> None:
    from sbomp.commonroad import import_commonroad
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import scenario_to_dict
    from verification.checker import check_plan

    sc, rep = import_commonroad(_roundabout(tmp_path / "ZAM_Ring-2.xml", True))
    cars = {o.id: o.trajectory for o in sc.others}
    assert set(cars) == {"5", "5.2"}, rep.warnings
    assert any("one vehicle per stay (5, 5.2)" in w for w in rep.warnings)
    for traj in cars.values():  # no car drives backwards along the corridor
        assert all(b.s >= a.s - 1e-9 for a, b in zip(traj, traj[1:], strict=False))
    first, entry = cars["5.2"][0], cars["5.2"][1]
    assert first.t == sc.ego.t and first.s == entry.s and entry.t > 5.0  # waits, then enters
    assert cars["5"][0].s > 200.0  # beside the exit at t0, then gone round the ring
    plan = PlanningInstance(sc).plan("st")
    assert plan.status == "optimal"
    assert check_plan(scenario_to_dict(sc), plan.to_dict()).ok
    t_pass = next(x.t for x in plan.states if x.s >= entry.s)
    assert t_pass >= entry.t  # the ego reaches the entry point only after the car has entered

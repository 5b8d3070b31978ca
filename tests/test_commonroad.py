"""CommonRoad import (GitHub issue 7): a synthetic scenario built with commonroad-io imports to
exactly the expected corridor, stations and light phases; the real files in
``../shared/scenarios/commonroad/`` import fast, plan and pass the independent checker."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("commonroad")

from sbomp.commonroad import (  # noqa: E402
    CommonRoadImportError,
    cli_import,
    import_commonroad,
)
from sbomp.planner import PlanningInstance  # noqa: E402
from sbomp.scenario import ScenarioError, load_scenario, scenario_to_dict  # noqa: E402

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "scenarios" / "commonroad"
REAL_FILES = (
    "USA_US101-4_1_T-1.xml",
    "DEU_A9-3_1_T-1.xml",
    "USA_Peach-4_8_T-1.xml",
    "ZAM_Tutorial-1_2_T-1.xml",
)
DT = 0.1  # s, the synthetic recording's time step
W = 3.5  # m, lane width
L_CAR, W_CAR = 4.0, 1.8  # m


# ----------------------------------------------------------------------------- builders


def _lanelet(lid: int, x0: float, x1: float, y: float, **kw: Any) -> Any:
    """A straight lanelet along x from x0 to x1 [m], centre at y [m], width W."""
    x = np.linspace(x0, x1, int(round((x1 - x0) / 10.0)) + 1)
    return _lanelet_along(lid, np.stack([x, np.full_like(x, y)], axis=1), **kw)


def _lanelet_along(lid: int, c: np.ndarray, **kw: Any) -> Any:
    """A lanelet of width W around the centreline ``c`` (n, 2) [m]."""
    from commonroad.scenario.lanelet import Lanelet, LaneletType

    tangent = np.gradient(c, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    left, right = c + normal * W / 2, c - normal * W / 2
    return Lanelet(left, c, right, lid, lanelet_type={LaneletType.HIGHWAY}, **kw)


def _states(xs: np.ndarray, ys: np.ndarray, v: float, first_step: int = 0) -> list[Any]:
    from commonroad.scenario.state import CustomState

    psi = np.arctan2(np.gradient(ys), np.gradient(xs)) if len(xs) > 1 else np.zeros(1)
    return [
        CustomState(time_step=first_step + k, position=np.array([x, y]), orientation=float(p),
                    velocity=v)
        for k, (x, y, p) in enumerate(zip(xs, ys, psi, strict=True))
    ]  # fmt: skip


def _car(oid: int, xs: np.ndarray, ys: np.ndarray, v: float, length: float = L_CAR) -> Any:
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import InitialState
    from commonroad.scenario.trajectory import Trajectory

    shape = RectObstacleShape(width=W_CAR, length=length)
    st = _states(xs, ys, v)
    init = InitialState(time_step=0, position=st[0].position, orientation=st[0].orientation,
                        velocity=v, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    pred = TrajectoryPrediction(Trajectory(1, st[1:]), shape)
    return DynamicObstacle(oid, ObstacleType.CAR, shape, init, pred)


def synthetic_scenario() -> tuple[Any, Any]:
    """Straight 3-lane road, x = 0..300 m in two sections (lanelets 11/12/13 then 21/22/23,
    lane centres y = 0, 3.5, 7), a light at x = 148 on section one, speed limits, 8 s at 0.1 s:

    * 1: lane 1 at 10 m/s from x = 60; 2: lane 0 -> 1 between t = 2 and 4 s at 15 m/s from x = 5;
    * 3: on a road 30 m away (dropped); 4: overlapping the ego at t0 (dropped);
    * 5: a parked car in lane 2 at x = 200; 6: crossing the road at x = 120 (5 m/s, from y = -10).
    """
    from commonroad.common.common_lanelet import LineMarking, StopLine
    from commonroad.common.util import Interval
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.lanelet import LaneletNetwork
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.traffic_light import (
        TrafficLight,
        TrafficLightCycle,
        TrafficLightCycleElement,
        TrafficLightState,
    )
    from commonroad.scenario.traffic_sign import (
        TrafficSign,
        TrafficSignElement,
        TrafficSignIDZamunda,
    )
    from shapely import Point

    lanelets = []
    for k, y in enumerate((0.0, W, 2 * W)):
        a, b = 11 + k, 21 + k
        left = {"adjacent_left": a + 1, "adjacent_left_same_direction": True} if k < 2 else {}
        right = {"adjacent_right": a - 1, "adjacent_right_same_direction": True} if k else {}
        stop = StopLine(np.array([148.0, y - W / 2]), np.array([148.0, y + W / 2]),
                        LineMarking.SOLID, traffic_light_ref={100})  # fmt: skip
        lanelets.append(
            _lanelet(a, 0.0, 150.0, y, successor=[b], stop_line=stop, traffic_lights={100},
                     **left, **right)
        )  # fmt: skip
        left2 = {"adjacent_left": b + 1, "adjacent_left_same_direction": True} if k < 2 else {}
        right2 = {"adjacent_right": b - 1, "adjacent_right_same_direction": True} if k else {}
        lanelets.append(_lanelet(b, 150.0, 300.0, y, predecessor=[a], **left2, **right2))
    net = LaneletNetwork.create_from_lanelet_list(lanelets)
    cycle = TrafficLightCycle(
        [
            TrafficLightCycleElement(TrafficLightState.GREEN, 100),
            TrafficLightCycleElement(TrafficLightState.YELLOW, 30),
            TrafficLightCycleElement(TrafficLightState.RED, 170),
        ],
        time_offset=50,
    )
    net.add_traffic_light(TrafficLight(100, np.array([150.0, -3.0]), cycle), {11, 12, 13})
    fast = TrafficSignElement(TrafficSignIDZamunda.MAX_SPEED, ["22.22"])
    slow = TrafficSignElement(TrafficSignIDZamunda.MAX_SPEED, ["13.89"])
    net.add_traffic_sign(TrafficSign(200, [fast], {21}, np.array([150.0, -3.0])), {21, 22, 23})
    net.add_traffic_sign(TrafficSign(201, [slow], {13}, np.array([0.0, 9.0])), {13})

    sc = Scenario(DT)
    sc.add_objects(net)
    t = np.arange(81) * DT
    sc.add_objects(_car(1, 60.0 + 10.0 * t, np.full_like(t, W), 10.0))
    y2 = np.interp(t, [0.0, 2.0, 4.0, 8.0], [0.0, 0.0, W, W])
    sc.add_objects(_car(2, 5.0 + 15.0 * t, y2, 15.0))
    sc.add_objects(_car(3, 100.0 + 20.0 * t, np.full_like(t, 30.0), 20.0))
    sc.add_objects(_car(4, 31.0 + 12.0 * t, np.zeros_like(t), 12.0))
    parked = InitialState(time_step=0, position=np.array([200.0, 2 * W]), orientation=0.0,
                          velocity=0.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    sc.add_objects(
        StaticObstacle(5, ObstacleType.PARKED_VEHICLE, RectObstacleShape(width=1.8, length=4.5),
                       parked)
    )  # fmt: skip
    t6 = np.arange(61) * DT
    car6 = _car(6, np.full_like(t6, 120.0), -10.0 + 5.0 * t6, 5.0)
    sc.add_objects(car6)

    ego = InitialState(time_step=0, position=np.array([30.0, 0.0]), orientation=0.0,
                       velocity=12.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    goal_area = RectOccupancy(rect_center=Point(250.0, 0.0), width=3.0, length=10.0,
                              orientation=0.0)  # fmt: skip
    goal = GoalRegion([CustomState(time_step=Interval(0, 80), position=goal_area)])
    pps = PlanningProblemSet([PlanningProblem(1, ego, goal)])
    return sc, pps


def _write(sc: Any, pps: Any, path: Path) -> Path:
    from commonroad.common.file_writer import (
        CommonRoadFileWriter,
        FileFormat,
        OverwriteExistingFile,
    )

    CommonRoadFileWriter(sc, pps, author="sbomp tests", affiliation="", source="synthetic",
                         tags=set(), file_format=FileFormat.XML).write_to_file(
        str(path), OverwriteExistingFile.ALWAYS, check_validity=False
    )  # fmt: skip
    return path


@pytest.fixture(scope="module")
def synthetic_xml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc, pps = synthetic_scenario()
    return _write(sc, pps, tmp_path_factory.mktemp("cr") / "SYN_Straight-1_1_T-1.xml")


def _samples(sc: Any, oid: str) -> list[tuple[float, float, int]]:
    o = next(o for o in sc.others if o.id == oid)
    return [(x.t, x.s, x.lane) for x in o.trajectory]


# ----------------------------------------------------------------------------- synthetic


def test_synthetic_corridor_ego_and_horizon(synthetic_xml: Path) -> None:
    sc, rep = import_commonroad(synthetic_xml)
    assert rep.lanes == sc.road.lanes == 3
    assert rep.lanelets == ((11, 21), (12, 22), (13, 23))  # lane 0 rightmost, along the road
    assert rep.corridor_length == pytest.approx(300.0, abs=0.1)
    assert (sc.ego.lane, sc.ego.v, sc.ego.t) == (0, 12.0, 0.0)
    assert sc.ego.s == pytest.approx(30.0 + 4.5 / 2, abs=1e-6)  # centre x = 30, front bumper
    assert rep.ego_lanelet == 11
    assert sc.planning.horizon_s == pytest.approx(200.0)  # capped (300 - 32.25 m remain)
    assert sc.planning.horizon_t == pytest.approx(8.0)  # the goal's latest time step, 80 * 0.1 s
    assert (sc.planning.dt, sc.planning.da) == (1.0, 0.5)  # SBOMP's lattice defaults
    assert rep.seconds >= 0.0  # timed, not judged: speed belongs to benchmarks


def test_synthetic_vehicles(synthetic_xml: Path) -> None:
    sc, rep = import_commonroad(synthetic_xml)
    assert rep.vehicles_kept == ("1", "2", "5")
    assert rep.vehicles_dropped == ("3",)  # on a road 30 m away
    assert rep.vehicles_overlapping == ("4",)  # overlaps the ego at t0
    assert rep.crossing == ("6",)
    assert any("obstacle 4 overlaps the ego" in w for w in rep.warnings)
    # vehicle 1: lane 1, centre x = 60 + 10 t, front bumper = centre + 2 m, every 0.5 s
    s1 = _samples(sc, "1")
    assert [t for t, _, _ in s1] == pytest.approx([0.5 * i for i in range(17)])
    for t, s, lane in s1:
        assert lane == 1
        assert s == pytest.approx(60.0 + 10.0 * t + L_CAR / 2, abs=0.1)
        assert s == pytest.approx(60.0 + 10.0 * t + L_CAR / 2, abs=1e-6)  # exact at samples
    assert next(o for o in sc.others if o.id == "1").length == L_CAR
    # vehicle 2: lane 0 -> 1; its body straddles the lane line (y = 1.75 m) from t = 2.54 to
    # 3.46 s, which the samples cover as "both lanes" between 2.5 s (lane 0) and 3.5 s (lane 1)
    s2 = _samples(sc, "2")
    for t, s, _lane in s2:
        assert s == pytest.approx(5.0 + 15.0 * t + L_CAR / 2, abs=1e-6)
    lanes = {t: lane for t, _, lane in s2}
    assert all(lane == 0 for t, lane in lanes.items() if t <= 2.5)
    assert all(lane == 1 for t, lane in lanes.items() if t >= 3.5)
    assert not [t for t in lanes if 2.5 < t < 3.5]
    from sbomp.prediction import position_at

    o2 = next(o for o in sc.others if o.id == "2")
    assert position_at(o2, 2.0, 0.0)[1] == (0,)
    assert position_at(o2, 3.0, 0.0)[1] == (0, 1)
    assert position_at(o2, 4.0, 0.0)[1] == (1,)
    # the parked car: a stationary vehicle, one sample
    assert _samples(sc, "5") == [(0.0, pytest.approx(200.0 + 4.5 / 2, abs=1e-6), 2)]


def test_synthetic_lights_and_limits(synthetic_xml: Path) -> None:
    sc, rep = import_commonroad(synthetic_xml)
    assert rep.lights == ("100",)
    lights = {tl.id: tl for tl in sc.traffic_lights}
    tl = lights["100"]
    assert tl.s == pytest.approx(148.0, abs=0.1)  # the stop line, not the lanelet's end
    # green on steps [50, 150) + 300 n, yellow [150, 180), red [180, 350): closed = not green,
    # over [t0, t0 + horizon_t + one period] = [0, 38] s
    assert tl.closed == ((0.0, 5.0), (15.0, 35.0))
    assert (tl.cycle, tl.green, tl.yellow, tl.offset) == pytest.approx((30.0, 10.0, 3.0, 25.0))
    # the crossing car 6 (x = 120, width 1.8 m, 5 m/s) blocks from t0 until its body and
    # gap_min have cleared the road: its centre leaves it (y > 8.75 m) after t = 3.7 s, then
    # (L / 2 + gap_min) / v = (2 + 2) / 5 = 0.8 s
    x6 = lights["x6"]
    assert x6.s == pytest.approx(120.0 - W_CAR / 2, abs=1e-3)
    assert x6.closed == ((0.0, pytest.approx(3.7 + 0.8)),)
    limits = sorted((z.lanes, z.start, z.end, z.v_max) for z in sc.road.speed_limits)
    assert limits == [
        ((0, 1, 2), pytest.approx(150.0), pytest.approx(300.0), 22.22),
        ((2,), pytest.approx(0.0), pytest.approx(150.0), 13.89),
    ]
    assert rep.speed_limits == 2


@pytest.mark.parametrize(
    "elements, offset",
    [
        ((("GREEN", 100), ("YELLOW", 30), ("RED", 170)), 50),
        ((("RED", 57), ("RED_YELLOW", 10), ("GREEN", 200), ("YELLOW", 30)), 0),
        ((("RED", 40), ("GREEN", 35), ("YELLOW", 5), ("GREEN", 20), ("INACTIVE", 13)), 7),
        ((("GREEN", 60), ("RED", 90), ("GREEN", 40)), 333),
        ((("RED", 50),), 3),
    ],
)
def test_light_phases_match_commonroad(elements: tuple[tuple[str, int], ...], offset: int) -> None:
    """Closed intervals (and the cyclic form where there is one) agree with commonroad-io's own
    ``get_state_at_time_step`` at every time step of the window (interior of each step)."""
    from commonroad.scenario.traffic_light import (
        TrafficLightCycle,
        TrafficLightCycleElement,
        TrafficLightState,
    )

    from sbomp.commonroad import _light_closed

    cycle = TrafficLightCycle(
        [TrafficLightCycleElement(TrafficLightState[st], du) for st, du in elements],
        time_offset=offset,
    )
    t0, t1 = 1.3, 61.0
    closed, cyc = _light_closed(cycle, DT, t0, t1)
    single_green = (
        sum(
            1
            for i, (st, _) in enumerate(elements)
            if st == "GREEN" and elements[i - 1][0] != "GREEN"
        )
        <= 1
    )
    assert (cyc is not None) == single_green
    for k in range(int(t0 / DT), int(t1 / DT)):
        green = cycle.get_state_at_time_step(k) == TrafficLightState.GREEN
        t = (k + 0.5) * DT  # inside step k
        if t < t0:
            continue
        in_closed = any(a <= t <= b for a, b in closed)
        assert in_closed == (not green), (k, closed)
        if cyc is not None:
            phase = (t + cyc["offset"]) % cyc["cycle"]
            assert (phase < cyc["green"]) == green, (k, cyc)


def test_synthetic_plans_and_passes_the_checker(synthetic_xml: Path) -> None:
    from verification.checker import check_plan

    sc, _ = import_commonroad(synthetic_xml)
    plan = PlanningInstance(sc).plan("dp")
    assert plan.status == "optimal"
    report = check_plan(scenario_to_dict(sc), plan.to_dict())
    assert report.ok, [str(v) for v in report.violations]


def test_deterministic_and_round_trips(synthetic_xml: Path, tmp_path: Path) -> None:
    a, _ = import_commonroad(synthetic_xml)
    b, _ = import_commonroad(synthetic_xml)
    assert json.dumps(scenario_to_dict(a)) == json.dumps(scenario_to_dict(b))
    out = tmp_path / "syn.json"
    assert cli_import(synthetic_xml, out) == 0
    assert scenario_to_dict(load_scenario(out)) == scenario_to_dict(a)


def test_overrides(synthetic_xml: Path) -> None:
    sc, rep = import_commonroad(
        synthetic_xml, horizon_s=80.0, horizon_t=5.0, planning_overrides={"dt": 0.5, "da": 0.25}
    )
    p = sc.planning
    assert (p.horizon_s, p.horizon_t, p.dt, p.da) == (80.0, 5.0, 0.5, 0.25)
    assert (rep.horizon_s, rep.horizon_t) == (80.0, 5.0)
    # the light's closed intervals follow the horizon: [0, 5 + 30] s
    assert {tl.id: tl for tl in sc.traffic_lights}["100"].closed == ((0.0, 5.0), (15.0, 35.0))
    with pytest.raises(CommonRoadImportError, match="planning_overrides: unknown setting 'x'"):
        import_commonroad(synthetic_xml, planning_overrides={"x": 1})
    fine, _ = import_commonroad(synthetic_xml, sample_dt=0.0)  # every recorded step
    assert len(_samples(fine, "1")) == 81


# ----------------------------------------------------------------------------- topology


def _branching(tmp_path: Path, goal_lanelet: int | None, ego_x: float = 10.0) -> Path:
    """Lanelet 1 (x 0..40) continues straight into 2 (x 40..240) and curves left into 3."""
    from commonroad.common.util import Interval
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.lanelet import LaneletNetwork
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState

    phi = np.linspace(0.0, math.pi / 2, 16)
    arc = np.stack([40.0 + 60.0 * np.sin(phi), 60.0 - 60.0 * np.cos(phi)], axis=1)
    net = LaneletNetwork.create_from_lanelet_list(
        [
            _lanelet(1, 0.0, 40.0, 0.0, successor=[2, 3]),
            _lanelet(2, 40.0, 240.0, 0.0, predecessor=[1]),
            _lanelet_along(3, arc, predecessor=[1]),
        ]
    )
    sc = Scenario(DT)
    sc.add_objects(net)
    ego = InitialState(time_step=0, position=np.array([ego_x, 0.0]), orientation=0.0,
                       velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    if goal_lanelet is None:
        goal = GoalRegion([CustomState(time_step=Interval(0, 50))])
    else:  # the goal position is the lanelet (written as a lanelet reference)
        area = net.find_lanelet_by_id(goal_lanelet).polygon
        state = CustomState(time_step=Interval(0, 50), position=area)
        goal = GoalRegion([state], {0: [goal_lanelet]})
    pps = PlanningProblemSet([PlanningProblem(7, ego, goal)])
    return _write(sc, pps, tmp_path / f"branch_{goal_lanelet}.xml")


def test_unresolvable_branch_names_the_lanelet(tmp_path: Path) -> None:
    path = _branching(tmp_path, None)
    with pytest.raises(CommonRoadImportError, match=r"lanelet 1 branches into \[2, 3\]"):
        import_commonroad(path)
    assert issubclass(CommonRoadImportError, ScenarioError)


def test_branch_followed_along_the_route(tmp_path: Path) -> None:
    sc, rep = import_commonroad(_branching(tmp_path, 3))
    assert rep.lanelets == ((1, 3),)
    assert rep.corridor_length == pytest.approx(40.0 + 60.0 * math.pi / 2, abs=0.5)
    sc2, rep2 = import_commonroad(_branching(tmp_path, 2))
    assert rep2.lanelets == ((1, 2),)
    assert rep2.corridor_length == pytest.approx(240.0, abs=0.1)


def _merge(tmp_path: Path, end_x: float) -> Path:
    """Two lanes (lanelets 1 right, 2 left, x 0..end_x) merge into one (lanelet 3, to 300 m);
    the ego drives in the left lane at x = 10 m."""
    from commonroad.common.util import Interval
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.lanelet import LaneletNetwork
    from commonroad.scenario.scenario import Scenario
    from commonroad.scenario.state import CustomState, InitialState

    same = {"adjacent_left_same_direction": True}
    net = LaneletNetwork.create_from_lanelet_list(
        [
            _lanelet(1, 0.0, end_x, -W, successor=[3], adjacent_left=2, **same),
            _lanelet(2, 0.0, end_x, 0.0, successor=[3], adjacent_right=1,
                     adjacent_right_same_direction=True),
            _lanelet(3, end_x, 300.0, 0.0, predecessor=[1, 2]),
        ]
    )  # fmt: skip
    sc = Scenario(DT)
    sc.add_objects(net)
    ego = InitialState(time_step=0, position=np.array([10.0, 0.0]), orientation=0.0,
                       velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    goal = GoalRegion([CustomState(time_step=Interval(0, 50))])
    pps = PlanningProblemSet([PlanningProblem(3, ego, goal)])
    return _write(sc, pps, tmp_path / f"merge_{end_x:.0f}.xml")


def test_lane_ending_soon_is_left_out(tmp_path: Path) -> None:
    sc, rep = import_commonroad(_merge(tmp_path, 40.0))
    assert rep.lanelets == ((2, 3),)
    assert (sc.ego.lane, sc.road.lanes) == (0, 1)
    assert rep.corridor_length == pytest.approx(300.0, abs=0.1)
    assert any("lane of lanelet(s) 1 does not continue" in w for w in rep.warnings)


def test_lane_ending_far_ahead_stops_the_corridor(tmp_path: Path) -> None:
    sc, rep = import_commonroad(_merge(tmp_path, 150.0))
    assert rep.lanelets == ((1,), (2,))
    assert (sc.ego.lane, sc.road.lanes) == (1, 2)
    assert rep.corridor_length == pytest.approx(150.0, abs=0.1)
    assert sc.planning.horizon_s == pytest.approx(150.0 - 12.25, abs=1e-6)
    assert any(w.startswith("corridor stops") and "lanelet(s) 1" in w for w in rep.warnings)


def test_cli_errors_are_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_import(tmp_path / "missing.xml", tmp_path / "x.json") == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no such file" in err and "Traceback" not in err
    junk = tmp_path / "junk.xml"
    junk.write_text("<not commonroad")
    assert cli_import(junk, tmp_path / "x.json") == 2
    err = capsys.readouterr().err
    assert "not a readable CommonRoad file" in err
    assert cli_import(_branching(tmp_path, None), tmp_path / "x.json") == 2
    assert "lanelet 1" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_missing_commonroad_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, synthetic_xml: Path
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "commonroad.common.file_reader", None)
    with pytest.raises(CommonRoadImportError, match="commonroad-io is not installed"):
        import_commonroad(synthetic_xml)


# ----------------------------------------------------------------------------- real files


@pytest.mark.parametrize("name", REAL_FILES)
def test_real_file_imports_plans_and_checks(name: str) -> None:
    path = REAL / name
    if not path.is_file():
        pytest.skip(f"{path} not present (../shared is not part of a fresh clone)")
    from verification.checker import check_plan

    import_commonroad(path)  # warm (module imports)
    t = time.perf_counter()
    sc, rep = import_commonroad(path)
    seconds = time.perf_counter() - t
    assert rep.seconds >= 0.0  # import speed is reported below, not asserted (load varies)
    assert rep.lanes >= 1 and rep.corridor_length > 0
    assert len(rep.vehicles_kept) == len(sc.others)
    assert sc.planning.horizon_s <= rep.corridor_length - sc.ego.s + 1e-6
    d = scenario_to_dict(sc)
    lines = [f"{name}: {rep.corridor_length:.1f} m, {rep.lanes} lanes,"
             f" {len(rep.vehicles_kept)} kept / {len(rep.vehicles_dropped)} dropped /"
             f" {len(rep.vehicles_overlapping)} overlapping / {len(rep.crossing)} crossing,"
             f" import {seconds * 1000:.0f} ms"]  # fmt: skip
    for label, overrides in (("default lattice", None), ("dt 0.5 s", {"dt": 0.5})):
        s2 = sc if overrides is None else import_commonroad(path, planning_overrides=overrides)[0]
        plan = PlanningInstance(s2).plan("dp")
        report = check_plan(scenario_to_dict(s2), plan.to_dict())
        assert report.ok, [str(v) for v in report.violations]
        if plan.states:
            assert report.recomputed_cost == pytest.approx(plan.cost, rel=1e-9)
        lines.append(
            f"  {label}: h_DP {plan.status}, cost {plan.cost / 1000:.2f} kJ,"
            f" {plan.stats['expanded']} expansions, checker ok"
        )
    assert json.loads(json.dumps(d)) == d
    print("\n".join(lines))

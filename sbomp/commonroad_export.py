"""Plans out to CommonRoad: ``sbomp export-commonroad SCENARIO.xml PLAN.json --out SOLUTION.xml``
(GitHub issue 29, CONVENTIONS 32).

The plan (``sbomp.plan/1``, planned on the scenario that :func:`sbomp.commonroad.import_commonroad`
made of SCENARIO.xml) becomes a CommonRoad *trajectory solution* written by commonroad-io's
``CommonRoadSolutionWriter``: one ``PlanningProblemSolution`` for the imported planning problem,
vehicle model KS (kinematic single track) by default, so each state is (position, steering
angle, velocity, orientation, time step):

* **Time.** The plan's motion (constant acceleration over each step, exact) sampled at every
  time step of the recording (``scenario.dt``), from the ego's initial time step to the plan's
  last state.
* **Position.** The ego's *centre* (CommonRoad states are centre-referenced, as the importer
  reads them): station ``s - length / 2`` along the corridor's reference line (the centreline
  of the ego's lanelet chain), moved sideways onto the centreline of the plan's lane (the lane
  centreline's lateral offset from the reference line at that station, interpolated). During a
  lane change the lateral offset moves linearly in time from the source to the target lane
  centreline over the change's ``lane_change_steps`` steps.
* **Orientation.** The heading of the reference line at that station, turned by the lane
  change's lateral speed (``atan2(d'(t), v)``; the centreline's heading when ``v`` < 0.1 m/s).
* **Steering angle.** ``atan(wheelbase * curvature)`` of the sampled path (the vehicle type's
  wheelbase), clipped to its steering limits (0 where the ego stands).

The lane change's duration is read off the plan (the states with ``to_lane`` != ``lane``).
The plan must start at the imported ego state (time, station, lane), else a
:class:`~sbomp.scenario.ScenarioError` says where each is.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.commonroad import (
    _choose_planning_problem,
    _ego_and_corridor,
    _Net,
    cli_error,
    read_commonroad,
)
from sbomp.commonroad_tracking import KsVehicle, track
from sbomp.plan import Plan, load_plan
from sbomp.scenario import ScenarioError

VEHICLE_MODELS = ("KS", "ST", "PM")
DEFAULT_VEHICLE_MODEL = "KS"
DEFAULT_VEHICLE_TYPE = "BMW_320i"
DEFAULT_COST_FUNCTION = "SM1"
#: plan start and imported ego must agree this closely [s, m]
START_TOL = 1e-6


@dataclass(frozen=True)
class SampledMotion:
    """The exported trajectory: arrays over the CommonRoad time steps ``time_step``."""

    time_step: np.ndarray  # int
    t: np.ndarray  # s
    s: np.ndarray  # m, front bumper station
    v: np.ndarray  # m/s
    lane: np.ndarray  # fractional lane coordinate (0 rightmost; between lanes mid-change)
    x: np.ndarray  # m
    y: np.ndarray  # m
    orientation: np.ndarray  # rad
    steering_angle: np.ndarray  # rad


def _lane_coordinates(plan: Plan) -> np.ndarray:
    """The fractional lane coordinate at each plan state: over a lane change (the states with
    ``to_lane`` != ``lane`` after the step that starts it, then the first state in the target
    lane) it moves by equal parts per step."""
    st = plan.states
    out = np.array([float(x.lane) for x in st])
    for n, act in enumerate(plan.actions):
        if act.lane_change == 0:
            continue
        m = 1
        while n + m < len(st) - 1 and st[n + m].to_lane != st[n + m].lane:
            m += 1
        for q in range(1, m + 1):
            out[n + q] = st[n].lane + act.lane_change * q / m
    return out


def sample_plan(plan: Plan, dt: float) -> tuple[np.ndarray, ...]:
    """(time steps, t [s], s [m], v [m/s], lane coordinate) of the plan at multiples of ``dt``
    [s] from its first to its last state: the exact constant-acceleration motion of each step."""
    st = plan.states
    t = np.array([x.t for x in st])
    k0 = int(round(t[0] / dt))
    k1 = int(math.floor(t[-1] / dt + 1e-6))
    ks = np.arange(k0, k1 + 1)
    tt = np.clip(ks * dt, t[0], t[-1])
    lanes = _lane_coordinates(plan)
    n = np.clip(np.searchsorted(t, tt, side="right") - 1, 0, max(len(st) - 2, 0))
    tau = tt - t[n]
    a = np.array([x.a for x in plan.actions] or [0.0])[np.minimum(n, max(len(plan.actions) - 1, 0))]
    s0 = np.array([x.s for x in st])[n]
    v0 = np.array([x.v for x in st])[n]
    s = s0 + v0 * tau + 0.5 * a * tau * tau
    v = np.maximum(v0 + a * tau, 0.0)
    if len(st) > 1:
        frac = tau / np.maximum(t[n + 1] - t[n], 1e-12)
        ln = lanes[n] + (lanes[n + 1] - lanes[n]) * frac
    else:
        ln = lanes[n]
    return ks, tt, s, v, ln


class _Geometry:
    """The corridor's reference line and its lanes' lateral offsets [m] along it."""

    def __init__(self, cor: Any) -> None:
        self.ref = cor.ref
        self.offsets = []
        for line in cor.lane_centers:
            xy = np.asarray(line.coords, dtype=np.float64)
            s_v, d_v, _ = self.ref.project(xy)
            order = np.argsort(s_v, kind="stable")
            self.offsets.append((s_v[order], d_v[order]))

    def point(self, sc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) [m, m, rad] of the reference line at stations ``sc``."""
        cum, xy = self.ref.cum, self.ref.xy
        x = np.interp(sc, cum, xy[:, 0], left=np.nan, right=np.nan)
        y = np.interp(sc, cum, xy[:, 1], left=np.nan, right=np.nan)
        seg = np.clip(np.searchsorted(cum, sc, side="right") - 1, 0, len(self.ref.heading) - 1)
        # beyond the ends the first/last segment continues
        for side, idx in ((sc < cum[0], 0), (sc > cum[-1], -1)):
            if side.any():
                h = self.ref.heading[idx]
                base = xy[0] if idx == 0 else xy[-1]
                d = sc[side] - (cum[0] if idx == 0 else cum[-1])
                x[side] = base[0] + d * math.cos(h)
                y[side] = base[1] + d * math.sin(h)
        return x, y, self.ref.heading[seg]

    def lateral(self, lane: np.ndarray, sc: np.ndarray) -> np.ndarray:
        """Lateral offset [m] (left positive) of fractional lane coordinate ``lane`` at ``sc``."""
        lo = np.clip(np.floor(lane).astype(int), 0, len(self.offsets) - 1)
        hi = np.clip(lo + 1, 0, len(self.offsets) - 1)
        f = np.clip(lane - lo, 0.0, 1.0)
        d_lo = np.array([np.interp(s, *self.offsets[i]) for s, i in zip(sc, lo, strict=True)])
        d_hi = np.array([np.interp(s, *self.offsets[i]) for s, i in zip(sc, hi, strict=True)])
        return np.asarray(d_lo + f * (d_hi - d_lo))


def _steering(x: np.ndarray, y: np.ndarray, psi: np.ndarray, wheelbase: float, lim: Any) -> Any:
    if len(x) < 3:
        return np.zeros(len(x))
    ds = np.hypot(np.gradient(x), np.gradient(y))
    dpsi = np.gradient(np.unwrap(psi))
    kappa = np.where(ds > 1e-3, dpsi / np.maximum(ds, 1e-3), 0.0)
    return np.clip(np.arctan(wheelbase * kappa), float(lim.min), float(lim.max))


def export_solution(
    scenario_path: str | Path,
    plan: Plan,
    out: str | Path,
    *,
    planning_problem_id: int | None = None,
    vehicle_model: str = DEFAULT_VEHICLE_MODEL,
    vehicle_type: str = DEFAULT_VEHICLE_TYPE,
    cost_function: str = DEFAULT_COST_FUNCTION,
    tracked: bool = True,
) -> SampledMotion:
    """Write ``plan`` as a CommonRoad solution of ``scenario_path`` to ``out`` (atomically) and
    return the sampled motion. Raises :class:`~sbomp.scenario.ScenarioError` naming the field."""
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
        vehicle_parameters,
    )
    from commonroad.scenario.state import KSState, PMState, STState
    from commonroad.scenario.trajectory import Trajectory

    if plan.status not in ("optimal", "bounded", "budget") or not plan.states:
        raise ScenarioError(f"plan: status {plan.status!r} has no trajectory to export")
    if vehicle_model not in VEHICLE_MODELS:
        raise ScenarioError(f"--vehicle-model: one of {', '.join(VEHICLE_MODELS)}")
    try:
        vtype = VehicleType[vehicle_type]
        cost = CostFunction[cost_function]
    except KeyError as e:
        raise ScenarioError(f"vehicle type / cost function: unknown {e.args[0]!r}") from None
    src = str(scenario_path)
    cr_scenario, pps = read_commonroad(scenario_path)
    pp_id, pp = _choose_planning_problem(pps, planning_problem_id, src)
    dt = float(cr_scenario.dt)
    nt = _Net(cr_scenario.lanelet_network, src)
    ego, cor, _lanelet = _ego_and_corridor(cr_scenario, pp, nt, dt, [])
    ego_s = round(float(cor.ref.project(ego.xy)[0][0]) + 0.5 * ego.vehicle.length, 6)
    first = plan.states[0]
    ego_lane = cor.offsets.index(0)
    if (
        abs(first.t - ego.t0) > START_TOL
        or abs(first.s - ego_s) > START_TOL
        or first.lane != ego_lane
        or max(x.lane for x in plan.states) >= cor.lanes
    ):
        raise ScenarioError(
            f"plan: starts at t {first.t:g} s, s {first.s:.6f} m, lane {first.lane}; the ego of"
            f" {src} (planning problem {pp_id}) is at t {ego.t0:g} s, s {ego_s:.6f} m, lane"
            f" {ego_lane} of {cor.lanes}: the plan was not made for this scenario"
        )
    ks, tt, s, v, lane = sample_plan(plan, dt)
    geo = _Geometry(cor)
    centre = s - 0.5 * ego.vehicle.length
    x0, y0, head = geo.point(centre)
    d = geo.lateral(lane, centre)
    nx, ny = -np.sin(head), np.cos(head)
    x, y = x0 + d * nx, y0 + d * ny
    if len(tt) > 1:
        d_dot = np.gradient(d, tt)
    else:
        d_dot = np.zeros_like(d)
    psi = np.where(v > 0.1, head + np.arctan2(d_dot, np.maximum(v, 1e-9)), head)
    params = vehicle_parameters[vtype]
    if tracked and len(tt) > 1:  # the KS vehicle drives it from the recorded start (CONVENTIONS 69)
        lim = params.steering
        veh = KsVehicle(float(params.a), float(params.b), float(lim.min), float(lim.max),
                        float(lim.v_min), float(lim.v_max))  # fmt: skip
        x, y, psi, delta = track(
            tt, v, x, y, (float(ego.xy[0]), float(ego.xy[1]), ego.psi, 0.0), veh
        )
    else:
        delta = _steering(x, y, psi, float(params.a + params.b), params.steering)
    motion = SampledMotion(ks, tt, s, v, lane, x, y, psi, delta)
    states = []
    for n in range(len(ks)):
        pos = np.array([x[n], y[n]])
        k = int(ks[n])
        if vehicle_model == "PM":
            states.append(
                PMState(time_step=k, position=pos, velocity=float(v[n] * math.cos(psi[n])),
                        velocity_y=float(v[n] * math.sin(psi[n])))
            )  # fmt: skip
        elif vehicle_model == "ST":
            states.append(
                STState(time_step=k, position=pos, steering_angle=float(delta[n]),
                        velocity=float(v[n]), orientation=float(psi[n]), yaw_rate=0.0,
                        slip_angle=0.0)
            )  # fmt: skip
        else:
            states.append(
                KSState(time_step=k, position=pos, steering_angle=float(delta[n]),
                        velocity=float(v[n]), orientation=float(psi[n]))
            )  # fmt: skip
    trajectory = Trajectory(int(ks[0]), states)
    try:
        pps_sol = PlanningProblemSolution(
            planning_problem_id=int(pp_id),
            vehicle_model=VehicleModel[vehicle_model],
            vehicle_type=vtype,
            cost_function=cost,
            trajectory=trajectory,
        )
    except Exception as e:  # noqa: BLE001 - commonroad-io refuses the combination
        raise ScenarioError(f"solution: {type(e).__name__}: {e}") from None
    solution = Solution(cr_scenario.scenario_id, [pps_sol])
    text = CommonRoadSolutionWriter(solution).dump(pretty=True)
    _write_text_atomic(Path(out), text)
    return motion


def _write_text_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cli_export(args: Any) -> int:
    """``sbomp export-commonroad``: exit 0 written, 2 bad input (``error: ...``)."""
    try:
        plan = load_plan(args.plan)
        motion = export_solution(
            args.scenario,
            plan,
            args.out,
            planning_problem_id=args.planning_problem,
            vehicle_model=args.vehicle_model,
            vehicle_type=args.vehicle_type,
            cost_function=args.cost_function,
            tracked=args.path == "tracked",
        )
    except (ScenarioError, OSError) as e:  # (CommonRoadImportError is a ScenarioError)
        return cli_error(e, args.out)
    print(
        f"wrote {args.out}: {len(motion.time_step)} states, time steps {int(motion.time_step[0])}"
        f"..{int(motion.time_step[-1])}, {args.vehicle_model} model, {args.vehicle_type},"
        f" cost function {args.cost_function}"
    )
    return 0


def register(sub: Any) -> None:
    """Add ``export-commonroad`` to ``sbomp``'s subparsers."""
    p = sub.add_parser(
        "export-commonroad",
        help="write a plan as a CommonRoad trajectory solution (commonroad-io's solution writer)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("scenario", help="the CommonRoad XML the plan's scenario was imported from")
    p.add_argument("plan", help="the plan (sbomp.plan/1 JSON)")
    p.add_argument("--out", required=True, help="the solution XML to write")
    p.add_argument(
        "--planning-problem",
        type=int,
        default=None,
        help="the planning problem's id (default: the lowest id)",
    )
    p.add_argument(
        "--vehicle-model",
        choices=VEHICLE_MODELS,
        default=DEFAULT_VEHICLE_MODEL,
        help=f"CommonRoad vehicle model of the states (default: {DEFAULT_VEHICLE_MODEL})",
    )
    p.add_argument(
        "--vehicle-type",
        default=DEFAULT_VEHICLE_TYPE,
        help=f"CommonRoad vehicle type (default: {DEFAULT_VEHICLE_TYPE})",
    )
    p.add_argument(
        "--cost-function",
        default=DEFAULT_COST_FUNCTION,
        help=f"CommonRoad cost function id (default: {DEFAULT_COST_FUNCTION})",
    )
    p.add_argument(
        "--path",
        choices=("tracked", "centreline"),
        default="tracked",
        help="tracked: the kinematic single-track vehicle drives the plan from the recorded "
        "start, steering within its limits (drivable); centreline: the lane centrelines "
        "exactly, heading and steering from their polyline (default: tracked)",
    )
    p.set_defaults(func=cli_export)

"""CommonRoad trajectory solutions in: a solution XML as a ``sbomp.trajectory/1`` on the corridor.

A CommonRoad solution (read with ``commonroad-io``'s ``CommonRoadSolutionReader``) holds, per
planning problem, the ego's states at the scenario's time steps (``KSState``/``STState``/
``MBState``/``KSTState``: position, velocity along the heading, orientation; ``PMState``:
position and the velocity's two components). The scenario is imported as ``sbomp
import-commonroad`` imports it (:func:`sbomp.commonroad.convert_commonroad`: the same corridor,
stations and lanes), and each state is mapped onto the corridor the same way:

* **station**: the state's position (the vehicle's centre, as the importer reads CommonRoad
  states) projected onto the reference line (the ego lane's centreline chain), plus half the
  ego's length: the front bumper. **lane**: the corridor lane whose centreline is laterally
  nearest to the projected point.
* **longitudinal speed**: the velocity's component along the reference line's tangent
  (``v cos(orientation - tangent)``; for PM states the dot product). Between two states the
  acceleration is constant, ``(v' - v) / (t' - t)``: the trajectory is the accelerations form
  of ``sbomp.trajectory/1``, starting at the scenario's ego (its station is the importer's).
  The stations it integrates are compared with the projected ones: the largest difference
  is reported (``station_error_max``), as is the largest lateral offset from a lane centre.
* **lane changes**: where the nearest lane changes between two states, the centre crossed the
  line between the lanes at the instant found by linear interpolation of the lateral offset;
  the sbomp change (``lane_change_steps dt`` long, DESIGN.md) is centred on that instant: it
  starts ``lane_change_steps dt / 2`` earlier (not before the start).
* **end**: the trajectory stops at its first terminal state (the goal station or the time
  horizon). A solution that ends before either (CommonRoad goals are regions, not the
  corridor's end) ends the problem there: the scenario's ``horizon_t`` becomes the solution's
  duration (reported as ``horizon_fitted``), so its last state is terminal with the
  obstacle-free cost-to-go V_free, as every plan's is at the time horizon.

:func:`import_solution` returns the scenario, the trajectory and what the conversion did;
``sbomp import-commonroad-solution SCENARIO.xml SOLUTION.xml --out PREFIX`` writes
``PREFIX.scenario.json`` and ``PREFIX.trajectory.json`` (a pair for ``sbomp audit --plans``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.commonroad import (
    CommonRoadImportError,
    ImportReport,
    _commonroad_reader,
    _num,
    _Polyline,
    _quiet_commonroad,
    _xy,
    cli_error,
    convert_commonroad,
)
from sbomp.scenario import Scenario, ScenarioError, save_scenario, write_json_atomic

TRAJECTORY_SCHEMA = "sbomp.trajectory/1"


def read_solution(path: str | Path) -> Any:
    """A CommonRoad solution file (``commonroad.common.solution.Solution``)."""
    try:
        from commonroad.common.solution import CommonRoadSolutionReader
    except ImportError:
        raise CommonRoadImportError(
            "commonroad-io is not installed: install the optional extra "
            "(pip install 'sbomp[commonroad]')"
        ) from None
    p = Path(path)
    if not p.is_file():
        raise CommonRoadImportError(f"{p}: cannot read (no such file)")
    try:
        with _quiet_commonroad():
            return CommonRoadSolutionReader.open(str(p))
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad file
        raise CommonRoadImportError(
            f"{p}: not a readable CommonRoad solution ({type(e).__name__}: {e})"
        ) from None


def _lane_geometry(cr_scenario: Any, report: ImportReport) -> tuple[_Polyline, np.ndarray]:
    """The reference line (the ego lane's centreline chain, as the importer builds it) and each
    corridor lane's lateral offset [m] from it (lane 0 rightmost)."""
    net = cr_scenario.lanelet_network

    def centre(ids: tuple[int, ...]) -> np.ndarray:
        pts = [np.asarray(net.find_lanelet_by_id(i).center_vertices, float) for i in ids]
        return np.concatenate(pts, axis=0)

    ref = _Polyline(centre(report.lanelets[report.ego_lane]))
    offsets = []
    for ids in report.lanelets:
        line = centre(ids)
        _, d, _ = ref.project(line)
        offsets.append(float(np.median(d)))
    return ref, np.array(offsets)


def _longitudinal_speed(state: Any, tangent: float) -> float:
    vy = getattr(state, "velocity_y", None)
    orientation = getattr(state, "orientation", None)
    v = _num(state.velocity)
    if orientation is None and vy is not None:  # PM: the velocity's components
        return v * math.cos(tangent) + _num(vy) * math.sin(tangent)
    return v * math.cos(_num(orientation or 0.0) - tangent)


def _states(solution: Any, pp_id: int, src: str) -> tuple[Any, list[Any]]:
    sols = {int(p.planning_problem_id): p for p in solution.planning_problem_solutions}
    if pp_id not in sols:
        raise CommonRoadImportError(
            f"{src}: no trajectory for planning problem {pp_id} (the solution has "
            f"{sorted(sols) or 'none'})"
        )
    pps = sols[pp_id]
    states = list(pps.trajectory.state_list)
    if not states or not all(hasattr(s, "position") and hasattr(s, "velocity") for s in states):
        raise CommonRoadImportError(
            f"{src}: planning problem {pp_id}: the trajectory holds no positions and velocities "
            "(an input trajectory: simulate it with its vehicle model into states first)"
        )
    return pps, sorted(states, key=lambda s: int(round(_num(s.time_step))))


def solution_trajectory(
    cr_scenario: Any,
    planning_problems: Any,
    solution: Any,
    *,
    source: str = "<memory>",
    solution_source: str = "<memory>",
    planning_problem_id: int | None = None,
    fit_horizon: bool = True,
    **convert_kw: Any,
) -> tuple[Scenario, dict[str, Any], dict[str, Any]]:
    """(scenario, ``sbomp.trajectory/1`` object, conversion info) of a solution (see the module
    docstring). Raises :class:`~sbomp.commonroad.CommonRoadImportError` naming the file."""
    sc, report = convert_commonroad(
        cr_scenario,
        planning_problems,
        source=source,
        planning_problem_id=planning_problem_id,
        **convert_kw,
    )
    pps, states = _states(solution, report.planning_problem_id, solution_source)
    dt_cr = float(cr_scenario.dt)
    ref, lane_d = _lane_geometry(cr_scenario, report)
    xy = np.array([_xy(s.position) for s in states])
    s_c, d, tangent = ref.project(xy)
    half = 0.5 * sc.vehicle.length
    t = np.array([int(round(_num(s.time_step))) * dt_cr for s in states])
    if abs(t[0] - sc.ego.t) > 1e-9:
        raise CommonRoadImportError(
            f"{solution_source}: the trajectory starts at t = {t[0]:g} s, the planning problem "
            f"at t0 = {sc.ego.t:g} s"
        )
    if np.any(np.diff(t) <= 0):
        raise CommonRoadImportError(f"{solution_source}: time steps are not increasing")
    v = np.array([_longitudinal_speed(s, float(h)) for s, h in zip(states, tangent, strict=True)])
    lane = np.argmin(np.abs(d[:, None] - lane_d[None, :]), axis=1)
    pl = sc.planning
    duration = pl.lane_change_steps * pl.dt
    changes, crossings = [], []
    for k in np.flatnonzero(np.diff(lane)):
        a, b = int(lane[k]), int(lane[k + 1])
        line = 0.5 * (lane_d[a] + lane_d[b])  # the line between the lanes
        f = (line - d[k]) / (d[k + 1] - d[k]) if d[k + 1] != d[k] else 0.5
        tx = float(t[k] + min(max(f, 0.0), 1.0) * (t[k + 1] - t[k]))
        crossings.append(tx)
        for _ in range(abs(b - a)):
            changes.append(
                {"t": max(sc.ego.t, tx - duration / 2), "direction": int(np.sign(b - a))}
            )
    # the accelerations form, from the scenario's start, up to the first terminal state
    s_goal, t_hor = sc.ego.s + pl.horizon_s, sc.ego.t + pl.horizon_t
    segs, s_int, vk = [], [sc.ego.s], float(v[0])
    for i in range(len(t) - 1):
        if s_int[-1] >= s_goal - 1e-9 or t[i] >= t_hor - 1e-9:
            break
        h = float(t[i + 1] - t[i])
        acc = (float(v[i + 1]) - vk) / h
        segs.append({"duration": h, "a": acc})
        s_int.append(s_int[-1] + vk * h + 0.5 * acc * h * h)
        vk += acc * h
    n = len(segs)
    t_end = float(t[n])
    fitted = False
    if s_int[-1] < s_goal - 1e-9 and t_end < t_hor - 1e-9:
        if not fit_horizon:
            pass  # the checker will say that the last state is not terminal
        else:
            sc = replace(sc, planning=replace(pl, horizon_t=round(t_end - sc.ego.t, 9)))
            fitted = True
    changes = [c for c in changes if c["t"] < t_end - 1e-9]
    err = np.abs(np.array(s_int) - (s_c[: n + 1] + half))
    lateral = np.abs(d[: n + 1] - lane_d[lane[: n + 1]])
    info = {
        "format": "commonroad-solution",
        "solution": solution_source,
        "scenario": source,
        "planning_problem_id": report.planning_problem_id,
        "vehicle_model": getattr(pps.vehicle_model, "name", str(pps.vehicle_model)),
        "vehicle_type": getattr(pps.vehicle_type, "name", str(pps.vehicle_type)),
        "cost_function": getattr(pps.cost_function, "name", str(pps.cost_function)),
        "commonroad_dt": dt_cr,
        "states": len(states),
        "states_used": n + 1,
        "station_error_max": float(err.max()),
        "lateral_offset_max": float(lateral.max()),
        "lane_crossings": crossings,
        "horizon_fitted": fitted,
        "horizon_t": sc.planning.horizon_t,
    }
    traj = {
        "schema": TRAJECTORY_SCHEMA,
        "planner": f"commonroad:{info['vehicle_model']}",
        "description": f"CommonRoad solution {Path(solution_source).name} on the corridor of "
        f"{Path(source).name}",
        "start": {"t": sc.ego.t, "s": sc.ego.s, "v": float(v[0]), "lane": int(lane[0])},
        "segments": segs,
        "lane_changes": changes,
        "metadata": {"converted_from": info},
    }
    return sc, traj, info


def import_solution(
    scenario_xml: str | Path, solution_xml: str | Path, **kw: Any
) -> tuple[Scenario, dict[str, Any], dict[str, Any]]:
    """Read a CommonRoad scenario and a solution of it; :func:`solution_trajectory`."""
    reader = _commonroad_reader()
    p = Path(scenario_xml)
    if not p.is_file():
        raise CommonRoadImportError(f"{p}: cannot read (no such file)")
    try:
        with _quiet_commonroad():
            cr_scenario, pps = reader(str(p)).open()
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad file
        raise CommonRoadImportError(
            f"{p}: not a readable CommonRoad file ({type(e).__name__}: {e})"
        ) from None
    solution = read_solution(solution_xml)
    return solution_trajectory(
        cr_scenario, pps, solution, source=str(p), solution_source=str(solution_xml), **kw
    )


def cli_import_solution(scenario_xml: str, solution_xml: str, out: str) -> int:
    """``sbomp import-commonroad-solution``: write OUT.scenario.json and OUT.trajectory.json."""
    try:
        sc, traj, info = import_solution(scenario_xml, solution_xml)
        save_scenario(sc, f"{out}.scenario.json")
        write_json_atomic(f"{out}.trajectory.json", traj)
    except (ScenarioError, OSError) as e:
        return cli_error(e, out)
    print(
        f"{info['solution']}: planning problem {info['planning_problem_id']}, "
        f"{info['vehicle_model']} states {info['states_used']}/{info['states']}; largest station "
        f"error {info['station_error_max']:.3g} m, lateral offset "
        f"{info['lateral_offset_max']:.3g} m; lane crossings at {info['lane_crossings']} s"
        + (f"; horizon_t fitted to {info['horizon_t']:g} s" if info["horizon_fitted"] else "")
    )
    print(f"  wrote {out}.scenario.json and {out}.trajectory.json")
    return 0


__all__ = ["cli_import_solution", "import_solution", "read_solution", "solution_trajectory"]

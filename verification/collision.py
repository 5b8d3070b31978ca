"""Collision check of a CommonRoad trajectory solution against the scenario's recorded obstacles.

    python verification/collision.py SCENARIO.xml SOLUTION.xml [--length L --width W] [--json OUT]

An independent check (CommonRoad's own collision checker, in commonroad-drivability-checker,
does not install beside commonroad-io 2026.1; docs/commonroad.md): this script imports nothing
of sbomp. It reads the scenario and the solution with commonroad-io's readers and, at every time
step of every planning-problem solution's trajectory, tests the ego's rectangle (centred on the
state's position, turned by its orientation; the vehicle type's length and width) against the
occupancy of every static and dynamic obstacle at that time step (``occupancy_at_time``:
rectangles, polygons, circles and groups of them; a dynamic obstacle past its recording has
none) with the separating-axis theorem: two convex polygons are disjoint iff their projections
on one of their edge normals are disjoint (for a circle, also the axis to the polygon's nearest
vertex). Non-convex polygons are tested by their convex hull (conservative: it can only report
more contacts). Touching counts as a collision (closed sets), to within ``TOL`` m.

An obstacle that already overlaps the ego at the trajectory's first time step is the
recording's own ego or a map artefact (the importer drops it, with a warning): it is reported
under ``start_overlaps`` and left out of the verdict, which the plan cannot change.

Prints one JSON object ``{"ok": bool, "problems": [{id, vehicle_type, length, width, states,
collisions: [{time_step, obstacle}], start_overlaps: [...]}]}`` and exits 0 without collisions,
1 with one, 2 when the files cannot be read.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

#: length, width [m] of CommonRoad's vehicle types (commonroad-vehicle-models' parameter sets)
VEHICLE_DIMENSIONS = {
    "FORD_ESCORT": (4.298, 1.674),
    "BMW_320i": (4.508, 1.610),
    "VW_VANAGON": (4.569, 1.844),
    "SEMI_TRAILER_TRUCK": (16.5, 2.55),
}
#: contact tolerance [m]: projections overlapping by less than this count as touching
TOL = 1e-9


def rectangle(x: float, y: float, psi: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) [m] of a rectangle centred at (x, y), its length along heading psi."""
    c, s = math.cos(psi), math.sin(psi)
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])


def _axes(poly: np.ndarray) -> np.ndarray:
    """Unit normals of a polygon's edges (k, 2)."""
    edges = np.roll(poly, -1, axis=0) - poly
    n = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    norm = np.linalg.norm(n, axis=1)
    return n[norm > 1e-12] / norm[norm > 1e-12, None]


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons (vertices (n, 2), either orientation)."""
    for axis in np.concatenate([_axes(a), _axes(b)]):
        pa, pb = a @ axis, b @ axis
        if pa.max() < pb.min() - TOL or pb.max() < pa.min() - TOL:
            return False
    return True


def polygon_circle_overlap(a: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    """Separating-axis test of a convex polygon and a disc."""
    near = a[np.argmin(np.linalg.norm(a - centre, axis=1))] - centre
    axes = list(_axes(a))
    if np.linalg.norm(near) > 1e-12:
        axes.append(near / np.linalg.norm(near))
    for axis in axes:
        pa, c = a @ axis, float(centre @ axis)
        if pa.max() < c - radius - TOL or c + radius < pa.min() - TOL:
            return False
    return True


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain: the convex hull's vertices, counter-clockwise."""
    p = np.unique(np.round(pts, 12), axis=0)
    if len(p) <= 2:
        return p

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for q in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], q) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def shapes_of(occupancy: Any) -> list[tuple[str, Any]]:
    """An occupancy as ("polygon", hull vertices) and ("circle", (centre, radius)) parts."""
    parts = getattr(occupancy, "shapes", None) or getattr(occupancy, "occupancies", None)
    if parts:
        return [p for part in parts for p in shapes_of(part)]
    radius = getattr(occupancy, "radius", None)
    if radius is not None:
        c = occupancy.center
        centre = np.array([c.x, c.y]) if hasattr(c, "x") else np.asarray(c, dtype=np.float64)
        return [("circle", (centre, float(radius)))]
    vertices = getattr(occupancy, "vertices", None)
    if vertices is None:
        raise ValueError(f"unsupported occupancy {type(occupancy).__name__}")
    return [("polygon", _convex_hull(np.asarray(vertices, dtype=np.float64)))]


def overlaps(ego: np.ndarray, occupancy: Any) -> bool:
    """Whether the ego's rectangle meets any part of an obstacle's occupancy."""
    for kind, geo in shapes_of(occupancy):
        hit = polygons_overlap(ego, geo) if kind == "polygon" else polygon_circle_overlap(ego, *geo)
        if hit:
            return True
    return False


def collisions(
    scenario: Any, states: list[Any], length: float, width: float
) -> tuple[list[dict[str, int]], list[int]]:
    """(collisions [{time_step, obstacle}], obstacles overlapping at the first state)."""
    obstacles = list(scenario.static_obstacles) + list(scenario.dynamic_obstacles)
    hits: list[dict[str, int]] = []
    first: list[int] = []
    for n, st in enumerate(states):
        k = int(st.time_step)
        x, y = (float(v) for v in np.asarray(st.position, dtype=np.float64).reshape(2))
        ego = rectangle(x, y, float(st.orientation), length, width)
        for obs in obstacles:
            oid = int(obs.obstacle_id)
            if oid in first:
                continue
            occ = obs.occupancy_at_time(k)
            if occ is None or not overlaps(ego, occ):
                continue
            if n == 0:
                first.append(oid)
            else:
                hits.append({"time_step": k, "obstacle": oid})
    return hits, sorted(first)


def check(
    scenario_xml: str, solution_xml: str, length: float | None = None, width: float | None = None
) -> dict[str, Any]:
    """The verdict on every planning-problem solution of the file."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import CommonRoadSolutionReader

    scenario, _pps = CommonRoadFileReader(scenario_xml).open()
    solution = CommonRoadSolutionReader.open(solution_xml)
    problems = []
    for pps in solution.planning_problem_solutions:
        vtype = pps.vehicle_type.name
        dims = VEHICLE_DIMENSIONS.get(vtype, VEHICLE_DIMENSIONS["BMW_320i"])
        ln, wd = length or dims[0], width or dims[1]
        states = list(pps.trajectory.state_list)
        hits, first = collisions(scenario, states, ln, wd)
        problems.append({
            "id": int(pps.planning_problem_id), "vehicle_type": vtype, "length": ln,
            "width": wd, "states": len(states), "collisions": hits, "start_overlaps": first,
        })  # fmt: skip
    return {"ok": all(not p["collisions"] for p in problems), "problems": problems}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("solution")
    ap.add_argument("--length", type=float, default=None, help="ego length [m] (vehicle type's)")
    ap.add_argument("--width", type=float, default=None, help="ego width [m] (vehicle type's)")
    ap.add_argument("--json", default=None, help="also write the verdict here")
    args = ap.parse_args(argv)
    try:
        res = check(args.scenario, args.solution, args.length, args.width)
    except (OSError, ValueError, KeyError, AttributeError) as e:
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

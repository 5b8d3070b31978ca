"""Import CommonRoad scenarios (XML, read with ``commonroad-io``) as ``sbomp.scenario/1``.

The CommonRoad world is a lanelet network with recorded traffic; SBOMP plans on a straight
multi-lane road in station coordinates. The import maps one onto the other (GitHub issue 7):

**Ego.** The file's planning problem (the lowest id unless chosen): its initial state gives the
ego's position, heading, speed (clipped to ``[0, v_max]``) and time ``t0 = time_step * dt``.
The ego lanelet is the lanelet holding the ego's position whose direction agrees with the ego's
heading; among several (a split right at the ego), the one with the shortest route to the goal.

**Route and corridor.** The goal's lanelets (or, without them, the lanelets under the goal
position) define the direction of travel. From the ego lanelet the *reference chain* follows
successors: a unique successor, else the successor with the shortest route to the goal, else the
successor that keeps its neighbours' lanes (the other branch is a lane that splits off). Each
lanelet of the chain with its same-direction neighbours (``adj_left/right_same_direction``,
transitively) forms a cross-section; a *lane* of the corridor is a lateral offset from the chain
that continues through successors in every cross-section (lanes added on the way are left out).
The corridor ends where the road ends, where it is long enough (``MAX_AHEAD`` m ahead of the
ego), or at unsupported topology: the chain branches with no route to choose, or a lane of the
corridor ends (merge). There the corridor stops with a warning if at least ``MIN_AHEAD`` m remain
ahead of the ego; a lane that ends sooner is dropped from the corridor (warning naming the
lanelet); a branch that cannot be resolved sooner is a :class:`CommonRoadImportError` naming the
lanelet. Backwards the corridor follows unique predecessors that keep all its lanes, up to
``MAX_BEHIND`` m behind the ego. A route through an intersection is handled like any other
chain: the corridor then is the turning lanelet's single lane (stations follow the turn).

**Stations.** The reference line is the centerline of the reference chain; a point's station is
the arc length of its orthogonal projection onto that polyline (the curvilinear abscissa),
``s = 0`` at the corridor's start, so the ego keeps its projected station (not 0). Every
station is a *front bumper*: the projected station of the shape's centre plus half its length
(CommonRoad states are centre-referenced, ``origin_x_shift`` honoured; a polygon's centre is
its area centroid). Lane 0 is the
rightmost lane of the corridor.

**Other road users.** Each dynamic obstacle's recorded states (initial state and trajectory) at
the recording's time step, subsampled to ``sample_dt`` (default 0.5 s; samples where the lane
changes and the last one are always kept, positions are exact at the samples) become samples
``(t, s, lane)``. A sample's lane is the corridor lane whose lanelet polygons contain the
obstacle's centre (the nearest centreline breaks ties on shared boundaries), or the nearest
lane when the centre lies outside the corridor by at most half the obstacle's width (its body
overlaps the lane); otherwise the sample is off the corridor. During a lane change the samples
whose body straddles the two lanes are left out, so that the vehicle occupies both lanes (as
DESIGN.md interpolates between samples of different lanes) for the whole time its body is over
the lane line, not only while its centre crosses it. Samples whose heading differs from
the corridor's by more than ``MAX_HEADING_DEG`` (crossing or oncoming traffic at an intersection)
cannot be expressed as a vehicle in a lane: see ``crossing`` below. Obstacles with no sample on
the corridor are dropped and counted. Before its first and after its last sample a vehicle moves
at the constant speed of its first/last segment (DESIGN.md), so predictions past the recording
are constant-speed extrapolations; a vehicle with a single recorded state and a speed gets a
second sample one second later at that speed. Static obstacles on the corridor are stationary
vehicles (a single sample). Vehicles that overlap the ego at ``t0`` (which would make the
scenario invalid) are dropped with a warning and counted separately; so is the second of two
vehicles that overlap each other at ``t0`` in a lane (a projection artefact).

**Set-based predictions.** An obstacle whose future is a set of occupancies per time step
(CommonRoad's ``*_S-*`` scenarios) is not one trajectory: if its initial shape or any occupancy
set meets a corridor lane the file is refused (``unsupported_prediction``); otherwise it is
dropped as off the corridor. Recorded states without a position (lateral and curvilinear
states) are left out with a warning; an obstacle with none is refused (``bad_obstacle``).

**Re-entering traffic.** An obstacle that leaves the corridor and comes back onto it *behind*
the station where it left (circulating around a roundabout's ring, or crossing lanelets whose
polygons overlap the corridor's) is split into one vehicle per stay, ``<id>``, ``<id>.2``, ...;
a single vehicle would be interpolated backwards along the corridor between its exit and its
re-entry. Each later stay waits at its entry point from ``t0`` until it enters (a first sample
``(t0, s_entry)``): the ego may not pass the point where that vehicle will enter before it has
entered, so it yields to traffic already in the ring (conservative where the ego could have
gone first). Stays that resume ahead of where the previous one ended stay one vehicle.

**Crossing traffic.** An obstacle whose on-corridor samples are all transversal (its centre in a
lane, turned more than ``MAX_HEADING_DEG`` from the corridor: crossing or oncoming traffic at an
intersection) cannot be a vehicle in a lane. It becomes a virtual stop line ``x<id>`` at the
smallest station its footprint covers on the corridor (or at the ego's front bumper, if that is
further), closed from ``t0`` until its body and ``gap_min`` have cleared the corridor: its last
on-corridor time plus ``(length / 2 + gap_min) / speed``. The ego yields: it cannot enter the
conflict area before the crossing obstacle has left, whatever its speed. Crossings wholly behind
the ego are ignored (warning; counted as dropped). An obstacle with both aligned and transversal
samples keeps its aligned ones.

**Traffic lights.** A light referenced by a corridor lanelet (``traffic_lights`` or its stop
line's ``traffic_light_ref``) is a stop line at the station of that lanelet's stop line (or of
its end), the smallest over the corridor's lanes (schema 1 lights apply to every lane, so this is
conservative where lanes differ). Its cycle (elements of ``(state, duration)`` in time steps,
``time_offset``) becomes ``closed`` intervals in absolute seconds: every non-green element is
closed; they cover ``[t0, t0 + horizon_t + one period]``. When the cycle has a single green
phase the light also carries the equivalent ``cycle/green/yellow/offset`` so that it stays exact
past that window. Lights behind the ego's front bumper and inactive lights are skipped (warning).

**Speed limits.** ``MAX_SPEED`` traffic-sign elements (m/s in CommonRoad) referenced by a
corridor lanelet bound that lanelet's station range in its lane (the minimum when several apply,
as ``commonroad-io``'s ``TrafficSignInterpreter.speed_limit``).

**Horizon.** ``horizon_s`` = the corridor's end minus the ego's station, capped at
``HORIZON_S_CAP`` m (the goal stays inside the corridor); ``horizon_t`` = the latest goal time of
the planning problem minus ``t0``, or the recording's length without goal times. Both can be
overridden, as can any planning setting (``planning_overrides``); the lattice keeps SBOMP's
defaults (dt 1 s, da 0.5 m/s^2). Vehicle parameters are SBOMP's defaults except the ego length
(from the obstacle ``ego_id`` of the planning problem, when present, else from the obstacle that
records the ego: the planning problem's id, same initial time and position within 1 cm; it is
skipped with a warning instead of being dropped as overlapping the ego).

``commonroad-io`` is an optional dependency (``pip install 'sbomp[commonroad]'``): it is imported
inside the functions, and a missing package is a clear :class:`CommonRoadImportError`.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import sys
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.model import VehicleParams
from sbomp.scenario import (
    EgoState,
    OtherVehicle,
    Planning,
    Road,
    Scenario,
    ScenarioError,
    SpeedLimit,
    TrafficLight,
    TrajectorySample,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

HORIZON_S_CAP = 200.0  # m, the largest horizon_s chosen by default
MIN_AHEAD = 50.0  # m ahead of the ego that make stopping the corridor acceptable
MAX_AHEAD = 400.0  # m ahead of the ego after which the corridor is not extended
MAX_BEHIND = 150.0  # m behind the ego after which the corridor is not extended backwards
MIN_CORRIDOR_AHEAD = 5.0  # m: less than this ahead of the ego leaves nothing to plan
MAX_HEADING_DEG = 45.0  # deg: samples turned further from the corridor are transversal
DEFAULT_SAMPLE_DT = 0.5  # s between kept trajectory samples
LANE_CHANGE_ROUTE_COST = 10.0  # m: cost of a lane change in the route search (a tie-breaker)
_NOT_VEHICLES = ("ROAD_BOUNDARY", "BUILDING", "PILLAR", "MEDIAN_STRIP")


#: why the importer refuses a file (``CommonRoadImportError.code``, CONVENTIONS 30)
REFUSAL_CODES = (
    "missing_dependency", "unreadable", "no_planning_problem", "bad_time_step",
    "empty_network", "broken_reference", "bad_ego", "ego_off_road", "unsupported_topology",
    "corridor_too_short", "bad_obstacle", "bad_option", "invalid_scenario",
    "unsupported_prediction",
)  # fmt: skip


class CommonRoadImportError(ScenarioError):
    """A CommonRoad file that cannot be imported; the message names the file and the lanelet,
    obstacle or light at fault, ``code`` (one of :data:`REFUSAL_CODES`) says which rule."""

    def __init__(self, message: str, code: str = "unsupported_topology") -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ImportReport:
    """What an import did.

    ``corridor_length`` [m] (stations 0 .. corridor_length along the reference line),
    ``lanelets`` the lanelet ids of each corridor lane along the corridor (lane 0 rightmost),
    ``ego_s`` [m] the ego's front-bumper station, ``horizon_s`` [m] and ``horizon_t`` [s] the
    chosen horizons, ``vehicles_kept`` / ``vehicles_dropped`` (never on the corridor) /
    ``vehicles_overlapping`` (dropped: overlapping the ego or another vehicle at t0) obstacle
    ids, ``crossing`` obstacle ids turned into virtual stop lines, ``lights`` the light ids kept,
    ``speed_limits`` the number of speed-limit zones, ``seconds`` [s] the import's wall time.
    """

    source: str
    name: str
    planning_problem_id: int
    corridor_length: float
    lanes: int
    lanelets: tuple[tuple[int, ...], ...]
    ego_lanelet: int
    ego_lane: int
    ego_s: float
    horizon_s: float
    horizon_t: float
    vehicles_kept: tuple[str, ...]
    vehicles_dropped: tuple[str, ...]
    vehicles_overlapping: tuple[str, ...]
    crossing: tuple[str, ...]
    lights: tuple[str, ...]
    speed_limits: int
    warnings: tuple[str, ...] = ()
    seconds: float = 0.0
    #: lanelets beside or across the corridor that it leaves out: (lanelet id, why) with why
    #: ``opposite direction``, ``not adjacent`` or ``crossing`` (:func:`_left_out`)
    left_out: tuple[tuple[int, str], ...] = ()

    def summary(self) -> str:
        """A few human-readable lines."""
        lanes = "; ".join(
            f"{i}: {'-'.join(str(x) for x in ids)}" for i, ids in enumerate(self.lanelets)
        )
        lines = [
            f"{self.name} (planning problem {self.planning_problem_id}) from {self.source}",
            f"  corridor {self.corridor_length:.1f} m, {self.lanes} lane(s) [{lanes}]",
            f"  ego on lanelet {self.ego_lanelet} (lane {self.ego_lane}) at s = {self.ego_s:.2f} m;"
            f" horizon_s {self.horizon_s:.1f} m, horizon_t {self.horizon_t:.2f} s",
            f"  vehicles: {len(self.vehicles_kept)} kept, {len(self.vehicles_dropped)} dropped"
            f" (off the corridor), {len(self.vehicles_overlapping)} dropped (overlapping at t0),"
            f" {len(self.crossing)} crossing",
            f"  traffic lights: {len(self.lights)}, speed-limit zones: {self.speed_limits}",
        ]
        lines += [f"  warning: {w}" for w in self.warnings]
        lines.append(f"  imported in {self.seconds * 1000:.0f} ms")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- small helpers


def _commonroad_reader() -> Any:
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise CommonRoadImportError(
            "commonroad-io is not installed: install the optional extra "
            "(pip install 'sbomp[commonroad]')",
            code="missing_dependency",
        ) from None
    return CommonRoadFileReader


@contextlib.contextmanager
def _quiet_commonroad() -> Iterator[None]:
    """Silence commonroad-io's logging (deprecation notes on old files) while reading."""
    lg = logging.getLogger("commonroad")
    old = lg.level
    lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():  # "Not a valid scenario ID" and the like
            warnings.simplefilter("ignore")
            yield
    finally:
        lg.setLevel(old)


def _num(x: Any) -> float:
    """A number from a CommonRoad value: plain number, or the midpoint of an ``Interval``."""
    if hasattr(x, "start") and hasattr(x, "end"):
        return 0.5 * (float(x.start) + float(x.end))
    return float(x)


def _xy(pos: Any) -> np.ndarray:
    """Position (2,) [m] from a CommonRoad state's position (array, or a shape's centre)."""
    if hasattr(pos, "center"):
        pos = pos.center
    if hasattr(pos, "x") and hasattr(pos, "y"):
        return np.array([float(pos.x), float(pos.y)])
    arr = np.asarray(pos, dtype=np.float64).reshape(-1)
    if arr.shape != (2,):
        raise ValueError(f"unsupported position {pos!r}")
    return arr


def _wrap(a: np.ndarray | float) -> Any:
    """Angle wrapped to (-pi, pi]."""
    return np.arctan2(np.sin(a), np.cos(a))


def _shape_dims(shape: Any) -> tuple[float, float, np.ndarray]:
    """(length, width, centre) [m] of an obstacle shape: its extent along and across the
    state's heading, and its centre in the state's frame (x along the heading): a rectangle's
    ``-origin_x_shift``; a polygon's area centroid (its vertices are in that frame, often the
    map's own with the state at the origin)."""
    if hasattr(shape, "length") and hasattr(shape, "width"):
        ox = -float(getattr(shape, "origin_x_shift", 0))
        return float(shape.length), float(shape.width), np.array([ox, 0.0])
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius), np.zeros(2)
    verts = getattr(shape, "vertices", None)
    if verts is not None:
        import shapely

        v = np.asarray(verts, dtype=np.float64)
        poly = shapely.Polygon(v)
        c = poly.centroid if poly.is_valid and poly.area > 0 else shapely.MultiPoint(v).centroid
        return float(np.ptp(v[:, 0])), float(np.ptp(v[:, 1])), np.array([c.x, c.y])
    raise ValueError(f"unsupported obstacle shape {type(shape).__name__}")


# ----------------------------------------------------------------------------- geometry


class _Polyline:
    """A reference polyline with arc length; projects points to (station, lateral offset)."""

    def __init__(self, xy: np.ndarray) -> None:
        keep = np.ones(len(xy), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9
        self.xy = xy[keep]
        if len(self.xy) < 2:
            raise ValueError("degenerate reference line")
        self.a = self.xy[:-1]
        self.seg = np.diff(self.xy, axis=0)
        self.seg_len = np.linalg.norm(self.seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])
        self.heading = np.arctan2(self.seg[:, 1], self.seg[:, 0])

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stations [m], signed lateral offsets [m] (left positive), tangent headings [rad]."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        rel = pts[:, None, :] - self.a[None, :, :]  # (N, M, 2)
        u = np.einsum("nmk,mk->nm", rel, self.seg) / (self.seg_len**2)[None, :]
        lo = np.zeros_like(u)
        hi = np.ones_like(u)
        lo[:, 0] = -np.inf  # extend the first and last segments beyond the ends
        hi[:, -1] = np.inf
        uc = np.clip(u, lo, hi)
        foot = self.a[None, :, :] + uc[:, :, None] * self.seg[None, :, :]
        d2 = np.sum((pts[:, None, :] - foot) ** 2, axis=2)
        m = np.argmin(d2, axis=1)
        n = np.arange(len(pts))
        s = self.cum[m] + uc[n, m] * self.seg_len[m]
        cross = self.seg[m, 0] * rel[n, m, 1] - self.seg[m, 1] * rel[n, m, 0]
        return s, cross / self.seg_len[m], self.heading[m]


# ----------------------------------------------------------------------------- the network


class _Net:
    """Typed access to a lanelet network, with errors naming the lanelet."""

    def __init__(self, net: Any, source: str) -> None:
        self.net = net
        self.source = source
        self.ids = sorted(int(ll.lanelet_id) for ll in net.lanelets)
        self.preds: dict[int, set[int]] = {i: set() for i in self.ids}
        for ll in net.lanelets:
            for s in ll.successor or ():
                if int(s) in self.preds:
                    self.preds[int(s)].add(int(ll.lanelet_id))
        self._length: dict[int, float] = {}

    def get(self, lid: int) -> Any:
        ll = self.net.find_lanelet_by_id(int(lid))
        if ll is None:
            raise CommonRoadImportError(
                f"{self.source}: lanelet {lid} is referenced but missing", code="broken_reference"
            )
        return ll

    def succ(self, lid: int) -> list[int]:
        return sorted(int(x) for x in (self.get(lid).successor or ()) if int(x) in self.preds)

    def pred(self, lid: int) -> list[int]:
        return sorted(self.preds.get(int(lid), ()))

    def length(self, lid: int) -> float:
        if lid not in self._length:
            c = np.asarray(self.get(lid).center_vertices, dtype=np.float64)
            self._length[lid] = float(np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)))
        return self._length[lid]

    def side(self, lid: int, left: bool) -> int | None:
        """The same-direction neighbour on one side, or None."""
        ll = self.get(lid)
        adj = ll.adj_left if left else ll.adj_right
        same = ll.adj_left_same_direction if left else ll.adj_right_same_direction
        if adj is None or not same or int(adj) not in self.preds:
            return None
        return int(adj)

    def cross_section(self, lid: int) -> dict[int, int]:
        """Lateral offset (0 = ``lid``, negative to the right) -> lanelet id."""
        out = {0: int(lid)}
        for left, step in ((False, -1), (True, 1)):
            cur, k = int(lid), 0
            while (nxt := self.side(cur, left)) is not None and nxt not in out.values():
                k += step
                out[k] = nxt
                cur = nxt
        return out


def _route_distances(nt: _Net, goal: set[int]) -> dict[int, float]:
    """Route length [m] from each lanelet's start to a goal lanelet (successors and lane
    changes), by Dijkstra on the reversed graph; lanelets without a route are absent."""
    dist: dict[int, float] = {g: 0.0 for g in goal if g in nt.preds}
    heap = [(0.0, g) for g in sorted(dist)]
    while heap:
        d, lid = heapq.heappop(heap)
        if d > dist.get(lid, math.inf):
            continue
        steps = [(p, d + nt.length(p)) for p in nt.pred(lid)]
        steps += [
            (q, d + LANE_CHANGE_ROUTE_COST)
            for q in (nt.side(lid, True), nt.side(lid, False))
            if q is not None
        ]
        for q, dq in steps:
            if dq < dist.get(q, math.inf) - 1e-12:
                dist[q] = dq
                heapq.heappush(heap, (dq, q))
    return dist


def _goal_lanelets(nt: _Net, pp: Any) -> set[int]:
    """Lanelets of the goal: given by the file, or those under the goal positions' centres."""
    goal = pp.goal
    out: set[int] = set()
    lanelets_of_goal = getattr(goal, "lanelets_of_goal_position", None)
    if lanelets_of_goal:
        for ids in lanelets_of_goal.values():
            out.update(int(i) for i in ids)
        return out
    pts = []
    for st in goal.state_list:
        pos = getattr(st, "position", None)
        if pos is None:
            continue
        occs = getattr(pos, "occupancies", None) or getattr(pos, "shapes", None) or [pos]
        for occ in occs:
            obj = getattr(occ, "shapely_object", None)
            if obj is not None:
                c = obj.centroid
                pts.append(np.array([c.x, c.y]))
            else:
                with contextlib.suppress(ValueError, TypeError):
                    pts.append(_xy(occ))
    if pts:
        for ids in nt.net.find_lanelet_by_position(pts):
            out.update(int(i) for i in ids)
    return out


# ----------------------------------------------------------------------------- the corridor


@dataclass
class _Corridor:
    slices: list[dict[int, int]]  # cross-sections along the chain: offset -> lanelet
    offsets: list[int]  # the corridor's lanes (sorted offsets; lane i = offsets[i])
    ref: _Polyline
    lane_polys: list[Any]
    lane_centers: list[Any]
    ego_lanelet: int
    warnings: list[str] = field(default_factory=list)
    left_out: list[tuple[int, str]] = field(default_factory=list)

    @property
    def lanes(self) -> int:
        return len(self.offsets)

    def lane_lanelets(self, lane: int) -> tuple[int, ...]:
        d = self.offsets[lane]
        return tuple(sl[d] for sl in self.slices)


def _next_on_chain(nt: _Net, cur: dict[int, int], dist: dict[int, float]) -> tuple[int | None, str]:
    """The chain's next lanelet after cross-section ``cur``, or (None, why)."""
    lid = cur[0]
    succ = nt.succ(lid)
    if not succ:
        return None, "end"
    if len(succ) == 1:
        return succ[0], ""
    routed = sorted((dist[s], s) for s in succ if s in dist)
    if routed:
        return routed[0][1], ""
    keep = []
    for s in succ:
        left, right = nt.side(s, True), nt.side(s, False)
        ok = (left is not None and 1 in cur and left in nt.succ(cur[1])) or (
            right is not None and -1 in cur and right in nt.succ(cur[-1])
        )
        if ok:
            keep.append(s)
    if len(keep) == 1:
        return keep[0], ""
    return None, f"lanelet {lid} branches into {succ} and no route to the goal chooses"


def _build_corridor(
    nt: _Net, ego_lanelet: int, ego_local_s: float, dist: dict[int, float]
) -> _Corridor:
    """Cross-sections forward and backward of the ego lanelet (see the module docstring)."""
    import shapely

    src = nt.source
    warnings: list[str] = []
    slices = [nt.cross_section(ego_lanelet)]
    offsets = set(slices[0])
    ahead = nt.length(ego_lanelet) - ego_local_s  # m from the ego to the chain's end
    visited = {ego_lanelet}
    while ahead < MAX_AHEAD:
        cur = slices[-1]
        nxt, why = _next_on_chain(nt, cur, dist)
        if nxt is None:
            if why == "end":
                break
            if ahead >= MIN_AHEAD:
                warnings.append(f"corridor stops {ahead:.0f} m ahead of the ego: {why}")
                break
            raise CommonRoadImportError(
                f"{src}: unsupported topology {ahead:.0f} m ahead of the ego: {why}",
                code="unsupported_topology",
            )
        if nxt in visited:
            break
        sl = nt.cross_section(nxt)
        cont = {d for d in offsets if d in sl and sl[d] in nt.succ(cur[d])}
        if cont != offsets:
            ended = ", ".join(str(cur[d]) for d in sorted(offsets - cont))
            if ahead >= MIN_AHEAD:
                warnings.append(
                    f"corridor stops {ahead:.0f} m ahead of the ego, where the lane of lanelet(s)"
                    f" {ended} does not continue beside lanelet {nxt} (lanes merge or end)"
                )
                break
            warnings.append(
                f"lane of lanelet(s) {ended} does not continue beside lanelet {nxt} only"
                f" {ahead:.0f} m ahead of the ego: that lane is left out of the corridor"
            )
            offsets = cont
        # lanelets outside the corridor that lead into it: traffic merges in there
        inside = set(cur.values())
        for d in sorted(offsets):
            outside = [p for p in nt.pred(sl[d]) if p not in inside]
            if outside:
                warnings.append(
                    f"lanelet {sl[d]} also continues lanelet(s) {outside} (traffic merging"
                    " there enters the corridor)"
                )
        slices.append(sl)
        visited.add(nxt)
        ahead += nt.length(nxt)
    behind = ego_local_s
    while behind < MAX_BEHIND:
        first = slices[0]
        preds = nt.pred(first[0])
        if len(preds) != 1 or preds[0] in visited:
            break
        sl = nt.cross_section(preds[0])
        if not all(d in sl and first[d] in nt.succ(sl[d]) for d in offsets):
            break
        slices.insert(0, sl)
        visited.add(preds[0])
        behind += nt.length(preds[0])
    order = sorted(offsets)
    chain = [sl[0] for sl in slices]
    pts = [np.asarray(nt.get(lid).center_vertices, dtype=np.float64) for lid in chain]
    ref = _Polyline(np.concatenate(pts, axis=0))
    polys, centers = [], []
    for d in order:
        ids = [sl[d] for sl in slices]
        polys.append(shapely.union_all([nt.get(i).polygon.shapely_object for i in ids]))
        line = np.concatenate(
            [np.asarray(nt.get(i).center_vertices, dtype=np.float64) for i in ids], axis=0
        )
        centers.append(shapely.LineString(line))
    return _Corridor(slices, order, ref, polys, centers, ego_lanelet, warnings)


def _choose_ego_lanelet(
    nt: _Net, xy: np.ndarray, psi: float, dist: dict[int, float], src: str
) -> tuple[int, float]:
    """The ego's lanelet and the ego centre's station along that lanelet's centerline [m]."""
    found = list(nt.net.find_lanelet_by_position([xy])[0])
    if not found:  # just outside every lanelet (a gap, or rounding): the nearest within 1 m
        import shapely

        pt = shapely.Point(float(xy[0]), float(xy[1]))
        near = [(nt.get(i).polygon.shapely_object.distance(pt), i) for i in nt.ids]
        found = [i for d, i in near if d <= 1.0]
    cands = []
    for lid in sorted(int(i) for i in found):
        line = _Polyline(np.asarray(nt.get(lid).center_vertices, dtype=np.float64))
        s, d, head = line.project(xy)
        if abs(float(_wrap(psi - head[0]))) > math.pi / 2:
            continue  # the lanelet runs against the ego's heading
        cands.append((0 if lid in dist else 1, dist.get(lid, 0.0), abs(float(d[0])), lid, s[0]))
    if not cands:
        raise CommonRoadImportError(
            f"{src}: the ego at ({xy[0]:.2f}, {xy[1]:.2f}) heading {math.degrees(psi):.0f} deg"
            f" is on no lanelet in its direction (lanelets there: {sorted(found) or 'none'})",
            code="ego_off_road",
        )
    best = min(cands)
    return best[3], float(best[4])


# ----------------------------------------------------------------------------- obstacles


def _lane_distances(cor: _Corridor, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances [m] of each point to each lane's polygons and centreline, (lanes, N) each."""
    import shapely

    geo = shapely.points(pts)
    pd = np.stack([shapely.distance(p, geo) for p in cor.lane_polys])
    cd = np.stack([shapely.distance(c, geo) for c in cor.lane_centers])
    return pd, cd


@dataclass
class _Track:
    """An obstacle's samples on the corridor (arrays over the kept samples)."""

    oid: str
    length: float
    t: np.ndarray  # s, absolute
    s: np.ndarray  # m, front bumper
    lane: np.ndarray
    speed: float  # m/s, of an obstacle with a single recorded state (else 0)
    crossing: bool  # every on-corridor sample is transversal
    s_lo: float  # m, the smallest station its footprint covers on the corridor
    s_hi: float  # m, the largest
    v_cross: float = 0.0  # m/s, mean speed of a crossing obstacle while on the corridor
    n_turned: int = 0  # on-corridor samples left out as transversal (an aligned obstacle)
    n_unplaced: int = 0  # recorded states without a position (left out)
    reentry: bool = False  # a later stay on the corridor, after the obstacle had left it backwards
    on_mask: np.ndarray | None = None  # per recorded state: on the corridor
    s_by_state: np.ndarray | None = None  # per recorded state: station of its centre [m]


def _obstacle_states(obs: Any) -> tuple[list[tuple[int, np.ndarray, float, float]], int]:
    """(time step, position [m], orientation [rad], speed [m/s]) of every recorded state with a
    position, and the number of states without one (CommonRoad's lateral and other curvilinear
    states carry a distance or curvature instead; they cannot be placed on the map).

    Raises ValueError when no state of the obstacle has a position."""
    states = [obs.initial_state]
    traj = getattr(getattr(obs, "prediction", None), "trajectory", None)
    if traj is not None:
        states += list(traj.state_list)
    out: dict[int, tuple[int, np.ndarray, float, float]] = {}
    unplaced = 0
    for st in states:
        if getattr(st, "position", None) is None:
            unplaced += 1
            continue
        k = int(round(_num(st.time_step)))
        psi = _num(getattr(st, "orientation", 0.0) or 0.0)
        v = getattr(st, "velocity", None)
        out.setdefault(k, (k, _xy(st.position), psi, _num(v) if v is not None else 0.0))
    if not out:
        raise ValueError(f"none of its {len(states)} recorded state(s) has a position")
    return [out[k] for k in sorted(out)], unplaced


def _set_based(obs: Any) -> bool:
    """Whether the obstacle's future is a set-based prediction (occupancy sets per time step)."""
    pred = getattr(obs, "prediction", None)
    return pred is not None and hasattr(pred, "occupancies") and not hasattr(pred, "trajectory")


def _set_touches(cor: _Corridor, obs: Any) -> bool:
    """Whether a set-based obstacle's initial shape or any occupancy set meets a corridor lane."""
    if _track(cor, obs, 1.0, 1) is not None:
        return True
    for occ in obs.prediction.occupancies.values():
        geo = getattr(occ, "shapely_object", None)
        if geo is None:
            shape = getattr(occ, "shape", None)
            geo = getattr(shape, "shapely_object", None)
        if geo is None or any(geo.intersects(poly) for poly in cor.lane_polys):
            return True  # a set it cannot place counts as reaching the corridor
    return False


def _stays(on: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[a, b)`` of consecutive recorded states on the corridor."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _tracks(cor: _Corridor, obs: Any, dt: float, stride: int) -> list[_Track]:
    """The obstacle's samples on the corridor: one track, or none when it never touches it.

    An obstacle that leaves the corridor and re-enters it *behind* the station where it left
    (around a roundabout's ring, or through lanelets whose polygons overlap the corridor's) is
    split at that re-entry: one track per stay, the later ones with ids ``<id>.2``, ``<id>.3``.
    One track would interpolate between its exit and its re-entry: a vehicle driving backwards
    along the corridor, which no recording shows. The later stays are marked ``reentry``."""
    whole = _track(cor, obs, dt, stride)
    if whole is None or whole.crossing:
        return [] if whole is None else [whole]
    if not np.any(np.diff(whole.s) < -whole.length):
        return [whole]
    out: list[_Track] = []
    assert whole.on_mask is not None and whole.s_by_state is not None
    for k, mask in enumerate(_split_masks(whole.on_mask, whole.s_by_state, whole.length)):
        tr = _track(cor, obs, dt, stride, mask)
        if tr is not None:
            tr.oid, tr.reentry = (whole.oid, False) if k == 0 else (f"{whole.oid}.{k + 1}", True)
            out.append(tr)
    return out


def _split_masks(on: np.ndarray, s: np.ndarray, tol: float) -> list[np.ndarray]:
    """Masks over the recorded states: the stays on the corridor, merged while each one starts
    ahead of (or within a car length behind) where the previous one ended."""
    masks: list[np.ndarray] = []
    last_end = -math.inf
    for a, b in _stays(on):
        if masks and s[a] >= last_end - tol:
            masks[-1][a:b] = True
        else:
            m = np.zeros(len(on), dtype=bool)
            m[a:b] = True
            masks.append(m)
        last_end = float(s[b - 1])
    return masks


def _track(
    cor: _Corridor, obs: Any, dt: float, stride: int, mask: np.ndarray | None = None
) -> _Track | None:
    """The obstacle's samples on the corridor, or None when it never touches it.

    A sample is on the corridor when its centre lies in a corridor lane, or (driving along the
    corridor) within half its width of one. Straddling samples (the body over two lanes) between
    samples of different lanes are left out, so that the vehicle occupies both lanes for the
    whole of its lane change; then every ``stride``-th time step is kept, plus the samples next
    to a lane change and the first and last one."""
    oid = str(obs.obstacle_id)
    length, width, offset = _shape_dims(obs.obstacle_shape)
    states, unplaced = _obstacle_states(obs)
    ks = np.array([x[0] for x in states])
    pos = np.array([x[1] for x in states])
    psi = np.array([x[2] for x in states])
    c, sn = np.cos(psi), np.sin(psi)
    centre = pos + np.stack([c * offset[0] - sn * offset[1], sn * offset[0] + c * offset[1]], 1)
    s_c, _d, head = cor.ref.project(centre)
    pd, cd = _lane_distances(cor, centre)
    n = np.arange(len(ks))
    lane = np.argmin(pd + 1e-6 * cd, axis=0)
    dmin = pd[lane, n]
    rel = np.abs(_wrap(psi - head))
    aligned = rel <= math.radians(MAX_HEADING_DEG)
    on = np.where(aligned, dmin <= 0.5 * width + 1e-9, dmin <= 1e-9)
    on_all = on.copy()
    if mask is not None:
        on &= mask
    if not on.any():
        return None
    half = 0.5 * (length * np.abs(np.cos(rel)) + width * np.abs(np.sin(rel)))
    crossing = not bool((on & aligned).any())
    if crossing:
        on_idx = np.flatnonzero(on)
        a, b = int(on_idx[0]), int(on_idx[-1])
        path = float(np.sum(np.linalg.norm(np.diff(centre[a : b + 1], axis=0), axis=1)))
        span = float(ks[b] - ks[a]) * dt
        v_cross = path / span if span > 0 else max(x[3] for x in states)
        return _Track(
            oid, length, ks[on] * dt, s_c[on], lane[on], 0.0, True,
            float(np.min(s_c[on] - half[on])), float(np.max(s_c[on] + half[on])), v_cross,
        )  # fmt: skip
    idx = np.flatnonzero(on & aligned)
    ln = lane[idx]
    straddle = (np.sum(pd[:, idx] < 0.5 * width - 0.1, axis=0) >= 2) if cor.lanes > 1 else None
    keep = np.ones(len(idx), dtype=bool)
    if straddle is not None:
        i = 0
        while i < len(idx):
            if not straddle[i]:
                i += 1
                continue
            j = i
            while j + 1 < len(idx) and straddle[j + 1]:
                j += 1
            if i > 0 and j + 1 < len(idx) and ln[i - 1] != ln[j + 1]:
                keep[i : j + 1] = False
            i = j + 1
    idx, ln = idx[keep], ln[keep]
    sel = ks[idx] % stride == 0
    sel[0] = sel[-1] = True
    sel[1:] |= ln[1:] != ln[:-1]
    sel[:-1] |= ln[1:] != ln[:-1]
    idx, ln = idx[sel], ln[sel]
    speed = states[0][3] if len(states) == 1 and hasattr(obs, "prediction") else 0.0
    return _Track(
        oid, length, ks[idx] * dt, s_c[idx] + 0.5 * length, ln, max(speed, 0.0), False,
        float(np.min(s_c[idx] - half[idx])), float(np.max(s_c[idx] + half[idx])),
        n_turned=int(np.count_nonzero(on & ~aligned)), n_unplaced=unplaced,
        on_mask=on_all, s_by_state=s_c,
    )  # fmt: skip


def _round_t(t: float) -> float:
    return round(float(t), 9)


def _vehicle_from_track(tr: _Track) -> OtherVehicle:
    samples = [
        TrajectorySample(_round_t(t), round(float(s), 6), int(ln))
        for t, s, ln in zip(tr.t, tr.s, tr.lane, strict=True)
    ]
    if len(samples) == 1 and tr.speed > 0:
        x = samples[0]
        samples.append(TrajectorySample(_round_t(x.t + 1.0), round(x.s + tr.speed, 6), x.lane))
    return OtherVehicle(tr.oid, tr.length, trajectory=tuple(samples))


# ----------------------------------------------------------------------------- lights, signs


def _light_closed(
    cycle: Any, dt: float, t_from: float, t_to: float
) -> tuple[list[tuple[float, float]], dict[str, float] | None]:
    """Closed intervals [s] covering [t_from, t_to], and the exact cyclic form when the cycle
    has a single green phase (None otherwise)."""
    elems = [(str(e.state.name), int(e.duration)) for e in cycle.cycle_elements]
    elems = [(st, du) for st, du in elems if du > 0]
    period = sum(du for _, du in elems)
    off = int(cycle.time_offset or 0)
    if period <= 0:
        return [], None
    # the non-green runs of one period, in steps relative to the period's start
    runs: list[list[int]] = []
    pos = 0
    for st, du in elems:
        if st != "GREEN":
            if runs and runs[-1][1] == pos:
                runs[-1][1] = pos + du
            else:
                runs.append([pos, pos + du])
        pos += du
    intervals: list[list[float]] = []
    k_from, k_to = t_from / dt, t_to / dt
    n0 = math.floor((k_from - off) / period) - 1
    n1 = math.ceil((k_to - off) / period) + 1
    for n in range(n0, n1 + 1):
        base = off + n * period
        for a, b in runs:
            ta, tb = (base + a) * dt, (base + b) * dt
            if intervals and abs(intervals[-1][1] - ta) < 1e-9:
                intervals[-1][1] = tb
            else:
                intervals.append([ta, tb])
    closed = [
        (max(_round_t(a), _round_t(t_from)), _round_t(b))
        for a, b in intervals
        if b >= t_from - 1e-9 and a <= t_to + 1e-9
    ]
    # cyclic form: exactly one green run (cyclically)
    greens = [i for i, (st, _) in enumerate(elems) if st == "GREEN"]
    cyc = None
    if not greens:
        cyc = {"cycle": period * dt, "green": 0.0, "yellow": 0.0, "offset": 0.0}
    else:
        starts = [i for i in greens if elems[i - 1][0] != "GREEN" or len(greens) == len(elems)]
        if len(greens) == len(elems):
            starts = [0]
        if len(starts) == 1:
            i0 = starts[0]
            rot = elems[i0:] + elems[:i0]
            p_g = sum(du for _, du in elems[:i0])
            g = 0
            j = 0
            while j < len(rot) and rot[j][0] == "GREEN":
                g += rot[j][1]
                j += 1
            y = 0
            while j < len(rot) and rot[j][0] == "YELLOW":
                y += rot[j][1]
                j += 1
            cyc_len = period * dt
            cyc = {
                "cycle": cyc_len,
                "green": g * dt,
                "yellow": y * dt,
                "offset": round((-(off + p_g) * dt) % cyc_len, 9),
            }
    return closed, cyc


def _max_speed(net: Any, ll: Any) -> float | None:
    """The smallest MAX_SPEED [m/s] among the lanelet's traffic signs, or None."""
    vals = []
    for sid in sorted(ll.traffic_signs or ()):
        sign = net.find_traffic_sign_by_id(int(sid))
        if sign is None:
            continue
        for el in sign.traffic_sign_elements:
            name = getattr(el.traffic_sign_element_id, "name", "")
            if name == "MAX_SPEED" and el.additional_values:
                with contextlib.suppress(ValueError, TypeError):
                    vals.append(float(el.additional_values[0]))
    return min(vals) if vals else None


def _speed_limits(nt: _Net, cor: _Corridor) -> list[SpeedLimit]:
    zones: list[tuple[int, float, float, float]] = []  # lane, from, to, v_max
    for lane in range(cor.lanes):
        for lid in cor.lane_lanelets(lane):
            ll = nt.get(lid)
            v = _max_speed(nt.net, ll)
            if v is None or not v > 0:
                continue
            c = np.asarray(ll.center_vertices, dtype=np.float64)
            s, _, _ = cor.ref.project(np.stack([c[0], c[-1]]))
            a, b = float(s[0]), float(s[1])
            if b <= a:
                continue
            prev = zones[-1] if zones else None
            if prev and prev[0] == lane and prev[3] == v and abs(prev[2] - a) < 1.0:
                zones[-1] = (lane, prev[1], b, v)
            else:
                zones.append((lane, a, b, v))
    grouped: dict[tuple[float, float, float], list[int]] = {}
    for lane, a, b, v in zones:
        grouped.setdefault((round(a, 4), round(b, 4), v), []).append(lane)
    return [
        SpeedLimit(tuple(sorted(lanes)), a, b, v) for (a, b, v), lanes in sorted(grouped.items())
    ]


# ----------------------------------------------------------------------------- the import


def _overlaps(a: tuple[set[int], float, float], b: tuple[set[int], float, float]) -> bool:
    """Two (lanes, rear, front) boxes share a lane and overlap with positive length."""
    return bool(a[0] & b[0]) and min(a[2], b[2]) - max(a[1], b[1]) > 1e-9


@dataclass
class _Ego:
    xy: np.ndarray  # m, centre
    psi: float  # rad
    v: float  # m/s, clipped to [0, v_max]
    t0: float  # s
    vehicle: VehicleParams
    obstacle_id: int | None  # the recorded obstacle that is the ego, if the file names one


def _ego(cr_scenario: Any, pp: Any, dt: float, src: str, warnings: list[str]) -> _Ego:
    st0 = pp.initial_state
    try:
        xy = _xy(st0.position)
    except ValueError as e:
        msg = f"{src}: planning problem {pp.planning_problem_id}: {e}"
        raise CommonRoadImportError(msg, code="bad_ego") from None
    psi = _num(getattr(st0, "orientation", 0.0) or 0.0)
    v_raw = _num(getattr(st0, "velocity", 0.0) or 0.0)
    t0 = _round_t(int(round(_num(st0.time_step))) * dt)
    vehicle = VehicleParams()
    ego_id = getattr(pp, "ego_id", None)
    obstacle = cr_scenario.obstacle_by_id(int(ego_id)) if ego_id is not None else None
    if obstacle is None:
        obstacle = _own_recording(cr_scenario, pp, xy)
        if obstacle is not None:
            warnings.append(
                f"obstacle {obstacle.obstacle_id} is the ego's own recording (the planning"
                " problem's id, its initial time and position): skipped, its length is the ego's"
            )
    if obstacle is not None:
        vehicle = replace(vehicle, length=_shape_dims(obstacle.obstacle_shape)[0])
    v = min(max(v_raw, 0.0), vehicle.v_max)
    if v != v_raw:
        warnings.append(f"ego speed {v_raw:.3f} m/s clipped to {v:.3f} m/s")
    return _Ego(xy, psi, v, t0, vehicle, None if obstacle is None else int(obstacle.obstacle_id))


def _own_recording(cr_scenario: Any, pp: Any, xy: np.ndarray) -> Any:
    """The obstacle that records the ego, when the file keeps it: the planning problem's id,
    recorded from the same time step at the same position (within 1 cm); else None."""
    ids = {int(o.obstacle_id) for o in cr_scenario.obstacles}
    if int(pp.planning_problem_id) not in ids:
        return None
    obs = cr_scenario.obstacle_by_id(int(pp.planning_problem_id))
    st = getattr(obs, "initial_state", None)
    if st is None or getattr(st, "position", None) is None:
        return None
    try:
        same_t = _num(st.time_step) == _num(pp.initial_state.time_step)
        near = float(np.linalg.norm(_xy(st.position) - xy)) <= 0.01
    except (TypeError, ValueError):  # a position the importer cannot read: not the ego's
        return None
    return obs if same_t and near else None


def _default_horizon_t(cr_scenario: Any, pp: Any, dt: float, t0: float) -> float:
    """The latest goal time, else the recording's end, minus t0 [s] (None: neither > 0)."""
    goal_steps = [
        _num(st.time_step.end) if hasattr(st.time_step, "end") else _num(st.time_step)
        for st in pp.goal.state_list
        if getattr(st, "time_step", None) is not None
    ]
    if goal_steps:
        return max(goal_steps) * dt - t0
    last = [
        o.prediction.final_time_step
        for o in cr_scenario.dynamic_obstacles
        if getattr(o, "prediction", None) is not None
    ]
    return max(last) * dt - t0 if last else -1.0


@dataclass
class _Others:
    kept: list[OtherVehicle] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    overlapping: list[str] = field(default_factory=list)
    crossing: list[str] = field(default_factory=list)
    lines: list[TrafficLight] = field(default_factory=list)  # crossing traffic's stop lines


def _other_road_users(
    cr_scenario: Any,
    cor: _Corridor,
    ego: _Ego,
    ego_box: tuple[set[int], float, float],
    gap_min: float,
    stride: int,
    warnings: list[str],
    src: str,
) -> _Others:
    """Every obstacle as a sampled vehicle, a crossing stop line, or dropped (module docstring)."""

    dt = float(cr_scenario.dt)
    t0 = ego.t0
    out = _Others()
    boxes: list[tuple[tuple[set[int], float, float], str]] = []
    obstacles = sorted(
        list(cr_scenario.dynamic_obstacles) + list(cr_scenario.static_obstacles),
        key=lambda o: int(o.obstacle_id),
    )
    for obs in obstacles:
        oid = str(obs.obstacle_id)
        if int(obs.obstacle_id) == ego.obstacle_id:
            continue
        if getattr(obs.obstacle_type, "name", "") in _NOT_VEHICLES:
            continue
        if _set_based(obs):
            if _set_touches(cor, obs):
                n = len(obs.prediction.occupancies)
                raise CommonRoadImportError(
                    f"{src}: obstacle {oid} has a set-based prediction ({n} occupancy sets) that"
                    " reaches the corridor; sbomp's vehicles follow one trajectory each, and no"
                    " single trajectory covers the set (neither does its initial state alone)",
                    code="unsupported_prediction",
                )
            out.dropped.append(oid)
            continue
        try:
            tracks = _tracks(cor, obs, dt, stride)
        except ValueError as e:
            raise CommonRoadImportError(
                f"{src}: obstacle {oid}: {e}", code="bad_obstacle"
            ) from None
        if not tracks:
            out.dropped.append(oid)
            continue
        if len(tracks) > 1:
            warnings.append(
                f"obstacle {oid} leaves the corridor and re-enters it behind where it left"
                f" (a roundabout's ring, or overlapping lanelets): one vehicle per stay"
                f" ({', '.join(t.oid for t in tracks)}); each later one waits at its entry"
                " point from t0 until it enters (the ego yields to it)"
            )
        _place_tracks(tracks, t0, ego_box, gap_min, boxes, out, warnings)
    return out


def _place_tracks(
    tracks: list[_Track],
    t0: float,
    ego_box: tuple[set[int], float, float],
    gap_min: float,
    boxes: list[tuple[tuple[set[int], float, float], str]],
    out: _Others,
    warnings: list[str],
) -> None:
    """Each track as a kept vehicle, a crossing stop line, or dropped (module docstring);
    ``ego_box`` (lanes, rear, front bumper [m]) is the ego at t0."""
    from sbomp.prediction import position_at

    _, ego_rear, ego_s = ego_box

    for tr in tracks:
        oid = tr.oid
        if tr.reentry and float(tr.t[0]) > t0:  # waits at its entry point until it enters
            tr.t = np.concatenate(([t0], tr.t))
            tr.s = np.concatenate((tr.s[:1], tr.s))
            tr.lane = np.concatenate((tr.lane[:1], tr.lane))
        if tr.crossing:
            if tr.s_hi <= ego_rear:
                warnings.append(
                    f"obstacle {oid} crosses the corridor behind the ego"
                    f" (s {tr.s_lo:.1f}..{tr.s_hi:.1f} m): ignored"
                )
                out.dropped.append(oid)
                continue
            if tr.s_lo < ego_s:
                warnings.append(
                    f"obstacle {oid} crosses the corridor at s {tr.s_lo:.1f}..{tr.s_hi:.1f} m,"
                    f" over the ego's front bumper ({ego_s:.1f} m): its stop line is put there"
                )
            clear = min((0.5 * tr.length + gap_min) / max(tr.v_cross, 0.5), 10.0)
            until = _round_t(float(tr.t[-1]) + clear)
            line = TrafficLight(f"x{oid}", round(max(tr.s_lo, ego_s), 6), closed=((t0, until),))
            out.lines.append(line)
            out.crossing.append(oid)
            continue
        if tr.n_unplaced:
            warnings.append(
                f"obstacle {oid}: {tr.n_unplaced} recorded state(s) have no position (lateral"
                f" or curvilinear states): left out, {len(tr.t)} sample(s) kept"
            )
        if tr.n_turned:
            warnings.append(
                f"obstacle {oid}: {tr.n_turned} recorded state(s) on the corridor turned more"
                f" than {MAX_HEADING_DEG:g} deg from it (by their orientation): left out,"
                f" {len(tr.t)} sample(s) kept"
            )
        ov = _vehicle_from_track(tr)
        s, lanes = position_at(ov, t0, t0)
        box = (set(lanes), s - ov.length, s)
        if _overlaps(ego_box, box):
            warnings.append(
                f"obstacle {oid} overlaps the ego at t0 in lane {min(box[0])}"
                f" ([{box[1]:.2f}, {box[2]:.2f}] m vs [{ego_box[1]:.2f}, {ego_box[2]:.2f}] m):"
                " dropped"
            )
            out.overlapping.append(oid)
            continue
        hit = next((other for b, other in boxes if _overlaps(b, box)), None)
        if hit is not None:
            warnings.append(f"obstacle {oid} overlaps obstacle {hit} at t0: dropped")
            out.overlapping.append(oid)
            continue
        boxes.append((box, oid))
        out.kept.append(ov)


def _traffic_lights(
    nt: _Net,
    cor: _Corridor,
    ego_s: float,
    t0: float,
    horizon_t: float,
    dt: float,
    warnings: list[str],
) -> list[TrafficLight]:
    """The lights referenced by corridor lanelets, as stop lines (module docstring)."""
    stops: dict[int, float] = {}
    for lane in range(cor.lanes):
        for lid in cor.lane_lanelets(lane):
            ll = nt.get(lid)
            refs = {int(x) for x in (ll.traffic_lights or ())}
            stop = ll.stop_line
            ref = getattr(stop, "traffic_light_ref", None)
            if isinstance(ref, int):
                refs.add(ref)
            elif ref:
                refs.update(int(x) for x in ref)
            if not refs:
                continue
            if stop is not None and stop.start is not None and stop.end is not None:
                p = 0.5 * (np.asarray(stop.start, float) + np.asarray(stop.end, float))
            else:
                p = np.asarray(ll.center_vertices, dtype=np.float64)[-1]
            s_stop = float(cor.ref.project(p)[0][0])
            for r in refs:
                stops[r] = min(stops.get(r, math.inf), s_stop)
    out = []
    for tid in sorted(stops):
        tl = nt.net.find_traffic_light_by_id(tid)
        if tl is None:
            raise CommonRoadImportError(
                f"{nt.source}: traffic light {tid} is referenced but missing",
                code="broken_reference",
            )
        s_l = round(stops[tid], 6)
        if s_l < ego_s:
            warnings.append(
                f"traffic light {tid} at s = {s_l:.1f} m is behind the ego's front bumper"
                f" ({ego_s:.1f} m): skipped"
            )
            continue
        cycle = tl.traffic_light_cycle
        if not tl.active or cycle is None or not cycle.cycle_elements:
            warnings.append(f"traffic light {tid} is inactive: skipped")
            continue
        period = sum(int(e.duration) for e in cycle.cycle_elements) * dt
        t_to = t0 + horizon_t + period
        closed, cyc = _light_closed(cycle, dt, t0, t_to)
        if cyc is not None:
            c = cyc
            out.append(
                TrafficLight(str(tid), s_l, c["cycle"], c["green"], c["yellow"], c["offset"],
                             tuple(closed))
            )  # fmt: skip
            continue
        warnings.append(
            f"traffic light {tid}: several green phases per cycle; its closed intervals cover"
            f" t <= {t_to:.1f} s only"
        )
        out.append(TrafficLight(str(tid), s_l, closed=tuple(closed)))
    return out


def _left_out(nt: _Net, cor: _Corridor) -> list[tuple[int, str]]:
    """Lanelets the corridor leaves out although they lie beside or across it: neighbours
    marked as driving the other way (``opposite direction``), and lanelets overlapping a
    corridor lane by more than 1 m^2 without being part of it, aligned with it within
    ``MAX_HEADING_DEG`` (``not adjacent``: not linked as a same-direction neighbour), against it
    (``opposite direction``) or across it (``crossing``)."""
    import shapely

    inside = {lid for sl in cor.slices for lid in sl.values()}
    out: dict[int, str] = {}
    for sl in cor.slices:
        for lid in sl.values():
            ll = nt.get(lid)
            for adj, same in ((ll.adj_left, ll.adj_left_same_direction),
                              (ll.adj_right, ll.adj_right_same_direction)):  # fmt: skip
                if adj is not None and not same and int(adj) in nt.preds and adj not in inside:
                    out[int(adj)] = "opposite direction"
    union = shapely.union_all(cor.lane_polys)
    for lid in nt.ids:
        if lid in inside or lid in out:
            continue
        poly = nt.get(lid).polygon.shapely_object
        if not poly.intersects(union) or poly.intersection(union).area <= 1.0:
            continue
        c = np.asarray(nt.get(lid).center_vertices, dtype=np.float64)
        mid = c[len(c) // 2 - 1 : len(c) // 2 + 1] if len(c) > 2 else c
        head = math.atan2(mid[-1, 1] - mid[0, 1], mid[-1, 0] - mid[0, 0])
        _s, _d, ref_head = cor.ref.project(mid.mean(axis=0))
        rel = abs(float(_wrap(head - ref_head[0])))
        if rel <= math.radians(MAX_HEADING_DEG):
            out[lid] = "not adjacent"
        elif rel >= math.pi - math.radians(MAX_HEADING_DEG):
            out[lid] = "opposite direction"
        else:
            out[lid] = "crossing"
    return sorted(out.items())


def _ego_and_corridor(
    cr_scenario: Any, pp: Any, nt: _Net, dt: float, warnings: list[str]
) -> tuple[_Ego, _Corridor, int]:
    """The ego, its corridor and the ego lanelet (module docstring: Ego, Route and corridor)."""
    src = nt.source
    ego = _ego(cr_scenario, pp, dt, src, warnings)
    goal = _goal_lanelets(nt, pp)
    dist = _route_distances(nt, goal) if goal else {}
    if not goal:
        warnings.append("no goal lanelets or position: the ego's heading sets the direction")
    ego_lanelet, ego_local = _choose_ego_lanelet(nt, ego.xy, ego.psi, dist, src)
    if goal and ego_lanelet not in dist:
        warnings.append(f"the goal lanelets {sorted(goal)} are not reachable from the ego")
    cor = _build_corridor(nt, ego_lanelet, ego_local + 0.5 * ego.vehicle.length, dist)
    warnings += cor.warnings
    left = _left_out(nt, cor)
    for why in ("opposite direction", "not adjacent", "crossing"):
        ids = [lid for lid, w in left if w == why]
        if ids:
            warnings.append(f"lanelet(s) {ids} left out of the corridor: {why}")
    cor.left_out = left
    return ego, cor, ego_lanelet


def _choose_planning_problem(pps: Any, wanted: int | None, src: str) -> tuple[int, Any]:
    probs = dict(getattr(pps, "planning_problem_dict", {}) or {})
    if not probs:
        raise CommonRoadImportError(
            f"{src}: the file has no planning problem (no ego)", code="no_planning_problem"
        )
    if wanted is None:
        return min(probs), probs[min(probs)]
    if wanted not in probs:
        raise CommonRoadImportError(
            f"{src}: no planning problem {wanted} (the file has {sorted(probs)})",
            code="no_planning_problem",
        )
    return wanted, probs[wanted]


def _ego_on_corridor(
    ego: _Ego, cor: _Corridor, src: str, warnings: list[str]
) -> tuple[int, float, float]:
    """The ego's lane, its station s [m] (front bumper) and the corridor's length ahead of it
    [m]; CommonRoadImportError when too little of the corridor lies ahead, a warning when the
    ego's heading is far from its lane's."""
    ego_sc, _d, ego_head = cor.ref.project(ego.xy)
    ego_s = round(float(ego_sc[0]) + 0.5 * ego.vehicle.length, 6)
    ego_lane = cor.offsets.index(0)
    ahead = cor.ref.length - ego_s
    if ahead < MIN_CORRIDOR_AHEAD:
        raise CommonRoadImportError(
            f"{src}: the corridor ends {ahead:.1f} m ahead of the ego (at the end of lanelet"
            f" {cor.slices[-1][0]}): nothing to plan",
            code="corridor_too_short",
        )
    turn = abs(float(_wrap(ego.psi - ego_head[0])))
    if turn > math.radians(MAX_HEADING_DEG):
        warnings.append(
            f"the ego's heading differs from its lane's by {math.degrees(turn):.0f} deg"
        )
    return ego_lane, ego_s, ahead


def _goal_horizon_t(cr_scenario: Any, pp: Any, dt: float, t0: float, warnings: list[str]) -> float:
    """The default horizon_t [s]: to the planning problem's goal time (module docstring), or
    Planning's default with a warning when the goal has no time after ``t0``."""
    horizon_t = _default_horizon_t(cr_scenario, pp, dt, t0)
    if not horizon_t > 0:
        warnings.append(f"no goal time after t0: horizon_t {Planning().horizon_t} s used")
        horizon_t = Planning().horizon_t
    return horizon_t


def _planning(
    horizon_s: float | None,
    horizon_t: float,
    overrides: dict[str, Any] | None,
    ahead: float,
    warnings: list[str],
) -> Planning:
    """The imported scenario's planning settings: ``horizon_s`` [m] (None: the corridor ahead,
    at most HORIZON_S_CAP; a warning when it reaches past the corridor's end), ``horizon_t``
    [s], then ``overrides`` (Planning fields; an unknown one is a CommonRoadImportError)."""
    if horizon_s is None:
        horizon_s = min(HORIZON_S_CAP, ahead)
    elif horizon_s > ahead + 1e-9:
        warnings.append(
            f"horizon_s {horizon_s:.1f} m reaches past the corridor's end ({ahead:.1f} m ahead)"
        )
    planning = replace(Planning(), horizon_s=round(float(horizon_s), 6), horizon_t=horizon_t)
    if overrides:
        unknown = sorted(set(overrides) - set(Planning.__dataclass_fields__))
        if unknown:
            raise CommonRoadImportError(
                f"planning_overrides: unknown setting {unknown[0]!r}", code="bad_option"
            )
        planning = replace(planning, **overrides)
    return planning


def _validated(sc: Scenario, src: str) -> Scenario:
    """``sc`` validated exactly as a file is (CommonRoadImportError when it is invalid)."""
    try:
        return scenario_from_dict(scenario_to_dict(sc))
    except ScenarioError as e:
        raise CommonRoadImportError(
            f"{src}: the imported scenario is invalid: {e}", code="invalid_scenario"
        ) from None


def convert_commonroad(
    cr_scenario: Any,
    planning_problems: Any,
    *,
    source: str = "<memory>",
    planning_problem_id: int | None = None,
    horizon_s: float | None = None,
    horizon_t: float | None = None,
    planning_overrides: dict[str, Any] | None = None,
    sample_dt: float = DEFAULT_SAMPLE_DT,
) -> tuple[Scenario, ImportReport]:
    """Convert commonroad-io objects (a ``Scenario`` and a ``PlanningProblemSet``) to a
    :class:`~sbomp.scenario.Scenario` and an :class:`ImportReport`.

    See the module docstring for every mapping choice. ``horizon_s`` [m], ``horizon_t`` [s]
    and ``planning_overrides`` (any :class:`~sbomp.scenario.Planning` field) override the
    chosen planning settings; ``sample_dt`` [s] is the spacing of the kept trajectory samples
    (0: every recorded step). Raises :class:`CommonRoadImportError`."""
    t_start = time.perf_counter()
    src = source
    dt = float(cr_scenario.dt)
    if not dt > 0:
        raise CommonRoadImportError(
            f"{src}: scenario time step dt = {dt} must be > 0", code="bad_time_step"
        )
    pp_id, pp = _choose_planning_problem(planning_problems, planning_problem_id, src)
    nt = _Net(cr_scenario.lanelet_network, src)
    if not nt.ids:
        raise CommonRoadImportError(f"{src}: the lanelet network is empty", code="empty_network")
    warnings: list[str] = []

    # ---- ego, route, corridor
    ego, cor, ego_lanelet = _ego_and_corridor(cr_scenario, pp, nt, dt, warnings)
    ego_lane, ego_s, ahead = _ego_on_corridor(ego, cor, src, warnings)

    # ---- planning settings
    if horizon_t is None:
        horizon_t = _goal_horizon_t(cr_scenario, pp, dt, ego.t0, warnings)
    planning = _planning(horizon_s, horizon_t, planning_overrides, ahead, warnings)

    # ---- road users, lights, limits
    stride = max(1, int(math.floor(sample_dt / dt + 1e-9))) if sample_dt > 0 else 1
    ego_box = ({ego_lane}, ego_s - ego.vehicle.length, ego_s)
    others = _other_road_users(
        cr_scenario, cor, ego, ego_box, planning.gap_min, stride, warnings, src
    )
    lights = _traffic_lights(nt, cor, ego_s, ego.t0, planning.horizon_t, dt, warnings)
    limits = _speed_limits(nt, cor)
    lanelets = tuple(cor.lane_lanelets(i) for i in range(cor.lanes))
    cr_id = str(getattr(cr_scenario, "scenario_id", "") or "")
    name = (Path(src).stem if src != "<memory>" else cr_id) or cr_id or "commonroad"
    sc = Scenario(
        name=name,
        road=Road(cor.lanes, tuple(limits), ()),
        ego=EgoState(ego_lane, ego_s, ego.v, ego.t0),
        vehicle=ego.vehicle,
        others=tuple(others.kept),
        traffic_lights=tuple(others.lines + lights),
        planning=planning,
        description=(
            f"Imported from CommonRoad {Path(src).name} (scenario {cr_id}, planning problem"
            f" {pp_id}) by"
            f" sbomp.commonroad: lanes (0 rightmost) of lanelets {[list(x) for x in lanelets]},"
            " s = 0 at the corridor's start."
        ),
    )
    sc = _validated(sc, src)
    report = ImportReport(
        source=src,
        name=name,
        planning_problem_id=int(pp_id),
        corridor_length=cor.ref.length,
        lanes=cor.lanes,
        lanelets=lanelets,
        ego_lanelet=ego_lanelet,
        ego_lane=ego_lane,
        ego_s=ego_s,
        horizon_s=planning.horizon_s,
        horizon_t=planning.horizon_t,
        vehicles_kept=tuple(o.id for o in others.kept),
        vehicles_dropped=tuple(others.dropped),
        vehicles_overlapping=tuple(others.overlapping),
        crossing=tuple(others.crossing),
        lights=tuple(tl.id for tl in lights),
        speed_limits=len(limits),
        warnings=tuple(warnings),
        left_out=tuple(cor.left_out),
        seconds=time.perf_counter() - t_start,
    )
    return sc, report


def read_commonroad(path: str | Path) -> tuple[Any, Any]:
    """commonroad-io's (Scenario, PlanningProblemSet) of a file; CommonRoadImportError naming
    the file when it cannot be read."""
    reader = _commonroad_reader()
    p = Path(path)
    if not p.is_file():
        raise CommonRoadImportError(f"{p}: cannot read (no such file)", code="unreadable")
    try:
        with _quiet_commonroad():
            return reader(str(p)).open()  # type: ignore[no-any-return]
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad file
        raise CommonRoadImportError(
            f"{p}: not a readable CommonRoad file ({type(e).__name__}: {e})", code="unreadable"
        ) from None


def import_commonroad(
    path: str | Path,
    *,
    horizon_s: float | None = None,
    horizon_t: float | None = None,
    planning_overrides: dict[str, Any] | None = None,
    planning_problem_id: int | None = None,
    sample_dt: float = DEFAULT_SAMPLE_DT,
) -> tuple[Scenario, ImportReport]:
    """Read a CommonRoad XML file and convert it (see :func:`convert_commonroad`).

    Raises :class:`CommonRoadImportError` (a :class:`~sbomp.scenario.ScenarioError`) for an
    unreadable file, a missing ``commonroad-io``, or unsupported input, naming the culprit."""
    t_start = time.perf_counter()
    p = Path(path)
    cr_scenario, pps = read_commonroad(p)
    sc, report = convert_commonroad(
        cr_scenario,
        pps,
        source=str(p),
        planning_problem_id=planning_problem_id,
        horizon_s=horizon_s,
        horizon_t=horizon_t,
        planning_overrides=planning_overrides,
        sample_dt=sample_dt,
    )
    return sc, replace(report, seconds=time.perf_counter() - t_start)


def is_commonroad_file(path: str | Path) -> bool:
    """True for a path that names a CommonRoad XML file (by its ``.xml`` suffix)."""
    return Path(path).suffix.lower() == ".xml"


def cli_error(e: ScenarioError | OSError, out: object) -> int:
    """How every CommonRoad command (import, solution import, export) reports a failure:
    ``error: MESSAGE`` on stderr for bad input (a ScenarioError, message naming the file and
    the field), ``error: OUT: cannot write (REASON)`` for an output that cannot be written
    (an OSError). Returns the exit code, 2."""
    if isinstance(e, OSError):
        print(f"error: {out}: cannot write ({e.strerror})", file=sys.stderr)
    else:
        print(f"error: {e}", file=sys.stderr)
    return 2


def cli_import(path: str | Path, out: str | Path | None, **kw: Any) -> int:
    """``sbomp import-commonroad FILE.xml --out SCENARIO.json``: import, save (when ``out``
    is given), print the report's summary to stdout. Returns the exit code: 0 on success, 2
    on an import error (message on stderr, no traceback). ``kw`` go to
    :func:`import_commonroad`."""
    try:
        sc, report = import_commonroad(path, **kw)
        if out is not None:
            save_scenario(sc, out)
    except (ScenarioError, OSError) as e:
        return cli_error(e, out)
    print(report.summary())
    if out is not None:
        print(f"  wrote {out}")
    return 0

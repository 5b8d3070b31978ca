"""Scenarios: the `sbomp.scenario/1` JSON format, its validation, loading and saving.

A scenario fixes the road (lanes, speed limits, lane-change bans), the ego's start state and
vehicle parameters, the other vehicles' predicted motion, traffic lights and the planning
settings (lattice and horizon). All quantities are SI (m, s, m/s, m/s^2, kg, W, J).

Validation errors are :class:`ScenarioError`, whose message names the offending field as a
JSON path (``others[2].length``) and the rule it breaks.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from sbomp import limits as _lim
from sbomp.model import VehicleParams

SCHEMA = "sbomp.scenario/1"


class ScenarioError(ValueError):
    """A scenario that is unreadable or breaks a rule; the message names the field."""


@dataclass(frozen=True)
class SpeedLimit:
    """Speed limit ``v_max`` [m/s] for front-bumper stations in ``[start, end)`` [m]."""

    lanes: tuple[int, ...]
    start: float
    end: float
    v_max: float


@dataclass(frozen=True)
class NoLaneChange:
    """Lane changes between two of ``lanes`` are banned where they meet ``(start, end)`` [m]."""

    lanes: tuple[int, ...]
    start: float
    end: float


@dataclass(frozen=True)
class Road:
    """Straight road with ``lanes`` lanes, lane 0 rightmost."""

    lanes: int = 1
    speed_limits: tuple[SpeedLimit, ...] = ()
    no_lane_change: tuple[NoLaneChange, ...] = ()


@dataclass(frozen=True)
class EgoState:
    """Start state: lane, front-bumper station s [m], speed v [m/s], time t [s]."""

    lane: int = 0
    s: float = 0.0
    v: float = 0.0
    t: float = 0.0


@dataclass(frozen=True)
class TrajectorySample:
    """One sample of a recorded/predicted trajectory: absolute time t [s], station s [m], lane."""

    t: float
    s: float
    lane: int


@dataclass(frozen=True)
class OtherVehicle:
    """Another road user: constant-acceleration prediction, or explicit samples."""

    id: str
    length: float = 4.5
    lane: int = 0
    s: float = 0.0
    v: float = 0.0
    a: float = 0.0
    trajectory: tuple[TrajectorySample, ...] = ()

    @property
    def sampled(self) -> bool:
        return len(self.trajectory) > 0


@dataclass(frozen=True)
class TrafficLight:
    """A stop line at station s [m]; cyclic phases and/or absolute closed intervals [s]."""

    id: str
    s: float
    cycle: float = 0.0  # 0: not cyclic
    green: float = 0.0
    yellow: float = 0.0
    offset: float = 0.0
    closed: tuple[tuple[float, float], ...] = ()

    @property
    def cyclic(self) -> bool:
        return self.cycle > 0.0


@dataclass(frozen=True)
class Planning:
    """Lattice and horizon settings.

    dt [s] step, da [m/s^2] acceleration quantum, horizon_s [m] and horizon_t [s] horizons,
    substeps safety checks per step, lane_change_steps steps per lane change,
    lane_change_cost [J], gap_min [m], time_headway [s].
    """

    dt: float = 1.0
    da: float = 0.5
    horizon_s: float = 200.0
    horizon_t: float = 20.0
    substeps: int = 4
    lane_change_steps: int = 2
    lane_change_cost: float = 5000.0
    gap_min: float = 2.0
    time_headway: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A whole planning problem (schema ``sbomp.scenario/1``)."""

    name: str
    road: Road = field(default_factory=Road)
    ego: EgoState = field(default_factory=EgoState)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    others: tuple[OtherVehicle, ...] = ()
    traffic_lights: tuple[TrafficLight, ...] = ()
    planning: Planning = field(default_factory=Planning)
    description: str = ""

    def with_planning(self, **changes: Any) -> Scenario:
        """A copy with some planning settings changed."""
        return replace(self, planning=replace(self.planning, **changes))


# ----------------------------------------------------------------------------- parsing


class _Reader:
    """Typed access to a JSON object with error messages naming the field path."""

    def __init__(self, obj: Any, path: str) -> None:
        if not isinstance(obj, dict):
            raise ScenarioError(f"{path or 'scenario'}: must be a JSON object")
        self.obj = obj
        self.path = path
        self.used: set[str] = set()

    def _p(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.obj

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.obj:
            if default is ...:
                raise ScenarioError(f"{self._p(key)}: missing required field")
            return default
        return self.obj[key]

    def number(self, key: str, default: Any = ..., *, integer: bool = False) -> Any:
        value = self.raw(key, default)
        if value is default and default is not ...:
            return value
        return checked_number(value, self._p(key), integer=integer)

    def string(self, key: str, default: Any = ...) -> Any:
        value = self.raw(key, default)
        if value is default and default is not ...:
            return value
        if not isinstance(value, str):
            raise ScenarioError(f"{self._p(key)}: must be a string, got {_short(value)}")
        cap = _lim.MAX_DESCRIPTION if key == "description" else _lim.MAX_STRING
        _require(len(value) <= cap, self._p(key), f"must have at most {cap} characters")
        return value

    def array(self, key: str, default: Any = ...) -> list[Any]:
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise ScenarioError(f"{self._p(key)}: must be a JSON array")
        cap = _lim.MAX_COUNTS.get(_lim.field_key(self._p(key)))
        if cap is not None:
            _require(len(value) <= cap, self._p(key), f"must have at most {cap} entries")
        return value

    def child(self, key: str, default_empty: bool = True) -> _Reader:
        value = self.raw(key, {} if default_empty else ...)
        return _Reader(value, self._p(key))

    def done(self) -> None:
        unknown = sorted(set(self.obj) - self.used)
        if unknown:
            raise ScenarioError(f"{self._p(unknown[0])}: unknown field")


def _require(cond: bool, path: str, rule: str) -> None:
    if not cond:
        raise ScenarioError(f"{path}: {rule}")


def _short(value: Any) -> str:
    """A value for an error message, cut to 60 characters (no giant reprs)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        return "a huge integer"
    text = repr(value) if isinstance(value, int | float | str | bool) or value is None else ""
    if not text:
        text = "a JSON array" if isinstance(value, list) else "a JSON object"
    return text if len(text) <= 60 else text[:57] + "..."


def checked_number(value: Any, path: str, *, integer: bool = False) -> Any:
    """``value`` as a float (int when ``integer``) when it is a finite JSON number in its
    field's valid range (:data:`sbomp.limits.RANGES`); else a ScenarioError naming ``path``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{path}: must be a number, got {_short(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ScenarioError(f"{path}: must be finite, got {value!r}")
    if integer and isinstance(value, float) and not value.is_integer():
        raise ScenarioError(f"{path}: must be an integer, got {value!r}")
    broken = _lim.range_error(path, value)
    if broken is not None:
        raise ScenarioError(f"{path}: {broken}")
    if isinstance(value, int) and abs(value) > 2**53:
        raise ScenarioError(f"{path}: must be at most 2**53 in magnitude, got {_short(value)}")
    return int(value) if integer else float(value)


def _lanes_field(r: _Reader, key: str, n_lanes: int) -> tuple[int, ...]:
    if not r.has(key):
        r.used.add(key)
        return tuple(range(n_lanes))
    values = r.array(key)
    out = []
    for i, v in enumerate(values):
        p = f"{r._p(key)}[{i}]"
        _require(isinstance(v, int) and not isinstance(v, bool), p, "must be an integer lane")
        _require(0 <= v < n_lanes, p, f"lane {_short(v)} out of range 0..{n_lanes - 1}")
        out.append(int(v))
    _require(len(out) > 0, r._p(key), "must list at least one lane")
    return tuple(sorted(set(out)))


def _parse_vehicle(r: _Reader) -> VehicleParams:
    d = VehicleParams()
    kw = {f.name: r.number(f.name, getattr(d, f.name)) for f in fields(VehicleParams)}
    r.done()
    p = r.path
    vp = VehicleParams(**kw)
    _require(vp.mass > 0, f"{p}.mass", "must be > 0")
    _require(vp.rolling_coeff >= 0, f"{p}.rolling_coeff", "must be >= 0")
    _require(vp.drag_area >= 0, f"{p}.drag_area", "must be >= 0")
    _require(vp.air_density >= 0, f"{p}.air_density", "must be >= 0")
    _require(0 < vp.drive_efficiency <= 1, f"{p}.drive_efficiency", "must be in (0, 1]")
    _require(0 <= vp.regen_efficiency <= 1, f"{p}.regen_efficiency", "must be in [0, 1]")
    _require(vp.aux_power >= 0, f"{p}.aux_power", "must be >= 0")
    _require(vp.length > 0, f"{p}.length", "must be > 0")
    _require(vp.a_min < 0, f"{p}.a_min", "must be < 0 (the ego must be able to brake)")
    _require(vp.a_max > 0, f"{p}.a_max", "must be > 0")
    _require(vp.v_max > 0, f"{p}.v_max", "must be > 0")
    _require(vp.gravity > 0, f"{p}.gravity", "must be > 0")
    return vp


def _parse_planning(r: _Reader) -> Planning:
    d = Planning()
    kw: dict[str, Any] = {}
    for f in fields(Planning):
        integer = f.name in ("substeps", "lane_change_steps")
        kw[f.name] = r.number(f.name, getattr(d, f.name), integer=integer)
    r.done()
    p = r.path
    pl = Planning(**kw)
    _require(pl.dt > 0, f"{p}.dt", "must be > 0")
    _require(pl.da > 0, f"{p}.da", "must be > 0")
    _require(pl.horizon_s > 0, f"{p}.horizon_s", "must be > 0")
    _require(pl.horizon_t > 0, f"{p}.horizon_t", "must be > 0")
    _require(pl.substeps >= 1, f"{p}.substeps", "must be >= 1")
    _require(pl.lane_change_steps >= 1, f"{p}.lane_change_steps", "must be >= 1")
    _require(pl.lane_change_cost >= 0, f"{p}.lane_change_cost", "must be >= 0")
    _require(pl.gap_min >= 0, f"{p}.gap_min", "must be >= 0")
    _require(pl.time_headway >= 0, f"{p}.time_headway", "must be >= 0")
    # horizons well above the 1e-9 tolerance (CONVENTIONS 27): the start is never terminal
    _require(
        pl.horizon_t >= 1e-3, f"{p}.horizon_t", "must be >= 0.001 s (the start is not terminal)"
    )
    _require(
        pl.horizon_s >= 1e-3, f"{p}.horizon_s", "must be >= 0.001 m (the start is not terminal)"
    )
    return pl


def _check_accelerations(vp: VehicleParams, pl: Planning) -> None:
    """At most :data:`sbomp.limits.MAX_ACCELERATIONS` accelerations m da in [a_min, a_max]."""
    eps = 1e-9
    n = math.floor((vp.a_max + eps) / pl.da) + math.floor((-vp.a_min + eps) / pl.da) + 1
    cap = _lim.MAX_ACCELERATIONS
    _require(
        n <= cap,
        "planning.da",
        f"gives {n} accelerations in [vehicle.a_min, vehicle.a_max] = [{vp.a_min:g}, "
        f"{vp.a_max:g}] m/s^2 (at most {cap}: increase da or narrow the range)",
    )


def scenario_from_dict(obj: Any) -> Scenario:
    """Parse and validate a scenario JSON object. Raises :class:`ScenarioError`."""
    r = _Reader(obj, "")
    schema = r.raw("schema")
    _require(schema == SCHEMA, "schema", f"unknown schema {schema!r} (expected {SCHEMA!r})")
    name = r.string("name")
    _require(len(name) > 0, "name", "must not be empty")
    description = r.string("description", "")

    rr = r.child("road", default_empty=False)
    n_lanes = rr.number("lanes", 1, integer=True)
    _require(1 <= n_lanes <= 8, "road.lanes", "must be between 1 and 8")
    road = _parse_road(rr, n_lanes)

    er = r.child("ego", default_empty=False)
    ego = EgoState(
        lane=er.number("lane", 0, integer=True),
        s=er.number("s", 0.0),
        v=er.number("v", 0.0),
        t=er.number("t", 0.0),
    )
    er.done()
    _require(0 <= ego.lane < n_lanes, "ego.lane", f"lane {ego.lane} out of range 0..{n_lanes - 1}")
    _require(ego.v >= 0, "ego.v", "must be >= 0")

    vehicle = _parse_vehicle(r.child("vehicle"))
    _require(ego.v <= vehicle.v_max + 1e-9, "ego.v", "must be <= vehicle.v_max")
    planning = _parse_planning(r.child("planning"))
    _check_accelerations(vehicle, planning)

    others = _parse_others(r, n_lanes)
    lights = _parse_lights(r)
    r.done()

    sc = Scenario(
        name=name,
        road=road,
        ego=ego,
        vehicle=vehicle,
        others=tuple(others),
        traffic_lights=tuple(lights),
        planning=planning,
        description=description,
    )
    _check_overlaps(sc)
    return sc


def _parse_road(rr: _Reader, n_lanes: int) -> Road:
    """The road's speed-limit and ban zones (``rr``: the ``road`` object, ``lanes`` read)."""
    limits = []
    for i, z in enumerate(rr.array("speed_limits", [])):
        zr = _Reader(z, f"road.speed_limits[{i}]")
        lanes = _lanes_field(zr, "lanes", n_lanes)
        start, end = zr.number("from"), zr.number("to")
        v_max = zr.number("v_max")
        zr.done()
        _require(end > start, f"{zr.path}.to", "must be > from")
        _require(v_max > 0, f"{zr.path}.v_max", "must be > 0")
        limits.append(SpeedLimit(lanes, start, end, v_max))
    bans = []
    for i, z in enumerate(rr.array("no_lane_change", [])):
        zr = _Reader(z, f"road.no_lane_change[{i}]")
        lanes = _lanes_field(zr, "lanes", n_lanes)
        start, end = zr.number("from"), zr.number("to")
        zr.done()
        _require(end > start, f"{zr.path}.to", "must be > from")
        bans.append(NoLaneChange(lanes, start, end))
    rr.done()
    return Road(n_lanes, tuple(limits), tuple(bans))


def _parse_others(r: _Reader, n_lanes: int) -> list[OtherVehicle]:
    """The other vehicles (constant acceleration or sampled trajectories) of the scenario."""
    others = []
    seen_ids: set[str] = set()
    n_samples = 0
    for i, o in enumerate(r.array("others", [])):
        orr = _Reader(o, f"others[{i}]")
        oid = orr.string("id", f"veh{i}")
        _require(oid not in seen_ids, f"others[{i}].id", f"duplicate id {oid!r}")
        seen_ids.add(oid)
        length = orr.number("length", 4.5)
        _require(length > 0, f"others[{i}].length", "must be > 0")
        if orr.has("trajectory"):
            samples: list[TrajectorySample] = []
            for k, smp in enumerate(orr.array("trajectory")):
                sr = _Reader(smp, f"others[{i}].trajectory[{k}]")
                ts = TrajectorySample(
                    sr.number("t"), sr.number("s"), sr.number("lane", integer=True)
                )
                sr.done()
                _require(0 <= ts.lane < n_lanes, f"{sr.path}.lane", f"lane {ts.lane} out of range")
                if samples:
                    _require(ts.t > samples[-1].t, f"{sr.path}.t", "must be strictly increasing")
                    speed = abs(ts.s - samples[-1].s) / (ts.t - samples[-1].t)
                    _require(
                        speed <= _lim.MAX_SAMPLED_SPEED,
                        f"{sr.path}.s",
                        f"implies {speed:.4g} m/s since the previous sample "
                        f"(at most {_lim.MAX_SAMPLED_SPEED:g} m/s)",
                    )
                samples.append(ts)
            _require(len(samples) > 0, f"others[{i}].trajectory", "must have at least one sample")
            n_samples += len(samples)
            _require(
                n_samples <= _lim.MAX_TOTAL_SAMPLES,
                f"others[{i}].trajectory",
                f"more than {_lim.MAX_TOTAL_SAMPLES} trajectory samples in all vehicles",
            )
            for key in ("lane", "s", "v", "a"):
                _require(
                    not orr.has(key),
                    f"others[{i}].{key}",
                    "not allowed together with trajectory",
                )
            others.append(OtherVehicle(oid, length, trajectory=tuple(samples)))
        else:
            ov = OtherVehicle(
                oid,
                length,
                lane=orr.number("lane", integer=True),
                s=orr.number("s"),
                v=orr.number("v", 0.0),
                a=orr.number("a", 0.0),
            )
            _require(0 <= ov.lane < n_lanes, f"others[{i}].lane", f"lane {ov.lane} out of range")
            _require(ov.v >= 0, f"others[{i}].v", "must be >= 0")
            others.append(ov)
        orr.done()
    return others


def _parse_lights(r: _Reader) -> list[TrafficLight]:
    """The traffic lights (cycles and / or closed intervals) of the scenario."""
    lights = []
    for i, tl in enumerate(r.array("traffic_lights", [])):
        tr = _Reader(tl, f"traffic_lights[{i}]")
        lid = tr.string("id", f"tl{i}")
        s = tr.number("s")
        cycle = tr.number("cycle", 0.0)
        green = tr.number("green", 0.0)
        yellow = tr.number("yellow", 0.0)
        offset = tr.number("offset", 0.0)
        closed = []
        for k, iv in enumerate(tr.array("closed", [])):
            p = f"traffic_lights[{i}].closed[{k}]"
            _require(isinstance(iv, list) and len(iv) == 2, p, "must be a [start, end] pair")
            a, b = (checked_number(x, f"{p}[{n}]") for n, x in enumerate(iv))
            _require(b >= a, p, "end must be >= start")
            closed.append((float(a), float(b)))
        tr.done()
        p = f"traffic_lights[{i}]"
        _require(cycle >= 0, f"{p}.cycle", "must be >= 0")
        if cycle > 0:
            _require(cycle >= 1.0, f"{p}.cycle", "must be 0 (not cyclic) or >= 1 s")
            _require(0 <= green <= cycle, f"{p}.green", "must be in [0, cycle]")
            _require(0 <= yellow <= cycle - green, f"{p}.yellow", "must be in [0, cycle - green]")
        else:
            _require(len(closed) > 0, p, "needs a cycle > 0 or closed intervals")
        lights.append(TrafficLight(lid, s, cycle, green, yellow, offset, tuple(closed)))
    return lights


def _check_overlaps(sc: Scenario) -> None:
    """No two vehicles (the ego included) may overlap physically at t0 in a shared lane.

    Per lane, the boxes [s - L, s] sorted by their rear end: a box overlaps an earlier one
    exactly when it starts more than 1e-9 m before the largest front end seen so far, so the
    check is O(n log n) (sorting) instead of comparing every pair."""
    from sbomp.prediction import positions

    t0 = sc.ego.t
    at = np.array([t0], dtype=np.float64)
    boxes = [("ego", 1 << sc.ego.lane, sc.ego.s - sc.vehicle.length, sc.ego.s)]
    for i, o in enumerate(sc.others):
        s, mask = positions(o, at, t0)
        boxes.append((f"others[{i}]", int(mask[0]), float(s[0]) - o.length, float(s[0])))
    for lane in range(sc.road.lanes):
        in_lane = sorted(
            (b[2], n) for n, b in enumerate(boxes) if b[1] >> lane & 1
        )  # (rear end, box index)
        front, holder = -math.inf, -1
        for lo_b, b in in_lane:
            if holder >= 0 and min(front, boxes[b][3]) - lo_b > 1e-9:
                na, nb = sorted((holder, b))
                _, _, lo_a, hi_a = boxes[na]
                _, _, lo_c, hi_c = boxes[nb]
                raise ScenarioError(
                    f"{boxes[nb][0]}: overlaps {boxes[na][0]} at t0 = {t0} s in lane {lane} "
                    f"([{lo_c:.2f}, {hi_c:.2f}] vs [{lo_a:.2f}, {hi_a:.2f}] m)"
                )
            if boxes[b][3] > front:
                front, holder = boxes[b][3], b


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """The scenario as a `sbomp.scenario/1` JSON object (all fields written)."""
    road: dict[str, Any] = {"lanes": sc.road.lanes}
    if sc.road.speed_limits:
        road["speed_limits"] = [
            {"lanes": list(z.lanes), "from": z.start, "to": z.end, "v_max": z.v_max}
            for z in sc.road.speed_limits
        ]
    if sc.road.no_lane_change:
        road["no_lane_change"] = [
            {"lanes": list(z.lanes), "from": z.start, "to": z.end} for z in sc.road.no_lane_change
        ]
    others = []
    for o in sc.others:
        if o.sampled:
            others.append(
                {
                    "id": o.id,
                    "length": o.length,
                    "trajectory": [{"t": x.t, "s": x.s, "lane": x.lane} for x in o.trajectory],
                }
            )
        else:
            others.append(
                {"id": o.id, "lane": o.lane, "s": o.s, "v": o.v, "a": o.a, "length": o.length}
            )
    lights = []
    for tl in sc.traffic_lights:
        d: dict[str, Any] = {"id": tl.id, "s": tl.s}
        if tl.cyclic:
            d.update(cycle=tl.cycle, green=tl.green, yellow=tl.yellow, offset=tl.offset)
        if tl.closed:
            d["closed"] = [list(iv) for iv in tl.closed]
        lights.append(d)
    out: dict[str, Any] = {"schema": SCHEMA, "name": sc.name}
    if sc.description:
        out["description"] = sc.description
    out.update(
        road=road,
        ego=asdict(sc.ego),
        vehicle=asdict(sc.vehicle),
        others=others,
        traffic_lights=lights,
        planning=asdict(sc.planning),
    )
    return out


def readable_mode(fd: int) -> None:
    """Give a temporary file the mode a plain ``open()`` would (0666 less the umask, usually
    0644) instead of mkstemp's 0600, so that an atomically written output reads like any
    other file."""
    mask = os.umask(0o022)
    os.umask(mask)
    os.fchmod(fd, 0o666 & ~mask)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON to ``path`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir():
        raise ScenarioError(f"{path}: is a directory (expected a file name)")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        readable_mode(fd)
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=1, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _first_bad_value(
    obj: Any, duplicates: dict[int, tuple[tuple[str, ...], dict[str, Any]]]
) -> str | None:
    """``PATH: rule`` for the first duplicated key (``duplicates``: by ``id`` of the object
    that had them) or non-finite number (NaN, Infinity or an overflowing literal such as
    1e400) in a parsed document, or None (an iterative walk)."""
    stack: list[tuple[str, Any]] = [("", obj)]
    while stack:
        path, x = stack.pop()
        if isinstance(x, dict):
            dups = duplicates[id(x)][0] if id(x) in duplicates else ()
            if dups:
                return f"{path}.{dups[0]}: duplicate key" if path else f"{dups[0]}: duplicate key"
            stack.extend((f"{path}.{k}" if path else str(k), v) for k, v in reversed(x.items()))
        elif isinstance(x, list):
            stack.extend((f"{path}[{i}]", v) for i, v in reversed(list(enumerate(x))))
        elif isinstance(x, float) and not math.isfinite(x):
            return f"{path or 'value'}: must be finite, got {x!r}"
    return None


def _parse_int(digits: str) -> int:
    """A JSON integer; one of more than 300 digits (outside every valid range) becomes a power
    of ten of its magnitude, so that the field reading it reports the range it breaks instead
    of Python's int_max_str_digits error."""
    if len(digits) <= 300:
        return int(digits)
    sign = -1 if digits.startswith("-") else 1
    return sign * 10 ** (len(digits.lstrip("-")) - 1)


def parse_json_text(text: str | bytes, where: str) -> Any:
    """Parse JSON strictly: duplicate keys, nesting deeper than the recursion limit, integers
    longer than Python's digit limit and non-finite numbers are refused (ScenarioError naming
    ``where`` and the field's JSON path)."""
    suspect = [False]  # a duplicate key or a non-finite number seen: find its path
    # by id of the (plain: it may be pickled) dict, kept alive so that no id is reused
    duplicates: dict[int, tuple[tuple[str, ...], dict[str, Any]]] = {}

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out = dict(items)
        if len(out) != len(items):
            seen: set[str] = set()
            dups = tuple(k for k, _ in items if k in seen or seen.add(k))  # type: ignore[func-returns-value]
            duplicates[id(out)] = (dups, out)
            suspect[0] = True
        return out

    def number(literal: str) -> float:  # NaN, Infinity, -Infinity and every decimal number
        x = float(literal)
        if not math.isfinite(x):
            suspect[0] = True
        return x

    try:
        obj = json.loads(
            text,
            object_pairs_hook=pairs,
            parse_int=_parse_int,
            parse_float=number,
            parse_constant=number,
        )
    except json.JSONDecodeError as e:
        raise ScenarioError(f"{where}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not valid JSON (nested too deeply)") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{where}: not valid JSON (not UTF-8 text)") from None
    except ValueError as e:  # int_max_str_digits
        raise ScenarioError(f"{where}: not valid JSON (a number is too long: {e})") from None
    bad = _first_bad_value(obj, duplicates) if suspect[0] else None
    if bad is not None:
        raise ScenarioError(f"{where}: {bad}")
    return obj


def read_json(path: str | Path) -> Any:
    """Read a JSON file; unreadable files raise :class:`ScenarioError` naming the file."""
    try:
        if Path(path).is_dir():
            raise ScenarioError(f"{path}: is a directory (expected a JSON file)")
        with open(path, "rb") as f:
            data = f.read(_lim.MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read ({e.strerror})") from None
    if len(data) > _lim.MAX_FILE_BYTES:
        raise ScenarioError(f"{path}: larger than {_lim.MAX_FILE_BYTES // 2**20} MiB")
    return parse_json_text(data, str(path))


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file."""
    obj = read_json(path)
    try:
        return scenario_from_dict(obj)
    except ScenarioError as e:
        raise ScenarioError(f"{path}: {e}") from None


def save_scenario(sc: Scenario, path: str | Path) -> None:
    """Save a scenario atomically."""
    write_json_atomic(path, scenario_to_dict(sc))

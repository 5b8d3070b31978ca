"""Independent plan checker: re-checks a `sbomp.plan/1` against its `sbomp.scenario/1`.

Independence is the point of this module: it shares **no code** with the planner. It does not
import :mod:`sbomp` (not the model, not the scenario loader); it parses both JSON files itself,
integrates the energy its own way (Gauss-Legendre quadrature on each piece of the step where the
wheel power keeps its sign, exact for the cubic integrand) and computes the terminal cost
``V_free`` with its own backward dynamic programme over the (s, v) lattice.

What is checked (``docs/CONVENTIONS.md`` item numbers in brackets), each rule its own
:attr:`Violation.kind`:

``format``        schema strings, status, field types, finite numbers, lane indices in range,
                  ``len(states) == len(actions) + 1``; in continuous mode ``control_dt`` as
                  described below
``start``         ``states[0]`` is the scenario's ego (lane, s, v, t), not mid-lane-change
``dynamics``      ``t' = t + dt``, ``v' = v + a dt``, ``s' = s + v dt + a dt^2/2``, ``v >= 0``,
                  ``a_min <= a <= a_max``
``lattice``       (lattice mode only) ``a = m da`` after the first step, states on the
                  (j, k) grid [1]
``lane_change``   lane-change progress [6]
``ban_zone``      lane changes in ``no_lane_change`` zones [7]
``safety``        gaps at every check instant against every other vehicle [8, 9]
``traffic_light`` crossings only while green / outside closed intervals [10]
``speed_limit``   at every (problem) state but the start, in every lane it occupies [2, 5]
``horizon``       the last state is terminal and no earlier (problem) state is [3]
``cost``          the plan's cost is the recomputed cost; ``lower_bound <= cost`` [11, 12]
``claim``         the status's claim: ``optimal`` lower bound = cost, ``bounded`` cost <=
                  epsilon lower bound, ``infeasible`` without states, cost or bound, its
                  optional ``reason`` {code, message, details} [27]

Tolerances (:class:`Tolerances`) are applied in the plan's favour: a violation is reported only
when a bound is broken by more than the tolerance. The terminal test and the goal test use the
contract's own ``1e-9`` (CONVENTIONS 3); traffic-light timing is compared exactly (the crossing
instant is ``t`` itself whenever the stop line is a state's station, which is the only case
that can sit on a boundary).

Continuous mode (``continuous=True``, for OCP references): accelerations are free (bounds still
apply) and there is no lattice rule. The plan may be *refined*: its control step is
``h = control_dt`` (default the scenario's ``dt``) with ``k = dt / control_dt`` an integer >= 1
(within 1e-9; else ``format``), ``control_dt`` must also divide the lane-change duration, the
plan must hold ``k N`` actions and ``k N + 1`` states for a whole number N of planner steps
(else ``format``), and a ``refine`` field, when present, must equal k. The problem's rules live
on the planner's grid (CONVENTIONS 15); the nodes between ``states[k i]`` are control nodes,
not states of the problem:

* safety is checked at the planner's instants ``T_n = t0 + n dt / substeps``,
  n = 0 .. N substeps, and nowhere else. The ego at ``T_n`` (n > 0) comes from the control step
  ``[t_c, t_c + h]`` that contains it (the earlier one when ``T_n`` is a control node; the
  instant is taken as ``t_c + tau``, the plan's own clock) and its constant acceleration,
  ``s = s_c + v_c tau + a_c tau^2 / 2``, ``v = v_c + a_c tau``; at a control node the
  node's own state is used. Occupied lanes: at a problem state
  (n a multiple of ``substeps``) those of ``states[k n / substeps]``; otherwise the union of
  those of ``states[k p]`` and ``states[k (p + 1)]``, ``p = floor(n / substeps)``. A violation's
  ``step`` is the control step's index;
* speed limits and the horizon rule apply to the problem states ``states[k i]`` only (the last
  state is ``states[k N]``; a control node in between may be past the goal or above a limit);
* dynamics, acceleration bounds, ``v >= 0``, lane-change progress (a change lasts
  ``lane_change_steps k`` control steps), ban zones, traffic lights and the cost are checked per
  control step, as in lattice mode.

With ``k = 1`` this is exactly lattice mode's treatment of these rules. The terminal cost is
the plan's own ``terminal_cost`` when given (only checked to be ``>= 0``); otherwise it is
``V_free`` at the lattice cell at or below the final state in both s and v (an approximation,
not a proven bound: the final state of a continuous plan is generally off the lattice).

Timed continuous mode (:func:`check_timed_plan`, for the ``sbomp.trajectory/1`` plans of other
planners, read by :mod:`verification.trajectory`): the steps have their own lengths
``t_i+1 - t_i``; the rules are the continuous mode's per step, a lane change lasts
``lane_change_steps dt`` seconds, safety is checked at the problem's instants
``t0 + n dt / substeps`` and at the last state, speed limits and the horizon at every state
(CONVENTIONS 33).

Command line::

    python -m verification.checker SCENARIO PLAN [--continuous] [--json OUT]

PLAN may be a ``sbomp.trajectory/1`` (checked in the timed continuous mode).

exits 0 for a valid plan, 1 when it has violations, 2 for unreadable or invalid input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from verification.checker_limits import (
    MAX_SAMPLED_SPEED,
    claim_problems,
    load_json_strict,
    range_rule,
)

SCENARIO_SCHEMA = "sbomp.scenario/1"
PLAN_SCHEMA = "sbomp.plan/1"
STATUSES = ("optimal", "bounded", "infeasible", "budget")
#: the contract's tolerance of the goal/terminal tests and of the lattice bounds (CONVENTIONS 1, 3)
CONTRACT_EPS = 1e-9

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


# ============================================================================ public results


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of the checker (CONVENTIONS 13).

    ``position`` [m], ``speed`` [m/s] in lattice mode and ``speed_continuous`` [m/s] in
    continuous mode, ``cost_rel`` / ``cost_rel_continuous`` relative cost tolerances (of
    ``max(1 J, |cost|)``), ``time`` [s], ``accel`` [m/s^2] (bounds and the ``m da`` grid).
    """

    position: float = 1e-6
    speed: float = 1e-9
    speed_continuous: float = 1e-6
    cost_rel: float = 1e-9
    cost_rel_continuous: float = 1e-6
    time: float = 1e-9
    accel: float = 1e-9


@dataclass(frozen=True)
class Violation:
    """One broken rule.

    ``step`` is the action index for step rules, the state index for state rules, ``None`` for
    global rules; ``t`` [s] the time of the violation; ``value`` the measured quantity and
    ``limit`` the bound it breaks (SI units, as in ``message``).
    """

    kind: str
    step: int | None
    t: float | None
    message: str
    value: float | None = None
    limit: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (non-finite numbers become ``None``)."""
        return {
            "kind": self.kind,
            "step": self.step,
            "t": _json_num(self.t),
            "message": self.message,
            "value": _json_num(self.value),
            "limit": _json_num(self.limit),
        }

    def __str__(self) -> str:
        where = "" if self.step is None else f" step {self.step}"
        when = "" if self.t is None else f" t={self.t:g} s"
        return f"[{self.kind}]{where}{when}: {self.message}"


@dataclass(frozen=True)
class CheckReport:
    """Result of :func:`check_plan`: violations and the checker's own cost [J] of the plan."""

    violations: tuple[Violation, ...]
    recomputed_cost: float
    terminal_cost: float
    states: int = 0  # states of the checked trajectory (0: a claim without one)

    @property
    def ok(self) -> bool:
        """True when the plan breaks no rule (an empty infeasible/budget claim breaks none)."""
        return not self.violations

    @property
    def verdict(self) -> str:
        """``VALID`` (a trajectory that breaks no rule), ``NO PLAN`` (a well-formed
        infeasible/budget claim without a trajectory: nothing to re-check) or ``INVALID``."""
        if self.violations:
            return "INVALID"
        return "VALID" if self.states else "NO PLAN"

    def kinds(self) -> set[str]:
        """The set of violated rule kinds."""
        return {v.kind for v in self.violations}

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (non-finite costs become ``None``)."""
        return {
            "ok": self.ok,
            "recomputed_cost": _json_num(self.recomputed_cost),
            "terminal_cost": _json_num(self.terminal_cost),
            "violations": [v.to_dict() for v in self.violations],
        }


class CheckerInputError(ValueError):
    """An unreadable or invalid input file or object; the message names the field."""


def _finite(x: Any) -> float | None:
    """``x`` as a float when it is a finite JSON number (not a bool), else ``None``."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        return None
    return float(x)


def _json_num(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(x)


# ============================================================================ the scenario


@dataclass(frozen=True)
class Vehicle:
    """Ego vehicle parameters (SI units)."""

    mass: float = 1500.0  # kg
    rolling_coeff: float = 0.01
    drag_area: float = 0.6  # m^2
    air_density: float = 1.2  # kg/m^3
    drive_efficiency: float = 0.85
    regen_efficiency: float = 0.85
    aux_power: float = 4500.0  # W
    length: float = 4.5  # m
    a_min: float = -3.0  # m/s^2
    a_max: float = 2.0  # m/s^2
    v_max: float = 30.0  # m/s
    gravity: float = 9.81  # m/s^2

    @property
    def f_air(self) -> float:
        """Aerodynamic coefficient 0.5 rho c_d A [kg/m]."""
        return 0.5 * self.air_density * self.drag_area


@dataclass(frozen=True)
class Planning:
    """Planning settings: dt [s], da [m/s^2], horizons [m], [s], gaps [m], headway [s]..."""

    dt: float = 1.0
    da: float = 0.5
    horizon_s: float = 200.0
    horizon_t: float = 20.0
    substeps: int = 4
    lane_change_steps: int = 2
    lane_change_cost: float = 5000.0  # J
    gap_min: float = 2.0
    time_headway: float = 1.0


@dataclass(frozen=True)
class Zone:
    """A road zone over stations ``lo..hi`` [m] in ``lanes``; ``v_max`` [m/s] for limits."""

    lanes: frozenset[int]
    lo: float
    hi: float
    v_max: float = math.inf


@dataclass(frozen=True)
class Other:
    """Another vehicle: constant acceleration from (lane, s, v, a) or samples (t, s, lane)."""

    id: str
    length: float
    lane: int = 0
    s: float = 0.0
    v: float = 0.0
    a: float = 0.0
    samples: tuple[tuple[float, float, int], ...] = ()


@dataclass(frozen=True)
class Light:
    """A stop line at ``s`` [m]: cyclic phases (``cycle > 0``) and/or closed intervals [s]."""

    id: str
    s: float
    cycle: float = 0.0
    green: float = 0.0
    offset: float = 0.0
    closed: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Problem:
    """A parsed scenario: everything the checker needs, in plain floats."""

    lanes: int
    limits: tuple[Zone, ...]
    bans: tuple[Zone, ...]
    ego_lane: int
    s0: float
    v0: float
    t0: float
    vehicle: Vehicle
    others: tuple[Other, ...]
    lights: tuple[Light, ...]
    planning: Planning


_REQUIRED: Any = object()


def _field(obj: dict[str, Any], key: str, path: str, default: Any = _REQUIRED) -> Any:
    if key not in obj:
        if default is _REQUIRED:
            raise CheckerInputError(f"{path}.{key}: missing required field")
        return default
    return obj[key]


def _number(
    obj: dict[str, Any], key: str, path: str, default: Any = _REQUIRED, *, integer: bool = False
) -> Any:
    """A finite number field (int when ``integer``), or ``default`` when absent."""
    if key not in obj and default is not _REQUIRED:
        return default
    x = _field(obj, key, path)
    name = f"{path}.{key}"
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise CheckerInputError(f"{name}: must be a number, got {x!r}")
    if not math.isfinite(x):
        raise CheckerInputError(f"{name}: must be finite, got {x!r}")
    broken = range_rule(name, x)
    if broken is not None:
        raise CheckerInputError(f"{name}: {broken}, got {x:g}")
    if integer:
        if x != int(x):
            raise CheckerInputError(f"{name}: must be an integer, got {x!r}")
        return int(x)
    return float(x)


def _object(x: Any, path: str) -> dict[str, Any]:
    if not isinstance(x, dict):
        raise CheckerInputError(f"{path}: must be a JSON object")
    return x


def _array(obj: dict[str, Any], key: str, path: str) -> list[Any]:
    x = obj.get(key, [])
    if not isinstance(x, list):
        raise CheckerInputError(f"{path}.{key}: must be a JSON array")
    return x


def _lane_set(obj: dict[str, Any], path: str, n_lanes: int) -> frozenset[int]:
    if "lanes" not in obj:
        return frozenset(range(n_lanes))
    raw = obj["lanes"]
    if not isinstance(raw, list) or not raw:
        raise CheckerInputError(f"{path}.lanes: must be a non-empty array of lane indices")
    lanes = set()
    for i, x in enumerate(raw):
        if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < n_lanes:
            raise CheckerInputError(f"{path}.lanes[{i}]: must be a lane in 0..{n_lanes - 1}")
        lanes.add(int(x))
    return frozenset(lanes)


def _check(cond: bool, name: str, rule: str) -> None:
    if not cond:
        raise CheckerInputError(f"{name}: {rule}")


def parse_scenario(obj: Any) -> Problem:
    """Parse and validate a `sbomp.scenario/1` object; raises :class:`CheckerInputError`.

    Defaults of absent optional fields are those of DESIGN.md's example (and of the scenario
    format): one lane, no zones, no other vehicles, no lights, ego (lane 0, s 0, v 0, t 0).
    """
    sc = _object(obj, "scenario")
    schema = sc.get("schema")
    _check(
        schema == SCENARIO_SCHEMA,
        "scenario.schema",
        f"expected {SCENARIO_SCHEMA!r}, got {schema!r}",
    )
    road = _object(sc.get("road", {}), "scenario.road")
    n_lanes = _number(road, "lanes", "scenario.road", 1, integer=True)
    _check(n_lanes >= 1, "scenario.road.lanes", "must be >= 1")

    limits = []
    for i, z in enumerate(_array(road, "speed_limits", "scenario.road")):
        p = f"scenario.road.speed_limits[{i}]"
        z = _object(z, p)
        zone = Zone(
            _lane_set(z, p, n_lanes),
            _number(z, "from", p),
            _number(z, "to", p),
            _number(z, "v_max", p),
        )
        _check(zone.v_max > 0, f"{p}.v_max", "must be > 0")
        limits.append(zone)
    bans = []
    for i, z in enumerate(_array(road, "no_lane_change", "scenario.road")):
        p = f"scenario.road.no_lane_change[{i}]"
        z = _object(z, p)
        bans.append(Zone(_lane_set(z, p, n_lanes), _number(z, "from", p), _number(z, "to", p)))

    ego = _object(sc.get("ego", {}), "scenario.ego")
    ego_lane = _number(ego, "lane", "scenario.ego", 0, integer=True)
    _check(0 <= ego_lane < n_lanes, "scenario.ego.lane", f"must be a lane in 0..{n_lanes - 1}")
    s0 = _number(ego, "s", "scenario.ego", 0.0)
    v0 = _number(ego, "v", "scenario.ego", 0.0)
    t0 = _number(ego, "t", "scenario.ego", 0.0)
    _check(v0 >= 0, "scenario.ego.v", "must be >= 0")

    veh = _parse_vehicle(sc)
    pl = _parse_planning(sc)
    others = _parse_others(sc, n_lanes)
    lights = _parse_lights(sc)

    return Problem(
        n_lanes,
        tuple(limits),
        tuple(bans),
        ego_lane,
        s0,
        v0,
        t0,
        veh,
        tuple(others),
        tuple(lights),
        pl,
    )


def _parse_vehicle(sc: dict[str, Any]) -> Vehicle:
    """The scenario's ``vehicle`` (defaults: :class:`Vehicle`), each field in its range."""
    vo = _object(sc.get("vehicle", {}), "scenario.vehicle")
    d = Vehicle()
    veh = Vehicle(
        **{
            name: _number(vo, name, "scenario.vehicle", getattr(d, name))
            for name in Vehicle.__dataclass_fields__
        }
    )
    for name, ok in (
        ("mass", veh.mass > 0),
        ("rolling_coeff", veh.rolling_coeff >= 0),
        ("drag_area", veh.drag_area >= 0),
        ("air_density", veh.air_density >= 0),
        ("drive_efficiency", 0 < veh.drive_efficiency <= 1),
        ("regen_efficiency", 0 <= veh.regen_efficiency <= 1),
        ("aux_power", veh.aux_power >= 0),
        ("length", veh.length > 0),
        ("a_min", veh.a_min < 0),
        ("a_max", veh.a_max > 0),
        ("v_max", veh.v_max > 0),
        ("gravity", veh.gravity > 0),
    ):
        _check(ok, f"scenario.vehicle.{name}", "out of range")
    return veh


def _parse_planning(sc: dict[str, Any]) -> Planning:
    """The scenario's ``planning`` (defaults: :class:`Planning`), each field in its range."""
    po = _object(sc.get("planning", {}), "scenario.planning")
    dp = Planning()
    pl = Planning(
        **{
            name: _number(
                po,
                name,
                "scenario.planning",
                getattr(dp, name),
                integer=name in ("substeps", "lane_change_steps"),
            )
            for name in Planning.__dataclass_fields__
        }
    )
    for name, ok in (
        ("dt", pl.dt > 0),
        ("da", pl.da > 0),
        ("substeps", pl.substeps >= 1),
        ("lane_change_steps", pl.lane_change_steps >= 1),
        ("lane_change_cost", pl.lane_change_cost >= 0),
        ("gap_min", pl.gap_min >= 0),
        ("time_headway", pl.time_headway >= 0),
    ):
        _check(ok, f"scenario.planning.{name}", "out of range")
    _check(pl.horizon_t >= 1e-3, "scenario.planning.horizon_t", "must be >= 0.001 s")
    _check(pl.horizon_s >= 1e-3, "scenario.planning.horizon_s", "must be >= 0.001 m")
    return pl


def _parse_others(sc: dict[str, Any], n_lanes: int) -> list[Other]:
    """The other vehicles: constant acceleration, or samples of (t, s, lane)."""
    others = []
    for i, o in enumerate(_array(sc, "others", "scenario")):
        p = f"scenario.others[{i}]"
        o = _object(o, p)
        oid = o.get("id", f"veh{i}")
        _check(isinstance(oid, str), f"{p}.id", "must be a string")
        length = _number(o, "length", p, 4.5)
        _check(length > 0, f"{p}.length", "must be > 0")
        if "trajectory" in o:
            raw = o["trajectory"]
            _check(isinstance(raw, list) and len(raw) > 0, f"{p}.trajectory", "must be non-empty")
            samples: list[tuple[float, float, int]] = []
            for k, smp in enumerate(raw):
                q = f"{p}.trajectory[{k}]"
                smp = _object(smp, q)
                ts, ss = _number(smp, "t", q), _number(smp, "s", q)
                lane = _number(smp, "lane", q, integer=True)
                _check(0 <= lane < n_lanes, f"{q}.lane", f"must be a lane in 0..{n_lanes - 1}")
                _check(not samples or ts > samples[-1][0], f"{q}.t", "must be strictly increasing")
                _check(
                    not samples
                    or abs(ss - samples[-1][1]) <= MAX_SAMPLED_SPEED * (ts - samples[-1][0]),
                    f"{q}.s",
                    f"implies more than {MAX_SAMPLED_SPEED:g} m/s since the previous sample",
                )
                samples.append((ts, ss, lane))
            others.append(Other(oid, length, samples=tuple(samples)))
        else:
            lane = _number(o, "lane", p, integer=True)
            _check(0 <= lane < n_lanes, f"{p}.lane", f"must be a lane in 0..{n_lanes - 1}")
            v = _number(o, "v", p, 0.0)
            _check(v >= 0, f"{p}.v", "must be >= 0")
            others.append(Other(oid, length, lane, _number(o, "s", p), v, _number(o, "a", p, 0.0)))
    return others


def _parse_lights(sc: dict[str, Any]) -> list[Light]:
    """The traffic lights: cycles and / or closed intervals."""
    lights = []
    for i, tl in enumerate(_array(sc, "traffic_lights", "scenario")):
        p = f"scenario.traffic_lights[{i}]"
        tl = _object(tl, p)
        closed = []
        for k, iv in enumerate(_array(tl, "closed", p)):
            q = f"{p}.closed[{k}]"
            ok = isinstance(iv, list) and len(iv) == 2
            ok = ok and all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in iv
            )
            _check(ok, q, "must be a [start, end] pair of finite numbers")
            for bound in iv:
                broken = range_rule(f"{p}.closed", bound)
                _check(broken is None, q, f"bounds {broken}")
            _check(iv[1] >= iv[0], q, "end must be >= start")
            closed.append((float(iv[0]), float(iv[1])))
        light = Light(
            str(tl.get("id", f"tl{i}")),
            _number(tl, "s", p),
            _number(tl, "cycle", p, 0.0),
            _number(tl, "green", p, 0.0),
            _number(tl, "offset", p, 0.0),
            tuple(closed),
        )
        _check(light.cycle >= 0, f"{p}.cycle", "must be >= 0")
        _check(light.cycle == 0 or light.cycle >= 1.0, f"{p}.cycle", "must be 0 or >= 1 s")
        lights.append(light)
    return lights


# ============================================================================ energy

# 5-node Gauss-Legendre: exact for polynomials up to degree 9 (the integrand is cubic per piece)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)


def battery_energy(v: Any, a: Any, dt: Any, veh: Vehicle) -> FloatArray:
    """Traction battery energy int_0^dt P_b dtau [J] of steps from speed ``v`` [m/s] with
    acceleration ``a`` [m/s^2] over ``dt`` [s] (vectorised, ``dt`` too; auxiliary power
    excluded).

    The wheel power P_w(tau) = (m a + m g c_r + f_air v(tau)^2) v(tau) is a cubic in tau; the
    step is split at all its real roots in (0, dt) (at most three), and each piece, on which
    P_b is one cubic, is integrated exactly by Gauss-Legendre quadrature.
    """
    v, a, dt_b = np.broadcast_arrays(
        np.asarray(v, dtype=np.float64),
        np.asarray(a, dtype=np.float64),
        np.asarray(dt, dtype=np.float64),
    )
    f_air = veh.f_air
    k_force = veh.mass * (a + veh.gravity * veh.rolling_coeff)
    with np.errstate(divide="ignore", invalid="ignore"):
        moving = a != 0.0
        v_star = np.sqrt(np.maximum(-k_force / f_air, 0.0)) if f_air > 0 else np.zeros_like(v)
        has_star = moving & (k_force < 0.0) & (f_air > 0.0)
        roots = [
            np.where(has_star, (v_star - v) / a, dt_b),  # F_w = 0, v(tau) = +v*
            np.where(has_star, (-v_star - v) / a, dt_b),  # F_w = 0, v(tau) = -v* (invalid plans)
            np.where(moving, -v / a, dt_b),  # v(tau) = 0
        ]
    cuts = [np.zeros_like(v)] + [np.clip(r, 0.0, dt_b) for r in roots] + [dt_b.copy()]
    pts = np.sort(np.stack(cuts, axis=-1), axis=-1)
    lo, hi = pts[..., :-1], pts[..., 1:]
    half = 0.5 * (hi - lo)
    tau = (0.5 * (hi + lo))[..., None] + half[..., None] * _GL_X
    vt = v[..., None, None] + a[..., None, None] * tau
    p_w = (k_force[..., None, None] + f_air * vt * vt) * vt
    p_b = np.where(p_w >= 0.0, p_w / veh.drive_efficiency, veh.regen_efficiency * p_w)
    return np.asarray(np.sum(half * (p_b @ _GL_W), axis=-1), dtype=np.float64)


def dissipated_energy(v: Any, a: Any, dt: Any, veh: Vehicle) -> FloatArray:
    """Dissipated energy [J] of steps (vectorised): battery + P_aux dt - kinetic energy stored.

    ``v`` [m/s] step start speed, ``a`` [m/s^2] acceleration, ``dt`` [s] step length (a number
    or one per step). The lane-change cost is not included.
    """
    v = np.asarray(v, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    v1 = v + a * dt
    kinetic = 0.5 * veh.mass * (v1 * v1 - v * v)
    return battery_energy(v, a, dt, veh) + veh.aux_power * dt - kinetic


def step_energy(v: float, a: float, dt: float, veh: Vehicle) -> float:
    """Dissipated energy [J] of one step from speed ``v`` [m/s] with acceleration ``a``."""
    return float(dissipated_energy(v, a, dt, veh))


# ============================================================================ road rules


def lane_speed_limits(p: Problem, s: Any) -> FloatArray:
    """Speed limit [m/s] per lane at front-bumper stations ``s`` [m]: shape (len(s), lanes).

    The vehicle's v_max everywhere, and the minimum of the zones with ``from <= s < to`` that
    list the lane (CONVENTIONS 5).
    """
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))
    lim = np.full((s.size, p.lanes), p.vehicle.v_max)
    for z in p.limits:
        inside = (s >= z.lo) & (s < z.hi)
        for lane in z.lanes:
            lim[:, lane] = np.where(inside, np.minimum(lim[:, lane], z.v_max), lim[:, lane])
    return lim


def other_positions(o: Other, t: Any, t0: float, n_lanes: int) -> tuple[FloatArray, BoolArray]:
    """Front-bumper stations [m] and lane occupancy (n, lanes) of ``o`` at absolute times ``t``.

    Constant acceleration from ``t0`` until standing (CONVENTIONS 9), or samples interpolated
    linearly, extrapolated with the first/last segment's speed, occupying both lanes strictly
    between two samples of different lanes.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    occ = np.zeros((t.size, n_lanes), dtype=bool)
    rows = np.arange(t.size)
    if not o.samples:
        tau = np.maximum(t - t0, 0.0)
        if o.a < 0.0:
            tau = np.minimum(tau, o.v / -o.a)
        occ[:, o.lane] = True
        return o.s + o.v * tau + 0.5 * o.a * tau * tau, occ
    ts = np.array([x[0] for x in o.samples])
    ss = np.array([x[1] for x in o.samples])
    ls = np.array([x[2] for x in o.samples], dtype=np.int64)
    n = ts.size
    if n == 1:
        occ[:, ls[0]] = True
        return np.full(t.size, ss[0]), occ
    s = np.interp(t, ts, ss)
    v_first = (ss[1] - ss[0]) / (ts[1] - ts[0])
    v_last = (ss[-1] - ss[-2]) / (ts[-1] - ts[-2])
    s = np.where(t < ts[0], ss[0] + v_first * (t - ts[0]), s)
    s = np.where(t > ts[-1], ss[-1] + v_last * (t - ts[-1]), s)
    i_lo = np.searchsorted(ts, t, side="right") - 1  # last sample at or before t
    i_a = np.clip(i_lo, 0, n - 1)
    i_b = np.clip(i_lo + 1, 0, n - 1)
    # at a sample time (1e-12 s slack for rounding): that sample's lane only
    at_a = np.abs(t - ts[i_a]) <= 1e-12
    at_b = np.abs(t - ts[i_b]) <= 1e-12
    i_b = np.where(at_a, i_a, i_b)
    i_a = np.where(at_b & ~at_a, i_b, i_a)
    occ[rows, ls[i_a]] = True
    occ[rows, ls[i_b]] = True
    return s, occ


def crossing_time(s: float, v: float, a: float, s_light: float, dt: float) -> float:
    """Smallest tau in [0, dt] [s] with s + v tau + a tau^2/2 = s_light (CONVENTIONS 10).

    Found by bracketing (brentq) on the monotone position; 0 when ``s == s_light`` and ``dt``
    when the kinematic end does not reach the line (inconsistent dynamics, flagged elsewhere).
    """
    if s >= s_light:
        return 0.0

    def f(tau: float) -> float:
        return s + v * tau + 0.5 * a * tau * tau - s_light

    if f(dt) <= 0.0:
        return dt
    return float(brentq(f, 0.0, dt, xtol=1e-15, rtol=4 * np.finfo(float).eps))


# ============================================================================ V_free


@dataclass(frozen=True)
class FreeValue:
    """V_free on the (j, k) lattice: ``values[j, k]`` [J] for ``j < j_goal`` (0 beyond).

    Station ``s = base + j ds`` [m], speed ``v = k dv`` [m/s] (CONVENTIONS 1, 4).
    """

    base: float
    ds: float
    dv: float
    j_goal: int
    values: FloatArray

    def at(self, j: int, k: int) -> float:
        """V_free [J] of lattice state (j, k); inf off the speed range, 0 at the goal."""
        if j >= self.j_goal:
            return 0.0
        if j < 0 or k < 0 or k >= self.values.shape[1]:
            return math.inf
        return float(self.values[j, k])


def _count_below(x: float, step: float) -> int:
    """Largest integer n with n * step <= x + CONTRACT_EPS (rounding-safe floor)."""
    n = math.floor((x + CONTRACT_EPS) / step)
    while n * step > x + CONTRACT_EPS:
        n -= 1
    while (n + 1) * step <= x + CONTRACT_EPS:
        n += 1
    return n


def accel_range(p: Problem) -> tuple[int, int]:
    """Integer range [m_lo, m_hi] of lattice accelerations m da within the vehicle's bounds."""
    da, veh = p.planning.da, p.vehicle
    return -_count_below(-veh.a_min, da), _count_below(veh.a_max, da)


def goal_index(p: Problem) -> int:
    """Smallest j >= 0 with base + j ds >= s0 + horizon_s - 1e-9 (CONVENTIONS 3)."""
    pl = p.planning
    ds = 0.5 * pl.da * pl.dt * pl.dt
    base = p.s0 + p.v0 * pl.dt / 2
    goal = p.s0 + pl.horizon_s - CONTRACT_EPS
    j = max(0, math.ceil((goal - base) / ds))
    while j > 0 and base + (j - 1) * ds >= goal:
        j -= 1
    while base + j * ds < goal:
        j += 1
    return j


def free_value_table(p: Problem) -> FreeValue:
    """V_free by backward DP over (j, k), vectorised over speeds and accelerations.

    Transitions ``(j, k) -> (j + 2k + m, k + m)`` at cost :func:`dissipated_energy` of
    ``(k dv, m da)``; the successor must satisfy the relaxed speed limit of its station (max over
    lanes of the lane limits, the vehicle's v_max included, +1e-9); standing still is excluded;
    ``V = 0`` for ``j >= j_goal``. Every transition increases j, so j descending is a valid order.
    """
    pl, veh = p.planning, p.vehicle
    dt, da = pl.dt, pl.da
    dv, ds = da * dt, 0.5 * da * dt * dt
    base = p.s0 + p.v0 * dt / 2
    j_goal = goal_index(p)
    m_lo, m_hi = accel_range(p)
    n_k = _count_below(veh.v_max, dv) + 1
    ks = np.arange(n_k)[:, None]
    ms = np.arange(m_lo, m_hi + 1)[None, :]
    kp = ks + ms  # successor speed index
    dj = ks + kp  # station increment 2k + m
    n_j = j_goal + max(0, 2 * (n_k - 1) + m_hi) + 1
    vlim = lane_speed_limits(p, base + np.arange(n_j) * ds).max(axis=1)
    kcap = np.array([_count_below(x, dv) for x in vlim])
    cost = dissipated_energy(ks * dv, ms * da, dt, veh)
    static = (kp >= 0) & (kp < n_k) & ~((ks == 0) & (ms == 0))
    kp_c = np.clip(kp, 0, n_k - 1)
    values = np.full((n_j, n_k), np.inf)
    values[j_goal:] = 0.0
    for j in range(j_goal - 1, -1, -1):
        jp = np.clip(j + dj, 0, n_j - 1)
        ok = static & (kp <= kcap[jp])
        cand = np.where(ok, cost + values[jp, kp_c], np.inf)
        values[j] = cand.min(axis=1)
    return FreeValue(base, ds, dv, j_goal, values[:j_goal].copy())


def free_value_start(p: Problem, table: FreeValue | None = None) -> float:
    """V_free [J] of the exact (off-lattice) start state: best first step onto the lattice."""
    table = table if table is not None else free_value_table(p)
    pl, veh = p.planning, p.vehicle
    if p.s0 >= p.s0 + pl.horizon_s - CONTRACT_EPS:
        return 0.0
    best = math.inf
    for k in range(table.values.shape[1]):
        a = (k * table.dv - p.v0) / pl.dt
        if not veh.a_min - CONTRACT_EPS <= a <= veh.a_max + CONTRACT_EPS:
            continue
        vlim = lane_speed_limits(p, table.base + k * table.ds).max()
        if k * table.dv > vlim + CONTRACT_EPS:
            continue
        best = min(best, step_energy(p.v0, a, pl.dt, veh) + table.at(k, k))
    return best


# ============================================================================ the plan


@dataclass(frozen=True)
class _Plan:
    t: FloatArray
    s: FloatArray
    v: FloatArray
    lane: NDArray[np.int64]
    to_lane: NDArray[np.int64]
    a: FloatArray
    lc: NDArray[np.int64]


def _plan_arrays(plan: dict[str, Any], n_lanes: int) -> tuple[_Plan | None, list[Violation]]:
    """Read states/actions; (None, violations) when they cannot be checked at all."""
    bad: list[Violation] = []
    states, actions = plan.get("states"), plan.get("actions", [])
    if not isinstance(states, list):
        return None, [Violation("format", None, None, "plan.states: missing or not an array")]
    if not isinstance(actions, list):
        return None, [Violation("format", None, None, "plan.actions: not an array")]
    cols: dict[str, list[float]] = {k: [] for k in ("t", "s", "v", "lane", "to_lane", "a", "lc")}

    def num(obj: Any, key: str, where: str, idx: int, integer: bool = False) -> float:
        raw = obj.get(key) if isinstance(obj, dict) else None
        x = _finite(raw)
        if x is None or (integer and x != int(x)):
            kind = "an integer" if integer else "a finite number"
            msg = f"{where}[{idx}].{key}: {raw!r} is not {kind}"
            bad.append(Violation("format", idx, None, msg))
            return 0.0
        return x

    for i, st in enumerate(states):
        for key in ("t", "s", "v"):
            cols[key].append(num(st, key, "plan.states", i))
        for key in ("lane", "to_lane"):
            lane = num(st, key, "plan.states", i, integer=True)
            if not 0 <= lane < n_lanes:
                msg = f"plan.states[{i}].{key}: lane {lane:g} out of range 0..{n_lanes - 1}"
                bad.append(Violation("format", i, None, msg, lane, n_lanes - 1))
            cols[key].append(lane)
    for i, ac in enumerate(actions):
        cols["a"].append(num(ac, "a", "plan.actions", i))
        lc = num(ac, "lane_change", "plan.actions", i, integer=True)
        if lc not in (-1.0, 0.0, 1.0):
            msg = f"plan.actions[{i}].lane_change: {lc:g} is not -1, 0 or +1"
            bad.append(Violation("format", i, None, msg, lc))
        cols["lc"].append(lc)
    if states and len(states) != len(actions) + 1:
        msg = f"{len(states)} states need {len(states) - 1} actions, got {len(actions)}"
        bad.append(Violation("format", None, None, msg))
    if not states and actions:
        bad.append(Violation("format", None, None, "actions without states"))
    if bad:
        return None, bad
    arr = _Plan(
        np.array(cols["t"]),
        np.array(cols["s"]),
        np.array(cols["v"]),
        np.array(cols["lane"], dtype=np.int64),
        np.array(cols["to_lane"], dtype=np.int64),
        np.array(cols["a"]),
        np.array(cols["lc"], dtype=np.int64),
    )
    return arr, []


# ============================================================================ the rules


def _check_start(p: Problem, x: _Plan, tol: Tolerances, v_tol: float) -> list[Violation]:
    out = []
    t = float(x.t[0])
    for name, got, want, eps in (
        ("lane", float(x.lane[0]), float(p.ego_lane), 0.0),
        ("s", float(x.s[0]), p.s0, tol.position),
        ("v", float(x.v[0]), p.v0, v_tol),
        ("t", t, p.t0, tol.time),
    ):
        if abs(got - want) > eps:
            msg = f"states[0].{name} = {got!r}, the scenario's ego has {want!r}"
            out.append(Violation("start", 0, t, msg, got, want))
    if x.to_lane[0] != x.lane[0]:
        msg = f"the start state is mid-lane-change (lane {x.lane[0]}, to_lane {x.to_lane[0]})"
        out.append(Violation("start", 0, t, msg))
    return out


def _check_dynamics(
    p: Problem, x: _Plan, h_steps: float | FloatArray, tol: Tolerances, v_tol: float
) -> list[Violation]:
    """``t' = t + h``, ``v' = v + a h``, ``s' = s + v h + a h^2 / 2``, ``v >= 0``, accel
    bounds, with ``h_steps`` the step length [s] (one number, or one per step)."""
    out = []
    veh = p.vehicle
    hs = np.broadcast_to(np.asarray(h_steps, dtype=np.float64), x.a.shape)
    for i in range(x.a.size):
        h = float(hs[i])
        t, s, v, a = float(x.t[i]), float(x.s[i]), float(x.v[i]), float(x.a[i])
        t1, s1, v1 = float(x.t[i + 1]), float(x.s[i + 1]), float(x.v[i + 1])
        checks = (
            ("t'", t1, t + h, tol.time, "t + dt"),
            ("v'", v1, v + a * h, v_tol, "v + a dt"),
            ("s'", s1, s + v * h + 0.5 * a * h * h, tol.position, "s + v dt + a dt^2/2"),
        )
        for name, got, want, eps, formula in checks:
            if abs(got - want) > eps:
                msg = f"{name} = {got!r} but {formula} = {want!r} (a = {a!r}, dt = {h!r})"
                out.append(Violation("dynamics", i, t, msg, got, want))
        if a < veh.a_min - tol.accel or a > veh.a_max + tol.accel:
            msg = f"a = {a!r} m/s^2 outside [{veh.a_min}, {veh.a_max}]"
            limit = veh.a_min if a < veh.a_min else veh.a_max
            out.append(Violation("dynamics", i, t, msg, a, limit))
        v_end = v + a * h
        if min(v, v_end) < -v_tol:
            msg = f"negative speed in the step: v = {v!r} -> {v_end!r} m/s"
            out.append(Violation("dynamics", i, t, msg, min(v, v_end), 0.0))
    return out


def _check_lattice(p: Problem, x: _Plan, tol: Tolerances) -> list[Violation]:
    pl = p.planning
    dv, ds = pl.da * pl.dt, 0.5 * pl.da * pl.dt * pl.dt
    base = p.s0 + p.v0 * pl.dt / 2
    out = []
    for i in range(1, x.a.size):
        a = float(x.a[i])
        m = round(a / pl.da)
        if abs(a - m * pl.da) > tol.accel:
            msg = f"a = {a!r} m/s^2 is not a multiple of da = {pl.da}"
            out.append(Violation("lattice", i, float(x.t[i]), msg, a, m * pl.da))
    for i in range(1, x.s.size):
        s, v = float(x.s[i]), float(x.v[i])
        j, k = round((s - base) / ds), round(v / dv)
        if abs(v - k * dv) > tol.speed or k < 0:
            msg = f"states[{i}].v = {v!r} is not on the speed grid k*{dv}"
            out.append(Violation("lattice", i, float(x.t[i]), msg, v, k * dv))
        if abs(s - (base + j * ds)) > tol.position or j < 0:
            msg = f"states[{i}].s = {s!r} is not on the station grid {base!r} + j*{ds}"
            out.append(Violation("lattice", i, float(x.t[i]), msg, s, base + j * ds))
    return out


def _check_lane_changes(p: Problem, x: _Plan, n_change: int) -> list[Violation]:
    """Lane-change progress (CONVENTIONS 6) with ``n_change`` steps per change."""
    out = []
    progress = 0 if x.to_lane[0] == x.lane[0] else 1
    for i in range(x.a.size):
        t = float(x.t[i])
        l0, d0, c = int(x.lane[i]), int(x.to_lane[i]), int(x.lc[i])
        l1, d1 = int(x.lane[i + 1]), int(x.to_lane[i + 1])
        if abs(d0 - l0) > 1:
            msg = f"states[{i}]: to_lane {d0} is not adjacent to lane {l0}"
            out.append(Violation("lane_change", i, t, msg))
        if progress == 0:
            if c == 0:
                want, nxt, why = (l0, l0), 0, "no change under way"
            else:
                target = l0 + c
                if not 0 <= target < p.lanes:
                    msg = f"lane_change {c:+d} from lane {l0} leaves the road (0..{p.lanes - 1})"
                    out.append(Violation("lane_change", i, t, msg, target))
                if n_change == 1:
                    want, nxt, why = (target, target), 0, "a one-step change ends at once"
                else:
                    want, nxt, why = (l0, target), 1, "a change starts"
        else:
            if c != 0:
                msg = f"lane_change {c:+d} while a change is under way (progress {progress})"
                out.append(Violation("lane_change", i, t, msg))
            if progress + 1 < n_change:
                want, nxt, why = (l0, d0), progress + 1, f"progress {progress + 1}/{n_change}"
            else:
                want, nxt, why = (d0, d0), 0, f"the change ends after {n_change} steps"
        if (l1, d1) != want:
            msg = (
                f"states[{i + 1}] has (lane {l1}, to_lane {d1}), expected (lane {want[0]}, "
                f"to_lane {want[1]}): {why}"
            )
            out.append(Violation("lane_change", i + 1, float(x.t[i + 1]), msg))
            nxt = 0 if l1 == d1 else (nxt if (l1, d1) == want else 1)
        progress = nxt
    return out


def _check_lane_changes_timed(p: Problem, x: _Plan, tol: Tolerances) -> list[Violation]:
    """Lane-change progress (CONVENTIONS 6) in time: a change started at the state ``states[i]``
    (its step's ``lane_change`` is +-1) lasts ``lane_change_steps dt`` seconds; the states
    before its end are mid-change (lane = source, to_lane = target) and a state must fall at
    its end (within the time tolerance), where lane = to_lane = target."""
    out = []
    duration = p.planning.lane_change_steps * p.planning.dt
    end: float | None = float(x.t[0]) + duration if x.to_lane[0] != x.lane[0] else None
    for i in range(x.a.size):
        t, t1 = float(x.t[i]), float(x.t[i + 1])
        l0, d0, c = int(x.lane[i]), int(x.to_lane[i]), int(x.lc[i])
        l1, d1 = int(x.lane[i + 1]), int(x.to_lane[i + 1])
        if abs(d0 - l0) > 1:
            msg = f"states[{i}]: to_lane {d0} is not adjacent to lane {l0}"
            out.append(Violation("lane_change", i, t, msg))
        if end is None and c == 0:
            want, why = (l0, l0), "no change under way"
        else:
            if end is None:
                target = l0 + c
                if not 0 <= target < p.lanes:
                    msg = f"lane_change {c:+d} from lane {l0} leaves the road (0..{p.lanes - 1})"
                    out.append(Violation("lane_change", i, t, msg, target))
                end, d0 = t + duration, target
            elif c != 0:
                msg = f"lane_change {c:+d} while a change is under way (it ends at t = {end:g} s)"
                out.append(Violation("lane_change", i, t, msg))
            if t1 < end - tol.time:
                want, why = (l0, d0), f"the change ends at t = {end:.9g} s"
            else:
                if t1 > end + tol.time:
                    msg = (
                        f"a lane change lasts {duration:g} s: it ends at t = {end:.9g} s, "
                        f"inside the step to t = {t1:.9g} s (a state must fall at its end)"
                    )
                    out.append(Violation("lane_change", i, t, msg, t1, end))
                want, why, end = (d0, d0), "the change is over", None
        if (l1, d1) != want:
            msg = (
                f"states[{i + 1}] has (lane {l1}, to_lane {d1}), expected (lane {want[0]}, "
                f"to_lane {want[1]}): {why}"
            )
            out.append(Violation("lane_change", i + 1, t1, msg))
            if l1 == d1:
                end = None
            elif end is None:
                end = t1 + duration
    return out


def _check_bans(p: Problem, x: _Plan, tol: Tolerances) -> list[Violation]:
    """No lane change step may meet a ban zone of both lanes: [s, s'] meets (from, to)."""
    out = []
    for i in range(x.a.size):
        if x.lc[i] != 0:
            pair = {int(x.lane[i]), int(x.lane[i] + x.lc[i])}
        elif x.to_lane[i] != x.lane[i]:
            pair = {int(x.lane[i]), int(x.to_lane[i])}
        else:
            continue
        lo, hi = sorted((float(x.s[i]), float(x.s[i + 1])))
        for z in p.bans:
            if pair <= z.lanes and hi > z.lo + tol.position and lo < z.hi - tol.position:
                msg = (
                    f"lane change {sorted(pair)} over [{lo:.6g}, {hi:.6g}] m meets the "
                    f"no_lane_change zone ({z.lo:g}, {z.hi:g}) m"
                )
                out.append(Violation("ban_zone", i, float(x.t[i]), msg, lo, z.lo))
    return out


def _check_safety(p: Problem, x: _Plan, h: float, k: int, tol: Tolerances) -> list[Violation]:
    """Gaps at the start and at ``q dt / substeps``, q = 1..substeps, of every planner step.

    The plan has ``k`` control steps of length ``h = dt / k`` per planner step (``k = 1``:
    the plan's steps are the planner's). The instant ``q dt / substeps`` into planner step
    ``p`` lies in control step ``c = k p + ceil(q k / substeps) - 1`` (the earlier one at a
    control node), at ``tau = h (q k - (c - k p) substeps) / substeps`` into it; at a node
    (``tau = h``) the node's state is used itself. Occupied lanes are those of the problem
    states ``states[k p]`` and ``states[k (p + 1)]`` (both inside, the latter at the end).
    """
    pl = p.planning
    n_q = pl.substeps
    n_big = x.a.size // k  # planner steps
    eye = np.eye(p.lanes, dtype=bool)
    occ_state = (eye[x.lane] | eye[x.to_lane])[::k]  # problem states: (n_big + 1, lanes)
    # instants: the start, then for each planner step q = 1..n_q
    q = np.arange(1, n_q + 1)
    sub = -(-(q * k) // n_q) - 1  # control step within the planner step: ceil(q k / n_q) - 1
    m = q * k - sub * n_q  # tau = h m / n_q, 1 <= m <= n_q (m = q when k = 1)
    tau = h * m / n_q  # (n_q,)
    ctrl = k * np.arange(n_big)[:, None] + sub[None, :]  # (n_big, n_q) control step indices
    s_i, v_i, a_i = x.s[ctrl], x.v[ctrl], x.a[ctrl]
    s_e = s_i + v_i * tau + 0.5 * a_i * tau * tau
    v_e = v_i + a_i * tau
    at_node = m == n_q  # the instant is a control node: its state, exactly
    s_e[:, at_node], v_e[:, at_node] = x.s[ctrl[:, at_node] + 1], x.v[ctrl[:, at_node] + 1]
    t_e = x.t[ctrl] + tau
    occ = np.repeat((occ_state[:-1] | occ_state[1:])[:, None, :], n_q, axis=1)
    occ[:, -1, :] = occ_state[1:]
    t_all = np.concatenate([x.t[:1], t_e.ravel()])
    s_all = np.concatenate([x.s[:1], s_e.ravel()])
    v_all = np.concatenate([x.v[:1], v_e.ravel()])
    occ_all = np.concatenate([occ_state[:1], occ.reshape(n_big * n_q, p.lanes)])
    step_all = np.concatenate([[0], ctrl.ravel()])
    return _gap_violations(p, t_all, s_all, v_all, occ_all, step_all, tol)


def _check_safety_timed(p: Problem, x: _Plan, tol: Tolerances) -> list[Violation]:
    """Gaps of a plan whose steps have their own lengths (:func:`check_timed_plan`).

    The instants are the problem's, ``T_n = t0 + n dt / substeps`` up to the last state's
    time, and that time itself (CONVENTIONS 15). The ego at ``T_n`` comes from the step
    ``[t_c, t_c+1]`` that contains it (the earlier one at a state) and its constant
    acceleration; at a state the state itself and its lanes; strictly inside a step the
    union of the lanes of both states the step joins (CONVENTIONS 8).
    """
    pl = p.planning
    t_end = float(x.t[-1])
    h_q = pl.dt / pl.substeps
    n_q = int(math.floor((t_end - p.t0) / h_q + 1e-9))
    t_all = p.t0 + h_q * np.arange(n_q + 1, dtype=np.float64)
    if t_end - t_all[-1] > tol.time:
        t_all = np.append(t_all, t_end)
    eye = np.eye(p.lanes, dtype=bool)
    occ_state = eye[x.lane] | eye[x.to_lane]
    n = x.a.size
    nxt = np.clip(np.searchsorted(x.t, t_all, side="left"), 0, n)  # first state at or after
    at_node = np.abs(x.t[nxt] - t_all) <= 1e-12 * max(1.0, abs(t_end))
    c = np.clip(nxt - 1, 0, max(n - 1, 0))
    tau = np.where(at_node, 0.0, t_all - x.t[c])
    a_c = x.a[c] if n else np.zeros_like(t_all)
    s_all = np.where(at_node, x.s[nxt], x.s[c] + x.v[c] * tau + 0.5 * a_c * tau * tau)
    v_all = np.where(at_node, x.v[nxt], x.v[c] + a_c * tau)
    inside = occ_state[c] | occ_state[np.clip(c + 1, 0, n)]
    occ_all = np.where(at_node[:, None], occ_state[nxt], inside)
    step_all = np.where(at_node, np.maximum(nxt - 1, 0), c)
    return _gap_violations(p, t_all, s_all, v_all, occ_all, step_all, tol)


def _gap_violations(
    p: Problem,
    t_all: FloatArray,
    s_all: FloatArray,
    v_all: FloatArray,
    occ_all: BoolArray,
    step_all: NDArray[np.int64],
    tol: Tolerances,
) -> list[Violation]:
    """The safety rule (DESIGN.md "Safety") at the ego's check instants ``t_all`` [s]:
    stations ``s_all`` [m], speeds ``v_all`` [m/s], occupied lanes ``occ_all`` (n, lanes);
    a violation is reported once per step (``step_all``), at its worst instant."""
    pl, veh = p.planning, p.vehicle
    out = []
    for o in p.others:
        s_o, occ_o = other_positions(o, t_all, p.t0, p.lanes)
        shared = (occ_all & occ_o).any(axis=1)
        gap_a = s_o - o.length - s_all
        req_a = pl.gap_min + pl.time_headway * v_all
        gap_b = s_all - veh.length - s_o
        req_b = pl.gap_min
        short = np.minimum(req_a - gap_a, req_b - gap_b)  # shortfall of the better alternative
        bad = shared & (short > tol.position)
        reported: set[int] = set()
        for n in np.flatnonzero(bad):
            step = int(step_all[n])
            if step in reported:
                continue
            reported.add(step)
            in_step = np.flatnonzero(bad & (step_all == step))
            w = int(in_step[np.argmax(short[in_step])])
            shared_lanes = np.flatnonzero(occ_all[w] & occ_o[w]).tolist()
            lanes = " and ".join(str(ln) for ln in shared_lanes)
            if req_a[w] - gap_a[w] <= req_b - gap_b[w]:
                gap, req, rel = gap_a[w], req_a[w], "ahead"
            else:
                gap, req, rel = gap_b[w], req_b, "behind"
            msg = (
                f"vehicle {o.id!r} in lane {lanes} at t = {t_all[w]:.6g} s: gap {rel} "
                f"{gap:.6g} m < required {req:.6g} m (ego s = {s_all[w]:.6g}, other s = "
                f"{s_o[w]:.6g}, ego v = {v_all[w]:.6g})"
            )
            out.append(Violation("safety", step, float(t_all[w]), msg, float(gap), float(req)))
    return out


def _check_lights(
    p: Problem, x: _Plan, h_steps: float | FloatArray, s_tol: float = 0.0
) -> list[Violation]:
    """A step crosses a light when its front bumper goes from <= s_L to > s_L + ``s_tol``
    (``s_tol`` > 0 only for trajectories whose stations are integrated, not given exactly:
    ending on the stop line up to rounding is stopping there)."""
    out = []
    hs = np.broadcast_to(np.asarray(h_steps, dtype=np.float64), x.a.shape)
    for i in range(x.a.size):
        s, s1 = float(x.s[i]), float(x.s[i + 1])
        for light in p.lights:
            if not s <= light.s < s1 - s_tol:
                continue
            h = float(hs[i])
            t_c = float(x.t[i]) + crossing_time(s, float(x.v[i]), float(x.a[i]), light.s, h)
            if light.cycle > 0:
                phase = (t_c + light.offset) % light.cycle
                if not phase < light.green:
                    msg = (
                        f"crosses light {light.id!r} at s = {light.s:g} m at t = {t_c:.9g} s "
                        f"in phase {phase:.6g} s (green on [0, {light.green:g}) of "
                        f"{light.cycle:g})"
                    )
                    out.append(Violation("traffic_light", i, t_c, msg, phase, light.green))
            for lo, hi in light.closed:
                if lo <= t_c <= hi:
                    msg = (
                        f"crosses light {light.id!r} at s = {light.s:g} m at t = {t_c:.9g} s, "
                        f"inside its closed interval [{lo:g}, {hi:g}]"
                    )
                    out.append(Violation("traffic_light", i, t_c, msg, t_c, lo))
    return out


def _check_speed_limits(p: Problem, x: _Plan, v_tol: float, k: int) -> list[Violation]:
    """Speed limits at the problem states ``states[k i]``, i >= 1 (not at control nodes)."""
    out = []
    lim = lane_speed_limits(p, x.s)
    for i in range(k, x.s.size, k):
        lanes = sorted({int(x.lane[i]), int(x.to_lane[i])})
        lane = min(lanes, key=lambda ln: lim[i, ln])
        v, vmax = float(x.v[i]), float(lim[i, lane])
        if v > vmax + v_tol:
            msg = f"v = {v:.9g} m/s > limit {vmax:g} m/s in lane {lane} at s = {x.s[i]:.6g} m"
            out.append(Violation("speed_limit", i, float(x.t[i]), msg, v, vmax))
    return out


def _terminal_flags(p: Problem, x: _Plan) -> tuple[BoolArray, BoolArray]:
    pl = p.planning
    goal = x.s >= p.s0 + pl.horizon_s - CONTRACT_EPS
    timed = x.t >= p.t0 + pl.horizon_t - CONTRACT_EPS
    return goal, timed


def _check_horizon(p: Problem, x: _Plan, k: int) -> list[Violation]:
    """The last state is terminal; no earlier problem state ``states[k i]`` is."""
    goal, timed = _terminal_flags(p, x)
    terminal = goal | timed
    out = []
    pl = p.planning
    earlier = np.arange(0, x.s.size - 1, k)
    for i in earlier[terminal[earlier]]:
        msg = (
            f"states[{i}] is already terminal (s = {x.s[i]:.6g} m, t = {x.t[i]:.6g} s) "
            f"but the plan goes on"
        )
        out.append(Violation("horizon", int(i), float(x.t[i]), msg))
    if not terminal[-1]:
        n = x.s.size - 1
        msg = (
            f"the last state (s = {x.s[n]:.6g} m, t = {x.t[n]:.6g} s) is not terminal: goal "
            f"s >= {p.s0 + pl.horizon_s:g} m, time horizon t >= {p.t0 + pl.horizon_t:g} s"
        )
        out.append(Violation("horizon", n, float(x.t[n]), msg, float(x.s[n]), p.s0 + pl.horizon_s))
    return out


def _terminal_cost(
    p: Problem, x: _Plan, plan: dict[str, Any], continuous: bool, tol: Tolerances
) -> tuple[float, list[Violation]]:
    """Terminal cost [J] of the last state (CONVENTIONS 3, 4) and its violations."""
    goal, _ = _terminal_flags(p, x)
    n = x.s.size - 1
    t = float(x.t[n])
    if goal[-1]:
        return 0.0, []
    if continuous and "terminal_cost" in plan:
        tc = _finite(plan["terminal_cost"])
        if tc is None:
            msg = f"plan.terminal_cost: {plan['terminal_cost']!r} is not a finite number"
            return math.inf, [Violation("format", None, t, msg)]
        if tc < 0:
            msg = f"plan.terminal_cost = {tc!r} J is negative"
            return tc, [Violation("cost", n, t, msg, tc, 0.0)]
        return tc, []
    table = free_value_table(p)
    if n == 0:
        value = free_value_start(p, table)
    else:
        rel_j = (float(x.s[n]) - table.base) / table.ds
        rel_k = float(x.v[n]) / table.dv
        if continuous:  # the lattice cell at or below the state in both s and v
            j = math.floor(rel_j + tol.position / table.ds)
            k = math.floor(rel_k + tol.speed_continuous / table.dv)
        else:
            j, k = round(rel_j), round(rel_k)
        value = table.at(j, k)
    if not math.isfinite(value):
        msg = f"the last state has no obstacle-free way to the goal (V_free = {value})"
        return value, [Violation("cost", n, t, msg)]
    return value, []


def _check_cost(
    p: Problem,
    x: _Plan,
    plan: dict[str, Any],
    h: float | FloatArray,
    continuous: bool,
    tol: Tolerances,
    claim_optional: bool = False,
) -> tuple[float, float, list[Violation]]:
    steps = dissipated_energy(x.v[:-1], x.a, h, p.vehicle)
    steps = steps + p.planning.lane_change_cost * (x.lc != 0)
    terminal, out = _terminal_cost(p, x, plan, continuous, tol)
    total = float(np.sum(steps)) + terminal
    rel = tol.cost_rel_continuous if continuous else tol.cost_rel
    cost = _finite(plan.get("cost"))
    if cost is None and claim_optional and plan.get("cost") is None:
        pass  # no claim to compare
    elif cost is None:
        msg = f"plan.cost: {plan.get('cost')!r} is not a finite number"
        out.append(Violation("format", None, None, msg))
    elif not abs(cost - total) <= rel * max(1.0, abs(total)):
        msg = (
            f"plan cost {cost!r} J != recomputed {total!r} J (steps {total - terminal!r}, "
            f"terminal {terminal!r}; difference {cost - total:.6g} J)"
        )
        out.append(Violation("cost", None, None, msg, cost, total))
    if not continuous and "terminal_cost" in plan and math.isfinite(terminal):
        tc = _finite(plan["terminal_cost"])
        if tc is None or not abs(tc - terminal) <= rel * max(1.0, abs(terminal)):
            msg = f"plan terminal_cost {plan['terminal_cost']!r} J != recomputed {terminal!r} J"
            out.append(Violation("cost", x.s.size - 1, float(x.t[-1]), msg, tc, terminal))
    lb_raw = plan.get("lower_bound")
    if lb_raw is not None and cost is not None:
        lb = lb_raw if isinstance(lb_raw, int | float) and not isinstance(lb_raw, bool) else None
        if lb is None or math.isnan(lb):
            out.append(Violation("format", None, None, f"plan.lower_bound: {lb_raw!r}"))
        elif lb > cost + rel * max(1.0, abs(cost)):
            msg = f"lower_bound {lb!r} J exceeds the plan's cost {cost!r} J"
            out.append(Violation("cost", None, None, msg, float(lb), cost))
    return total, terminal, out


# ============================================================================ entry points


def check_plan(
    scenario: dict[str, Any],
    plan: dict[str, Any],
    *,
    continuous: bool = False,
    tol: Tolerances = Tolerances(),  # noqa: B008 - frozen, immutable default
) -> CheckReport:
    """Check ``plan`` (a `sbomp.plan/1` object) against ``scenario`` (`sbomp.scenario/1`).

    Returns every violation found and the checker's own cost [J] of the plan (steps plus the
    terminal cost). Raises :class:`CheckerInputError` when the scenario is invalid or the plan
    is not a JSON object; problems inside the plan are ``format`` violations.
    """
    p = parse_scenario(scenario)
    if not isinstance(plan, dict):
        raise CheckerInputError("plan: must be a JSON object")
    out: list[Violation] = []
    if plan.get("schema") != PLAN_SCHEMA:
        msg = f"plan.schema: expected {PLAN_SCHEMA!r}, got {plan.get('schema')!r}"
        out.append(Violation("format", None, None, msg))
    status = plan.get("status")
    if status not in STATUSES:
        msg = f"plan.status: {status!r} is not one of {', '.join(STATUSES)}"
        out.append(Violation("format", None, None, msg))
    x, bad = _plan_arrays(plan, p.lanes)
    out += bad
    if x is None:
        return CheckReport(tuple(out), math.nan, math.nan)
    out += [
        Violation("claim", None, None, m) for m in claim_problems(plan, int(x.s.size), continuous)
    ]
    if x.s.size == 0:
        if status not in ("infeasible", "budget"):
            out.append(Violation("format", None, None, f"a plan with status {status!r} is empty"))
        return CheckReport(tuple(out), math.nan, math.nan)

    pl = p.planning
    h, k, n_change = pl.dt, 1, pl.lane_change_steps
    if continuous:
        control_dt = _finite(plan.get("control_dt", pl.dt))
        if control_dt is None or control_dt <= 0:
            msg = f"plan.control_dt: {plan.get('control_dt')!r} is not a number > 0"
            out.append(Violation("format", None, None, msg))
            return CheckReport(tuple(out), math.nan, math.nan)
        h = control_dt
        ratio = pl.dt / h
        k = round(ratio)
        if abs(ratio - k) > 1e-9 or k < 1:
            msg = (
                f"plan.control_dt {h!r} s is not dt / k for an integer k >= 1 "
                f"(dt = {pl.dt!r} s, dt / control_dt = {ratio!r})"
            )
            out.append(Violation("format", None, None, msg))
            return CheckReport(tuple(out), math.nan, math.nan)
        ratio = pl.lane_change_steps * pl.dt / h
        n_change = round(ratio)
        if abs(ratio - n_change) > 1e-9 or n_change < 1:
            msg = f"plan.control_dt {h!r} s does not divide the lane change duration"
            out.append(Violation("format", None, None, msg))
            return CheckReport(tuple(out), math.nan, math.nan)
        refine = plan.get("refine", k)
        if isinstance(refine, bool) or refine != k:
            msg = f"plan.refine {refine!r} is not dt / control_dt = {k}"
            out.append(Violation("format", None, None, msg, _finite(refine), float(k)))
            return CheckReport(tuple(out), math.nan, math.nan)
        if x.a.size % k:
            msg = (
                f"{x.a.size} actions are not a whole number of planner steps "
                f"({k} control steps of {h!r} s each)"
            )
            out.append(Violation("format", None, None, msg, float(x.a.size), float(k)))
            return CheckReport(tuple(out), math.nan, math.nan)
    v_tol = tol.speed_continuous if continuous else tol.speed

    out += _check_start(p, x, tol, v_tol)
    out += _check_dynamics(p, x, h, tol, v_tol)
    if not continuous:
        out += _check_lattice(p, x, tol)
    out += _check_lane_changes(p, x, n_change)
    out += _check_bans(p, x, tol)
    out += _check_safety(p, x, h, k, tol)
    out += _check_lights(p, x, h)
    out += _check_speed_limits(p, x, v_tol, k)
    out += _check_horizon(p, x, k)
    total, terminal, cost_violations = _check_cost(p, x, plan, h, continuous, tol)
    out += cost_violations
    return CheckReport(tuple(out), total, terminal, int(x.s.size))


def check_timed_plan(
    scenario: dict[str, Any],
    plan: dict[str, Any],
    *,
    tol: Tolerances = Tolerances(),  # noqa: B008 - frozen, immutable default
) -> CheckReport:
    """Continuous mode for a plan whose steps have their own lengths (off-lattice plans of
    other planners: :mod:`verification.trajectory` reads ``sbomp.trajectory/1`` into this).

    ``plan`` holds ``states`` and ``actions`` as in `sbomp.plan/1` (no schema or status
    needed) with strictly increasing ``t``; each step ``[t_i, t_i+1]`` has its constant
    acceleration ``actions[i].a``. ``cost`` is optional (compared when given); a
    ``terminal_cost`` is ignored (V_free of the last state is always recomputed). The rules
    are those of the continuous mode, with step lengths ``t_i+1 - t_i``: dynamics, bounds and
    ``v >= 0`` per step, lane changes lasting ``lane_change_steps dt`` seconds
    (:func:`_check_lane_changes_timed`), bans and lights per step, safety at the problem's
    instants ``t0 + n dt / substeps`` and at the end (:func:`_check_safety_timed`), speed
    limits and the horizon rule at every state, the terminal cost at the lattice cell at or
    below the last state (CONVENTIONS 15, 34).
    """
    p = parse_scenario(scenario)
    if not isinstance(plan, dict):
        raise CheckerInputError("plan: must be a JSON object")
    plan = {k: v for k, v in plan.items() if k != "terminal_cost"}
    x, bad = _plan_arrays(plan, p.lanes)
    out = list(bad)
    if x is None:
        return CheckReport(tuple(out), math.nan, math.nan)
    if x.s.size < 2:
        out.append(Violation("format", None, None, "a trajectory needs at least two states"))
        return CheckReport(tuple(out), math.nan, math.nan)
    h = np.diff(x.t)
    short = np.flatnonzero(h <= tol.time)
    if short.size:
        i = int(short[0])
        msg = f"states[{i + 1}].t = {x.t[i + 1]!r} is not after states[{i}].t = {x.t[i]!r}"
        out.append(Violation("format", i + 1, float(x.t[i + 1]), msg))
        return CheckReport(tuple(out), math.nan, math.nan)
    v_tol = tol.speed_continuous
    out += _check_start(p, x, tol, v_tol)
    out += _check_dynamics(p, x, h, tol, v_tol)
    out += _check_lane_changes_timed(p, x, tol)
    out += _check_bans(p, x, tol)
    out += _check_safety_timed(p, x, tol)
    out += _check_lights(p, x, h, CONTRACT_EPS)
    out += _check_speed_limits(p, x, v_tol, 1)
    out += _check_horizon(p, x, 1)
    total, terminal, cost_violations = _check_cost(p, x, plan, h, True, tol, claim_optional=True)
    out += cost_violations
    return CheckReport(tuple(out), total, terminal, int(x.s.size))


def _read_json(path: str | Path, what: str) -> Any:
    try:
        with open(path, encoding="utf-8") as f:
            return load_json_strict(f.read())
    except OSError as e:
        raise CheckerInputError(f"{what} {path}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckerInputError(f"{what} {path}: not valid JSON ({e})") from None
    except ValueError as e:
        raise CheckerInputError(f"{what} {path}: not accepted JSON ({e})") from None


def check_files(
    scenario_path: str | Path, plan_path: str | Path, *, continuous: bool = False
) -> CheckReport:
    """:func:`check_plan` on two JSON files; unreadable or invalid files raise
    :class:`CheckerInputError` with the file's path and the offending field."""
    scenario = _read_json(scenario_path, "scenario")
    plan = _read_json(plan_path, "plan")
    try:
        parse_scenario(scenario)
    except CheckerInputError as e:
        raise CheckerInputError(f"{scenario_path}: {e}") from None
    if not isinstance(plan, dict):
        raise CheckerInputError(f"{plan_path}: plan: must be a JSON object")
    if plan.get("schema") == "sbomp.trajectory/1":  # another planner's, off the lattice
        from verification.trajectory import check_trajectory

        try:
            return check_trajectory(scenario, plan)
        except CheckerInputError as e:
            raise CheckerInputError(f"{plan_path}: {e}") from None
    return check_plan(scenario, plan, continuous=continuous)


def main(argv: list[str] | None = None) -> int:
    """Command line: print the violations; exit 0 valid, 1 violations, 2 invalid input."""
    parser = argparse.ArgumentParser(
        prog="python -m verification.checker",
        description="Independently re-check a sbomp.plan/1 against its sbomp.scenario/1.",
    )
    parser.add_argument("scenario", help="scenario JSON (sbomp.scenario/1)")
    parser.add_argument("plan", help="plan JSON (sbomp.plan/1) or trajectory (sbomp.trajectory/1)")
    parser.add_argument("--continuous", action="store_true", help="continuous (OCP) plan")
    parser.add_argument("--json", metavar="OUT", help="write the report as JSON to OUT")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return 0 if e.code in (0, None) else 2
    try:
        report = check_files(args.scenario, args.plan, continuous=args.continuous)
    except CheckerInputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for v in report.violations:
        print(v)
    cost = report.recomputed_cost
    cost_txt = f"{cost / 1000:.6f} kJ" if math.isfinite(cost) else str(cost)
    if report.verdict == "NO PLAN":
        plan = _read_json(args.plan, "plan")
        reason = plan.get("reason")
        why = ""
        if isinstance(reason, dict) and isinstance(reason.get("message"), str):
            why = f" (reason: {reason['message']})"
        print(f"NO PLAN: the plan claims {plan.get('status')!r}{why}; no trajectory to re-check")
    elif report.ok:
        print(f"VALID: recomputed cost {cost_txt}")
    else:
        print(f"INVALID: {len(report.violations)} violation(s); recomputed cost {cost_txt}")
    if args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as f:
                json.dump(report.to_dict(), f, indent=1, allow_nan=False)
                f.write("\n")
        except OSError as e:
            print(f"error: cannot write {args.json} ({e.strerror})", file=sys.stderr)
            return 2
    return 0 if report.verdict == "VALID" else 1


if __name__ == "__main__":
    sys.exit(main())

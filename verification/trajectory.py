"""Continuous trajectories of other planners: the ``sbomp.trajectory/1`` format.

A trajectory is a plan that need not lie on the lattice: its steps have their own lengths and
accelerations. It comes in one of two forms (JSON Schema: ``docs/trajectory-schema.json``):

* **samples**: ``samples`` [{t, s, v, lane, to_lane?}] with strictly increasing ``t`` [s];
  between two samples the acceleration is constant, ``a = (v' - v) / (t' - t)``, so the
  positions must agree with it: ``s' = s + (v + v') (t' - t) / 2`` (the checker's dynamics
  rule, 1e-6 m). ``lane``/``to_lane`` mean what they mean in a plan's states (``to_lane`` !=
  ``lane`` while a change is under way; default ``to_lane = lane``).
* **accelerations**: ``start`` {t, s, v, lane} and ``segments`` [{duration, a}]
  (piecewise-constant accelerations [m/s^2] over durations [s]); the states are integrated
  exactly.

Both forms may give ``lane_changes`` [{t, direction}]: the instants [s] at which a change
toward ``lane + direction`` (+1 left, -1 right) *starts*; it lasts ``lane_change_steps dt``
(the scenario's), and during it the ego occupies both lanes (DESIGN.md "Lane change"). A state
is inserted at each change's start and end where the trajectory has none (exactly, on the
constant-acceleration piece that holds it), and the lanes of every state come from the list
(with ``lane_changes``, the samples' ``lane``/``to_lane`` are not read, only
``samples[0].lane``, the start lane). Without it (samples form), the changes are read off
``to_lane``. Optional fields: ``name``, ``planner`` (shown in reports), ``description``,
``cost`` (a claimed cost [J]: compared with the recomputed one when given), ``metadata``.

:func:`timed_plan` turns a trajectory into the state/action lists of the checker's timed
continuous mode (:func:`verification.checker.check_timed_plan`); :func:`check_trajectory`
checks it. Like the checker, this module does not import :mod:`sbomp`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from verification.checker import (
    CheckerInputError,
    CheckReport,
    Tolerances,
    check_timed_plan,
    parse_scenario,
)

TRAJECTORY_SCHEMA = "sbomp.trajectory/1"
#: the JSON Schema of the format (in the source tree)
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "docs" / "trajectory-schema.json"
#: two instants closer than this [s] are one state (a change start on a sample, say)
MERGE_TIME = 1e-9
_FIELDS = frozenset(
    ("schema", "name", "planner", "description", "cost", "samples", "start", "segments")
    + ("lane_changes", "metadata")
)


def _num(obj: Any, key: str, path: str, *, integer: bool = False, default: Any = None) -> Any:
    if not isinstance(obj, dict):
        raise CheckerInputError(f"{path}: must be a JSON object")
    if key not in obj:
        if default is not None:
            return default
        raise CheckerInputError(f"{path}.{key}: missing required field")
    x = obj[key]
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise CheckerInputError(f"{path}.{key}: must be a finite number, got {x!r}")
    if integer:
        if x != int(x):
            raise CheckerInputError(f"{path}.{key}: must be an integer, got {x!r}")
        return int(x)
    return float(x)


def _list(obj: dict[str, Any], key: str, path: str, *, required: bool = True) -> list[Any]:
    x = obj.get(key)
    if x is None and not required:
        return []
    if not isinstance(x, list) or (required and not x):
        raise CheckerInputError(f"{path}.{key}: must be a non-empty JSON array")
    return x


def _pieces(traj: dict[str, Any]) -> tuple[list[float], list[float], list[float], list[float]]:
    """(times, s, v, accelerations) of the states as given (before lane-change instants)."""
    if "samples" in traj:
        t, s, v, a = [], [], [], []
        for i, smp in enumerate(_list(traj, "samples", "trajectory")):
            q = f"trajectory.samples[{i}]"
            t.append(_num(smp, "t", q))
            s.append(_num(smp, "s", q))
            v.append(_num(smp, "v", q))
            if i and not t[-1] > t[-2]:
                raise CheckerInputError(f"{q}.t: must be strictly increasing")
        if len(t) < 2:
            raise CheckerInputError("trajectory.samples: needs at least two samples")
        a = [(v[i + 1] - v[i]) / (t[i + 1] - t[i]) for i in range(len(t) - 1)]
        return t, s, v, a
    start = traj.get("start")
    t0, s0, v0 = (_num(start, k, "trajectory.start") for k in ("t", "s", "v"))
    t, s, v, a = [t0], [s0], [v0], []
    for i, seg in enumerate(_list(traj, "segments", "trajectory")):
        q = f"trajectory.segments[{i}]"
        h, acc = _num(seg, "duration", q), _num(seg, "a", q)
        if not h > 0:
            raise CheckerInputError(f"{q}.duration: must be > 0, got {h!r}")
        t.append(t[-1] + h)
        s.append(s[-1] + v[-1] * h + 0.5 * acc * h * h)
        v.append(v[-1] + acc * h)
        a.append(acc)
    return t, s, v, a


def _changes(traj: dict[str, Any]) -> list[tuple[float, int]]:
    out = []
    for i, ch in enumerate(_list(traj, "lane_changes", "trajectory", required=False)):
        q = f"trajectory.lane_changes[{i}]"
        d = _num(ch, "direction", q, integer=True)
        if d not in (-1, 1):
            raise CheckerInputError(f"{q}.direction: must be -1 or +1, got {d}")
        out.append((_num(ch, "t", q), d))
    return sorted(out)


def _insert(
    t: list[float], s: list[float], v: list[float], a: list[float], tc: float
) -> tuple[int, bool]:
    """Index of the state at ``tc`` (inserted on its constant-acceleration piece where the
    trajectory has none); False when ``tc`` is outside ``[t[0], t[-1]]``."""
    for i, ti in enumerate(t):
        if abs(ti - tc) <= MERGE_TIME:
            return i, True
    if not t[0] < tc < t[-1]:
        return -1, False
    i = max(j for j in range(len(t)) if t[j] < tc)  # the piece [t_i, t_i+1] holds tc
    tau = tc - t[i]
    t.insert(i + 1, tc)
    s.insert(i + 1, s[i] + v[i] * tau + 0.5 * a[i] * tau * tau)
    v.insert(i + 1, v[i] + a[i] * tau)
    a.insert(i + 1, a[i])
    return i + 1, True


def timed_plan(trajectory: Any, scenario: dict[str, Any]) -> dict[str, Any]:
    """The trajectory as the states and actions of the checker's timed continuous mode.

    Raises :class:`CheckerInputError` naming the field for input that cannot be read (not
    the schema string, a missing field, a non-number, non-increasing sample times, both or
    neither form); rule breaks are left to the checker.
    """
    if not isinstance(trajectory, dict):
        raise CheckerInputError("trajectory: must be a JSON object")
    if trajectory.get("schema") != TRAJECTORY_SCHEMA:
        got = trajectory.get("schema")
        raise CheckerInputError(f"trajectory.schema: expected {TRAJECTORY_SCHEMA!r}, got {got!r}")
    unknown = sorted(set(trajectory) - _FIELDS)
    if unknown:
        raise CheckerInputError(
            f"trajectory.{unknown[0]}: unknown field (known: {', '.join(sorted(_FIELDS))}; "
            "put anything else under metadata)"
        )
    forms = [k for k in ("samples", "segments") if k in trajectory]
    if len(forms) != 1:
        raise CheckerInputError(
            "trajectory: must have exactly one of samples (t, s, v, lane) or start + segments "
            f"(piecewise-constant accelerations); got {forms or 'neither'}"
        )
    p = parse_scenario(scenario)
    t, s, v, a = _pieces(trajectory)
    changes = _changes(trajectory)
    if "samples" in trajectory:
        raw = trajectory["samples"]
        lane0 = _num(raw[0], "lane", "trajectory.samples[0]", integer=True)
    else:
        lane0 = _num(trajectory["start"], "lane", "trajectory.start", integer=True)
    n_orig = len(t)
    duration = p.planning.lane_change_steps * p.planning.dt
    for i, (tc, _) in enumerate(changes):
        if not _insert(t, s, v, a, tc)[1] or abs(tc - t[-1]) <= MERGE_TIME:
            raise CheckerInputError(
                f"trajectory.lane_changes[{i}].t: {tc!r} s is not within the trajectory "
                f"[{t[0]!r}, {t[-1]!r}) s"
            )
        _insert(t, s, v, a, tc + duration)
    lanes, to_lanes, lc = [lane0] * len(t), [lane0] * len(t), [0] * (len(t) - 1)
    if changes:
        cur, target, end, ci = lane0, lane0, math.inf, 0
        for k in range(len(t)):
            if t[k] >= end - MERGE_TIME:  # the change under way ends here
                cur, end = target, math.inf
            lanes[k], to_lanes[k] = cur, (target if math.isfinite(end) else cur)
            while ci < len(changes) and changes[ci][0] <= t[k] + MERGE_TIME:
                tc, d = changes[ci]
                ci += 1
                if k < len(lc):
                    lc[k] = d  # a second change while one is under way: the checker says so
                if not math.isfinite(end):
                    target, end = cur + d, tc + duration
    elif "samples" in trajectory:
        assert len(t) == n_orig
        for i, smp in enumerate(trajectory["samples"]):
            q = f"trajectory.samples[{i}]"
            lanes[i] = _num(smp, "lane", q, integer=True)
            to_lanes[i] = _num(smp, "to_lane", q, integer=True, default=lanes[i])
        for i in range(len(lc)):
            if lanes[i] == to_lanes[i] and to_lanes[i + 1] != lanes[i]:
                lc[i] = to_lanes[i + 1] - lanes[i]
    out: dict[str, Any] = {
        "states": [
            {"t": t[i], "s": s[i], "v": v[i], "lane": lanes[i], "to_lane": to_lanes[i]}
            for i in range(len(t))
        ],
        "actions": [{"a": a[i], "lane_change": lc[i]} for i in range(len(a))],
    }
    if trajectory.get("cost") is not None:
        out["cost"] = trajectory["cost"]
    return out


def check_trajectory(
    scenario: dict[str, Any],
    trajectory: Any,
    *,
    tol: Tolerances = Tolerances(),  # noqa: B008 - frozen, immutable default
) -> CheckReport:
    """Check a ``sbomp.trajectory/1`` object against its scenario (timed continuous mode)."""
    return check_timed_plan(scenario, timed_plan(trajectory, scenario), tol=tol)


def load_schema() -> dict[str, Any]:
    """The JSON Schema of ``sbomp.trajectory/1`` (docs/trajectory-schema.json)."""
    with open(SCHEMA_PATH, encoding="utf-8") as f:
        obj: dict[str, Any] = json.load(f)
    return obj


def trajectory_from_states(
    states: list[dict[str, Any]], *, planner: str = "", cost: float | None = None
) -> dict[str, Any]:
    """A samples-form trajectory from states {t, s, v, lane, to_lane?} (e.g. a plan's)."""
    out: dict[str, Any] = {
        "schema": TRAJECTORY_SCHEMA,
        "samples": [
            {
                "t": float(x["t"]),
                "s": float(x["s"]),
                "v": float(x["v"]),
                "lane": int(x["lane"]),
                "to_lane": int(x.get("to_lane", x["lane"])),
            }
            for x in states
        ],
    }
    if planner:
        out["planner"] = planner
    if cost is not None:
        out["cost"] = float(cost)
    return out


__all__ = [
    "TRAJECTORY_SCHEMA",
    "check_trajectory",
    "load_schema",
    "timed_plan",
    "trajectory_from_states",
]

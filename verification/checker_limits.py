"""The independent checker's own copy of the scenario ranges, and its judgement of a plan's
claim (status, cost, lower bound, reason); CONVENTIONS 27.

Like :mod:`verification.checker` this module imports nothing from :mod:`sbomp`: the ranges are
written out again (``tests/test_hostile.py`` compares them with :data:`sbomp.limits.RANGES`),
so that the planner and the checker refuse the same scenarios and judge the same ones.
"""

from __future__ import annotations

import json
import math
from typing import Any

# (lo, hi, lo_open, hi_open): |stations|, |times| <= 1e6 keep float64 spacing below 1e-9
_S = (-1e6, 1e6, False, False)

RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "ego.s": _S,
    "ego.t": _S,
    "ego.v": (0.0, 100.0, False, False),
    "vehicle.mass": (1.0, 1e5, False, False),
    "vehicle.rolling_coeff": (0.0, 1.0, False, False),
    "vehicle.drag_area": (0.0, 100.0, False, False),
    "vehicle.air_density": (0.0, 10.0, False, False),
    "vehicle.drive_efficiency": (0.01, 1.0, False, False),
    "vehicle.regen_efficiency": (0.0, 1.0, False, False),
    "vehicle.aux_power": (0.0, 1e6, False, False),
    "vehicle.length": (0.1, 100.0, False, False),
    "vehicle.a_min": (-20.0, 0.0, False, True),
    "vehicle.a_max": (0.0, 20.0, True, False),
    "vehicle.v_max": (0.0, 100.0, True, False),
    "vehicle.gravity": (0.1, 100.0, False, False),
    "planning.dt": (0.01, 60.0, False, False),
    "planning.da": (0.01, 20.0, False, False),
    "planning.horizon_s": (0.0, 1e5, True, False),
    "planning.horizon_t": (0.0, 1e5, True, False),
    "planning.substeps": (1, 100, False, False),
    "planning.lane_change_steps": (1, 50, False, False),
    "planning.lane_change_cost": (0.0, 1e9, False, False),
    "planning.gap_min": (0.0, 1e3, False, False),
    "planning.time_headway": (0.0, 100.0, False, False),
    "road.speed_limits.from": _S,
    "road.speed_limits.to": _S,
    "road.speed_limits.v_max": (0.0, 1e3, True, False),
    "road.no_lane_change.from": _S,
    "road.no_lane_change.to": _S,
    "others.length": (0.1, 100.0, False, False),
    "others.s": _S,
    "others.v": (0.0, 150.0, False, False),
    "others.a": (-20.0, 20.0, False, False),
    "others.trajectory.t": _S,
    "others.trajectory.s": _S,
    "traffic_lights.s": _S,
    "traffic_lights.cycle": (0.0, 1e5, False, False),
    "traffic_lights.green": (0.0, 1e5, False, False),
    "traffic_lights.yellow": (0.0, 1e5, False, False),
    "traffic_lights.offset": _S,
    "traffic_lights.closed": _S,
}
#: fastest motion [m/s] a sampled trajectory may imply between two samples
MAX_SAMPLED_SPEED = 150.0


def range_rule(path: str, x: float) -> str | None:
    """The rule a number at JSON path ``path`` (``scenario.`` prefix and indices allowed)
    breaks, or None."""
    key = "".join(_outside_brackets(path.removeprefix("scenario.")))
    r = RANGES.get(key)
    if r is None:
        return None
    lo, hi, lo_open, hi_open = r
    ok = (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if ok:
        return None
    return f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _outside_brackets(path: str) -> list[str]:
    out, depth = [], 0
    for ch in path:
        depth += (ch == "[") - (ch == "]")
        if depth == 0 and ch != "]":
            out.append(ch)
    return out


def _number(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x)


def claim_problems(plan: dict[str, Any], n_states: int, continuous: bool = False) -> list[str]:
    """What is wrong with a plan's claim, as messages (the caller makes them violations).

    * ``infeasible``: no states and no actions, ``cost`` and ``lower_bound`` absent or null
      (no plan, no bound); ``reason``, when present, is ``{code: str, message: str,
      details: object}``.
    * an empty ``budget`` plan: ``cost`` null; ``lower_bound`` null or a number >= 0.
    * ``optimal``: a finite ``lower_bound`` equal to the cost (the certificate of optimality;
      within 1e-9 relative).
    * ``bounded``: ``epsilon`` a number >= 1 (its lower bound need not certify the ratio:
      weighted A* without reopening proves cost <= epsilon C* with a weaker bound)
      (the certified ratio; within 1e-9 relative). Lattice mode only: a continuous
      (OCP) plan's ``optimal`` is its solver's verdict, with no lower bound.
    """
    status = plan.get("status")
    out: list[str] = []
    cost, lb = plan.get("cost"), plan.get("lower_bound")
    if status == "infeasible":
        if n_states or plan.get("actions"):
            out.append("an infeasible claim carries no states or actions")
        for key, raw in (("cost", cost), ("lower_bound", lb)):
            x = _number(raw)
            if raw is not None and not (x is not None and math.isinf(x)):
                out.append(f"plan.{key}: {raw!r} where an infeasible claim has none (null)")
        if "reason" in plan:
            out += _reason_problems(plan["reason"])
        return out
    if "reason" in plan and plan["reason"] is not None:
        out.append(f"plan.reason: only an infeasible plan carries a reason (status {status!r})")
    if n_states == 0:
        if status == "budget":
            if cost is not None:
                out.append(f"plan.cost: {cost!r} where a budget plan without states has none")
            x = _number(lb)
            if lb is not None and not (x is not None and x >= 0 and not math.isnan(x)):
                out.append(f"plan.lower_bound: {lb!r} is not null or a number >= 0")
        return out
    c, b = _number(cost), _number(lb)
    if status in ("optimal", "bounded") and not continuous:
        if b is None or not math.isfinite(b):
            return out + [f"plan.lower_bound: {lb!r}: a {status} claim needs a finite bound"]
        if c is None or not math.isfinite(c):
            return out  # the cost rule reports it
        eps = 1.0
        if status == "bounded":
            e = _number(plan.get("epsilon"))
            if e is None or not e >= 1.0:
                return out + [f"plan.epsilon: {plan.get('epsilon')!r} is not a number >= 1"]
            return out  # cost <= eps C* needs no certificate: weighted A* without reopening
        if c > eps * b + 1e-9 * max(1.0, abs(c)):
            what = "optimal: cost > lower bound" if status == "optimal" else "cost > eps * bound"
            out.append(
                f"the {status} claim is not certified ({what}: cost {c!r} J, lower bound "
                f"{b!r} J, epsilon {eps:g})"
            )
    return out


def _reason_problems(reason: Any) -> list[str]:
    if not isinstance(reason, dict):
        return ["plan.reason: must be an object {code, message, details}"]
    out = []
    for key in ("code", "message"):
        if not isinstance(reason.get(key), str) or not reason.get(key):
            out.append(f"plan.reason.{key}: must be a non-empty string")
    if "details" in reason and not isinstance(reason["details"], dict):
        out.append("plan.reason.details: must be an object")
    return out


def load_json_strict(text: str) -> Any:
    """Parse JSON text as the checker reads its inputs: duplicate keys and numbers of more than
    300 digits are refused (ValueError naming the key or the number), deep nesting raises
    ValueError instead of RecursionError."""

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out = dict(items)
        if len(out) != len(items):
            seen: set[str] = set()
            for k, _ in items:
                if k in seen:
                    raise ValueError(f"{k}: duplicate key")
                seen.add(k)
        return out

    def integer(digits: str) -> int:
        if len(digits.lstrip("-")) > 300:
            raise ValueError(f"an integer of {len(digits)} digits")
        return int(digits)

    try:
        return json.loads(text, object_pairs_hook=pairs, parse_int=integer)
    except RecursionError:
        raise ValueError("nested too deeply") from None

"""Plans: the `sbomp.plan/1` JSON format (see DESIGN.md "Files").

The module is also callable: ``sbomp.plan(scenario, heuristic, **options)`` is
:func:`sbomp.api.plan` (the public API's one-call planner; a function named ``plan`` in the
package would hide this module).
"""

from __future__ import annotations

import math
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sbomp.scenario import ScenarioError, read_json, write_json_atomic

PLAN_SCHEMA = "sbomp.plan/1"
STATUSES = ("optimal", "bounded", "infeasible", "budget")


@dataclass(frozen=True)
class PlanState:
    """t [s], front-bumper station s [m], speed v [m/s], lane, target lane (≠ lane mid-change)."""

    t: float
    s: float
    v: float
    lane: int
    to_lane: int


@dataclass(frozen=True)
class PlanAction:
    """Acceleration a [m/s^2] of one step; lane_change −1/0/+1 when the step starts a change."""

    a: float
    lane_change: int


@dataclass(frozen=True)
class Plan:
    """A planner result. ``cost`` and ``lower_bound`` in J; ``epsilon`` the guaranteed ratio."""

    status: str
    cost: float
    lower_bound: float
    heuristic: str
    epsilon: float
    states: tuple[PlanState, ...] = ()
    actions: tuple[PlanAction, ...] = ()
    stats: dict[str, float] = field(default_factory=dict)
    #: why an ``infeasible`` plan has no states: {code, message, details} (sbomp.diagnosis)
    reason: dict[str, Any] | None = None

    @property
    def suboptimality_bound(self) -> float:
        """Proven ratio cost / C* upper bound (cost / lower_bound)."""
        if not self.states or self.lower_bound <= 0:
            return math.inf if self.cost > 0 else 1.0
        return self.cost / self.lower_bound

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        out: dict[str, Any] = {
            "schema": PLAN_SCHEMA,
            "status": self.status,
            "cost": num(self.cost),
            "lower_bound": num(self.lower_bound),
            "heuristic": self.heuristic,
            "epsilon": self.epsilon,
            "states": [
                {"t": x.t, "s": x.s, "v": x.v, "lane": x.lane, "to_lane": x.to_lane}
                for x in self.states
            ],
            "actions": [{"a": x.a, "lane_change": x.lane_change} for x in self.actions],
            "stats": dict(self.stats),
        }
        if self.reason is not None:
            out["reason"] = self.reason
        return out


def plan_from_dict(obj: Any) -> Plan:
    """Parse a `sbomp.plan/1` object (ScenarioError naming the field on bad input)."""
    if not isinstance(obj, dict):
        raise ScenarioError("plan: must be a JSON object")
    if obj.get("schema") != PLAN_SCHEMA:
        raise ScenarioError(
            f"schema: unknown schema {obj.get('schema')!r} (expected {PLAN_SCHEMA!r})"
        )
    status = obj.get("status")
    if status not in STATUSES:
        raise ScenarioError(f"status: must be one of {', '.join(STATUSES)}, got {status!r}")

    def f(x: Any, name: str) -> float:
        if x is None:
            return math.inf
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ScenarioError(f"{name}: must be a number")
        return float(x)

    try:
        states = tuple(
            PlanState(
                float(s["t"]), float(s["s"]), float(s["v"]), int(s["lane"]), int(s["to_lane"])
            )
            for s in obj.get("states", [])
        )
        actions = tuple(
            PlanAction(float(a["a"]), int(a["lane_change"])) for a in obj.get("actions", [])
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ScenarioError(f"states/actions: malformed entry ({e})") from None
    if states and len(actions) != len(states) - 1:
        raise ScenarioError("actions: must have one entry per step (len(states) - 1)")
    reason = obj.get("reason")
    if reason is not None and not (
        isinstance(reason, dict) and isinstance(reason.get("code"), str)
    ):
        raise ScenarioError("reason: must be an object with a string 'code'")
    return Plan(
        status=status,
        cost=f(obj.get("cost"), "cost"),
        lower_bound=f(obj.get("lower_bound"), "lower_bound"),
        heuristic=str(obj.get("heuristic", "")),
        epsilon=f(obj.get("epsilon", 1.0), "epsilon"),
        states=states,
        actions=actions,
        stats=dict(obj.get("stats", {})),
        reason=reason,
    )


def save_plan(plan: Plan, path: str | Path) -> None:
    """Write a plan atomically."""
    write_json_atomic(path, plan.to_dict())


def load_plan(path: str | Path) -> Plan:
    """Read a plan file."""
    return plan_from_dict(read_json(path))


class _CallablePlanModule(types.ModuleType):
    """This module, callable as :func:`sbomp.api.plan` (``sbomp.plan(scenario, "st")``)."""

    def __call__(self, scenario: Any, heuristic: str = "st", **options: Any) -> Plan:
        from sbomp.api import plan

        return plan(scenario, heuristic, **options)


sys.modules[__name__].__class__ = _CallablePlanModule

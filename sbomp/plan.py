"""Plans: the `sbomp.plan/1` JSON format (see DESIGN.md "Files").

The module is also callable: ``sbomp.plan(scenario, heuristic, **options)`` is
:func:`sbomp.api.plan` (the public API's one-call planner; a function named ``plan`` in the
package would hide this module).
"""

from __future__ import annotations

import math
import sys
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

from sbomp.scenario import ScenarioError, read_json, write_json_atomic

PLAN_SCHEMA = "sbomp.plan/1"
STATUSES = ("optimal", "bounded", "infeasible", "budget")


#: counts among the stats (integers in the JSON)
STATS_COUNTS = (
    "expanded",
    "generated",
    "reopened",
    "nodes",
    "evaluations",
    "certified_start",
    "incumbent",
    "rollout",
    "fallback",
)


class SearchStats(TypedDict):
    """The stats of every plan sbomp makes: the same keys on every path (every heuristic, h_ML's
    exits, infeasible and budget plans); docs/plan-schema.json. Times in s, wall clock.

    The flags and h_ML's own figures are 0 where they do not apply.
    """

    expanded: int  # nodes expanded (a walk: its steps)
    generated: int  # successors generated
    reopened: int  # closed nodes reopened with a better g
    nodes: int  # search nodes stored (the largest search's)
    seconds: float  # the searches' wall time (h_ML: with the model's evaluations in them)
    lattice_seconds: float  # building the instance's lattice
    table_seconds: float  # building the heuristic tables the plan used (charged in full)
    table_estimate_seconds: float  # budget plan: estimated table time over the budget; else 0
    diagnosis_seconds: float  # explaining an infeasible plan (sbomp.diagnosis); else 0
    wall_seconds: float  # the whole plan call, table building excluded
    search_seconds: float  # seconds less inference_seconds
    inference_seconds: float  # h_ML: evaluating the model (field set-up and rollout included)
    evaluations: int  # h_ML: model evaluations
    certified_start: int  # 1: the start certificate gave the plan (CONVENTIONS 19)
    incumbent: int  # 1: the plan ends with an incumbent's walk (CONVENTIONS 20)
    rollout: int  # 1: the plan is the learned rollout's (CONVENTIONS 23)
    rollout_seconds: float  # h_ML: the learned rollout (counted in inference_seconds)
    fallback: int  # 1: outside the model's support, the anchor's A* was run


#: the keys of :class:`SearchStats`, in order
STATS_KEYS = tuple(SearchStats.__annotations__)


def search_stats(values: Mapping[str, float], **defaults: float) -> dict[str, float]:
    """The full :class:`SearchStats` of ``values``: missing keys from ``defaults``, else 0
    (``search_seconds``: ``seconds``; ``wall_seconds``: ``seconds``); counts as int. A
    ValueError names an unknown key (a typo would otherwise pass unseen)."""
    unknown = sorted(set(values).union(defaults) - set(STATS_KEYS))
    if unknown:
        raise ValueError(f"stats: unknown key(s) {', '.join(unknown)} (see SearchStats)")
    merged = {**defaults, **values}
    seconds = float(merged.get("seconds", 0.0))
    merged.setdefault("search_seconds", seconds)
    merged.setdefault("wall_seconds", seconds)
    return {
        k: (int(merged.get(k, 0)) if k in STATS_COUNTS else float(merged.get(k, 0.0)))
        for k in STATS_KEYS
    }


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
    #: :class:`SearchStats` for sbomp's plans (a loaded plan keeps what its file holds)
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

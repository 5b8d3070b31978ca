"""SBOMP: search-based optimal motion planning (see README.md and DESIGN.md).

The public Python API (issue 33)::

    import sbomp
    scenario = sbomp.load_scenario("scenario.json")   # or sbomp.open_scenario("builtin:NAME")
    plan = sbomp.plan(scenario, "st")                 # a Plan: status, cost, states, stats
                                                      # (sbomp.plan is the module sbomp.plan,
                                                      # callable as sbomp.api.plan)
    inst = sbomp.PlanningInstance(scenario)           # one lattice, several heuristics
    plan = inst.plan("weighted", epsilon=1.2, anchor="st")

The names load lazily (module ``__getattr__``): ``import sbomp`` itself imports neither numpy's
kernels nor the planner. Importing the package points numba's on-disk cache at a folder keyed
by a hash of the package's sources (:func:`sbomp.numba_cache.key_numba_cache`), before any
kernel is defined.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from sbomp.numba_cache import key_numba_cache, sources_hash

key_numba_cache()

#: public name -> the module that defines it
_API = {
    "load_scenario": "sbomp.scenario",
    "save_scenario": "sbomp.scenario",
    "Scenario": "sbomp.scenario",
    "ScenarioError": "sbomp.scenario",
    "open_scenario": "sbomp.api",
    "PlanningInstance": "sbomp.planner",
    "SearchOptions": "sbomp.planner",
    "Plan": "sbomp.plan",
    "load_plan": "sbomp.plan",
    "save_plan": "sbomp.plan",
}

__all__ = [
    "Plan",
    "PlanningInstance",
    "Scenario",
    "ScenarioError",
    "SearchOptions",
    "load_plan",
    "load_scenario",
    "open_scenario",
    "plan",
    "save_plan",
    "save_scenario",
    "sources_hash",
]

if TYPE_CHECKING:
    from sbomp import plan
    from sbomp.api import open_scenario
    from sbomp.plan import Plan, load_plan, save_plan
    from sbomp.planner import PlanningInstance, SearchOptions
    from sbomp.scenario import Scenario, ScenarioError, load_scenario, save_scenario


def __getattr__(name: str) -> Any:
    if name == "plan":  # the plan module, callable as sbomp.api.plan (sbomp/plan.py)
        return import_module("sbomp.plan")
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'sbomp' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value  # (looked up once)
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API, "plan"})

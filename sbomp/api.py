"""The public Python API in one call: a scenario (object, file or built-in name) in, a plan out.

>>> import sbomp
>>> plan = sbomp.plan("builtin:free_road", "st")      # A* with h_ST
>>> plan.status, plan.cost                             # ('optimal', cost in J)

:func:`plan` builds a :class:`sbomp.planner.PlanningInstance` and calls its
:meth:`~sbomp.planner.PlanningInstance.plan`; keep an instance yourself to plan one scenario
with several heuristics (its lattice and tables are built once).
"""

from __future__ import annotations

import os
from typing import Any

from sbomp.plan import Plan
from sbomp.scenario import Scenario, ScenarioError, load_scenario


def open_scenario(source: Scenario | str | os.PathLike[str]) -> Scenario:
    """A scenario from a :class:`Scenario` (returned as it is), a ``sbomp.scenario/1`` JSON
    file, a CommonRoad XML file (``*.xml``, with the ``commonroad`` extra) or a built-in name
    ``builtin:NAME``; a ScenarioError naming the problem otherwise."""
    if isinstance(source, Scenario):
        return source
    path = os.fspath(source)
    if path.startswith("builtin:"):
        from sbomp.suite import builtin_scenario

        try:
            return builtin_scenario(path.split(":", 1)[1])
        except KeyError as e:
            raise ScenarioError(str(e.args[0])) from None
    if path.lower().endswith(".xml"):
        from sbomp.commonroad import import_commonroad

        scenario, _report = import_commonroad(path)
        return scenario
    return load_scenario(path)


def plan(
    scenario: Scenario | str | os.PathLike[str], heuristic: str = "st", **options: Any
) -> Plan:
    """Plan a scenario (anything :func:`open_scenario` reads) with ``heuristic`` (default
    ``st``: A* with h_ST, optimal); ``options`` are those of
    :meth:`sbomp.planner.PlanningInstance.plan` (``epsilon``, ``anchor``, ``options`` =
    :class:`sbomp.planner.SearchOptions`, ...). ``ml`` (the learned heuristic) registers
    itself here. The plan's stats (:class:`sbomp.plan.SearchStats`) include the build times
    ``lattice_seconds`` and ``table_seconds``."""
    from sbomp.planner import plan_scenario

    if heuristic == "ml":
        import sbomp.learning  # noqa: F401 - registers the "ml" strategy (sbomp.registry)
    return plan_scenario(open_scenario(scenario), heuristic, **options)

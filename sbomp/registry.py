"""Heuristic strategies that live above the planner, registered by name (issue 33, item 5).

The planner (:mod:`sbomp.planner`) is a lower layer than the learned heuristic
(:mod:`sbomp.learning`): it must not import it. Instead a higher layer registers a *planning
strategy* here, and :meth:`sbomp.planner.PlanningInstance.plan` asks for it by name::

    register_strategy("ml", plan_ml)        # done by ``import sbomp.learning``
    strategy("ml")(inst, epsilon=1.1, ...)  # what the planner does for heuristic "ml"

A strategy is a callable ``fn(inst, *, checkpoint, epsilon, anchor, options, config) ->
Plan`` (``config``: the strategy's own configuration object or a mapping of its fields; None:
its defaults). ``import sbomp.learning`` registers h_ML
(cheaply: the heavy modules load on the first plan); the CLI, the audit and the public API
(``sbomp.plan``) import it for the ``ml`` heuristic.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

#: a planning strategy: ``fn(inst, **options) -> Plan`` (see the module docstring)
Strategy = Callable[..., Any]

_STRATEGIES: dict[str, Strategy] = {}

#: the package that registers each known strategy on import (named in the error message)
PROVIDERS = {"ml": "sbomp.learning"}


def register_strategy(name: str, fn: Strategy) -> None:
    """Register (or replace) the planning strategy of heuristic ``name``."""
    if not name or not callable(fn):
        raise ValueError(f"strategy: a name and a callable are required, got {name!r}, {fn!r}")
    _STRATEGIES[name] = fn


def unregister_strategy(name: str) -> Strategy | None:
    """Remove the strategy of ``name``; returns it (None when none was registered)."""
    return _STRATEGIES.pop(name, None)


def strategy(name: str) -> Strategy:
    """The registered strategy of heuristic ``name``; a ValueError naming what registers it
    when none is registered."""
    fn = _STRATEGIES.get(name)
    if fn is None:
        provider = PROVIDERS.get(name)
        hint = f": import {provider} (it registers {name!r})" if provider else ""
        raise ValueError(f"heuristic: no strategy registered for {name!r}{hint}")
    return fn


def registered() -> tuple[str, ...]:
    """Names of the registered strategies, sorted."""
    return tuple(sorted(_STRATEGIES))

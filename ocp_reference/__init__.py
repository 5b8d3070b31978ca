"""Continuous optimal-control references: how far is a discrete plan from the continuous
optimum of the same problem?

Same model (the single-source energy model, :mod:`sbomp.model`), same ``dt``, same safety
rules, lights, limits and horizon as the planner, but continuous accelerations in
``[a_min, a_max]`` (piecewise constant, optionally ``refine`` intervals per planner step),
solved by CasADi/IPOPT (MUMPS, ``expand=True``) for the lane sequence and the other discrete
choices of a seed plan. Modules, bottom up:

* :mod:`ocp_reference.trajectory` -- piecewise-constant-acceleration trajectories, refinement;
* :mod:`ocp_reference.structure`  -- the discrete choices read off a seed (lanes, orders, light
  windows, ban sides, speed cells, termination) and their enumeration;
* :mod:`ocp_reference.ocp`        -- the OCP (states, controls, constraints, objective) and
  IPOPT's options (:data:`~ocp_reference.ocp.IPOPT_OPTIONS`, in one place);
* :mod:`ocp_reference.reference`  -- :func:`compute_reference`, :func:`refinement_series`, the
  exact evaluation and the reference file;
* :mod:`ocp_reference.cli`        -- ``sbomp reference`` (:func:`run_reference`);
* :mod:`ocp_reference.fixtures`   -- regenerates the committed references of the built-in
  suite: ``python -m ocp_reference.fixtures`` (writes ``tests/fixtures/ocp``).
"""

from ocp_reference.ocp import IPOPT_OPTIONS, LongitudinalOCP, OCPOptions
from ocp_reference.reference import (
    EnumerationBudget,
    Reference,
    WarmStart,
    compute_reference,
    refinement_series,
)

__all__ = [
    "EnumerationBudget",
    "IPOPT_OPTIONS",
    "LongitudinalOCP",
    "OCPOptions",
    "Reference",
    "WarmStart",
    "compute_reference",
    "refinement_series",
]

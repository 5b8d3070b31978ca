"""How the search reads a heuristic table, whatever its type (numba only).

A table is a float64 array indexed ``[i, lane, c, j, k]`` (broadcast views are fine) or
another type that gives its own view by an overload of :func:`lookup` (h_ML's lazy field). The
search reads values through :func:`lookup`'s view, lets a table record the plans it knows from
a state with :func:`probe`, and reads those plans back from a ``plan_memo`` with
:func:`plan_incumbent`.
"""

from __future__ import annotations

import numba
from numba.core import types
from numba.extending import overload

from sbomp.kernels import OVERLOAD_NO_REFCOUNT


def lookup(table):  # type: ignore[no-untyped-def]
    """What the kernel indexes for a heuristic table (numba only): an array itself; another
    table type gives its own view by an overload of this function (h_ML's lazy field: its
    parts, so that reading them in the search loop updates no reference counts)."""
    return table


@overload(lookup, inline="always")
def _lookup_array(table):  # type: ignore[no-untyped-def]
    if isinstance(table, types.Array):
        return lambda table: table
    return None


def probe(table, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """Let a heuristic table record the plans it knows from a state (numba only), without
    reading its value: the focal policy's walk probes (:class:`sbomp.selection.Focal`), after
    which the search reads ``plan_memo`` there. An array records nothing; another table type
    gives its own by an overload of this function (h_ML's lazy field: its anchor walks, no
    model)."""


@overload(probe, jit_options=OVERLOAD_NO_REFCOUNT)
def _probe_array(table, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    if isinstance(table, types.Array):
        return lambda table, i, lane, c, j, k: None
    return None


@numba.njit(cache=True, inline="always")
def plan_incumbent(plan_memo, state, g0, n0, inc_cost, inc_node):  # type: ignore[no-untyped-def]
    """(incumbent cost, node) after node n0 (``state`` = (i, lane, c, j, k); path cost g0)
    offers the plan recorded in ``plan_memo`` there (U + 1; 0: none): g0 + U where it is
    cheaper."""
    i, lane, c, j, k = state
    wm = plan_memo[i, lane, c, j, k]
    if wm != 0.0 and g0 + wm - 1.0 < inc_cost:
        return g0 + wm - 1.0, n0
    return inc_cost, inc_node

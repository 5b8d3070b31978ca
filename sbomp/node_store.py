"""The search's node store and counters: growable numba arrays, one named tuple.

A node is a generated lattice state with its best path so far. :class:`Nodes` holds one row
per node (node 0 is the exact start); :class:`Workspace` bundles the nodes, OPEN
(:class:`sbomp.open_list.OpenList`), the successor buffer
(:class:`sbomp.successors.Successors`) and the search's counters, so that the parts of the
search (:mod:`sbomp.astar`, :mod:`sbomp.selection`) share one argument. The counters are two
small arrays indexed by the slot constants below: the first ``N_COUNTS`` integer slots are the
counts the search returns (:class:`sbomp.search_types.SearchCounts`).

The arrays grow (doubling) between expansions, never inside one: the kernel checks that one
expansion's successors fit first (an array variable that the inner loop may reassign would
cost a reference-count update per pass, docs/numba.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sbomp.open_list import OpenList, grow_array, grown_open_list, new_open_list
from sbomp.successors import Successors, successor_buffer

#: the search's status codes
STATUS_FOUND = 0
STATUS_INFEASIBLE = 1
STATUS_BUDGET = 2

# ---- integer slots: the returned counts first (SearchCounts' order), then the search's own
EXPANDED = 0  # nodes expanded (the start is the first)
GENERATED = 1  # feasible successors generated
REOPENED = 2  # closed nodes reopened
N_NODES = 3  # nodes stored
WALK = 4  # 1: the goal's plan continues with a known walk (the incumbent rule)
N_COUNTS = 5  # the slots above are the returned counts
SIZE = 5  # entries in the f-heap
LB_SIZE = 6  # entries in the LB-heap
INC_NODE = 7  # the incumbent's node (-1: none)
BEST_TERM = 8  # the cheapest terminal node found (-1: none)
POPS = 9  # selections since the first incumbent (the focal policy)
CLEANUPS = 10  # cleanup expansions among them
LB_ONLY = 11  # 1: every selection is a cleanup, the f-heap is no longer filled
STATUS = 12  # the search's status (STATUS_* above)
GOAL = 13  # the node returned (-1: none)
NEXT = 14  # the node to expand next (-1: the search stopped)
N_INT_SLOTS = 15
# ---- float slots
INC_COST = 0  # the incumbent's cost [J] (inf: none)
BEST_TERM_COST = 1  # the cheapest terminal node's g + terminal cost [J]
LB_KEY = 2  # the lower bound the DPS keys were computed with [J]
N_FLOAT_SLOTS = 3


class Nodes(NamedTuple):
    """One row per node: state ``keys`` (-1: the start), path cost ``g`` [J], ``best_g`` (the
    best g seen, also for INCONS), ``hb`` its h_bound [J], ``parent``, the first step's
    ``acc`` [m/s^2], the lane change ``lcs`` its step starts, ``term`` its terminal cost [J]
    (-1: not terminal), ``closed``, ``incons`` (in ARA*'s INCONS), expansion ``order`` (-1:
    never) and ``ho`` the ordering h (NaN: not read yet)."""

    keys: np.ndarray
    g: np.ndarray
    best_g: np.ndarray
    hb: np.ndarray
    parent: np.ndarray
    acc: np.ndarray
    lcs: np.ndarray
    term: np.ndarray
    closed: np.ndarray
    incons: np.ndarray
    order: np.ndarray
    ho: np.ndarray


class Workspace(NamedTuple):
    """The search's arrays: ``nodes``, ``open`` (OPEN), ``succ`` (the successor buffer) and
    the counters ``ints`` / ``floats`` (slots above)."""

    nodes: Nodes
    open: OpenList
    succ: Successors
    ints: np.ndarray
    floats: np.ndarray


@numba.njit(cache=True)
def _new_nodes(cap):  # type: ignore[no-untyped-def]
    return Nodes(
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.float64),
        np.empty(cap, dtype=np.float64),
        np.empty(cap, dtype=np.float64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.float64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.float64),
        np.zeros(cap, dtype=np.bool_),
        np.zeros(cap, dtype=np.bool_),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.float64),
    )


@numba.njit(cache=True)
def new_workspace(L, capacity, with_lb, initial_incumbent):  # type: ignore[no-untyped-def]
    """A workspace holding the start as node 0 (closed, expanded first), room for
    ``capacity`` nodes and heap entries, the LB-heap ``with_lb``, and the first incumbent's
    cost [J] (inf: none; else held by the start node)."""
    N = _new_nodes(capacity)
    N.keys[0] = -1
    N.g[0] = 0.0
    N.best_g[0] = 0.0
    N.hb[0] = 0.0
    N.parent[0] = -1
    N.acc[0] = 0.0
    N.lcs[0] = 0
    N.term[0] = -1.0
    N.closed[0] = True
    N.order[0] = 0
    N.ho[0] = 0.0
    ints = np.zeros(N_INT_SLOTS, dtype=np.int64)
    floats = np.zeros(N_FLOAT_SLOTS, dtype=np.float64)
    ints[EXPANDED] = 1
    ints[N_NODES] = 1
    ints[BEST_TERM] = -1
    ints[GOAL] = -1
    ints[STATUS] = STATUS_INFEASIBLE
    floats[BEST_TERM_COST] = np.inf
    floats[INC_COST] = initial_incumbent
    ints[INC_NODE] = 0 if initial_incumbent < np.inf else -1
    O = new_open_list(capacity, with_lb)
    return Workspace(N, O, successor_buffer(L), ints, floats)


@numba.njit(cache=True)
def _grown_nodes(N):  # type: ignore[no-untyped-def]
    return Nodes(
        grow_array(N.keys),
        grow_array(N.g),
        grow_array(N.best_g),
        grow_array(N.hb),
        grow_array(N.parent),
        grow_array(N.acc),
        grow_array(N.lcs),
        grow_array(N.term),
        grow_array(N.closed),
        grow_array(N.incons),
        grow_array(N.order),
        grow_array(N.ho),
    )


@numba.njit(cache=True, inline="always")
def fits(W, room, with_lb):  # type: ignore[no-untyped-def]
    """True when ``room`` more nodes and heap entries fit in the workspace's arrays."""
    ints = W.ints
    return not (
        ints[N_NODES] + room > W.nodes.keys.shape[0]
        or ints[SIZE] + room > W.open.f.shape[0]
        or (with_lb and ints[LB_SIZE] + room > W.open.lb_f.shape[0])
    )


@numba.njit(cache=True)
def grown_workspace(W, room, with_lb):  # type: ignore[no-untyped-def]
    """``W`` with every array doubled that ``room`` more entries would overflow."""
    N = W.nodes
    if W.ints[N_NODES] + room > N.keys.shape[0]:
        N = _grown_nodes(N)
    O = grown_open_list(W.open, W.ints[SIZE], W.ints[LB_SIZE], room, with_lb)
    return Workspace(N, O, W.succ, W.ints, W.floats)

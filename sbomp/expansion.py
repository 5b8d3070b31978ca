"""Expansion and the termination rule's budgets: the policy-free parts of the search (numba).

:func:`expand` takes a node's feasible steps from the successor iterator
(:func:`sbomp.successors.successors`), stores each new state as a node (the state index,
:mod:`sbomp.state_index`, finds duplicates), improves a known one (reopening a closed node, or
ARA*'s INCONS without reopening) and queues it. :func:`budget_spent` and
:func:`stop_on_budget` are the budgets of the termination rule (expansions, seconds);
:func:`close` closes the node a policy selected.

numba note (docs/numba.md): these helpers are inlined into the policies' search loops
(:mod:`sbomp.selection`), which take the workspace as an argument and call no
``inline="always"`` overload. numba 0.68's dead-code elimination, which runs after an
overload is inlined, drops writes into arrays that a function reaches through a named tuple
it did not receive as an argument (its alias analysis does not follow tuple members).
"""

from __future__ import annotations

import time

import numba
import numpy as np

from sbomp.kernels import decode_key, state_key
from sbomp.node_store import (
    BEST_TERM,
    BEST_TERM_COST,
    EXPANDED,
    GENERATED,
    GOAL,
    INC_COST,
    INC_NODE,
    LB_KEY,
    LB_ONLY,
    LB_SIZE,
    N_NODES,
    REOPENED,
    SIZE,
    STATUS,
    STATUS_BUDGET,
    WALK,
)
from sbomp.open_list import heap_push
from sbomp.state_index import index_get, index_store
from sbomp.successors import successors

INF = np.inf

#: relative tolerance below which a new g does not count as an improvement
G_TOL = 1e-12


@numba.njit(cache=True)
def now() -> float:
    """perf_counter [s], from numba code."""
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


@numba.njit(cache=True, inline="always")
def uses_incumbent(rule, settings):  # type: ignore[no-untyped-def]
    """The incumbent rule is on: an epsilon, reopening, and not the exhaustive search."""
    return rule.epsilon > 0.0 and settings.reopen and not settings.exhaust


@numba.njit(cache=True, inline="always")
def potential_key(bound, g, h):  # type: ignore[no-untyped-def]
    """Dynamic Potential Search's key of a node (a ratio): -(bound - g) / h, the
    least first (the node of largest potential (bound - g) / h); h <= 0: -inf where
    g <= bound, else inf."""
    slack = bound - g
    if h > 0.0:
        return -slack / h
    return -INF if slack >= 0.0 else INF


@numba.njit(cache=True, inline="always")
def open_key(W, rule, g, h, potential):  # type: ignore[no-untyped-def]
    """The f-heap key of an open node of path cost g and ordering value h [J]: g + h
    (best-first), or with ``potential`` the :func:`potential_key` for bound eps LB, LB the
    lower bound as of the heap's last re-keying (``W.floats[LB_KEY]``)."""
    if not potential:
        return g + h
    return potential_key(rule.epsilon * W.floats[LB_KEY], g, h)


@numba.njit(cache=True, inline="always")
def new_node(nodes, nid, key, tc, hbv):  # type: ignore[no-untyped-def]
    nodes.keys[nid] = key
    nodes.closed[nid] = False
    nodes.incons[nid] = False
    nodes.order[nid] = -1
    nodes.term[nid] = tc
    nodes.hb[nid] = hbv


@numba.njit(cache=True, inline="always")
def expand(L, T, W, index, node, spec, weight, potential):  # type: ignore[no-untyped-def]
    """Expand ``node``: store or improve each feasible successor and queue it in the f-heap
    with its :func:`open_key` (h = ``weight`` h_order read at generation; deferred nodes:
    h_bound; ``potential``: the potential key) and, with the
    incumbent rule, in the LB-heap with g + h_bound. The state ``index`` must have room for
    the successors (:func:`sbomp.state_index.index_has_room`)."""
    N, O, S, ints, fl = W.nodes, W.open, W.succ, W.ints, W.floats
    settings = spec.settings
    use_inc = uses_incumbent(spec.rule, settings)
    state = (0, L.lane0, 0, 0, 0) if node == 0 else decode_key(L, N.keys[node])
    i1 = state[0] + 1
    for q in range(successors(L, T.vfree, T.h_bound, node == 0, state, S)):
        nl, nc, j1, k1, sd = S.lane[q], S.code[q], S.j[q], S.k[q], S.starts[q]
        tc, hbv = S.term[q], S.bound[q]
        g1 = N.g[node] + S.cost[q] + (L.lc_cost if sd != 0 else 0.0)
        ints[GENERATED] += 1
        key = state_key(L, i1, nl, nc, j1, k1)
        nid = index_get(index, key)
        # an improvement must beat float noise: equal-cost paths summed in another order
        # differ in the last bits and must not trigger reopenings
        if nid >= 0 and g1 >= N.best_g[nid] - G_TOL * (1.0 + N.best_g[nid]):
            continue
        if nid < 0:
            nid = ints[N_NODES]
            ints[N_NODES] += 1
            new_node(N, nid, key, tc, hbv)
            # the ordering value is read only for feasible new states, and with ``defer``
            # only when the node reaches the top of OPEN
            if tc >= 0.0:
                N.ho[nid] = tc
            elif settings.defer:
                N.ho[nid] = np.nan
            else:
                N.ho[nid] = weight * T.h_order[i1, nl, nc, j1, k1]
            index_store(index, key, nid)
        elif N.closed[nid]:
            if not settings.reopen:
                N.best_g[nid] = g1  # ARA*'s INCONS: the better g for the lower bound only
                N.incons[nid] = True
                continue
            N.closed[nid] = False
            ints[REOPENED] += 1
        N.g[nid] = g1
        N.best_g[nid] = g1
        N.parent[nid] = node
        N.acc[nid] = S.acc[q]
        N.lcs[nid] = sd
        if tc >= 0.0 and g1 + tc < fl[BEST_TERM_COST]:
            fl[BEST_TERM_COST] = g1 + tc
            ints[BEST_TERM] = nid
        if use_inc and tc >= 0.0 and g1 + tc < fl[INC_COST]:
            fl[INC_COST] = g1 + tc
            ints[INC_NODE] = nid
        hval = N.ho[nid] if N.ho[nid] == N.ho[nid] else hbv  # NaN: deferred, h_bound for now
        if ints[LB_ONLY] == 0:
            key1 = open_key(W, spec.rule, g1, hval, potential)
            ints[SIZE] = heap_push(O.f, O.g, O.node, ints[SIZE], key1, g1, nid)
        if use_inc:
            ints[LB_SIZE] = heap_push(O.lb_f, O.lb_g, O.lb_node, ints[LB_SIZE], g1 + hbv, g1, nid)


@numba.njit(cache=True, inline="always")
def budget_spent(W, spec, t_start):  # type: ignore[no-untyped-def]
    """The termination rule's budgets: expansions and seconds (checked every 4096
    expansions)."""
    ints, settings = W.ints, spec.settings
    return ints[EXPANDED] >= settings.max_expansions or (
        (ints[EXPANDED] & 4095) == 0 and now() - t_start > settings.max_seconds
    )


@numba.njit(cache=True, inline="always")
def stop_on_budget(W, node, f0, g0):  # type: ignore[no-untyped-def]
    """Budget spent: the cheapest plan known is returned (a terminal node's, or the
    incumbent's where cheaper); the popped node was not expanded, so it stays in OPEN (and
    in the certified lower bound)."""
    N, O, ints, fl = W.nodes, W.open, W.ints, W.floats
    ints[STATUS] = STATUS_BUDGET
    ints[GOAL] = ints[BEST_TERM]
    if ints[INC_NODE] >= 0 and fl[INC_COST] < fl[BEST_TERM_COST]:
        ints[GOAL] = ints[INC_NODE]
        if N.term[ints[INC_NODE]] < 0.0:
            ints[WALK] = 1
    ints[SIZE] = heap_push(O.f, O.g, O.node, ints[SIZE], f0, g0, node)


@numba.njit(cache=True, inline="always")
def close(W, node):  # type: ignore[no-untyped-def]
    """Close ``node``: it is expanded, with the next expansion rank."""
    W.nodes.closed[node] = True
    W.nodes.order[node] = W.ints[EXPANDED]
    W.ints[EXPANDED] += 1

"""Selection policies of the search: which open node is expanded next (numba).

A policy is a named tuple; its *type* picks the search loop at compile time
(:func:`run_policy`, a numba ``@overload`` on the tuple's class, as
:func:`sbomp.table_access.lookup` does for tables): each policy has its own loop, a few lines
that call the shared parts (:func:`sbomp.expansion.expand`, the budgets, :func:`close`) and its
own selection, so the search loop tests no policy. A policy is added by its class, its
selection, its loop and one line of :func:`run_policy`.

* :class:`BestFirst`: A* (``weight`` 1) and weighted A*: the node of least g + weight h_order
  (:func:`pop_best`), with deferred reads of h_order (a node waits with a lower bound of its
  key until it reaches the top, CONVENTIONS 18), the incumbent rule's proofs (CONVENTIONS 20)
  and the goal test (a terminal node on top).
* :class:`Focal`: optimistic search / EES's cleanup (Thayer & Ruml 2008, 2011): once an
  incumbent is known, a ``cleanup`` share of the selections take the node of least g + h_bound
  (the one holding the lower bound down) instead, every ``probe_every``-th of them probed for
  plans (CONVENTIONS 20, 26); otherwise :func:`pop_best`.
* :class:`DPS`: Dynamic Potential Search (Gilon, Felner & Stern 2016), parameter-free: the
  node of largest potential (eps LB - g) / h_order, LB = min over OPEN of g + h_bound (the f-heap
  re-keyed whenever LB rises); the first terminal it generates below the bound is the
  incumbent, and the search stops once that costs <= eps LB. Needs the incumbent rule.

The bound of each policy is the termination rule's (the incumbent proven within eps LB, or the
first terminal taken from the top of OPEN when the keys lie in the band), not the order's.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from sbomp.expansion import (
    budget_spent,
    close,
    expand,
    potential_key,
    stop_on_budget,
    uses_incumbent,
)
from sbomp.kernels import NO_REFCOUNT, OVERLOAD_NO_REFCOUNT, decode_key
from sbomp.node_store import (
    CLEANUPS,
    EXPANDED,
    GOAL,
    INC_COST,
    INC_NODE,
    LB_KEY,
    LB_ONLY,
    LB_SIZE,
    NEXT,
    POPS,
    SIZE,
    STATUS,
    STATUS_FOUND,
    WALK,
    fits,
)
from sbomp.open_list import drop_stale_top, heap_pop, heap_push, less
from sbomp.state_index import index_has_room
from sbomp.successors import successor_room
from sbomp.table_access import plan_incumbent, probe

INF = np.inf


class BestFirst(NamedTuple):
    """A* (``weight`` 1) or weighted A* (``weight`` > 1 times h_order in the key)."""

    weight: float


class Focal(NamedTuple):
    """Optimistic search's cleanup selections: ``cleanup`` in (0, 1] the share of selections
    after the first incumbent that take the node of least g + h_bound (1: all of them; the
    f-heap is then no longer filled); ``probe_every`` m > 0: every m-th of them first probes
    its node for plans (0: never). Needs the incumbent rule."""

    cleanup: float
    probe_every: int


class DPS(NamedTuple):
    """Dynamic Potential Search: no parameter (its bound is the incumbent rule's epsilon)."""


def _policy_is(policy, cls) -> bool:  # type: ignore[no-untyped-def]
    return (
        isinstance(policy, types.BaseNamedTuple) and getattr(policy, "instance_class", None) is cls
    )


def run_policy(policy, L, T, W, index, spec, t_start):  # type: ignore[no-untyped-def]
    """Run the search loop of ``policy`` (numba only: its type picks the loop) from the node
    in ``W.ints[NEXT]`` until the search stops (NEXT -1; status and goal in the counters) or
    the workspace's arrays or the state index need to grow (NEXT the node still to expand).
    The loops are compiled without reference counts (docs/numba.md): they allocate nothing."""


@overload(run_policy, jit_options=OVERLOAD_NO_REFCOUNT)
def _run_policy_nb(policy, L, T, W, index, spec, t_start):  # type: ignore[no-untyped-def]
    if _policy_is(policy, BestFirst):
        return lambda policy, L, T, W, index, spec, t_start: _run_best_first(
            L, T, W, index, spec, t_start
        )
    if _policy_is(policy, Focal):
        return lambda policy, L, T, W, index, spec, t_start: _run_focal(
            L, T, W, index, spec, t_start
        )
    if _policy_is(policy, DPS):
        return lambda policy, L, T, W, index, spec, t_start: _run_dps(L, T, W, index, spec, t_start)
    return None


@numba.njit(cache=True, inline="always")
def _after_selection(W, spec, node, f0, g0, t_start):  # type: ignore[no-untyped-def]
    """The node to expand next, or -1: the search stopped (the selection stopped it, or a
    budget is spent); closes the node it returns."""
    if node < 0:
        return -1
    if budget_spent(W, spec, t_start):
        stop_on_budget(W, node, f0, g0)
        return -1
    close(W, node)
    return node


@numba.njit(**NO_REFCOUNT)
def _run_best_first(L, T, W, index, spec, t_start):  # type: ignore[no-untyped-def]
    """The search loop of :class:`BestFirst` (see :func:`run_policy`)."""
    room, use_inc = successor_room(L), uses_incumbent(spec.rule, spec.settings)
    weight = spec.policy.weight
    node = W.ints[NEXT]
    while node >= 0 and fits(W, room, use_inc) and index_has_room(index, room):
        expand(L, T, W, index, node, spec, weight, False)
        node, f0, g0 = pop_best(L, T, W, spec.rule, spec.settings)
        node = _after_selection(W, spec, node, f0, g0, t_start)
    W.ints[NEXT] = node


@numba.njit(**NO_REFCOUNT)
def _run_focal(L, T, W, index, spec, t_start):  # type: ignore[no-untyped-def]
    """The search loop of :class:`Focal` (see :func:`run_policy`)."""
    room, use_inc = successor_room(L), uses_incumbent(spec.rule, spec.settings)
    node = W.ints[NEXT]
    while node >= 0 and fits(W, room, use_inc) and index_has_room(index, room):
        expand(L, T, W, index, node, spec, 1.0, False)
        node, f0, g0 = _focal_select(spec.policy, L, T, W, spec.rule, spec.settings)
        node = _after_selection(W, spec, node, f0, g0, t_start)
    W.ints[NEXT] = node


@numba.njit(cache=True, inline="always")
def stop_found(W, goal):  # type: ignore[no-untyped-def]
    """The search ends with ``goal``'s plan (its walk continues it where it is not terminal)."""
    W.ints[GOAL] = goal
    W.ints[STATUS] = STATUS_FOUND
    if W.nodes.term[goal] < 0.0:
        W.ints[WALK] = 1


@numba.njit(cache=True, inline="always")
def _proven(W, rule, f0):  # type: ignore[no-untyped-def]
    """The incumbent is proven within the bound: it costs no more than the key ``f0`` at the
    top of OPEN, or than eps times LB, the top of the LB-heap (stale entries dropped)."""
    inc = W.floats[INC_COST]
    if inc <= f0:
        return True
    if not inc < INF:
        return False
    O, ints = W.open, W.ints
    ints[LB_SIZE] = drop_stale_top(
        O.lb_f, O.lb_g, O.lb_node, ints[LB_SIZE], W.nodes.closed, W.nodes.g
    )
    return ints[LB_SIZE] > 0 and inc <= rule.epsilon * O.lb_f[0]


@numba.njit(cache=True, inline="always")
def _read_deferred(L, T, W, rule, n0, g0, use_inc):  # type: ignore[no-untyped-def]
    """Read a deferred node's h_order (and, with the incumbent rule, the plan it records)."""
    N, ints, fl = W.nodes, W.ints, W.floats
    st = decode_key(L, N.keys[n0])
    N.ho[n0] = T.h_order[st]
    if use_inc:
        fl[INC_COST], ints[INC_NODE] = plan_incumbent(
            rule.plan_memo, st, g0, n0, fl[INC_COST], ints[INC_NODE]
        )


@numba.njit(cache=True, inline="always")
def pop_best(L, T, W, rule, settings):  # type: ignore[no-untyped-def]
    """The selection of best-first search: pop the top of the f-heap (stale entries
    dropped; a deferred node read and queued again when its key grew past the next entry),
    stop where the incumbent is proven or a terminal node is on top (the exhaustive search
    closes it and goes on), else return the node."""
    N, O, ints = W.nodes, W.open, W.ints
    use_inc = uses_incumbent(rule, settings)
    while ints[SIZE] > 0:
        f0, g0, n0, size = heap_pop(O.f, O.g, O.node, ints[SIZE])
        ints[SIZE] = size
        if N.closed[n0] or g0 != N.g[n0]:
            continue  # stale entry
        if N.ho[n0] != N.ho[n0]:  # deferred: read the ordering value now
            _read_deferred(L, T, W, rule, n0, g0, use_inc)
            if g0 + N.ho[n0] > f0:
                f_new = g0 + N.ho[n0]
                if size > 0 and not less(f_new, g0, O.f[0], O.g[0]):
                    ints[SIZE] = heap_push(O.f, O.g, O.node, size, f_new, g0, n0)
                    continue
                f0 = f_new  # it would be the top again: the pop that pushing it leads to
        if use_inc and _proven(W, rule, f0):
            # the incumbent is proven within the bound: stop (n0 stays in OPEN)
            stop_found(W, ints[INC_NODE])
            ints[SIZE] = heap_push(O.f, O.g, O.node, ints[SIZE], f0, g0, n0)
            return -1, f0, g0
        if N.term[n0] >= 0.0:
            if settings.exhaust:
                N.closed[n0] = True
                N.order[n0] = ints[EXPANDED]
                ints[EXPANDED] += 1
                continue
            stop_found(W, n0)  # kept in OPEN for the bound
            ints[SIZE] = heap_push(O.f, O.g, O.node, ints[SIZE], f0, g0, n0)
            return -1, f0, g0
        return n0, f0, g0
    return -1, 0.0, 0.0


@numba.njit(cache=True, inline="always")
def _focal_select(policy, L, T, W, rule, settings):  # type: ignore[no-untyped-def]
    """The selection of :class:`Focal`: a cleanup selection (the top of the LB-heap,
    expanded without reading its h_order) when its share is due and the incumbent is not yet
    proven by it, else :func:`pop_best`."""
    N, O, ints, fl = W.nodes, W.open, W.ints, W.floats
    if uses_incumbent(rule, settings) and fl[INC_COST] < INF:
        ints[POPS] += 1
        lb_only = policy.cleanup >= 1.0
        ints[LB_ONLY] = lb_only
        if ints[CLEANUPS] + 1 <= policy.cleanup * ints[POPS]:
            ints[CLEANUPS] += 1
            lsize = drop_stale_top(O.lb_f, O.lb_g, O.lb_node, ints[LB_SIZE], N.closed, N.g)
            ints[LB_SIZE] = lsize
            inc = fl[INC_COST]
            if lb_only and (lsize == 0 or inc <= rule.epsilon * O.lb_f[0]):
                # proven by LB (an empty OPEN: no cheaper plan remains)
                stop_found(W, ints[INC_NODE])
                return -1, 0.0, 0.0
            if lsize > 0 and inc > rule.epsilon * O.lb_f[0] and N.term[O.lb_node[0]] < 0.0:
                node = O.lb_node[0]
                if policy.probe_every > 0 and ints[CLEANUPS] % policy.probe_every == 0:
                    # a walk probe (the incumbent is checked at the next selection)
                    st = decode_key(L, N.keys[node])
                    pi, pl, pc, pj, pk = st
                    probe(T.h_order, pi, pl, pc, pj, pk)
                    fl[INC_COST], ints[INC_NODE] = plan_incumbent(
                        rule.plan_memo, st, N.g[node], node, fl[INC_COST], ints[INC_NODE]
                    )
                return node, O.lb_f[0], N.g[node]
    return pop_best(L, T, W, rule, settings)


@numba.njit(**NO_REFCOUNT)
def _run_dps(L, T, W, index, spec, t_start):  # type: ignore[no-untyped-def]
    """The search loop of :class:`DPS` (see :func:`run_policy`)."""
    room = successor_room(L)
    node = W.ints[NEXT] if uses_incumbent(spec.rule, spec.settings) else -1
    while node >= 0 and fits(W, room, True) and index_has_room(index, room):
        expand(L, T, W, index, node, spec, 1.0, True)
        node, f0, g0 = _dps_select(W, spec.rule)
        node = _after_selection(W, spec, node, f0, g0, t_start)
    W.ints[NEXT] = node


@numba.njit(cache=True, inline="always")
def _rekey(W, rule, lb):  # type: ignore[no-untyped-def]
    """Rebuild the f-heap with the potential keys of bound eps ``lb`` (stale entries
    dropped): Dynamic Potential Search's reordering of OPEN when LB rises."""
    N, O, ints = W.nodes, W.open, W.ints
    W.floats[LB_KEY] = lb
    bound = rule.epsilon * lb
    n_old, size = ints[SIZE], 0
    for q in range(n_old):  # pushing entry q writes only positions <= q: read it first
        n0, g0 = O.node[q], O.g[q]
        if N.closed[n0] or g0 != N.g[n0]:
            continue
        size = heap_push(O.f, O.g, O.node, size, potential_key(bound, g0, N.ho[n0]), g0, n0)
    ints[SIZE] = size


@numba.njit(cache=True, inline="always")
def _dps_select(W, rule):  # type: ignore[no-untyped-def]
    """The selection of :class:`DPS`: stop when the incumbent costs <= eps LB (or OPEN is
    empty: nothing cheaper remains); else re-key OPEN if LB rose and take the node of
    largest potential (terminal nodes, incumbents already, are closed on the way)."""
    N, O, ints, fl = W.nodes, W.open, W.ints, W.floats
    while True:
        lsize = drop_stale_top(O.lb_f, O.lb_g, O.lb_node, ints[LB_SIZE], N.closed, N.g)
        ints[LB_SIZE] = lsize
        inc = fl[INC_COST]
        if lsize == 0 or inc <= rule.epsilon * O.lb_f[0]:
            if inc < INF:
                stop_found(W, ints[INC_NODE])
            return -1, 0.0, 0.0
        if O.lb_f[0] > fl[LB_KEY]:
            _rekey(W, rule, O.lb_f[0])
        if ints[SIZE] == 0:
            return -1, 0.0, 0.0
        f0, g0, n0, size = heap_pop(O.f, O.g, O.node, ints[SIZE])
        ints[SIZE] = size
        if N.closed[n0] or g0 != N.g[n0]:
            continue  # stale entry
        if N.term[n0] >= 0.0:
            N.closed[n0] = True  # a terminal: its plan is an incumbent since its generation
            continue
        return n0, f0, g0

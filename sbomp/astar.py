"""A* over the exact integer lattice, in numba: array binary heap, dense state index.

The kernel :func:`astar` is heuristic-agnostic: it reads a table ``h_order`` (the heuristic
that orders OPEN, multiplied by ``weight``) and a table ``h_bound`` (an admissible heuristic:
it prunes dead ends, where it is inf, and yields the certified lower bound). Both are indexed
``[i, lane, c, j, k]`` (NumPy broadcasting views are fine for tables that ignore some axes).
"""

from __future__ import annotations

import time

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from sbomp.kernels import (
    action_step,
    decode_key,
    lane_transitions,
    node_motion,
    start_safe,
    state_key,
    step_feasible,
    terminal_cost,
)
from sbomp.open_list import drop_stale_top, grow_array, heap_pop, heap_push, less
from sbomp.state_index import index_get, index_put

INF = np.inf

#: relative tolerance below which a new g does not count as an improvement
G_TOL = 1e-12

STATUS_FOUND = 0
STATUS_INFEASIBLE = 1
STATUS_BUDGET = 2


@numba.njit(cache=True)
def _now() -> float:
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


def state_index_size(L) -> int:  # type: ignore[no-untyped-def]
    """Number of cells of the dense state index (every lattice state, terminal layer included)."""
    return int((L.i_horizon + 1) * L.n_lanes * L.n_lc * L.n_j * L.n_k)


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
    reading its value: the kernel's walk probes (``probe_every`` of :func:`astar`), after
    which it reads ``plan_memo`` there. An array records nothing; another table type gives
    its own by an overload of this function (h_ML's lazy field: its anchor walks, no model)."""


@overload(probe, inline="always")
def _probe_array(table, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    if isinstance(table, types.Array):
        return lambda table, i, lane, c, j, k: None
    return None


@numba.njit(cache=True, inline="always")
def _plan_incumbent(plan_memo, i, lane, c, j, k, g0, n0, inc_cost, inc_node):  # type: ignore[no-untyped-def]
    """(incumbent cost, node) after node n0 (state i, lane, c, j, k; path cost g0) offers the
    plan recorded in ``plan_memo`` there (U + 1; 0: none): g0 + U where it is cheaper."""
    wm = plan_memo[i, lane, c, j, k]
    if wm != 0.0 and g0 + wm - 1.0 < inc_cost:
        return g0 + wm - 1.0, n0
    return inc_cost, inc_node


@numba.njit(cache=True)
def astar(  # type: ignore[no-untyped-def]
    L,
    vfree,
    h_order,
    h_bound,
    weight,
    reopen,
    max_expansions,
    max_seconds,
    exhaust,
    index,
    defer,
    plan_memo,
    incumbent,
    cleanup,
    inherit,
    inc_init,
    stall_after,
    stall_ratio,
    probe_every,
):
    """Search the lattice from the exact start state.

    Returns ``(status, goal, keys, g, parent, acc, lcs, term, order, stats, lower_bound)``:
    ``goal`` the terminal node returned (-1 if none), per-node ``keys`` (-1 for the start),
    path cost ``g`` [J], ``parent``, first-step-exact acceleration ``acc`` [m/s^2], ``lcs``
    the lane change a step starts, ``term`` the terminal cost (-1: not terminal), ``order``
    the expansion rank of every node (-1: never expanded) and ``stats`` = [expanded,
    generated, reopened, nodes, incumbent's walk (below), stalled (below)]. With ``exhaust``
    the search runs until OPEN is empty (the paper's dataset Algorithm 1); ``goal`` is then
    the cheapest terminal found.

    ``index`` is a zeroed int32 array with one cell per lattice state (node id + 1, 0 = not
    generated): see :func:`state_index_size`. It is passed in so that NumPy's lazily zeroed
    (calloc) pages are only touched where the search goes.

    ``defer`` (deferred heuristic evaluation, for expensive ordering heuristics such as
    h_ML): a new node is queued with f = g + h_bound (h_order >= h_bound must hold, as it
    does for every table clamped to the band) and ``h_order`` is read only when the node
    reaches the top of OPEN; if it is larger, the node is queued again with its true f
    (unless that still beats the next entry: it is then expanded at once, as the pop after
    queueing it would). A node is thus expanded exactly when its true f is the smallest in
    OPEN (the entries of the others are lower bounds of theirs): the same search as reading
    ``h_order`` at generation, with the heuristic evaluated on the popped nodes only.
    ``weight`` must be 1.

    ``inherit`` = beta in [0, 1] (with the incumbent rule): a deferred node is queued with
    g + rho h_bound instead, rho = 1 + beta (r - 1), where r is its parent's h_order /
    h_bound (clamped to [1, eps]) when the parent's value was read, else the parent's own
    rho. The entries are then estimates of the true f rather than lower bounds: a node
    queued too high waits, one queued too low is evaluated and queued again, so the order is
    no longer exactly A*'s with ``h_order``; and a node that a cleanup expansion takes before
    it reaches the top of OPEN is never evaluated. Every entry stays <= g + eps h_bound, so
    the bound below holds (beta = 0: lower bounds, the exact order).

    ``incumbent`` = eps > 0 (with ``reopen`` and ``defer``; h_ML, CONVENTIONS 20):
    ``plan_memo[i, lane, c, j, k]`` holds U + 1 for states from which a feasible plan to the
    horizon of cost U is known (0: none), written by ``h_order`` as it evaluates (h_ML's
    walks; read right after the deferred read of ``h_order``). The cheapest
    g + U (or g + terminal cost) seen so far is the incumbent; the search stops as soon as
    the incumbent costs no more than eps * LB, LB = min over OPEN of g + h_bound (kept in a
    second heap), or no more than the f at the top of OPEN. With reopening and an
    admissible h_bound, LB <= C* (OPEN holds a node of an optimal path with its optimal g),
    and the top's f <= eps * C* when ``weight * h_order <= eps * h_bound`` (the band; a
    deferred entry is <= g + eps * h_bound too): the incumbent costs <= eps * C*. ``goal`` is
    then the incumbent's node and, when it is not terminal, ``stats[4]`` = 1: the plan
    continues with the walk from the goal's state (the caller rebuilds it). With
    ``incumbent`` = 0, plan_memo is not read (a 1x1x1x1x1 array will do).

    ``cleanup`` = a share in [0, 1] (with the incumbent rule): once an incumbent is known,
    that share of the expansions are *cleanup* expansions (as in optimistic search, Thayer &
    Ruml 2008; 0.5: every second, 0.75: three of four): the node of least g + h_bound, the
    one that holds LB down, is expanded instead of the top of OPEN, without reading its
    ``h_order``. The other expansions follow ``h_order`` and may find a cheaper incumbent; the
    cleanup ones raise LB towards incumbent / eps. The proof above holds for any expansion
    order, so the bound is the same; 0 = never. With a share of 1 every expansion after the
    first incumbent is a cleanup: the first heap is then no longer filled, and the search
    stops when incumbent <= eps * LB or OPEN is empty (then nothing cheaper remains). A search
    stopped by its budget returns the cheapest plan known: the incumbent's where it is cheaper
    than every terminal node found (``stats[4]`` as above).

    ``inc_init`` (with the incumbent rule): the cost [J] of a feasible plan from the start
    known before the search (h_ML's learned rollout; inf: none). It is the first incumbent,
    held by the start node: when it is the one returned, ``goal`` is 0 with ``stats[4]`` = 1
    and the caller continues the plan with that plan's steps.

    ``stall_after`` > 0 (with the incumbent rule): the search also counts its budget as spent
    (status budget, ``stats[5]`` = 1) as soon as it has expanded at least ``stall_after``
    nodes while its incumbent costs more than ``stall_ratio`` * eps * LB: h_ML's prelude hands
    over to the learned search when its own progress shows it will not prove its incumbent
    soon (CONVENTIONS 24). 0 = never.

    ``probe_every`` = m > 0 (with the incumbent rule and ``cleanup``): every m-th cleanup
    expansion first probes its node, :func:`probe` on ``h_order`` (h_ML: the anchor walks,
    recorded in ``plan_memo``), and takes g + U as the incumbent where it is cheaper. A
    cleanup expansion reads no ``h_order`` value, so where every expansion is one (share 1)
    the search would otherwise find plans only at terminal nodes; the probes find them on
    the way, and a plan close to C* ends the search once LB reaches it / eps (CONVENTIONS
    26). Any expansion may be probed without changing the bound. 0 = never.
    """
    t_start = _now()
    cap = 1 << 10
    keys = np.empty(cap, dtype=np.int64)
    g = np.empty(cap, dtype=np.float64)
    best_g = np.empty(cap, dtype=np.float64)
    hb = np.empty(cap, dtype=np.float64)
    parent = np.empty(cap, dtype=np.int64)
    acc = np.empty(cap, dtype=np.float64)
    lcs = np.empty(cap, dtype=np.int64)
    term = np.empty(cap, dtype=np.float64)
    closed = np.zeros(cap, dtype=np.bool_)
    incons = np.zeros(cap, dtype=np.bool_)
    order = np.empty(cap, dtype=np.int64)
    ho = np.empty(cap, dtype=np.float64)  # the ordering h of a node (NaN: not read yet)
    rho = np.ones(cap, dtype=np.float64)  # a deferred node's key ratio, h_key / h_bound
    hcap = 1 << 10
    hf = np.empty(hcap, dtype=np.float64)
    hg = np.empty(hcap, dtype=np.float64)
    hn = np.empty(hcap, dtype=np.int64)
    size = 0
    n_nodes = 1
    keys[0] = -1
    g[0] = 0.0
    best_g[0] = 0.0
    hb[0] = 0.0
    parent[0] = -1
    acc[0] = 0.0
    lcs[0] = 0
    term[0] = -1.0
    closed[0] = True
    order[0] = 0
    ho[0] = 0.0
    stats = np.zeros(6, dtype=np.int64)
    h_look = lookup(h_order)
    use_inc = incumbent > 0.0 and reopen and defer and not exhaust
    # the second heap: OPEN by g + h_bound, for the lower bound of the incumbent rule
    lf = np.empty(hcap if use_inc else 1, dtype=np.float64)
    lg = np.empty(hcap if use_inc else 1, dtype=np.float64)
    ln = np.empty(hcap if use_inc else 1, dtype=np.int64)
    lsize = 0
    # the incumbent: the cheapest known plan (path to inc_node, then its walk)
    inc_cost = inc_init if use_inc and inc_init < INF else INF
    inc_node = 0 if inc_cost < INF else -1
    pops = 0  # pops since the first incumbent, and the cleanup expansions among them
    n_cleanup = 0
    # cleanup share 1 with an incumbent: every expansion is a cleanup, so OPEN's first heap is
    # no longer read (nor filled) and the second heap alone decides and proves
    lb_only = False
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    n_m = L.m_hi - L.m_lo + 1
    best_term = -1
    best_term_cost = INF
    goal = -1
    status = STATUS_INFEASIBLE
    if not start_safe(L):
        stats[3] = n_nodes
        return (
            status,
            goal,
            keys[:1],
            g[:1],
            parent[:1],
            acc[:1],
            lcs[:1],
            term[:1],
            order[:1],
            stats,
            INF,
        )

    expanded = 1
    node = 0
    i = 0
    lane = L.lane0
    c = 0
    j = 0
    k = 0
    # The arrays grow outside the search loop (the inner one): an array variable that the loop
    # may reassign becomes a phi node, and numba updates its reference count on every pass.
    room = 3 * max(n_m, L.first_k.shape[0])
    grow = False
    while True:
        if grow:
            grow = False
            if n_nodes + room > keys.shape[0]:
                keys = grow_array(keys)
                g = grow_array(g)
                best_g = grow_array(best_g)
                hb = grow_array(hb)
                parent = grow_array(parent)
                acc = grow_array(acc)
                lcs = grow_array(lcs)
                term = grow_array(term)
                closed = grow_array(closed)
                incons = grow_array(incons)
                order = grow_array(order)
                ho = grow_array(ho)
                rho = grow_array(rho)
            if size + room > hf.shape[0]:
                hf = grow_array(hf)
                hg = grow_array(hg)
                hn = grow_array(hn)
            if use_inc and lsize + room > lf.shape[0]:
                lf = grow_array(lf)
                lg = grow_array(lg)
                ln = grow_array(ln)
        while True:
            # room for this expansion's successors (each adds at most one node and one entry
            # to each heap; the pops after it push back no more than they pop), else grow
            if (
                n_nodes + room > keys.shape[0]
                or size + room > hf.shape[0]
                or (use_inc and lsize + room > lf.shape[0])
            ):
                grow = True
                break
            # ---- expand `node` (state i, lane, c, j, k; the start when node == 0)
            s, v, n_act = node_motion(L, node == 0, j, k)
            n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
            # the key ratio the deferred children inherit: the node's own h_order / h_bound
            # when it was read, else the ratio it inherited (kept in [1, eps]: keys stay in
            # the band)
            rho_parent = 1.0
            if use_inc and inherit > 0.0:
                if ho[node] == ho[node] and hb[node] > 0.0:
                    r = min(max(ho[node] / hb[node], 1.0), incumbent)
                    rho_parent = 1.0 + inherit * (r - 1.0)
                else:
                    rho_parent = rho[node]
            for col in range(n_act):
                j1, k1, a, step_cost, ok = action_step(L, node == 0, j, k, col)
                if not ok:
                    continue
                s1 = L.s_base + j1 * L.ds
                i1 = i + 1
                tc = terminal_cost(L, i1, j1, k1, vfree)
                if tc == INF:
                    continue  # a time-horizon state from which the goal is unreachable: a dead end
                for q in range(n_tr):
                    nl, nc, sd = out_lane[q], out_c[q], out_start[q]
                    g1 = g[node] + step_cost + (L.lc_cost if sd != 0 else 0.0)
                    if tc >= 0.0:
                        hbv = tc
                    else:
                        hbv = h_bound[i1, nl, nc, j1, k1]
                        if hbv == INF:
                            continue
                    if not step_feasible(L, i, lane, c, s, v, a, s1, nl, nc, sd, j1, k1):
                        continue
                    stats[1] += 1
                    key = state_key(L, i1, nl, nc, j1, k1)
                    nid = index_get(index, key)
                    # an improvement must beat float noise: equal-cost paths summed in another
                    # order differ in the last bits and must not trigger reopenings
                    if nid >= 0 and g1 >= best_g[nid] - G_TOL * (1.0 + best_g[nid]):
                        continue
                    if nid < 0:
                        nid = n_nodes
                        n_nodes += 1
                        keys[nid] = key
                        closed[nid] = False
                        incons[nid] = False
                        order[nid] = -1
                        term[nid] = tc
                        hb[nid] = hbv
                        # the ordering value is read only for feasible new states (a lazily
                        # evaluated field, h_ML, computes nothing for rejected steps), and with
                        # ``defer`` only when the node reaches the top of OPEN
                        if tc >= 0.0:
                            ho[nid] = tc
                        elif defer:
                            ho[nid] = np.nan
                        else:
                            ho[nid] = weight * h_look[i1, nl, nc, j1, k1]
                        index = index_put(index, key, nid)
                    elif closed[nid]:
                        if not reopen:
                            # ARA*'s INCONS: keep the better g for the lower bound only
                            best_g[nid] = g1
                            incons[nid] = True
                            continue
                        closed[nid] = False
                        stats[2] += 1
                    g[nid] = g1
                    best_g[nid] = g1
                    parent[nid] = node
                    acc[nid] = a
                    lcs[nid] = sd
                    if tc >= 0.0 and g1 + tc < best_term_cost:
                        best_term_cost = g1 + tc
                        best_term = nid
                    if use_inc and tc >= 0.0 and g1 + tc < inc_cost:
                        inc_cost = g1 + tc
                        inc_node = nid
                    if ho[nid] == ho[nid]:
                        hval = ho[nid]
                    else:  # NaN: deferred, h_bound times the inherited ratio for now
                        rho[nid] = rho_parent
                        hval = hbv * rho_parent
                    if not lb_only:
                        size = heap_push(hf, hg, hn, size, g1 + hval, g1, nid)
                    if use_inc:
                        lsize = heap_push(lf, lg, ln, lsize, g1 + hbv, g1, nid)
            # ---- pop the next node
            found = False
            if use_inc and cleanup > 0.0 and inc_cost < INF:
                pops += 1
                lb_only = cleanup >= 1.0
                if n_cleanup + 1 <= cleanup * pops:
                    n_cleanup += 1
                    # a cleanup expansion: the node of least g + h_bound, which holds LB down
                    # (expanded without reading h_order: it may still be deferred)
                    lsize = drop_stale_top(lf, lg, ln, lsize, closed, g)
                    if lb_only and (lsize == 0 or inc_cost <= incumbent * lf[0]):
                        # proven by LB (an empty OPEN: no cheaper plan remains; a terminal
                        # node on top holds LB = its cost >= the incumbent's)
                        goal = inc_node
                        status = STATUS_FOUND
                        if term[inc_node] < 0.0:
                            stats[4] = 1
                        break
                    if lsize > 0 and inc_cost > incumbent * lf[0] and term[ln[0]] < 0.0:
                        node = ln[0]
                        g0 = g[node]
                        f0 = lf[0]
                        found = True
                        if probe_every > 0 and n_cleanup % probe_every == 0:
                            # a walk probe (the incumbent is checked at the next pop)
                            pi, pl, pc, pj, pk = decode_key(L, keys[node])
                            probe(h_look, pi, pl, pc, pj, pk)
                            inc_cost, inc_node = _plan_incumbent(
                                plan_memo, pi, pl, pc, pj, pk, g0, node, inc_cost, inc_node
                            )
            while size > 0 and not found:
                f0, g0, n0, size = heap_pop(hf, hg, hn, size)
                if closed[n0] or g0 != g[n0]:
                    continue  # stale entry
                if ho[n0] != ho[n0]:  # deferred: read the ordering value now
                    di, dl, dc, dj, dk = decode_key(L, keys[n0])
                    ho[n0] = h_look[di, dl, dc, dj, dk]
                    if use_inc:
                        inc_cost, inc_node = _plan_incumbent(
                            plan_memo, di, dl, dc, dj, dk, g0, n0, inc_cost, inc_node
                        )
                    if g0 + ho[n0] > f0:
                        f_new = g0 + ho[n0]
                        if size > 0 and not less(f_new, g0, hf[0], hg[0]):
                            size = heap_push(hf, hg, hn, size, f_new, g0, n0)
                            continue
                        # it would be the top again: the pop that pushing it back leads to
                        f0 = f_new
                proven = use_inc and inc_cost <= f0
                if use_inc and not proven and inc_cost < INF:
                    # the lower bound: the top of the second heap, stale entries dropped
                    lsize = drop_stale_top(lf, lg, ln, lsize, closed, g)
                    proven = lsize > 0 and inc_cost <= incumbent * lf[0]
                if proven:
                    # the incumbent is proven within the bound: stop (n0 stays in OPEN)
                    goal = inc_node
                    status = STATUS_FOUND
                    if term[inc_node] < 0.0:
                        stats[4] = 1
                    size = heap_push(hf, hg, hn, size, f0, g0, n0)
                    break
                if term[n0] >= 0.0:
                    if exhaust:
                        closed[n0] = True
                        order[n0] = expanded
                        expanded += 1
                        continue
                    goal = n0
                    status = STATUS_FOUND
                    heap_back = heap_push(
                        hf, hg, hn, size, f0, g0, n0
                    )  # keep it in OPEN for the bound
                    size = heap_back
                    break
                found = True
                node = n0
                break
            if status == STATUS_FOUND:
                break
            if not found:
                if best_term >= 0:
                    goal = best_term
                    status = STATUS_FOUND
                break
            stalled = (
                use_inc
                and 0 < stall_after <= expanded
                and inc_cost < INF
                and lsize > 0
                and inc_cost > stall_ratio * incumbent * lf[0]
            )
            if stalled:
                stats[5] = 1
            if (
                stalled
                or expanded >= max_expansions
                or ((expanded & 4095) == 0 and _now() - t_start > max_seconds)
            ):
                # budget spent: the popped node was not expanded, so it stays in OPEN (and in the
                # certified lower bound)
                status = STATUS_BUDGET
                goal = best_term
                if inc_node >= 0 and inc_cost < best_term_cost:
                    # the cheapest plan known is the incumbent's (a path and its walk, or the
                    # plan given at the start)
                    goal = inc_node
                    if term[inc_node] < 0.0:
                        stats[4] = 1
                size = heap_push(hf, hg, hn, size, f0, g0, node)
                break
            closed[node] = True
            order[node] = expanded
            expanded += 1
            i, lane, c, j, k = decode_key(L, keys[node])
        if not grow:
            break
    # ---- certified lower bound: min over OPEN and INCONS of g + h_bound (+ the solution)
    lb = INF
    if status == STATUS_FOUND and not exhaust:
        lb = g[goal] + term[goal] if stats[4] == 0 else inc_cost
    if not exhaust:
        # OPEN: with the incumbent rule its second heap holds every open node (the first may
        # have stopped being filled: lb_only)
        n_open = lsize if use_inc else size
        for q in range(n_open):
            n0 = ln[q] if use_inc else hn[q]
            if not closed[n0] and (lg[q] if use_inc else hg[q]) == g[n0]:
                val = g[n0] + (term[n0] if term[n0] >= 0.0 else hb[n0])
                if val < lb:
                    lb = val
        for n0 in range(n_nodes):
            if incons[n0]:
                val = best_g[n0] + (term[n0] if term[n0] >= 0.0 else hb[n0])
                if val < lb:
                    lb = val
    else:
        lb = best_term_cost
    stats[0] = expanded
    stats[3] = n_nodes
    return (
        status,
        goal,
        keys[:n_nodes],
        g[:n_nodes],
        parent[:n_nodes],
        acc[:n_nodes],
        lcs[:n_nodes],
        term[:n_nodes],
        order[:n_nodes],
        stats,
        lb,
    )

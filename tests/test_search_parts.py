"""The parts of the search (issue 33): the successor iterator against the step rules it
composes, the policies' mapping from a search's options, and the growth of the state index
between expansions."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sbomp.astar import search_spec
from sbomp.kernels import (
    LaneMove,
    Motion,
    Origin,
    action_step,
    decode_key,
    lane_transitions,
    node_motion,
    state_key,
    step_feasible,
    terminal_cost,
)
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.search_types import IncumbentRule
from sbomp.selection import BestFirst, Focal
from sbomp.successors import successor_buffer, successors
from verification.strategies import scenarios

INF = np.inf


def _reference_steps(L, vfree, h_bound, at_start, state):  # type: ignore[no-untyped-def]
    """Every feasible step of ``state``, enumerated in Python from the kernels' step rules."""
    i, lane, c, j, k = state
    s, v, n_act = node_motion(L, at_start, j, k)
    tr_lane, tr_c, tr_start = (np.zeros(3, dtype=np.int64) for _ in range(3))
    n_tr = lane_transitions(L, lane, c, tr_lane, tr_c, tr_start)
    out = []
    for col in range(n_act):
        j1, k1, a, cost, ok = action_step(L, at_start, j, k, col)
        if not ok:
            continue
        tc = terminal_cost(L, i + 1, j1, k1, vfree)
        if tc == INF:
            continue
        for q in range(n_tr):
            nl, nc, sd = int(tr_lane[q]), int(tr_c[q]), int(tr_start[q])
            hb = tc if tc >= 0.0 else (0.0 if h_bound is None else h_bound[i + 1, nl, nc, j1, k1])
            if hb == INF:
                continue
            s1 = L.s_base + j1 * L.ds
            if not step_feasible(
                L, Origin(i, lane, c, s, v), Motion(a, s1, j1, k1), LaneMove(nl, nc, sd)
            ):
                continue
            out.append((col, nl, nc, int(j1), int(k1), float(a), float(cost), sd, float(tc), hb))
    return out


def _buffer_rows(S, n):  # type: ignore[no-untyped-def]
    return [
        (
            int(S.col[q]),
            int(S.lane[q]),
            int(S.code[q]),
            int(S.j[q]),
            int(S.k[q]),
            float(S.acc[q]),
            float(S.cost[q]),
            int(S.starts[q]),
            float(S.term[q]),
            float(S.bound[q]),
        )
        for q in range(n)
    ]


@given(sc=scenarios(), picks=st.lists(st.integers(0, 10**9), min_size=1, max_size=8))
@settings(max_examples=40, deadline=None)
def test_successors_are_the_step_rules(sc, picks) -> None:  # type: ignore[no-untyped-def]
    """The iterator's steps (start and lattice states a search generated; with and without
    h_bound pruning) are exactly the feasible steps of the step rules, in their order."""
    inst = PlanningInstance(sc)
    L, vfree = inst.lattice, inst.free_cost_to_go()
    h = inst.table("dp")
    res = inst.search(h, h, 1.0, SearchOptions(max_expansions=200))
    keys = [int(res.keys[n]) for n in range(1, len(res.keys)) if res.term[n] < 0.0]
    states = [(True, (0, L.lane0, 0, 0, 0))]
    states += [(False, decode_key(L, keys[p % len(keys)])) for p in picks if keys]
    S = successor_buffer(L)
    for at_start, state in states:
        state = tuple(int(x) for x in state)
        for table in (h, None):
            n = successors(L, vfree, table, at_start, state, S)
            assert _buffer_rows(S, n) == _reference_steps(L, vfree, table, at_start, state)


def test_search_spec_picks_the_policy() -> None:
    """Best-first without a rule or without a cleanup share; the focal policy with one."""
    memo = np.zeros((1, 1, 1, 1, 1))
    opts = SearchOptions()
    assert search_spec(1.3, opts).policy == BestFirst(1.3)
    assert search_spec(1.0, opts, rule=IncumbentRule(memo, 1.1)).policy == BestFirst(1.0)
    rule = IncumbentRule(memo, 1.1, cleanup=0.5, probe_every=4)
    assert search_spec(1.0, opts, rule=rule).policy == Focal(0.5, 4)
    assert search_spec(1.0, opts, rule=rule).rule.epsilon == 1.1
    assert search_spec(1.0, opts).rule.epsilon == 0.0  # no rule


def test_state_keys_roundtrip_for_the_iterators_steps() -> None:
    """decode_key inverts state_key on the states the iterator emits (the search stores keys)."""
    from sbomp.suite import builtin_scenarios

    inst = PlanningInstance(builtin_scenarios()[0])
    L = inst.lattice
    S = successor_buffer(L)
    n = successors(L, inst.free_cost_to_go(), None, True, (0, L.lane0, 0, 0, 0), S)
    assert n > 0
    for q in range(n):
        st_ = (1, int(S.lane[q]), int(S.code[q]), int(S.j[q]), int(S.k[q]))
        assert tuple(int(x) for x in decode_key(L, state_key(L, *st_))) == st_

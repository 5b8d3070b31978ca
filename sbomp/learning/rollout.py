"""The learned rollout: a first plan from the start, followed from h_ML's own estimates.

Before the h_ML search runs, :func:`learned_rollout` walks from the start, at every step to the
feasible successor of least step cost + h_hat, where h_hat is the model's *unclamped* estimate
of the cost-to-go capped by the anchor walks' U_min (the band's clamp would make the estimates
of the successors nearly equal at small eps). Where the best successor's estimate is its walk
(h_hat = U_min), the rollout ends with that walk, a feasible plan; where a state has no
successor with a finite estimate (or every one leads to such states), it backtracks, depth
first, the states found dead remembered, within a budget of expanded states. The successors
are the search's own (the successor iterator :func:`sbomp.successors.successors`), so the
plan is a path of the lattice and its cost is exact.

The plan's cost U is an upper bound of C*: the search takes it as its first incumbent
(the incumbent rule's ``initial`` incumbent, CONVENTIONS 20) and, with the start certificate's
lower bound LB, the plan settles the instance at once when U <= eps LB.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba
import numpy as np
from numba.core import types
from numba.typed import Dict

from sbomp.kernels import NO_REFCOUNT, start_safe, state_key
from sbomp.learning.features import anchor_value, certified, cheapest_walk, node_features
from sbomp.learning.heuristic import field_mlp, mlp_forward, record_plan
from sbomp.plan import Plan, PlanAction, PlanState
from sbomp.successors import successor_buffer, successor_room, successors
from sbomp.table_access import lookup

INF = np.inf

#: a successor flagged by the dead-end head (no walk known) is tried after every other one:
#: its estimate is multiplied by this factor (kept finite: the head may be wrong)
DEAD_FACTOR = 1e6


@numba.njit(**NO_REFCOUNT)
def rollout_estimate(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """(h_hat [J], it is the walk's U_min) of a non-terminal state: the model's estimate
    h_A + e_scale max(z, 0), capped by U_min (h_A where a walk certifies h_* = h_A; inf where
    h_A is inf; DEAD_FACTOR h_A where the dead-end head fires and no walk is known). Records
    U_min for the incumbent rule as the search's evaluations do."""
    h_a = anchor_value(V.ctx, i, j, k)
    if not h_a < INF:
        return INF, False
    h_a, _h_dp, u_min = node_features(V.sit, V.lat, V.ctx, (i, lane, c, j, k), V.buf)
    if V.sit.walks:
        record_plan(V, i, lane, c, j, k, u_min)
    if certified(h_a, u_min):
        return u_min, True
    z, logit = mlp_forward(field_mlp(V), V.buf, V.h1, V.h2)
    if logit > V.dead_threshold and not u_min < INF:
        return DEAD_FACTOR * h_a, False
    h = h_a + V.ctx.e_scale * max(z, 0.0)
    if u_min <= h:
        return u_min, True
    return h, False


class RolloutResult(NamedTuple):
    """A learned rollout (or any plan from the start given as steps): its ``cost`` [J] (inf
    when none was found), ``steps`` n, the ``states`` (int [n, 5]: i, lane, code, j, k) after
    each step, their accelerations ``acc`` [m/s^2], the lane change ``lcs`` each step starts,
    the states ``expanded`` and the model ``evaluations`` computed."""

    cost: float
    steps: int
    states: np.ndarray
    acc: np.ndarray
    lcs: np.ndarray
    expanded: int
    evaluations: int


def learned_rollout(F: Any, vfree: np.ndarray, budget: int) -> RolloutResult:
    """The learned rollout from the start of field ``F``'s instance (a :class:`LazyField`;
    ``vfree`` the terminal cost table), expanding at most ``budget`` states."""
    cost, n, states, acc, lcs, n_exp, n_eval = _learned_rollout(F, vfree, int(budget))
    return RolloutResult(float(cost), int(n), states, acc, lcs, int(n_exp), int(n_eval))


class _Candidates(NamedTuple):
    """Per depth d of the rollout, its state's successors sorted by step cost + estimate:
    ``val`` [J], whether the estimate is the walk's (``walk``), terminal cost ``term`` [J]
    (-1: none), step cost ``step`` [J], acceleration ``acc`` [m/s^2] and ``state`` (lane,
    code, j, k, started change)."""

    val: np.ndarray
    walk: np.ndarray
    term: np.ndarray
    step: np.ndarray
    acc: np.ndarray
    state: np.ndarray


@numba.njit(**NO_REFCOUNT)
def _sort_in(C, d, n, S, q, val, is_walk, step):  # type: ignore[no-untyped-def]
    """Insert successor q of buffer S (value ``val``, step cost ``step``) into depth d's n
    sorted candidates (ties keep the iterator's order)."""
    p = n
    while p > 0 and C.val[d, p - 1] > val:
        C.val[d, p] = C.val[d, p - 1]
        C.walk[d, p] = C.walk[d, p - 1]
        C.term[d, p] = C.term[d, p - 1]
        C.step[d, p] = C.step[d, p - 1]
        C.acc[d, p] = C.acc[d, p - 1]
        for m in range(5):
            C.state[d, p, m] = C.state[d, p - 1, m]
        p -= 1
    C.val[d, p] = val
    C.walk[d, p] = is_walk
    C.term[d, p] = S.term[q]
    C.step[d, p] = step
    C.acc[d, p] = S.acc[q]
    C.state[d, p, 0] = S.lane[q]
    C.state[d, p, 1] = S.code[q]
    C.state[d, p, 2] = S.j[q]
    C.state[d, p, 3] = S.k[q]
    C.state[d, p, 4] = S.starts[q]


@numba.njit(cache=True)
def _learned_rollout(F, vfree, budget):  # type: ignore[no-untyped-def]
    """:func:`learned_rollout`'s kernel: its fields as a tuple."""
    V = lookup(F)
    L = V.lat
    A = V.ctx
    n_i = L.i_horizon
    if not start_safe(L):
        return INF, 0, np.zeros((0, 5), dtype=np.int64), np.zeros(0), np.zeros(0, np.int64), 0, 0
    n_cand = successor_room(L)
    # per depth d (the state at layer d): its successors sorted by estimate, the next to try
    C = _Candidates(
        np.empty((n_i, n_cand)),
        np.zeros((n_i, n_cand), dtype=np.bool_),
        np.empty((n_i, n_cand)),
        np.empty((n_i, n_cand)),
        np.empty((n_i, n_cand)),
        np.empty((n_i, n_cand, 5), dtype=np.int64),
    )
    n_c = np.zeros(n_i, dtype=np.int64)
    nxt = np.zeros(n_i, dtype=np.int64)
    states = np.zeros((n_i, 5), dtype=np.int64)
    acc = np.zeros(n_i)
    lcs = np.zeros(n_i, dtype=np.int64)
    step_cost = np.zeros(n_i)
    walk_acc = np.zeros(n_i)
    walk_cost = np.zeros(n_i)
    S = successor_buffer(L)
    dead = Dict.empty(key_type=types.int64, value_type=types.boolean)
    n_exp = 0
    n_eval = 0
    d = 0
    lane, c, j, k = L.lane0, 0, 0, 0
    expand = True
    while True:
        if expand:
            # ---- the successors of the state at depth d, sorted by step cost + estimate
            n_exp += 1
            n = 0
            for q in range(successors(L, vfree, None, d == 0, (d, lane, c, j, k), S)):
                nl, nc, j1, k1, sd = S.lane[q], S.code[q], S.j[q], S.k[q], S.starts[q]
                tc = S.term[q]
                if tc < 0.0 and state_key(L, d + 1, nl, nc, j1, k1) in dead:
                    continue
                sc = S.cost[q] + (L.lc_cost if sd != 0 else 0.0)
                is_walk = False
                if tc >= 0.0:
                    h = tc
                else:
                    n_eval += 1
                    h, is_walk = rollout_estimate(V, d + 1, nl, nc, j1, k1)
                    if not h < INF:
                        continue
                _sort_in(C, d, n, S, q, sc + h, is_walk, sc)
                n += 1
            n_c[d] = n
            nxt[d] = 0
            expand = False
        # ---- take the next successor at depth d, or backtrack
        if nxt[d] >= n_c[d]:
            if d == 0:
                break
            dead[state_key(L, d, lane, c, j, k)] = True
            d -= 1
            if d == 0:
                lane, c, j, k = L.lane0, 0, 0, 0
            else:
                lane, c, j, k = (
                    states[d - 1, 1],
                    states[d - 1, 2],
                    states[d - 1, 3],
                    states[d - 1, 4],
                )
            continue
        q = nxt[d]
        nxt[d] += 1
        nl, nc, j1, k1, sd = (
            C.state[d, q, 0],
            C.state[d, q, 1],
            C.state[d, q, 2],
            C.state[d, q, 3],
            C.state[d, q, 4],
        )
        states[d, 0] = d + 1
        states[d, 1] = nl
        states[d, 2] = nc
        states[d, 3] = j1
        states[d, 4] = k1
        acc[d] = C.acc[d, q]
        lcs[d] = sd
        step_cost[d] = C.step[d, q]
        if C.term[d, q] >= 0.0:  # a terminal state: the plan is complete
            return (
                step_cost[: d + 1].sum() + C.term[d, q],
                d + 1,
                states[: d + 1],
                acc[: d + 1],
                lcs[: d + 1],
                n_exp,
                n_eval,
            )
        if C.walk[d, q]:  # the estimate is the walk's: finish with the walk
            state1 = (d + 1, nl, nc, j1, k1)
            m, u, first_lc = cheapest_walk(L, A, state1, states[d + 1 :], walk_acc, walk_cost)
            if u < INF:
                acc[d + 1 : d + 1 + m] = walk_acc[:m]
                lcs[d + 1 : d + 1 + m] = 0
                if m > 0:
                    lcs[d + 1] = first_lc
                n = d + 1 + m
                return step_cost[: d + 1].sum() + u, n, states[:n], acc[:n], lcs[:n], n_exp, n_eval
        if n_exp >= budget:
            break
        d += 1
        lane, c, j, k = nl, nc, j1, k1
        expand = True
    return INF, 0, states[:0], acc[:0], lcs[:0], n_exp, n_eval


def rollout_plan(
    inst: Any, roll: RolloutResult, label: str, lower: float = 0.0, epsilon: float = 1.0
) -> Plan:
    """The :class:`~sbomp.plan.Plan` of a rollout (:func:`learned_rollout`'s result) on
    instance ``inst``: ``infeasible`` when it found none (cost inf: no claim about C*); else
    ``optimal`` where its cost U <= ``lower`` (1 + CERT_TOL), ``lower`` a lower bound of C*
    [J], and ``bounded`` with ``epsilon`` otherwise (the caller vouches U <= eps C*). Its
    ``expanded`` are the rollout's expanded states, ``evaluations`` its model estimates."""
    from sbomp.learning.features import CERT_TOL
    from sbomp.planner import plan_state

    L = inst.lattice
    cost, n, path, acc, lcs, n_exp, n_eval = roll
    stats = {
        "expanded": int(n_exp),
        "generated": int(n),
        "reopened": 0,
        "nodes": int(n) + 1,
        "seconds": 0.0,
        "evaluations": int(n_eval),
    }
    cost = float(cost)
    if not cost < INF:
        return Plan("infeasible", INF, min(lower, INF), label, epsilon, (), (), stats)
    states = [PlanState(L.t0, L.s0, L.v0, L.lane0, L.lane0)]
    states += [plan_state(L, *row) for row in path.tolist()]
    actions = [
        PlanAction(float(a), int(lc)) for a, lc in zip(acc.tolist(), lcs.tolist(), strict=True)
    ]
    status, eps = ("optimal", 1.0) if cost <= lower * (1.0 + CERT_TOL) else ("bounded", epsilon)
    return Plan(status, cost, min(lower, cost), label, eps, tuple(states), tuple(actions), stats)


def rollout_from_start(
    inst: Any, anchor: str = "st", checkpoint: str | None = None, budget: int | None = None
) -> Plan | None:
    """The learned rollout of instance ``inst`` with the anchor h_``anchor`` and a checkpoint
    (None: the shipped one) as a plan (:func:`rollout_plan`, heuristic ``rollout-<anchor>``;
    status ``bounded`` with eps inf: a feasible plan, no bound claimed); None where the
    instance is outside the model's support. ``budget``: expanded states (default
    the presets' ``rollout_budget_per_step`` per step of the horizon)."""
    from sbomp.learning.heuristic import load_checkpoint, make_field, support_problem

    ck = load_checkpoint(checkpoint)
    if support_problem(ck, inst) is not None:
        return None
    field = make_field(inst, ck, anchor, 1.0)
    from sbomp.learning.search_config import preset, rollout_budget

    cfg = preset(anchor, 1.1, checkpoint)
    n = rollout_budget(cfg, inst.lattice.i_horizon) if budget is None else int(budget)
    roll = learned_rollout(field.field, inst.free_cost_to_go(), n)
    return rollout_plan(inst, roll, f"rollout-{anchor}", 0.0, INF)

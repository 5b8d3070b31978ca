"""The planner's guarantees as plain functions: one per property, each returning a small result.

Every function takes a :class:`~sbomp.scenario.Scenario` (or an already built
:class:`~sbomp.planner.PlanningInstance`, so that one lattice and its tables serve several
properties) and the property's parameters, and returns a :class:`PropertyResult`: ``ok``, the
measured ``value`` (a suboptimality ratio cost/C* or a largest violation), the ``bound`` it must
respect and a message. The tests (``tests/test_properties.py``) call them through hypothesis;
the audit calls them at scale over a scenario suite (:func:`check_all`).

Properties:

``admissibility``       h <= h_* on every reachable state (h_DP, h_MB, h_ST), relative 1e-9
``consistency``         h(n) <= c(n, n') + h(n') on every feasible edge (h_DP, h_ST)
``free_value``          h_DP = V_free equals the independent checker's own backward DP
``optimality``          A* with an admissible heuristic returns cost C* (the oracle's)
``band``                A* with a table clamped to [h_A, eps h_A] returns cost <= eps C*;
                        the tables are adversarial (:data:`BAND_KINDS`)
``admissible_mix``      A* with an admissible but inconsistent table (between h_DP and h_*)
                        returns C* when reopening
``weighted``            weighted A* (w h_DP or w h_ST) returns cost <= w C*
``start_certificate``   h_ML's start certificate (CONVENTIONS 19) is sound: its lower bound
                        LB <= C* <= U, the cost of its walk; where it certifies (U <= LB),
                        its plan has cost C* and passes the checker; with eps > 1 a walk of
                        U <= eps LB (CONVENTIONS 20) costs <= eps C*
``learned``             the h_ML planner (shipped checkpoint; start certificate, incumbent
                        rule and share of cleanup expansions as chosen)
                        returns cost <= eps C*
``learned_rollout``     h_ML's learned rollout (CONVENTIONS 23) is a real plan: accepted by
                        the checker, cost >= C*; none where C* is inf

Every search property also checks every returned plan with the independent checker
(:func:`verification.checker.check_plan`), that the certified lower bound is <= C*, and that
the status says what it must (``infeasible`` exactly when C* is infinite).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import sbomp.learning  # noqa: F401 - registers the planner's "ml" strategy (sbomp.registry)
from sbomp.graph import admissibility_violation, consistency_violation, reachable_states
from sbomp.plan import Plan
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.scenario import (
    Scenario,
    load_scenario,
    read_json,
    save_scenario,
    scenario_to_dict,
    write_json_atomic,
)
from verification.checker import check_plan, free_value_table, lane_speed_limits, parse_scenario

#: relative tolerance of cost comparisons (CONVENTIONS 14)
REL_TOL = 1e-9
#: absolute tolerance [J] of cost comparisons (rounding of sums of a few hundred kJ)
ABS_TOL = 1e-6

#: heuristics with the admissibility guarantee, the consistency guarantee, and A*-optimal ones
ADMISSIBLE = ("dp", "mb", "st")
CONSISTENT = ("dp", "st")
#: anchors of the bounded heuristics
ANCHORS = ("dp", "st")
OPTIMAL = ("zero", "dp", "mb", "st", "oracle")

#: adversarial tables inside the band [h_A, eps h_A] (see :func:`band_table`)
BAND_KINDS = (
    "random",
    "upper",
    "lower",
    "parity-i",
    "parity-j",
    "two-point",
    "trap",
    "trap-layers",
    "layers",
    "layers-lane",
)
#: admissible, inconsistent tables between h_DP and h_* (see :func:`admissible_mix_table`)
MIX_KINDS = ("random", "parity-i", "parity-j", "two-point", "trap")

Source = Scenario | PlanningInstance


@dataclass(frozen=True)
class PropertyResult:
    """The outcome of one property on one scenario.

    ``value`` is the measured quantity (ratio cost/C*, or a violation: relative for
    admissibility, J for consistency and V_free agreement) and ``bound`` what it must not
    exceed; ``ok`` says whether every check of the property held (the bound and, for searches,
    the plan check and the lower bound); ``message`` explains a failure.
    """

    name: str
    params: dict[str, Any]
    ok: bool
    value: float
    bound: float
    message: str = ""
    c_star: float = math.nan
    cost: float = math.nan
    details: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        args = ", ".join(f"{k}={v}" for k, v in self.params.items())
        verdict = "ok" if self.ok else "FAILED"
        return (
            f"{self.name}({args}): {verdict}, {self.value:.6g} vs {self.bound:.6g} {self.message}"
        )


# ============================================================================ helpers


def instance(source: Source) -> PlanningInstance:
    """The planning instance of a scenario (built here) or the instance itself."""
    return source if isinstance(source, PlanningInstance) else PlanningInstance(source)


def _close(a: float, b: float) -> bool:
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= REL_TOL * max(abs(a), abs(b)) + ABS_TOL


def _le(a: float, b: float) -> bool:
    """a <= b up to the cost tolerances."""
    if math.isinf(b):
        return True
    return a <= b + REL_TOL * abs(b) + ABS_TOL


def ratio(cost: float, c_star: float) -> float:
    """cost / C* with 0/0 = 1 and x/0 = inf (x > 0); 1 when both are infinite."""
    if math.isinf(c_star):
        return 1.0 if math.isinf(cost) else math.inf
    if c_star <= ABS_TOL:
        return 1.0 if cost <= ABS_TOL else math.inf
    return cost / c_star


def plan_problems(inst: PlanningInstance, plan: Plan, c_star: float) -> list[str]:
    """What is wrong with a returned plan: status, independent check, certified lower bound."""
    out: list[str] = []
    if math.isinf(c_star):
        if plan.status != "infeasible":
            out.append(f"status {plan.status!r} where no plan exists (C* = inf)")
        return out
    if plan.status not in ("optimal", "bounded"):
        out.append(f"status {plan.status!r} where C* = {c_star:.9g} J")
        return out
    report = check_plan(scenario_to_dict(inst.scenario), plan.to_dict())
    if not report.ok:
        out += [f"checker: {v}" for v in report.violations[:3]]
    if not _le(plan.lower_bound, c_star):
        out.append(f"lower bound {plan.lower_bound:.9g} J > C* = {c_star:.9g} J")
    if not _le(c_star, plan.cost):
        out.append(f"cost {plan.cost:.9g} J < C* = {c_star:.9g} J (the oracle is not optimal)")
    return out


def bound_problems(
    inst: PlanningInstance, plan: Plan, c_star: float, bound: float
) -> tuple[float, bool, list[str]]:
    """cost / C* of ``plan``, whether it is at most ``bound`` (REL_TOL relative, ABS_TOL [J]
    absolute; always when C* = inf) and what is wrong with the plan (:func:`plan_problems`,
    with the excess over the bound first)."""
    r = ratio(plan.cost, c_star)
    problems = plan_problems(inst, plan, c_star)
    within = math.isinf(c_star) or r <= bound * (1.0 + REL_TOL) + ABS_TOL / max(c_star, 1.0)
    if not within:
        problems.insert(0, f"cost {plan.cost:.9g} J = {r:.9g} C* exceeds {bound:g} C*")
    return r, within, problems


def _search_result(
    name: str,
    params: dict[str, Any],
    inst: PlanningInstance,
    plan: Plan,
    c_star: float,
    bound: float,
) -> PropertyResult:
    """A search property's result: ratio cost/C* <= bound, and the plan's problems."""
    r, _within, problems = bound_problems(inst, plan, c_star, bound)
    details = {
        "expanded": int(plan.stats.get("expanded", 0)),
        "reopened": int(plan.stats.get("reopened", 0)),
        "lower_bound": plan.lower_bound,
        "status": plan.status,
    }
    return PropertyResult(
        name, params, not problems, r, bound, "; ".join(problems), c_star, plan.cost, details
    )


def optimal_path_layers(inst: PlanningInstance) -> np.ndarray:
    """The time layer of every state on *some* optimal path, -1 elsewhere (shape ``inst.shape``).

    From g* (an exhaustive Dijkstra) and h_* (the oracle): n is on an optimal path when
    g*(n) + h*(n) = C*. Used by the ``trap`` tables to delay the optimal path.
    """
    h_star, c_star = inst.oracle()
    out = np.full(inst.shape, -1, dtype=np.int64)
    if math.isinf(c_star):
        return out
    inst.plan("zero", exhaust=True)
    res = inst.last_search
    keys, g = res.keys[1:], res.g[1:]
    L = inst.lattice
    k = keys % L.n_k
    rest = keys // L.n_k
    j = rest % L.n_j
    rest //= L.n_j
    c = rest % L.n_lc
    rest //= L.n_lc
    lane = rest % L.n_lanes
    i = rest // L.n_lanes
    inside = (i < L.i_horizon) & (j < L.j_goal)
    i, lane, c, j, k, g = i[inside], lane[inside], c[inside], j[inside], k[inside], g[inside]
    total = g + h_star[i, lane, c, j, k]
    on = np.isfinite(total) & (total <= c_star * (1.0 + 1e-12) + 1e-9)
    out[i[on], lane[on], c[on], j[on], k[on]] = i[on]
    return out


def _pattern(inst: PlanningInstance, kind: str, seed: int, split: float) -> np.ndarray:
    """Weights w in [0, 1] of the upper end of a band, one per state (shape ``inst.shape``).

    ``random``: uniform; ``upper``: 1; ``lower``: 0; ``parity-i`` / ``parity-j``: 1 on odd time
    layers / stations, else 0; ``two-point``: 0 or 1 at random; ``trap``: 1 on the states of the
    optimal paths before time layer ``split * i_horizon``, 0 elsewhere (the search is lured away
    from the optimal path early, and its later states are closed on the way round);
    ``trap-layers``: 1 on the states of the optimal paths in the time layers i whose bit i of
    ``seed`` is set (several lures along the path, whose losses add up); ``layers``: 1 on every
    state of the time layers whose bit of ``seed`` is set; ``layers-lane``: the same in the
    ego's start lane only (detours through the other lanes look cheap).
    """
    shape = inst.shape
    if kind == "random":
        return np.random.default_rng(seed).random(shape)
    if kind == "upper":
        return np.ones(shape)
    if kind == "lower":
        return np.zeros(shape)
    if kind == "parity-i":
        return np.broadcast_to((np.arange(shape[0]) % 2)[:, None, None, None, None], shape) * 1.0
    if kind == "parity-j":
        return np.broadcast_to((np.arange(shape[3]) % 2)[None, None, None, :, None], shape) * 1.0
    if kind == "two-point":
        return (np.random.default_rng(seed).random(shape) < 0.5) * 1.0
    if kind == "trap":
        layers = optimal_path_layers(inst)
        cut = split * shape[0]
        return ((layers >= 0) & (layers < cut)) * 1.0
    if kind == "trap-layers":
        layers = optimal_path_layers(inst)
        chosen = (seed >> np.clip(layers, 0, 62)) & 1
        return ((layers >= 0) & (chosen == 1)) * 1.0
    if kind in ("layers", "layers-lane"):
        bits = (seed >> np.minimum(np.arange(shape[0]), 62)) & 1
        w = np.broadcast_to(bits[:, None, None, None, None] * 1.0, shape)
        if kind == "layers-lane":
            lane0 = inst.scenario.ego.lane
            w = w * (np.arange(shape[1]) == lane0)[None, :, None, None, None]
        return np.ascontiguousarray(w)
    raise ValueError(f"kind: unknown {kind!r}")


def band_table(
    inst: PlanningInstance,
    anchor: str,
    epsilon: float,
    kind: str,
    seed: int = 0,
    split: float = 0.5,
) -> np.ndarray:
    """An adversarial heuristic table inside the band [h_A, eps h_A], shape ``inst.shape``.

    ``kind`` in :data:`BAND_KINDS` (see :func:`_pattern`): h = h_A + w (eps - 1) h_A.
    """
    h_a = np.asarray(inst.table(anchor), dtype=np.float64)
    w = _pattern(inst, kind, seed, split)
    with np.errstate(invalid="ignore"):
        out = h_a + w * (epsilon - 1.0) * h_a
    return np.ascontiguousarray(np.where(np.isinf(h_a), np.inf, out))


def admissible_mix_table(
    inst: PlanningInstance, kind: str, seed: int = 0, split: float = 0.5
) -> np.ndarray:
    """An admissible, generally inconsistent table between h_DP and h_*: h_DP + w (h_* - h_DP).

    For ``trap`` the weights are *reversed* late on the optimal path (h_* early on it, h_DP
    everywhere else), so that later optimal-path states look cheap from suboptimal routes.
    """
    h_dp = np.asarray(inst.table("dp"), dtype=np.float64)
    h_star = np.asarray(inst.table("oracle"), dtype=np.float64)
    w = _pattern(inst, kind, seed, split)
    with np.errstate(invalid="ignore"):
        out = np.where(np.isinf(h_star), h_star, h_dp + w * (h_star - h_dp))
    return np.ascontiguousarray(np.where(np.isinf(h_dp), np.inf, out))


# ============================================================================ properties


def admissibility(source: Source, heuristic: str) -> PropertyResult:
    """h <= h_* (relative 1e-9) on every state reachable from the start with finite h_*,
    and at the start itself for h_ST (its start value <= C*)."""
    inst = instance(source)
    h_star, c_star = inst.oracle()
    viol, where = admissibility_violation(
        inst.table(heuristic), h_star, reachable_states(inst.lattice)
    )
    msg = ""
    ok = viol <= REL_TOL
    if not ok:
        msg = f"{heuristic} exceeds h_* by {viol:.3g} (relative) at [i, lane, c, j, k] = {where}"
    if heuristic == "st":
        h0 = inst.spatiotemporal()[1]
        if not _le(h0, c_star):
            ok = False
            msg += f"; h_ST(start) = {h0:.9g} J > C* = {c_star:.9g} J"
    return PropertyResult("admissibility", {"heuristic": heuristic}, ok, viol, REL_TOL, msg, c_star)


def consistency(source: Source, heuristic: str) -> PropertyResult:
    """h(n) - c(n, n') - h(n') <= 0 (to rounding) on every feasible edge from a reachable
    state with finite h_* (the terminal cost stands for h at terminal states)."""
    inst = instance(source)
    h_star, c_star = inst.oracle()
    viol, n_edges, where = consistency_violation(
        inst.lattice, inst.free_cost_to_go(), inst.table(heuristic), h_star
    )
    viol = float(viol)
    tol = ABS_TOL + REL_TOL * (c_star if math.isfinite(c_star) else 0.0)
    ok = viol <= tol
    msg = (
        ""
        if ok
        else f"{heuristic} inconsistent by {viol:.6g} J at [i,lane,c,j,k,m] = {list(where)}"
    )
    return PropertyResult(
        "consistency",
        {"heuristic": heuristic},
        ok,
        viol,
        tol,
        msg,
        c_star,
        details={"edges": int(n_edges)},
    )


def free_value(source: Source) -> PropertyResult:
    """h_DP = V_free agrees with the independent checker's backward DP (both inf, or equal to
    1e-9 relative) on every station up to the goal and every speed within that station's
    relaxed limit; a speed above it must be above it for the checker too (such states are never
    entered, and the planner marks them inf)."""
    inst = instance(source)
    L = inst.lattice
    mine = inst.free_cost_to_go()[: L.j_goal]
    problem = parse_scenario(scenario_to_dict(inst.scenario))
    theirs = free_value_table(problem).values
    if mine.shape != theirs.shape:
        msg = f"V_free tables differ in shape: planner {mine.shape}, checker {theirs.shape}"
        return PropertyResult("free_value", {}, False, math.inf, 0.0, msg)
    speeds = L.dv * np.arange(L.n_k)
    allowed = np.arange(L.n_k)[None, :] <= L.kcap_relaxed[: L.j_goal, None]
    stations = L.s_base + L.ds * np.arange(L.j_goal)
    limit = lane_speed_limits(problem, stations).max(axis=1) if L.j_goal else np.zeros(0)
    over_for_checker = speeds[None, :] > limit[:, None] + 1e-9
    disagree = ~allowed & ~over_for_checker
    if disagree.any():
        j, k = np.argwhere(disagree)[0]
        msg = f"speed {speeds[k]:g} m/s at station index {j}: over the limit for the planner only"
        return PropertyResult("free_value", {}, False, math.inf, 0.0, msg)
    both_inf = np.isinf(mine) & np.isinf(theirs)
    with np.errstate(invalid="ignore"):
        diff = np.where(both_inf | ~allowed, 0.0, np.abs(mine - theirs))
        rel = diff / np.maximum(np.abs(np.where(both_inf | ~allowed, 1.0, theirs)), 1.0)
    rel = np.where(np.isnan(rel), np.inf, rel)
    worst = float(rel.max()) if rel.size else 0.0
    ok = worst <= REL_TOL
    msg = ""
    if not ok:
        j, k = np.unravel_index(int(np.argmax(rel)), rel.shape)
        msg = f"V_free[j={j}, k={k}]: planner {mine[j, k]:.9g} J, checker {theirs[j, k]:.9g} J"
    return PropertyResult("free_value", {}, ok, worst, REL_TOL, msg)


def optimality(source: Source, heuristic: str, reopen: bool = True) -> PropertyResult:
    """A* with an admissible heuristic returns the oracle's cost C* (``infeasible`` when C* is
    infinite), a plan the independent checker accepts and a lower bound <= C*."""
    inst = instance(source)
    c_star = inst.oracle()[1]
    plan = inst.plan(heuristic, options=SearchOptions(reopen=reopen))
    res = _search_result(
        "optimality", {"heuristic": heuristic, "reopen": reopen}, inst, plan, c_star, 1.0
    )
    if plan.states and plan.status != "optimal":
        return _fail(res, f"status {plan.status!r}, expected 'optimal'")
    return res


def band(
    source: Source,
    anchor: str,
    epsilon: float,
    kind: str,
    *,
    reopen: bool = True,
    seed: int = 0,
    split: float = 0.5,
) -> PropertyResult:
    """A* ordered by an adversarial table clamped to [h_A, eps h_A] returns cost <= eps C*.

    Guaranteed with reopening; without it the bound needs more than the band (the table is
    generally inconsistent), which is what this property searches for.
    """
    inst = instance(source)
    c_star = inst.oracle()[1]
    table = band_table(inst, anchor, epsilon, kind, seed, split)
    plan = inst.plan(
        "table",
        order_table=table,
        epsilon=epsilon,
        anchor=anchor,
        options=SearchOptions(reopen=reopen),
    )
    params = {
        "anchor": anchor,
        "epsilon": epsilon,
        "kind": kind,
        "reopen": reopen,
        "seed": seed,
        "split": split,
    }
    return _search_result("band", params, inst, plan, c_star, epsilon)


def admissible_mix(
    source: Source,
    kind: str,
    *,
    reopen: bool = True,
    seed: int = 0,
    split: float = 0.5,
    bound: float = 1.0,
) -> PropertyResult:
    """A* ordered by an admissible but inconsistent table (between h_DP and h_*) returns C*
    (ratio <= ``bound`` = 1) when closed nodes are reopened. Without reopening it need not
    (A* needs consistency for that): pass ``bound=math.inf`` to require only a valid plan and a
    certified lower bound."""
    inst = instance(source)
    c_star = inst.oracle()[1]
    table = admissible_mix_table(inst, kind, seed, split)
    # a band wide enough never to bind: the table is its own heuristic, h_DP only prunes
    plan = inst.plan(
        "table",
        order_table=table,
        epsilon=1e12,
        anchor="dp",
        options=SearchOptions(reopen=reopen),
    )
    params = {"kind": kind, "reopen": reopen, "seed": seed, "split": split, "bound": bound}
    return _search_result("admissible_mix", params, inst, plan, c_star, bound)


def weighted(
    source: Source, weight: float, *, anchor: str = "dp", reopen: bool = True
) -> PropertyResult:
    """Weighted A* (weight * h_A, h_A consistent) returns cost <= weight * C*, with or without
    reopening (a consistent heuristic times w is w-consistent, which suffices)."""
    inst = instance(source)
    c_star = inst.oracle()[1]
    plan = inst.plan(
        "weighted", epsilon=weight, anchor=anchor, options=SearchOptions(reopen=reopen)
    )
    params = {"weight": weight, "anchor": anchor, "reopen": reopen}
    return _search_result("weighted", params, inst, plan, c_star, weight)


def budgeted(
    source: Source,
    heuristic: str,
    max_expansions: int,
    *,
    reopen: bool = True,
    epsilon: float = 1.0,
    anchor: str = "st",
) -> PropertyResult:
    """A search stopped by an expansion budget: status ``budget`` with the best plan found so
    far (or none; h_ML's: its incumbent, which may be its learned rollout's plan) or a
    finished search; every returned plan is valid, the certified lower bound is <= C*, and a
    finished search returns cost <= ``epsilon`` C* (C* for an admissible one; ``epsilon``
    and ``anchor`` for the bounded heuristics)."""
    inst = instance(source)
    c_star = inst.oracle()[1]
    options = SearchOptions(reopen=reopen, max_expansions=max_expansions)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (h_ML outside the model's support: its anchor)
        plan = inst.plan(heuristic, options=options, epsilon=epsilon, anchor=anchor)
    params = {
        "heuristic": heuristic,
        "max_expansions": max_expansions,
        "reopen": reopen,
        "epsilon": epsilon,
        "anchor": anchor,
    }
    problems: list[str] = []
    if plan.status == "budget":
        if not _le(plan.lower_bound, c_star):
            problems.append(f"lower bound {plan.lower_bound:.9g} J > C* = {c_star:.9g} J")
        if plan.states:
            report = check_plan(scenario_to_dict(inst.scenario), plan.to_dict())
            problems += [f"checker: {v}" for v in report.violations[:3]]
            if not _le(c_star, plan.cost):
                problems.append(f"cost {plan.cost:.9g} J < C* = {c_star:.9g} J")
        r = ratio(plan.cost, c_star) if plan.states else 1.0
        details = {"status": plan.status, "expanded": int(plan.stats.get("expanded", 0))}
        return PropertyResult(
            "budgeted",
            params,
            not problems,
            r,
            math.inf,
            "; ".join(problems),
            c_star,
            plan.cost,
            details,
        )
    return _search_result("budgeted", params, inst, plan, c_star, epsilon)


#: orderings of :func:`wander` (see :func:`wander_table`)
WANDER_KINDS = ("random", "lane-change", "fast", "lane-change-fast", "slow")


def wander_table(inst: PlanningInstance, kind: str, seed: int = 0) -> np.ndarray:
    """A deliberately *uninformed* ordering table (shape ``inst.shape``), scaled so that it
    dominates g: the search becomes a greedy walk towards what ``kind`` prefers.

    ``random`` -- i.i.d. uniform; ``lane-change`` -- states in the middle of a lane change;
    ``fast`` / ``slow`` -- high / low speed indices; ``lane-change-fast`` -- both. Each adds
    uniform noise, so that different seeds walk different paths.
    """
    rng = np.random.default_rng(seed)
    _, _, n_lc, _, n_k = inst.shape
    vfree = np.asarray(inst.free_cost_to_go())
    finite = vfree[np.isfinite(vfree)]
    scale = 1e3 * max(float(finite.max()) if finite.size else 0.0, 1e4)
    noise = rng.random(inst.shape)
    c = np.arange(n_lc).reshape(1, 1, n_lc, 1, 1)
    k = np.arange(n_k).reshape(1, 1, 1, 1, n_k) / max(n_k - 1, 1)
    pref = {
        "random": noise,
        "lane-change": 0.9 * (c == 0) + 0.1 * noise,
        "fast": 0.9 * (1.0 - k) + 0.1 * noise,
        "slow": 0.9 * k + 0.1 * noise,
        "lane-change-fast": 0.45 * (c == 0) + 0.45 * (1.0 - k) + 0.1 * noise,
    }[kind]
    return np.ascontiguousarray(np.broadcast_to(scale * pref, inst.shape), dtype=np.float64)


def wander(source: Source, kind: str, *, seed: int = 0, reopen: bool = False) -> PropertyResult:
    """Whatever path a search takes, the plan it returns is valid: A* ordered by an
    uninformed table (:func:`wander_table`; a band so wide that it never binds) walks into
    corners an informed search avoids (lane changes at speed, braking to a stand, late
    crossings), and the independent checker must accept the plan it returns, its cost must be
    >= C* and its certified lower bound <= C*. Suboptimality is not bounded here.

    This is what ties the planner's transition rules to the checker's: a kernel that accepts
    a step the rules forbid is invisible to the optimality properties when the oracle shares
    the kernel, but not to this one."""
    inst = instance(source)
    c_star = inst.oracle()[1]
    table = wander_table(inst, kind, seed)
    plan = inst.plan(
        "table",
        order_table=table,
        epsilon=1e15,
        anchor="dp",
        options=SearchOptions(reopen=reopen),
    )
    params = {"kind": kind, "seed": seed, "reopen": reopen}
    return _search_result("wander", params, inst, plan, c_star, math.inf)


def start_certificate(source: Source, anchor: str = "st", epsilon: float = 1.0) -> PropertyResult:
    """h_ML's start certificate is sound: LB <= C* <= U (U the cost of its walk, a real plan);
    where it certifies U <= LB (1 + tol), its plan is optimal: cost C*, status ``optimal``;
    where it settles by U <= eps LB (``epsilon`` > 1, the incumbent rule), status ``bounded``
    and cost <= eps C*. Either plan is accepted by the independent checker, lower bound <= C*.
    ``value`` is U / C* (1 where U and C* are inf); ``bound`` eps."""
    from sbomp.learning.heuristic import certified_start

    inst = instance(source)
    c_star = inst.oracle()[1]
    cert = certified_start(inst, anchor, epsilon)
    params = {"anchor": anchor, "epsilon": epsilon}
    details = {
        "certified": cert.certified,
        "lower_bound": cert.lower_bound,
        "upper_bound": cert.upper_bound,
    }
    problems = []
    if not _le(cert.lower_bound, c_star):
        problems.append(f"lower bound {cert.lower_bound:.9g} J > C* = {c_star:.9g} J")
    if not _le(c_star, cert.upper_bound):
        problems.append(f"walk cost {cert.upper_bound:.9g} J < C* = {c_star:.9g} J")
    if cert.certified:
        plan = cert.plan
        if plan is None:
            problems.append("certified, but no plan")
        else:
            if plan.status == "optimal":
                if not _close(plan.cost, c_star):
                    problems.append(f"certified plan costs {plan.cost:.9g} J, C* = {c_star:.9g} J")
            elif plan.status != "bounded" or epsilon <= 1.0:
                problems.append(f"certified plan has status {plan.status!r}")
            elif not _le(plan.cost, epsilon * c_star):
                problems.append(
                    f"plan settled by U <= eps LB costs {plan.cost:.9g} J > {epsilon:g} C*"
                )
            problems += plan_problems(inst, plan, c_star)
    value = ratio(cert.upper_bound, c_star) if cert.certified else 1.0
    cost = cert.plan.cost if cert.plan is not None else math.nan
    return PropertyResult(
        "start_certificate",
        params,
        not problems,
        value,
        float(epsilon),
        "; ".join(problems),
        c_star,
        cost,
        details,
    )


def learned(
    source: Source,
    anchor: str,
    epsilon: float,
    *,
    certify_start: bool = True,
    incumbent: bool = True,
    cleanup: float | None = None,
    rollout: bool | None = None,
) -> PropertyResult:
    """The h_ML planner (the shipped checkpoint, the lazy field, reopening) returns cost
    <= eps C*, with the start certificate (CONVENTIONS 19), the incumbent rule
    (CONVENTIONS 20) and the learned rollout (CONVENTIONS 23; None: the anchor's choice) on
    or off, with any share of cleanup expansions (None: the default); its plan passes the
    checker, its lower bound is <= C*."""
    from sbomp.learning.heuristic import plan_with_learned_heuristic

    inst = instance(source)
    c_star = inst.oracle()[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (outside the model's support: the anchor's A*)
        plan = plan_with_learned_heuristic(
            inst,
            epsilon=epsilon,
            anchor=anchor,
            certify_start=certify_start,
            incumbent=incumbent,
            cleanup=cleanup,
            rollout=rollout,
        )
    params = {
        "anchor": anchor,
        "epsilon": epsilon,
        "certify_start": certify_start,
        "incumbent": incumbent,
        "cleanup": cleanup,
        "rollout": rollout,
    }
    return _search_result("learned", params, inst, plan, c_star, epsilon)


def learned_rollout(source: Source, anchor: str = "st") -> PropertyResult:
    """h_ML's learned rollout (CONVENTIONS 23) is a real plan: where it finds one, the
    independent checker accepts it and its cost U >= C*; where C* is inf it finds none (a
    rollout that finds no plan claims nothing). ``value`` is U / C* (inf: none found, 1 where
    C* is inf); ``bound`` inf."""
    from sbomp.learning.rollout import rollout_from_start

    inst = instance(source)
    c_star = inst.oracle()[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan = rollout_from_start(inst, anchor)
    params = {"anchor": anchor}
    if plan is None:  # outside the model's support: h_ML falls back to its anchor
        return PropertyResult("learned_rollout", params, True, 1.0, math.inf, "", c_star, math.nan)
    problems = [] if plan.status == "infeasible" else plan_problems(inst, plan, c_star)
    details = {"expanded": int(plan.stats["expanded"]), "status": plan.status}
    return PropertyResult(
        "learned_rollout",
        params,
        not problems,
        ratio(plan.cost, c_star),
        math.inf,
        "; ".join(problems),
        c_star,
        plan.cost,
        details,
    )


def _fail(res: PropertyResult, why: str) -> PropertyResult:
    msg = f"{why}; {res.message}" if res.message else why
    return PropertyResult(
        res.name, res.params, False, res.value, res.bound, msg, res.c_star, res.cost, res.details
    )


# ============================================================================ regressions

#: schema of the ``.replay.json`` file beside a regression scenario
REGRESSION_SCHEMA = "sbomp.regression/1"


def _json_params(params: dict[str, Any]) -> dict[str, Any]:
    return {
        k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v)
        for k, v in params.items()
    }


def _python_params(params: dict[str, Any]) -> dict[str, Any]:
    return {k: (float(v) if v in ("inf", "-inf", "nan") else v) for k, v in params.items()}


@dataclass(frozen=True)
class RegressionCase:
    """A regression scenario file and its replay: the property, its parameters, what to
    expect (``expect``: ``holds``, or ``breaks`` for a documented counterexample of a variant
    that is not guaranteed) and, while a planner bug is open, ``xfail`` (the reason)."""

    name: str
    path: Path
    scenario: Scenario
    property: str
    params: dict[str, Any]
    expect: str = "holds"
    xfail: str | None = None
    note: str = ""


def save_regression(
    folder: str | Path,
    name: str,
    scenario: Scenario,
    result: PropertyResult,
    *,
    found_by: str = "",
    note: str = "",
    expect: str = "holds",
    xfail: str | None = None,
) -> Path:
    """Write ``folder/name.json`` (the scenario, described) and ``folder/name.replay.json``
    (the property and parameters that failed on it). Returns the scenario file's path."""
    folder = Path(folder)
    summary = f"{result.name}({', '.join(f'{k}={v}' for k, v in result.params.items())})"
    desc = f"Regression: {summary} failed ({result.message})"
    if found_by:
        desc += f"; found by {found_by}"
    path = folder / f"{name}.json"
    save_scenario(replace(scenario, name=name, description=note or desc), path)
    replay = {
        "schema": REGRESSION_SCHEMA,
        "property": result.name,
        "params": _json_params(result.params),
        "expect": expect,
        "xfail": xfail,
        "found_by": found_by,
        "message": result.message,
        "note": note,
    }
    write_json_atomic(folder / f"{name}.replay.json", replay)
    return path


def load_regressions(folder: str | Path) -> list[RegressionCase]:
    """Every regression scenario of ``folder`` (``*.json`` but ``*.replay.json``), sorted, with
    its replay (a scenario without one replays the default battery only)."""
    out = []
    for path in sorted(Path(folder).glob("*.json")):
        if path.name.endswith(".replay.json"):
            continue
        sc = load_scenario(path)
        side = path.with_name(path.stem + ".replay.json")
        if side.exists():
            r = read_json(side)
            out.append(
                RegressionCase(
                    path.stem,
                    path,
                    sc,
                    str(r["property"]),
                    _python_params(dict(r.get("params", {}))),
                    str(r.get("expect", "holds")),
                    r.get("xfail"),
                    str(r.get("note", "")),
                )
            )
        else:
            out.append(RegressionCase(path.stem, path, sc, "", {}))
    return out


# ============================================================================ the whole set

#: the default battery of :func:`check_all`: (property, keyword arguments)
DEFAULT_BATTERY: tuple[tuple[Callable[..., PropertyResult], dict[str, Any]], ...] = (
    *((admissibility, {"heuristic": h}) for h in ADMISSIBLE),
    *((consistency, {"heuristic": h}) for h in CONSISTENT),
    (free_value, {}),
    *((optimality, {"heuristic": h}) for h in OPTIMAL),
    *(
        (band, {"anchor": a, "epsilon": e, "kind": k, "reopen": True, "seed": 1})
        for a in ("dp", "st")
        for e in (1.1, 1.5)
        for k in BAND_KINDS
    ),
    *((admissible_mix, {"kind": k, "reopen": True, "seed": 1}) for k in MIX_KINDS),
    *((weighted, {"weight": w, "reopen": r}) for w in (1.2, 2.0) for r in (True, False)),
    *((wander, {"kind": k, "seed": 1}) for k in WANDER_KINDS),
    *((start_certificate, {"anchor": a, "epsilon": e}) for a in ("dp", "st") for e in (1.0, 1.5)),
    *((learned, {"anchor": a, "epsilon": e}) for a in ("dp", "st") for e in (1.1, 1.5)),
    *((learned_rollout, {"anchor": a}) for a in ("dp", "st")),
)


#: the properties by name (as in :attr:`PropertyResult.name` and regression replays)
PROPERTIES: dict[str, Callable[..., PropertyResult]] = {
    "admissibility": admissibility,
    "consistency": consistency,
    "free_value": free_value,
    "optimality": optimality,
    "band": band,
    "admissible_mix": admissible_mix,
    "weighted": weighted,
    "budgeted": budgeted,
    "wander": wander,
    "start_certificate": start_certificate,
    "learned": learned,
    "learned_rollout": learned_rollout,
}


def replay(case: RegressionCase, source: Source | None = None) -> PropertyResult:
    """Run a regression case's property with its parameters (on ``source`` if given)."""
    return PROPERTIES[case.property](source or case.scenario, **case.params)


def check_all(
    source: Source,
    battery: Iterable[tuple[Callable[..., PropertyResult], dict[str, Any]]] = DEFAULT_BATTERY,
) -> list[PropertyResult]:
    """Every property of ``battery`` on one scenario, sharing its planning instance."""
    inst = instance(source)
    return [fn(inst, **kw) for fn, kw in battery]


__all__ = [
    "ADMISSIBLE",
    "ANCHORS",
    "PROPERTIES",
    "REGRESSION_SCHEMA",
    "RegressionCase",
    "load_regressions",
    "replay",
    "save_regression",
    "BAND_KINDS",
    "CONSISTENT",
    "DEFAULT_BATTERY",
    "MIX_KINDS",
    "OPTIMAL",
    "PropertyResult",
    "admissibility",
    "admissible_mix",
    "admissible_mix_table",
    "band",
    "band_table",
    "budgeted",
    "check_all",
    "consistency",
    "free_value",
    "instance",
    "learned",
    "learned_rollout",
    "optimal_path_layers",
    "optimality",
    "plan_problems",
    "ratio",
    "start_certificate",
    "weighted",
    "WANDER_KINDS",
    "wander",
    "wander_table",
]

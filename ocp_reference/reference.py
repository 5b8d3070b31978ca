"""Continuous references for plans: the OCP seeded by a plan, its exact cost and its report.

Usage::

    ref = compute_reference(scenario)          # seeded by the optimal h_DP plan
    ref.reference_cost <= ref.plan_cost + ref.tolerance
    refs = refinement_series(scenario)         # refine = 1, 2, 4

The number reported as ``reference_cost`` is the **exact** cost (the single-source model,
:func:`sbomp.model.dissipated_energy_np`) of the trajectory IPOPT returns, plus the lane-change
costs and the terminal cost of its end (the exact cost of its obstacle-free tail, or the
closed-form bound). It is the cost of a concrete continuous trajectory, which the independent
checker re-checks. Why it is (up to ``tolerance``) a lower bound of the plan's cost:

1. The plan is a feasible point of the OCP (every constraint is read off it; reported as
   ``seed_violation``, 0 up to the 1e-6 s traffic-light margin) and the OCP's objective there
   is the plan's cost (``seed_objective``, equal to 1e-9): the drive/regen split is exact on
   lattice steps, and the tail at the seed's end is the lattice V_free path itself (the
   ``bound`` terminal is below V_free instead).
2. IPOPT, started at the plan, returns a point whose objective ``relaxed_cost`` is at most
   that (a local solver; this is checked, not assumed).
3. The objective is below the exact cost of every trajectory (the split relaxation, see
   :mod:`ocp_reference.ocp`): ``reference_cost = relaxed_cost + relaxation_gap`` with
   ``0 <= relaxation_gap <= relaxation_bound`` (a priori, :func:`~ocp_reference.ocp.
   relaxation_bound`: tens of joules at the default lattice; the exact gap is a few joules).

Hence ``relaxed_cost <= plan_cost`` and ``reference_cost <= plan_cost + tolerance`` with
``tolerance = relaxation_bound + 1e-7 plan_cost`` [J] (the relative part for IPOPT's
tolerances and rounding).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from ocp_reference.ocp import (
    IPOPT_OPTIONS,
    LongitudinalOCP,
    OCPOptions,
    OCPSolution,
    relaxation_bound,
    terminal_bound,
)
from ocp_reference.structure import (
    LIGHT_MARGINS,
    LIGHT_PAST,
    Change,
    Structure,
    apply_change,
    build_structure,
    changes,
    lights_valid,
    plausible,
    with_lights,
    with_steps,
)
from ocp_reference.trajectory import Trajectory, simulate, trajectory_from_plan
from sbomp.model import dissipated_energy_np
from sbomp.plan import PLAN_SCHEMA, Plan
from sbomp.planner import PlanningInstance
from sbomp.scenario import Scenario

REFERENCE_KIND = "ocp_reference/1"
#: relative part of ``tolerance`` (IPOPT's tolerances, rounding)
REL_TOLERANCE = 1e-7
#: ``solver_status`` of a scenario whose seed plan is empty (nothing was solved)
NO_SEED = "no_seed_plan"


@dataclass(frozen=True)
class Candidate:
    """One solved structure of an enumeration (costs in J; inf when not solved)."""

    label: str
    solver_status: str
    reference_cost: float
    iterations: int
    solve_seconds: float


@dataclass(frozen=True)
class Reference:
    """A continuous reference for one scenario and seed plan (see the module docstring)."""

    scenario: str
    status: str  # plan-schema status: optimal (IPOPT converged) | infeasible | budget
    solver_status: str  # IPOPT's return status (or why no solve happened)
    refine: int
    dt: float
    plan_cost: float
    plan_terminal_cost: float
    reference_cost: float = math.inf
    relaxed_cost: float = math.inf
    terminal_cost: float = math.inf
    iterations: int = 0
    solve_seconds: float = 0.0
    build_seconds: float = 0.0
    total_seconds: float = 0.0
    relaxation_gap: float = math.inf
    relaxation_bound: float = math.inf
    seed_shortfall: float = 0.0
    seed_objective: float = math.nan
    seed_violation: float = math.nan
    light_margin: float = LIGHT_MARGINS[0]
    terminal: str = "goal"
    trajectory: Trajectory | None = None
    tail: Trajectory | None = None
    choice: str = "seed"
    candidates: tuple[Candidate, ...] = ()
    message: str = ""
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def gap(self) -> float:
        """(plan_cost - reference_cost) / plan_cost: the plan's excess over the reference."""
        if not (math.isfinite(self.reference_cost) and math.isfinite(self.plan_cost)):
            return math.nan
        return (self.plan_cost - self.reference_cost) / self.plan_cost

    @property
    def tolerance(self) -> float:
        """Tolerance [J] of ``reference_cost <= plan_cost`` (see the module docstring)."""
        if not math.isfinite(self.plan_cost):
            return math.nan
        return self.relaxation_bound + REL_TOLERANCE * abs(self.plan_cost)

    @property
    def ok(self) -> bool:
        return self.status == "optimal"

    def to_dict(self) -> dict[str, Any]:
        """The reference file: a `sbomp.plan/1` object (checkable in continuous mode) plus the
        reference's own fields."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        states: list[dict[str, Any]] = []
        actions: list[dict[str, Any]] = []
        if self.trajectory is not None and self.ok:
            st, ac = self.trajectory.states_actions()
            states = [
                {"t": x.t, "s": x.s, "v": x.v, "lane": x.lane, "to_lane": x.to_lane} for x in st
            ]
            actions = [{"a": x.a, "lane_change": x.lane_change} for x in ac]
        out: dict[str, Any] = {
            "schema": PLAN_SCHEMA,
            "kind": REFERENCE_KIND,
            "scenario": self.scenario,
            "status": self.status,
            "solver_status": self.solver_status,
            "message": self.message,
            "cost": num(self.reference_cost),
            "lower_bound": num(self.relaxed_cost),
            "heuristic": "ocp",
            "epsilon": 1.0,
            "control_dt": self.dt / self.refine,
            "dt": self.dt,
            "refine": self.refine,
            "checks": self.options.get("checks", "planner"),
            "terminal": self.terminal,
            "terminal_cost": num(self.terminal_cost) if self.terminal != "goal" else 0.0,
            "reference_cost": num(self.reference_cost),
            "relaxed_cost": num(self.relaxed_cost),
            "plan_cost": num(self.plan_cost),
            "plan_terminal_cost": num(self.plan_terminal_cost),
            "gap": num(self.gap),
            "tolerance": num(self.tolerance),
            "tolerances": {
                "relaxation_gap": num(self.relaxation_gap),
                "relaxation_bound": num(self.relaxation_bound),
                "relative": REL_TOLERANCE,
                "ipopt_tol": IPOPT_OPTIONS["tol"],
                "constr_viol_tol": IPOPT_OPTIONS["constr_viol_tol"],
                "light_margin_s": self.light_margin,
                "light_past_m": LIGHT_PAST,
                "seed_shortfall_m": self.seed_shortfall,
                "seed_violation": num(self.seed_violation),
            },
            "seed_objective": num(self.seed_objective),
            "iterations": self.iterations,
            "solve_seconds": self.solve_seconds,
            "build_seconds": self.build_seconds,
            "total_seconds": self.total_seconds,
            "casadi_version": ca.CasadiMeta.version(),
            "choice": self.choice,
            "candidates": [
                {
                    "label": c.label,
                    "solver_status": c.solver_status,
                    "reference_cost": num(c.reference_cost),
                    "iterations": c.iterations,
                    "solve_seconds": c.solve_seconds,
                }
                for c in self.candidates
            ],
            "options": dict(self.options),
            "states": states,
            "actions": actions,
            "stats": {"iterations": self.iterations, "seconds": self.total_seconds},
        }
        if self.tail is not None and self.ok:
            out["tail"] = {
                "control_dt": self.tail.h,
                "states": [
                    {"t": float(t), "s": float(s), "v": float(v)}
                    for t, s, v in zip(self.tail.t, self.tail.s, self.tail.v, strict=True)
                ],
                "actions": [{"a": float(a)} for a in self.tail.a],
            }
        return out


# ------------------------------------------------------------------------------ helpers


def free_path(inst: PlanningInstance, s: float, v: float, t: float, lane: int) -> Trajectory:
    """The lattice V_free path [planner steps] from the lattice state (s, v) to the goal."""
    L = inst.lattice
    vfree = inst.free_cost_to_go()
    j = int(round((s - L.s_base) / L.ds))
    k = int(round(v / L.dv))
    acc: list[float] = []
    while j < L.j_goal:
        best, arg = math.inf, None
        for col in range(L.m_hi - L.m_lo + 1):
            m = L.m_lo + col
            k1 = k + m
            if k1 < 0 or k1 >= L.n_k:
                continue
            j1 = j + 2 * k + m
            if j1 == j or k1 > L.kcap_relaxed[j1]:
                continue
            c = L.cost_table[k, col] + vfree[j1, k1]
            if c < best:
                best, arg = c, (m, j1, k1)
        if arg is None:
            raise ValueError(f"no obstacle-free way to the goal from s = {s}, v = {v}")
        acc.append(arg[0] * L.da)
        j, k = arg[1], arg[2]
    a = np.array(acc, dtype=np.float64)
    ss, vv = simulate(s, v, a, L.dt)
    lanes = np.full(a.size + 1, lane, dtype=np.int64)
    return Trajectory(t, L.dt, ss, vv, a, lanes, lanes.copy(), np.zeros(a.size, dtype=np.int64))


def exact_running_cost(traj: Trajectory, sc: Scenario) -> float:
    """Exact dissipated energy of a trajectory [J] plus its lane-change costs."""
    if traj.n == 0:
        return 0.0
    steps = dissipated_energy_np(traj.v[:-1], traj.a, traj.h, sc.vehicle)
    lc = sc.planning.lane_change_cost * float(np.count_nonzero(traj.lane_change))
    return float(np.sum(steps)) + lc


def _status(sol: OCPSolution) -> str:
    if sol.success:
        return "optimal"
    if "Infeasible" in sol.solver_status or "Restoration" in sol.solver_status:
        return "infeasible"
    return "budget"


@dataclass(frozen=True)
class _Evaluated:
    structure: Structure
    solution: OCPSolution
    reference_cost: float
    terminal_cost: float
    relaxation_bound: float


def _evaluate(sc: Scenario, st: Structure, sol: OCPSolution, opt: OCPOptions) -> _Evaluated:
    traj = sol.trajectory
    running = exact_running_cost(traj, sc)
    bound = relaxation_bound(traj.a, traj.h, sc.vehicle, opt.quadrature)
    if st.goal:
        terminal = 0.0
    elif sol.tail is not None:
        terminal = exact_running_cost(sol.tail, sc)
        bound += relaxation_bound(sol.tail.a, sol.tail.h, sc.vehicle, opt.quadrature)
    else:
        terminal, _ = terminal_bound(st.s_goal - float(traj.s[-1]), float(traj.v[-1]), sc.vehicle)
    cost = running + terminal if sol.success else math.inf
    return _Evaluated(st, sol, cost, terminal, bound)


def _solve(
    sc: Scenario,
    st: Structure,
    opt: OCPOptions,
    guess: Trajectory | None = None,
    tail_guess: Trajectory | None = None,
    audit_seed: bool = False,
) -> tuple[_Evaluated, float, float]:
    """Solve one structure; with ``audit_seed`` also return the OCP's objective [J] and its
    largest constraint violation at the seed itself (else nan, nan)."""
    seed_obj = seed_viol = math.nan
    for margin in LIGHT_MARGINS:
        st = replace(st, light_margin=margin)
        ocp = LongitudinalOCP(sc, st, opt)
        if audit_seed and margin == LIGHT_MARGINS[0]:
            tail_seed = st.tail.seed if (st.tail is not None and ocp.tail is not None) else None
            seed_obj = ocp.objective_at(st.seed, tail_seed)
            seed_viol = ocp.constraint_violation(st.seed, tail_seed)
        sol = ocp.solve(guess, tail_guess)
        if not sol.success or lights_valid(sc, sol.trajectory):
            break
    return _evaluate(sc, st, sol, opt), seed_obj, seed_viol


def _search_steps(f: Any, n0: int, f0: float, lo: int, hi: int, budget: int) -> None:
    """Pattern search over the step count: from ``n0`` (cost ``f0``) move by doubling steps in
    the improving direction, then halve the step; ``f(n)`` is evaluated at most ``budget``
    times (it records what it solves)."""
    seen: dict[int, float] = {n0: f0}

    def cost(n: int) -> float:
        if n < lo or n > hi:
            return math.inf
        if n not in seen:
            if len(seen) > budget:
                return math.inf
            seen[n] = f(n)
        return seen[n]

    best_n, best = n0, f0
    down, up = cost(n0 - 1), cost(n0 + 1)
    if not min(down, up) < best:
        return
    d = -1 if down <= up else 1
    best_n, best = n0 + d, min(down, up)
    step = 2
    while cost(best_n + d * step) < best:  # expand
        best_n += d * step
        best = seen[best_n]
        step *= 2
    step //= 2
    while step >= 1:  # contract
        moved = False
        for n in (best_n - step, best_n + step):
            if cost(n) < best:
                best_n, best, moved = n, seen[n], True
                break
        if not moved:
            step //= 2


def _enumerate(
    sc: Scenario,
    seed: Trajectory,
    st: Structure,
    opt: OCPOptions,
    first: _Evaluated,
    budget: EnumerationBudget,
) -> list[_Evaluated]:
    """The seed's structure (already solved: ``first``), its changes and, for a goal-reaching
    seed, other step counts of each (:func:`_search_steps`)."""
    i_horizon = max(1, math.ceil(sc.planning.horizon_t / sc.planning.dt - 1e-9))
    out: list[_Evaluated] = []
    for change in [None, *changes(sc, st, budget.max_candidates)]:
        base = first if change is None else _solve(sc, apply_change(st, change), opt)[0]
        out.append(base)
        if not st.goal or budget.max_step_solves <= 0:
            continue

        def solve_steps(n: int, change: Change | None = change) -> float:
            traj = with_steps(seed, n)
            if traj is None:
                return math.inf
            try:
                st_n, _ = build_structure(sc, traj, refine=st.refine, goal=True, checks=st.checks)
            except ValueError:  # the cut or continued seed breaks a light or a ban
                return math.inf
            st_n = with_lights(st_n, st.lights)
            if change is not None:
                st_n = apply_change(st_n, change)
            st_n = replace(st_n, label=f"{change.label if change else 'seed'}; {n} steps")
            if not plausible(sc, st_n):
                return math.inf
            res = _solve(sc, st_n, opt)[0]
            out.append(res)
            return res.reference_cost

        _search_steps(
            solve_steps, seed.n, base.reference_cost, 1, i_horizon, budget.max_step_solves
        )
    return out


# ---------------------------------------------------------------------------- the API


@dataclass(frozen=True)
class EnumerationBudget:
    """What :func:`compute_reference` with ``enumerate_combinations`` may solve: up to
    ``max_candidates`` other light windows and vehicle orders and, for each, at most
    ``max_step_solves`` solves of the pattern search over step counts."""

    max_candidates: int = 8
    max_step_solves: int = 12


class WarmStart(NamedTuple):
    """The OCP's starting point: the trajectory and the time-horizon tail (None: the seed
    plan's, refined, and the seed's tail)."""

    trajectory: Trajectory | None = None
    tail: Trajectory | None = None


def seed_plan(sc: Scenario, inst: PlanningInstance | None = None) -> tuple[Plan, PlanningInstance]:
    """The default seed: the optimal plan of A* with h_DP."""
    inst = inst or PlanningInstance(sc)
    return inst.plan("dp"), inst


def compute_reference(
    sc: Scenario,
    plan: Plan | None = None,
    *,
    refine: int = 1,
    enumerate_combinations: bool = False,
    budget: EnumerationBudget = EnumerationBudget(),  # noqa: B008 - frozen
    options: OCPOptions | None = None,
    instance: PlanningInstance | None = None,
    warm_start: WarmStart = WarmStart(),  # noqa: B008 - immutable
) -> Reference:
    """The continuous reference of ``sc`` for the lane sequence of ``plan`` (default: the
    optimal h_DP plan), with ``refine`` control intervals per planner step.

    With ``enumerate_combinations``, up to ``budget.max_candidates`` other light windows and
    vehicle orders (:func:`ocp_reference.structure.changes`) are solved too and, for a seed
    that reaches the goal, other step counts for each of them (a pattern search of at most
    ``budget.max_step_solves`` solves each); the cheapest converged candidate is kept.
    Failures are results: ``status`` is then ``infeasible`` or ``budget`` and
    ``solver_status`` IPOPT's status. ``warm_start`` overrides the starting point (default:
    the plan, refined).
    """
    t_all = time.perf_counter()
    opt = options or OCPOptions()
    inst = instance
    if plan is None:
        plan, inst = seed_plan(sc, inst)
    dt = sc.planning.dt
    opts = {
        "quadrature": opt.quadrature,
        "terminal": opt.terminal,
        "checks": opt.checks,
        "enumerate": enumerate_combinations,
        "max_candidates": budget.max_candidates,
        "max_step_solves": budget.max_step_solves,
        "seed": plan.heuristic,
    }
    base: dict[str, Any] = {"scenario": sc.name, "refine": refine, "dt": dt, "options": opts}
    if not plan.states or len(plan.states) < 2 or not math.isfinite(plan.cost):
        return Reference(
            status="infeasible",
            solver_status=NO_SEED,
            plan_cost=math.inf,
            plan_terminal_cost=math.inf,
            message=f"{sc.name}: the seed plan has status {plan.status!r}; nothing to refer to",
            **base,
        )
    seed = trajectory_from_plan(plan)
    if abs(seed.h - dt) > 1e-9:
        raise ValueError(f"plan: its step {seed.h} s is not the scenario's dt {dt} s")
    s_goal = sc.ego.s + sc.planning.horizon_s
    goal = bool(seed.s[-1] >= s_goal - 1e-9)
    tail_seed = None
    plan_terminal = 0.0
    if not goal:
        inst = inst or PlanningInstance(sc)
        running = exact_running_cost(seed, sc)
        plan_terminal = plan.cost - running
        if opt.terminal == "tail":
            last = plan.states[-1]
            tail_seed = free_path(inst, last.s, last.v, last.t, last.lane)
    try:
        st, shortfall = build_structure(
            sc, seed, refine=refine, goal=goal, tail=tail_seed, checks=opt.checks
        )
    except ValueError as e:
        return Reference(
            status="infeasible",
            solver_status="invalid_seed",
            plan_cost=plan.cost,
            plan_terminal_cost=plan_terminal,
            message=f"{sc.name}: {e}",
            **base,
        )
    terminal = "goal" if goal else opt.terminal
    first, seed_objective, seed_violation = _solve(
        sc, st, opt, warm_start.trajectory, warm_start.tail, audit_seed=True
    )
    results = [first]
    if enumerate_combinations:
        results = _enumerate(sc, seed, st, opt, first, budget)
    fields = {
        "plan_cost": plan.cost,
        "plan_terminal_cost": plan_terminal,
        "seed_shortfall": shortfall,
        "seed_objective": seed_objective,
        "seed_violation": seed_violation,
        "terminal": terminal,
        **base,
    }
    return _best_reference(sc, results, fields, t_all)


def _best_reference(
    sc: Scenario, results: list[_Evaluated], fields: dict[str, Any], t_all: float
) -> Reference:
    """The reference of the cheapest converged candidate of ``results`` (else the seed's), with
    every candidate listed; ``fields``: the seed's figures and the run's options; ``t_all``:
    the run's start (``time.perf_counter``)."""
    best = min(results, key=lambda r: r.reference_cost)
    if not math.isfinite(best.reference_cost):
        best = results[0]
    sol = best.solution
    status = _status(sol)
    candidates = tuple(
        Candidate(
            r.structure.label,
            r.solution.solver_status,
            r.reference_cost,
            r.solution.iterations,
            r.solution.solve_seconds,
        )
        for r in results
    )
    relaxed = sol.objective if status == "optimal" else math.inf
    cost = best.reference_cost if status == "optimal" else math.inf
    message = ""
    if status != "optimal":
        message = (
            f"{sc.name}: IPOPT ended with {sol.solver_status} after {sol.iterations} iterations"
        )
    return Reference(
        status=status,
        solver_status=sol.solver_status,
        reference_cost=cost,
        relaxed_cost=relaxed,
        terminal_cost=best.terminal_cost,
        iterations=sum(r.solution.iterations for r in results),
        solve_seconds=sum(r.solution.solve_seconds for r in results),
        build_seconds=sum(r.solution.build_seconds for r in results),
        total_seconds=time.perf_counter() - t_all,
        relaxation_gap=cost - relaxed if status == "optimal" else math.inf,
        relaxation_bound=best.relaxation_bound,
        light_margin=best.structure.light_margin,
        trajectory=sol.trajectory,
        tail=sol.tail,
        choice=best.structure.label,
        candidates=candidates,
        message=message,
        **fields,
    )


def refinement_series(
    sc: Scenario,
    plan: Plan | None = None,
    ks: tuple[int, ...] = (1, 2, 4),
    options: OCPOptions | None = None,
) -> list[Reference]:
    """References for increasing ``refine``, each warm-started from the previous solution
    (refined), so that the local solver follows the nested control spaces."""
    inst = None
    if plan is None:
        plan, inst = seed_plan(sc)
    out: list[Reference] = []
    warm = WarmStart()
    k_prev = 1
    for k in ks:
        if out and out[-1].ok and out[-1].trajectory is not None:
            if k % k_prev:
                raise ValueError(f"refine: {k} is not a multiple of {k_prev}")
            warm = WarmStart(out[-1].trajectory.refined(k // k_prev), out[-1].tail)
        ref = compute_reference(sc, plan, refine=k, options=options, instance=inst, warm_start=warm)
        out.append(ref)
        k_prev = k
    return out

"""Receding-horizon simulation: drive the planner the way a car would.

Each cycle, at the current time ``t`` and ego state:

1. **Situation.** A new scenario is built: the ego at its executed state (``t``, ``s``, ``v``,
   lane), the same road, lights (absolute times), vehicle and planning settings, and the same
   receding window (``horizon_s`` ahead of the ego, ``horizon_t`` from ``t``). What the
   planner is told about the other vehicles is its *prediction*:

   * ``prediction_noise = 0`` (default): the scenario's own predictions, which are also the
     truth. Constant-acceleration vehicles are re-anchored at ``t`` (their true station and
     speed at ``t``, the same acceleration; a stopped one stands); sampled vehicles keep their
     samples (absolute times).
   * ``prediction_noise = SIGMA > 0``: the planner sees every vehicle as moving at constant
     velocity from a noisy estimate of its current state: station + N(0, (SIGMA * 1 s)^2),
     speed + N(0, SIGMA^2) [m/s] (clamped at 0), in the lane it occupies (the lane it is
     heading to while it changes lanes). The truth still follows the scenario, so safety is
     no longer guaranteed: that is what the option measures.

2. **Plan** with the chosen heuristic over the window.

3. **Execute** the first ``replan_every`` seconds of the plan: any period > 0, also below
   ``dt`` (then the loop replans from the exact, off-lattice state it reached: the plan's
   motion, constant acceleration within a step, cut at the period; :mod:`sbomp.replan`).
   Lane changes are executed to completion before replanning (a replan never starts
   mid-change), so the planner's start state is never mid-change; a cut that would end above
   a speed limit runs to the end of its step. Before a segment is executed it is *admitted*:
   safe by the prediction at every safety instant of the scenario (``t0 + n dt/substeps``)
   it spans; a plan whose segment is not is replaced by one planned on the strict check grid
   (``substeps`` refined so that those instants are the plan's own:
   :func:`sbomp.replan.schedule`). When a replan finds no plan, the rest of the previous plan
   is executed (it is still safe against the predictions it was made for); when none is
   left, the car brakes as hard as allowed (recorded as a fallback).

The loop stops when the ego reaches the original goal station ``s0 + horizon_s``
(``goal``), when ``duration`` has elapsed (``duration``), or at once when there is no safe
plan from the start (``infeasible``: nothing is executed).

The result: the executed trajectory and its energy (the sum of the executed steps' dissipated
energy from :mod:`sbomp.model`, lane-change costs included), travel time, distance, minimum
gap and safety margin to the other vehicles' *true* motion (a negative margin is a ``safety``
violation), and the violations the independent checker (``verification.checker.check_plan``,
passed in as ``check``: the command line and the tests do) finds in the executed trajectory
against the truth: dynamics, lattice, lane changes, bans, safety, lights, speed limits, and
the energy recomputed independently. The truth frame is the original scenario with the goal at the
executed end station (``horizon_s = s_end - s0``) and ``horizon_t = T + horizon_t`` (T the
executed travel time: long enough that the hindsight plan reaches the goal station too); the
checker's ``horizon`` rule is not applied (a closed loop may stand at its final station).

With a period that is a whole number of steps the executed trajectory is a lattice plan
(``sbomp.plan/1``, checked in lattice mode); otherwise it is off the lattice and is checked
in the timed continuous mode (``check_timed``: ``verification.checker.check_timed_plan``) and
saved as ``sbomp.trajectory/1``.

The **hindsight optimum** is one plan over that whole frame with the true motion known in
advance (A* with h_ST, exact). With a whole-step period the closed-loop trajectory lies on the
same lattice (replanned starts are lattice states) and is a feasible path of that frame, so
``hindsight cost <= closed-loop energy`` and ``energy / hindsight`` >= 1 is the price of
replanning with a receding horizon (and of noisy predictions). Off the lattice (a shorter
period) the ratio may fall below 1: the continuous motion can beat the lattice's optimum.

Each cycle's planning wall time (tables and search, a strict replan included) is recorded;
:meth:`SimulationResult.cycle_ms` gives its p50 / p95 / max.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sbomp.plan import Plan, PlanAction, PlanState
from sbomp.scenario import EgoState, OtherVehicle, Scenario

#: kinds of checker violations that are not failures of a closed loop (see the module doc)
IGNORED_CHECKS = ("horizon",)


@dataclass(frozen=True)
class SimulationOptions:
    """Options of :func:`simulate` (times in s, noise in m/s)."""

    replan_every: float = 1.0
    duration: float = 60.0
    heuristic: str = "st"
    epsilon: float = 1.1
    anchor: str = "st"
    checkpoint: str | None = None
    prediction_noise: float = 0.0
    seed: int = 0
    reopen: bool = True
    max_seconds: float = 30.0
    hindsight: bool = True
    #: reuse the start-free tables across cycles (False: rebuild everything, the baseline)
    reuse: bool = True
    #: h_ST over the first ``st_window`` seconds only, V_free after (``--heuristic st``;
    #: exact plans, :func:`sbomp.replan.windowed_st`); None: the full h_ST; ``"auto"``: half
    #: the time horizon when the period is below dt and the heuristic is st, else None
    st_window: float | str | None = "auto"

    def window(self, planning: Any) -> float | None:
        """The h_ST window [s] of a loop on ``planning`` (``st_window`` resolved)."""
        if self.st_window == "auto":
            below = self.heuristic == "st" and self.replan_every < planning.dt - 1e-9
            return 0.5 * planning.horizon_t if below else None
        return None if self.st_window is None else float(self.st_window)

    def validate(self) -> None:
        """Raise ValueError naming the option for bad values."""
        if not (
            isinstance(self.replan_every, int | float)
            and math.isfinite(self.replan_every)
            and self.replan_every > 0
        ):
            raise ValueError(
                f"--replan-every: must be a finite number of seconds > 0, got {self.replan_every}"
            )
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"--duration: must be > 0, got {self.duration}")
        if not (self.prediction_noise >= 0 and math.isfinite(self.prediction_noise)):
            raise ValueError(f"--prediction-noise: must be >= 0, got {self.prediction_noise}")
        if self.epsilon < 1:
            raise ValueError(f"--epsilon: must be >= 1, got {self.epsilon}")
        if self.st_window not in (None, "auto"):
            w = self.st_window
            if not (isinstance(w, int | float) and math.isfinite(w) and w > 0):
                raise ValueError(f"--st-window: must be > 0 seconds, got {self.st_window}")
            if self.heuristic != "st":
                raise ValueError(
                    f"--st-window: applies to --heuristic st only, got {self.heuristic!r}"
                )


@dataclass
class Cycle:
    """One planning cycle: where it started, what the planner returned, what was executed."""

    index: int
    t: float
    s: float
    v: float
    lane: int
    status: str
    plan_cost: float | None
    lower_bound: float | None
    expanded: int
    generated: int
    search_seconds: float
    build_seconds: float
    steps_executed: int
    executed_energy: float
    fallback: str = ""
    plan_states: tuple[PlanState, ...] = ()
    #: the cycle's planning wall time [s]: instance, tables, search, a strict replan
    plan_seconds: float = 0.0
    #: seconds of motion executed
    duration: float = 0.0
    #: the plan was made on the strict check grid (its first segment was not admitted)
    strict: bool = False
    #: of ``plan_seconds``, the lattice and V_free [s] (what the reused tables shorten)
    base_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("plan_states")
        return d


@dataclass
class SimulationResult:
    """The closed loop's outcome (energies in J, times in s, distances in m)."""

    scenario: str
    options: SimulationOptions
    status: str  # goal | duration | infeasible
    cycles: list[Cycle]
    executed: Plan
    truth: Scenario
    energy: float
    travel_time: float
    distance: float
    min_gap: float | None
    min_margin: float | None
    violations: list[dict[str, Any]] = field(default_factory=list)
    hindsight: Plan | None = None
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: the tables' reuse counts (:class:`sbomp.replan.ReuseCounts`, as a dict)
    reuse: dict[str, Any] = field(default_factory=dict)
    #: the executed trajectory is off the lattice (a period that is not a whole step)
    timed: bool = False

    @property
    def hindsight_cost(self) -> float | None:
        h = self.hindsight
        return h.cost if h is not None and h.states and math.isfinite(h.cost) else None

    @property
    def ratio(self) -> float | None:
        """Closed-loop energy / hindsight optimum (>= 1)."""
        hc = self.hindsight_cost
        return self.energy / hc if hc and self.executed.actions else None

    @property
    def safe(self) -> bool:
        return not self.violations

    def cycle_ms(self) -> dict[str, float | int | None]:
        """Per-cycle planning wall time [ms]: p50, p95, max (None without cycles), and the
        number of cycles and of strict replans."""
        ms = np.array([1e3 * c.plan_seconds for c in self.cycles])
        pct = (lambda q: float(np.percentile(ms, q))) if ms.size else (lambda q: None)
        return {
            "p50": pct(50),
            "p95": pct(95),
            "max": float(ms.max()) if ms.size else None,
            "cycles": int(ms.size),
            "strict": sum(c.strict for c in self.cycles),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe log: options, per-cycle records, the result and the hindsight comparison."""

        def num(x: float | None) -> float | None:
            return float(x) if x is not None and math.isfinite(x) else None

        h = self.hindsight
        return {
            "schema": "sbomp.simulation/1",
            "scenario": self.scenario,
            "options": dataclasses.asdict(self.options),
            "status": self.status,
            "energy": num(self.energy),
            "travel_time": num(self.travel_time),
            "distance": num(self.distance),
            "min_gap": num(self.min_gap),
            "min_margin": num(self.min_margin),
            "safe": self.safe,
            "violations": self.violations,
            "hindsight": None
            if h is None
            else {
                "status": h.status,
                "cost": num(h.cost),
                "expanded": int(h.stats.get("expanded", 0)),
                "travel_time": num(h.states[-1].t - h.states[0].t) if h.states else None,
            },
            "ratio": num(self.ratio),
            "cycle_ms": self.cycle_ms(),
            "reuse": dict(self.reuse),
            "cycles": [c.to_dict() for c in self.cycles],
            "executed": self.executed.to_dict(),
            "notes": list(self.notes),
            "seconds": self.seconds,
        }


# ----------------------------------------------------------------------------- situation


def true_state(o: OtherVehicle, t: float, t0: float) -> tuple[float, float, tuple[int, ...]]:
    """Station [m], speed [m/s] and occupied lanes of vehicle ``o`` at time ``t`` (truth)."""
    from sbomp.prediction import position_at

    s, lanes = position_at(o, t, t0)
    if not o.sampled:
        tau = max(t - t0, 0.0)
        v = max(o.v + o.a * tau, 0.0)
    else:
        h = 1e-3
        s1, _ = position_at(o, t + h, t0)
        v = max((s1 - s) / h, 0.0)
    return s, v, lanes


def situation(
    truth: Scenario, ego: PlanState, rng: np.random.Generator | None, noise: float
) -> Scenario:
    """The scenario the planner solves at ``ego.t`` (see the module doc)."""
    t, t0 = ego.t, truth.ego.t
    others = []
    for o in truth.others:
        if noise <= 0.0:
            if o.sampled:
                others.append(o)
                continue
            s, v, _ = true_state(o, t, t0)
            a = o.a if v > 0.0 else 0.0
            others.append(replace(o, s=s, v=v, a=a))
            continue
        assert rng is not None
        s, v, lanes = true_state(o, t, t0)
        if len(lanes) > 1:
            _, _, ahead = true_state(o, t + truth.planning.dt, t0)
            lanes = ahead if len(ahead) == 1 else lanes
        s_obs = s + noise * float(rng.standard_normal())
        v_obs = max(v + noise * float(rng.standard_normal()), 0.0)
        others.append(OtherVehicle(o.id, o.length, max(lanes), s_obs, v_obs, 0.0))
    return replace(
        truth,
        name=f"{truth.name}@t={t:g}",
        ego=EgoState(lane=ego.lane, s=ego.s, v=ego.v, t=t),
        others=tuple(others),
    )


# ----------------------------------------------------------------------------- the loop


def _plan(
    sc: Scenario, opt: SimulationOptions, tables: Any, diagnose: bool = False
) -> tuple[Plan, float]:
    """(plan, table/lattice build seconds) of one cycle (``tables``: the loop's
    :class:`sbomp.replan.CycleTables`)."""
    from sbomp.planner import SearchOptions

    t = time.perf_counter()
    inst = tables.instance(sc)
    options = SearchOptions(reopen=opt.reopen, max_seconds=opt.max_seconds)
    window = opt.window(sc.planning)
    if window is not None:
        plan = _plan_windowed(inst, opt, window, options, diagnose, tables)
        build = time.perf_counter() - t - float(plan.stats.get("seconds", 0.0))
        tables.base_seconds += inst.build_seconds["lattice"] + inst.build_seconds.get("dp", 0.0)
        return plan, build
    plan = inst.plan(
        opt.heuristic,
        epsilon=opt.epsilon,
        anchor=opt.anchor,
        options=options,
        checkpoint=opt.checkpoint,
        diagnose=diagnose,
    )
    build = time.perf_counter() - t - float(plan.stats.get("seconds", 0.0))
    tables.base_seconds += inst.build_seconds["lattice"] + inst.build_seconds.get("dp", 0.0)
    return plan, build


def _plan_windowed(
    inst: Any, opt: SimulationOptions, window: float, options: Any, diagnose: bool, tables: Any
) -> Plan:
    """A* with the windowed h_ST (:func:`sbomp.replan.windowed_st`) and at most
    :data:`~sbomp.replan.WINDOW_EXPANSIONS` expansions; past them, A* with the full h_ST (both
    exact: the first search's work is the price of the window where it is blind), which the
    next :data:`~sbomp.replan.WINDOW_RETRY` cycles then use at once."""
    from sbomp.heuristics import spatiotemporal_cost_to_go
    from sbomp.replan import WINDOW_EXPANSIONS, WINDOW_RETRY, windowed_st

    L = inst.lattice
    layers = max(1, int(math.floor(window / L.dt + 1e-9)))
    if tables.full_st_cycles > 0:
        tables.full_st_cycles -= 1
        return inst.plan("st", options=options, diagnose=diagnose)  # type: ignore[no-any-return]
    vfree = inst.free_cost_to_go()
    t = time.perf_counter()
    inst.seed_table("st", windowed_st(L, vfree, layers), time.perf_counter() - t)
    capped = replace(options, max_expansions=min(WINDOW_EXPANSIONS, options.max_expansions))
    plan = inst.plan("st", options=capped, diagnose=diagnose)
    if layers >= L.i_horizon or plan.status != "budget":
        return plan  # type: ignore[no-any-return]
    if int(plan.stats.get("expanded", 0)) < capped.max_expansions:
        return plan  # type: ignore[no-any-return]  # the time budget, not the window's
    tables.full_st_cycles = WINDOW_RETRY
    t = time.perf_counter()
    inst.seed_table("st", spatiotemporal_cost_to_go(L, vfree), time.perf_counter() - t)
    full = inst.plan("st", options=options, diagnose=diagnose)
    stats = dict(full.stats)
    stats["window_expanded"] = plan.stats.get("expanded", 0)
    return replace(full, stats=stats)


def step_energy(sc: Scenario, v: float, action: PlanAction, duration: float | None = None) -> float:
    """Dissipated energy [J] of one executed step or piece of ``duration`` [s] (default dt)
    with the model's, lane-change cost included."""
    from sbomp.model import dissipated_energy_np

    h = sc.planning.dt if duration is None else duration
    e = float(dissipated_energy_np(v, action.a, h, sc.vehicle))
    return e + (sc.planning.lane_change_cost if action.lane_change else 0.0)


def _brake(sc: Scenario, st: PlanState) -> tuple[PlanAction, PlanState]:
    """One step of the hardest lattice braking (v stays >= 0), ending any lane change."""
    pl, veh = sc.planning, sc.vehicle
    dv = pl.da * pl.dt
    m = max(math.ceil(veh.a_min / pl.da - 1e-9), -round(st.v / dv))
    a = m * pl.da
    s = st.s + st.v * pl.dt + 0.5 * a * pl.dt**2
    v = max(st.v + a * pl.dt, 0.0)
    return PlanAction(a, 0), PlanState(st.t + pl.dt, s, v, st.to_lane, st.to_lane)


def simulate(
    scenario: Scenario,
    options: SimulationOptions | None = None,
    *,
    on_cycle: Callable[[Cycle], None] | None = None,
    check: Callable[[dict[str, Any], dict[str, Any]], Any] | None = None,
    check_timed: Callable[[dict[str, Any], dict[str, Any]], Any] | None = None,
) -> SimulationResult:
    """Run the receding-horizon loop on ``scenario`` (the truth); see the module doc.

    ``on_cycle(cycle)`` is called after every cycle (progress output). ``check(scenario,
    plan)`` is the independent checker (``verification.checker.check_plan``: ``sbomp`` does
    not import ``verification``, so the command line and the tests pass it in), and
    ``check_timed`` its timed continuous mode (``verification.checker.check_timed_plan``)
    for a period that is not a whole number of steps (required then when ``check`` is
    given); their violations of the executed trajectory are the result's ``violations``,
    with this module's own re-check of the safety margins to the true motion, which always
    runs.
    """
    from sbomp.replan import CycleTables, schedule

    opt = options or SimulationOptions()
    opt.validate()
    t_start = time.perf_counter()
    truth = scenario
    sched = schedule(opt.replan_every, truth.planning.dt, truth.planning.substeps)
    timed = sched.whole_steps == 0
    if timed and check is not None and check_timed is None:
        raise ValueError("check_timed: required with check for a period that is not whole steps")
    tables = CycleTables(reuse=opt.reuse)
    loop = _closed_loop(truth, opt, sched, tables, on_cycle)
    states, actions, cycles = loop.states, loop.actions, loop.cycles
    executed_plan = Plan(
        # a feasible trajectory without an optimality claim: status budget, trivial bound 0
        # (a "bounded" claim needs cost <= epsilon * lower bound; CONVENTIONS 27)
        "budget" if actions else "infeasible",
        loop.energy if actions else math.inf,
        0.0 if actions else math.inf,
        f"closed-loop:{opt.heuristic}",
        opt.epsilon if opt.heuristic in ("weighted", "clamped-oracle", "ml") else 1.0,
        tuple(states) if actions else (),
        tuple(actions),
        {"expanded": sum(c.expanded for c in cycles), "cycles": len(cycles)},
    )
    frame = truth_frame(truth, states)
    result = SimulationResult(
        scenario=truth.name,
        options=opt,
        status=loop.status,
        cycles=cycles,
        executed=executed_plan,
        truth=frame,
        energy=loop.energy,
        travel_time=states[-1].t - states[0].t,
        distance=states[-1].s - states[0].s,
        min_gap=None,
        min_margin=None,
        notes=loop.notes,
        reuse=tables.counts.to_dict(),
        timed=timed,
    )
    if actions:
        _judge(result, truth, check_timed if timed else check)
    result.seconds = time.perf_counter() - t_start
    return result


@dataclass
class _Loop:
    """What the closed loop executed: states, actions, cycles, notes, energy [J], status."""

    states: list[PlanState]
    actions: list[PlanAction] = field(default_factory=list)
    cycles: list[Cycle] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    energy: float = 0.0
    status: str = "duration"


def _closed_loop(
    truth: Scenario,
    opt: SimulationOptions,
    sched: Any,
    tables: Any,
    on_cycle: Callable[[Cycle], None] | None,
) -> _Loop:
    """Plan, execute ``sched.period`` seconds of it (lane changes to completion), replan;
    until the goal station or the duration (a cycle without a plan falls back on the previous
    plan's tail, else on braking)."""
    from sbomp.replan import Move

    pl = truth.planning
    s_goal = truth.ego.s + pl.horizon_s
    t_end = truth.ego.t + opt.duration
    rng = np.random.default_rng(opt.seed) if opt.prediction_noise > 0 else None
    state = PlanState(truth.ego.t, truth.ego.s, truth.ego.v, truth.ego.lane, truth.ego.lane)
    loop = _Loop([state])
    states, actions, cycles, notes = loop.states, loop.actions, loop.cycles, loop.notes
    tail: list[Move] = []
    while True:
        if state.s >= s_goal - 1e-9:
            loop.status = "goal"
            break
        if state.t >= t_end - 1e-9:
            loop.status = "duration"
            break
        sc = situation(truth, state, rng, opt.prediction_noise)
        t_plan = time.perf_counter()
        tables.base_seconds = 0.0
        plan, build = _plan(sc, opt, tables, diagnose=not cycles)
        segment_end = _segment_end(sched, state.t, t_end)
        seg, rest, strict, plan, build = _segment(
            truth, sc, opt, sched, tables, state, plan, build, segment_end, s_goal
        )
        plan_seconds = time.perf_counter() - t_plan
        fallback = ""
        if seg:
            tail = rest
        elif not cycles:
            loop.status = "infeasible"
            why = str(plan.reason.get("message", "")) if plan.reason is not None else ""
            notes.append(
                f"no safe plan from the start (status {plan.status}): nothing executed"
                + (f" ({why})" if why else "")
            )
            cycles.append(_cycle(0, state, plan, build, 0, 0.0, "none", plan_seconds))
            break
        else:
            seg, tail, fallback = _fallback(truth, sc, sched, state, tail, segment_end, s_goal)
        e_cycle = 0.0
        start = state
        for mv in seg:
            e_cycle += step_energy(truth, state.v, mv.action, mv.duration)
            actions.append(mv.action)
            states.append(mv.end)
            state = mv.end
        loop.energy += e_cycle
        cyc = _cycle(len(cycles), start, plan, build, len(seg), e_cycle, fallback, plan_seconds)
        cyc.duration = state.t - start.t
        cyc.strict = strict
        cyc.base_seconds = tables.base_seconds
        cycles.append(cyc)
        if fallback:
            notes.append(f"cycle {cyc.index} (t={cyc.t:g} s): no plan, fallback: {fallback}")
        if on_cycle is not None:
            on_cycle(cyc)
    return loop


def _segment_end(sched: Any, t: float, t_end: float) -> float:
    """The time [s] a cycle starting at ``t`` executes to: ``t`` + the period, not past
    ``t_end`` (the duration); with a whole-step period a whole number of steps (the last one
    may pass ``t_end``, as a step is not cut)."""
    if sched.whole_steps:
        n = min(sched.whole_steps, max(1, math.ceil((t_end - t) / sched.dt - 1e-9)))
        return t + n * sched.dt
    return min(t + sched.period, t_end)


def _segment(
    truth: Scenario,
    sc: Scenario,
    opt: SimulationOptions,
    sched: Any,
    tables: Any,
    state: PlanState,
    plan: Plan,
    build: float,
    segment_end: float,
    s_goal: float,
) -> tuple[list[Any], list[Any], bool, Plan, float]:
    """(segment, rest of the plan, strict, plan, build seconds) of a cycle: with a whole-step
    period its first ``whole_steps`` steps (lane changes completed), else the cut of
    :func:`sbomp.replan.cut_segment`, admitted or replanned on the strict check grid."""
    from sbomp.replan import admitted, cut_segment, plan_moves

    if not (plan.states and plan.actions):
        return [], [], False, plan, build
    moves = plan_moves(plan.states, plan.actions)
    if sched.whole_steps:  # n whole steps (fewer before the duration), changes completed
        seg, rest = cut_segment(truth, state, moves, segment_end, s_goal)
        return seg, rest, False, plan, build
    seg, rest = cut_segment(truth, state, moves, segment_end, s_goal)
    if admitted(sc, state, seg, truth.ego.t, sched.check_interval):
        return seg, rest, False, plan, build
    strict_sc = sc.with_planning(substeps=sched.strict_substeps)
    plan2, build2 = _plan(strict_sc, opt, tables)
    build += build2 + float(plan.stats.get("seconds", 0.0))
    if not (plan2.states and plan2.actions):
        return [], [], True, plan2, build
    moves = plan_moves(plan2.states, plan2.actions)
    seg, rest = cut_segment(truth, state, moves, segment_end, s_goal)
    if not admitted(sc, state, seg, truth.ego.t, sched.check_interval):
        return [], [], True, plan2, build
    return seg, rest, True, plan2, build


def _fallback(
    truth: Scenario,
    sc: Scenario,
    sched: Any,
    state: PlanState,
    tail: list[Any],
    segment_end: float,
    s_goal: float,
) -> tuple[list[Any], list[Any], str]:
    """(segment, rest, fallback) without a plan: the previous plan's tail when it is
    admitted, else braking (one lattice step, or the period off the lattice)."""
    from sbomp.replan import Move, admitted, brake_move, cut_segment

    if tail:
        if sched.whole_steps:
            seg, rest = cut_segment(truth, state, tail, segment_end, s_goal)
            return seg, rest, "previous plan"
        seg, rest = cut_segment(truth, state, tail, segment_end, s_goal)
        if seg and admitted(sc, state, seg, truth.ego.t, sched.check_interval):
            return seg, rest, "previous plan"
    if sched.whole_steps:
        out, cur = [], state
        while True:  # to the segment's end, then out of any lane change
            act, nxt = _brake(truth, cur)
            out.append(Move(act, nxt.t - cur.t, nxt))
            cur = nxt
            if cur.t >= segment_end - 1e-9 or cur.s >= s_goal - 1e-9:
                return out, [], "braking"
    return [brake_move(truth, state, max(segment_end - state.t, 1e-3))], [], "braking"


def _judge(
    result: SimulationResult,
    truth: Scenario,
    check: Callable[[dict[str, Any], dict[str, Any]], Any] | None,
) -> None:
    """The executed trajectory's margins to the true motion, the independent check, and the
    hindsight optimum (``options.hindsight``), into ``result``."""
    opt, frame, executed_plan = result.options, result.truth, result.executed
    states, actions = list(executed_plan.states), list(executed_plan.actions)
    result.min_gap, result.min_margin = gaps(truth, states, actions)
    if result.min_margin is not None and result.min_margin < -1e-6:
        result.violations.append(
            {
                "kind": "safety",
                "step": None,
                "t": None,
                "message": f"safety margin to the true motion {result.min_margin:.3f} m < 0",
                "value": result.min_margin,
                "limit": 0.0,
            }
        )
    if check is not None:
        result.violations += check_closed_loop(frame, executed_plan, check)
    if opt.hindsight:
        try:
            from sbomp.planner import PlanningInstance, SearchOptions

            result.hindsight = PlanningInstance(frame).plan(
                "st", options=SearchOptions(max_seconds=max(opt.max_seconds, 60.0))
            )
        except (ValueError, MemoryError) as e:
            result.notes.append(f"hindsight optimum unavailable: {e}")


def _cycle(
    index: int,
    st: PlanState,
    plan: Plan,
    build: float,
    steps: int,
    energy: float,
    fb: str,
    plan_seconds: float = 0.0,
) -> Cycle:
    found = bool(plan.states)
    return Cycle(
        index=index,
        t=st.t,
        s=st.s,
        v=st.v,
        lane=st.lane,
        status=plan.status,
        plan_cost=plan.cost if found else None,
        lower_bound=plan.lower_bound if found else None,
        expanded=int(plan.stats.get("expanded", 0)),
        generated=int(plan.stats.get("generated", 0)),
        search_seconds=float(plan.stats.get("seconds", 0.0)),
        build_seconds=build,
        steps_executed=steps,
        executed_energy=energy,
        fallback=fb,
        plan_states=plan.states,
        plan_seconds=plan_seconds,
    )


def truth_frame(truth: Scenario, states: list[PlanState]) -> Scenario:
    """The original scenario with the goal at the executed end station and the time horizon
    extended by the executed travel time (the frame of the check and of the hindsight)."""
    dist = states[-1].s - truth.ego.s
    travel = states[-1].t - truth.ego.t
    horizon_s = dist if dist > 1e-9 else truth.planning.horizon_s
    return truth.with_planning(horizon_s=horizon_s, horizon_t=travel + truth.planning.horizon_t)


def check_closed_loop(
    frame: Scenario, executed: Plan, check: Callable[[dict[str, Any], dict[str, Any]], Any]
) -> list[dict[str, Any]]:
    """Violations of the executed trajectory against the truth, by the checker ``check``."""
    from sbomp.scenario import scenario_to_dict

    rep = check(scenario_to_dict(frame), executed.to_dict())
    return [v.to_dict() for v in rep.violations if v.kind not in IGNORED_CHECKS]


def gaps(
    truth: Scenario, states: list[PlanState], actions: list[PlanAction]
) -> tuple[float | None, float | None]:
    """(minimum bumper-to-bumper gap [m], minimum safety margin [m]) to the true motion of the
    other vehicles sharing a lane with the ego, over every check instant (CONVENTIONS 8): the
    scenario's ``t0 + n dt/substeps`` inside each executed step or piece, and every executed
    state. The margin is the gap minus the required one (gap_min, plus time_headway * v
    behind a vehicle); a negative margin is unsafe. None when no vehicle ever shares a lane."""
    from sbomp.replan import check_instants, min_margin, plan_moves

    if not actions:
        return None, None
    pl = truth.planning
    moves = plan_moves(tuple(states), tuple(actions))
    inst = check_instants(states, moves, truth.ego.t, pl.dt / pl.substeps)
    best_gap, best_margin = min_margin(truth, truth.ego.t, inst)
    if not math.isfinite(best_gap):
        return None, None
    return best_gap, best_margin


# ----------------------------------------------------------------------------- output


def plot_closed_loop(result: SimulationResult, path: str | Path) -> None:
    """s-t diagrams of the closed loop against the true motion, hindsight optimum overlaid."""
    from sbomp.plotting import plot_plan

    plot_plan(
        result.truth,
        result.executed if result.executed.states else None,
        path,
        overlay=result.hindsight,
        overlay_label="hindsight optimum",
    )


def plot_cycles(result: SimulationResult, path: str | Path) -> None:
    """Per-cycle plan time, expansions and planned cost."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = result.cycles
    t = [x.t for x in c]
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    axes[0].plot(
        t,
        [1e3 * (x.search_seconds + x.build_seconds) for x in c],
        "o-",
        ms=3,
        label="tables + search",
    )
    axes[0].plot(t, [1e3 * x.search_seconds for x in c], "s--", ms=3, label="search")
    axes[0].set_ylabel("plan time [ms]")
    axes[0].legend(fontsize=7)
    axes[1].semilogy(t, [max(x.expanded, 1) for x in c], "o-", ms=3)
    axes[1].set_ylabel("expansions")
    axes[2].plot(
        t, [x.plan_cost / 1e3 if x.plan_cost is not None else math.nan for x in c], "o-", ms=3
    )
    axes[2].set_ylabel("planned cost [kJ]")
    axes[2].set_xlabel("cycle start t [s]")
    r = result.ratio
    axes[0].set_title(
        f"{result.scenario}: {len(c)} cycles, closed loop {result.energy / 1e3:.2f} kJ"
        + (f", hindsight x{r:.4f}" if r else "")
    )
    fig.tight_layout()
    _save(fig, path)


def _save(fig: Any, path: str | Path) -> None:
    import os
    import tempfile

    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix, dir=path.parent)
    from sbomp.scenario import readable_mode

    readable_mode(fd)  # 0666 less the umask, not mkstemp's 0600
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=100)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def _lane_position(
    states: tuple[PlanState, ...], actions: tuple[PlanAction, ...], n_change: int
) -> np.ndarray:
    """Drawing ordinate of the ego at each state: the lane, moving linearly during changes."""
    y = np.array([float(s.lane) for s in states])
    for i, act in enumerate(actions):
        if act.lane_change:
            for p in range(1, n_change + 1):
                if i + p < len(states):
                    y[i + p] = states[i].lane + act.lane_change * p / n_change
    return y


def animate_closed_loop(result: SimulationResult, path: str | Path, fps: int = 6) -> bool:
    """A GIF of the closed loop (bird's-eye view: lanes, vehicles, lights, the current plan).
    Returns False (and writes nothing) when Pillow is not installed."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Rectangle

    from sbomp.prediction import positions

    ex = result.executed
    if not ex.states:
        return False
    sc = result.truth
    pl = sc.planning
    y_state = _lane_position(ex.states, ex.actions, pl.lane_change_steps)
    sub = 1 if result.timed else 2  # short pieces: one frame each, at about real time
    if result.timed:
        fps = int(min(20, max(2, round(1.0 / result.options.replan_every))))
    frames = [(i, f / sub) for i in range(len(ex.actions)) for f in range(sub)]
    frames.append((len(ex.actions), 0.0))
    cycle_of_step = []
    for c in result.cycles:
        cycle_of_step += [c] * c.steps_executed
    fig, ax = plt.subplots(figsize=(8, 1.4 + 0.7 * sc.road.lanes))
    fig.subplots_adjust(bottom=0.32, top=0.86, left=0.08, right=0.98)
    L_e = sc.vehicle.length

    def ego_at(i: int, frac: float) -> tuple[float, float, float]:
        if i >= len(ex.actions):
            st = ex.states[-1]
            return st.t, st.s, float(y_state[-1])
        st, a = ex.states[i], ex.actions[i].a
        tau = frac * (ex.states[i + 1].t - st.t)  # the step's or the piece's length
        y = y_state[i] + frac * (y_state[i + 1] - y_state[i])
        return st.t + tau, st.s + st.v * tau + 0.5 * a * tau * tau, float(y)

    def draw(k: int) -> None:
        ax.clear()
        i, frac = frames[k]
        t, s, y = ego_at(i, frac)
        lo, hi = s - 40.0, s + 110.0
        for lane in range(sc.road.lanes + 1):
            ax.axhline(lane - 0.5, color="k", lw=0.6)
        for tl in sc.traffic_lights:
            blocked = (tl.cyclic and ((t + tl.offset) % tl.cycle) >= tl.green) or any(
                a <= t <= b for a, b in tl.closed
            )
            ax.plot(
                [tl.s, tl.s],
                [-0.5, sc.road.lanes - 0.5],
                lw=3,
                color="tab:red" if blocked else "tab:green",
            )
        for o in sc.others:
            s_o, mask = positions(o, np.array([t]), sc.ego.t)
            lanes = [ln for ln in range(sc.road.lanes) if int(mask[0]) >> ln & 1]
            if not lanes:
                continue
            y_o = sum(lanes) / len(lanes)
            ax.add_patch(
                Rectangle((float(s_o[0]) - o.length, y_o - 0.3), o.length, 0.6, color="tab:gray")
            )
        c = cycle_of_step[min(i, len(cycle_of_step) - 1)] if cycle_of_step else None
        if c is not None and c.plan_states:
            ax.plot(
                [p.s for p in c.plan_states],
                [p.lane + 0.5 * (p.to_lane - p.lane) for p in c.plan_states],
                ".",
                color="tab:blue",
                ms=3,
                alpha=0.6,
            )
        ax.add_patch(Rectangle((s - L_e, y - 0.3), L_e, 0.6, color="tab:blue"))
        ax.set_xlim(lo, hi)
        ax.set_ylim(-0.6, sc.road.lanes - 0.4)
        ax.set_yticks(range(sc.road.lanes))
        ax.set_xlabel("s [m]")
        ax.set_ylabel("lane")
        ax.set_title(
            f"{result.scenario}  t = {t:5.1f} s  v = {ex.states[i].v:4.1f} m/s", fontsize=9
        )

    anim = FuncAnimation(fig, draw, frames=len(frames))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.gif")
    try:
        anim.save(str(tmp), writer=PillowWriter(fps=fps), dpi=80)
        tmp.replace(path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return True


def cycle_ms_line(r: SimulationResult) -> str:
    """Per-cycle planning time: ``cycles N  plan ms p50 X  p95 Y  max Z`` (strict replans)."""
    c = r.cycle_ms()
    if not c["cycles"]:
        return "no planning cycles"

    def f(x: Any) -> str:
        return f"{x:.1f}"

    return (
        f"{c['cycles']} cycles every {r.options.replan_every:g} s, planning ms: "
        f"p50 {f(c['p50'])}  p95 {f(c['p95'])}  max {f(c['max'])}"
        + (f"  ({c['strict']} strict replans)" if c["strict"] else "")
    )


def executed_trajectory(r: SimulationResult) -> dict[str, Any]:
    """The executed trajectory as ``sbomp.trajectory/1`` (samples form: t, s, v, lane,
    to_lane; constant acceleration between samples), checkable against ``r.truth``."""
    ex = r.executed
    return {
        "schema": "sbomp.trajectory/1",
        "name": f"{r.scenario} closed loop",
        "planner": f"sbomp simulate (replan every {r.options.replan_every:g} s)",
        "cost": float(r.energy),
        "samples": [
            {"t": st.t, "s": st.s, "v": st.v, "lane": st.lane, "to_lane": st.to_lane}
            for st in ex.states
        ],
    }


def summary_line(r: SimulationResult) -> str:
    """One line per scenario: status, energy, hindsight, ratio, time, min gap, violations."""
    hc = r.hindsight_cost
    ratio = r.ratio
    return (
        f"{r.scenario:24s} {r.status:10s} {len(r.cycles):3d} cycles  "
        f"energy {r.energy / 1e3:8.2f} kJ  hindsight "
        f"{(f'{hc / 1e3:8.2f} kJ') if hc is not None else '       –   '}  ratio "
        f"{(f'{ratio:.4f}') if ratio else '  –   '}  time {r.travel_time:5.1f} s  "
        f"dist {r.distance:6.1f} m  min gap "
        f"{(f'{r.min_gap:6.2f} m') if r.min_gap is not None else '    – '}  "
        f"violations {len(r.violations)}"
    )


__all__ = [
    "Cycle",
    "SimulationOptions",
    "SimulationResult",
    "animate_closed_loop",
    "check_closed_loop",
    "cycle_ms_line",
    "executed_trajectory",
    "gaps",
    "plot_closed_loop",
    "plot_cycles",
    "simulate",
    "situation",
    "summary_line",
    "true_state",
    "truth_frame",
]

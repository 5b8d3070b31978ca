"""The h_ML pipeline as stages sharing one deadline (issue 33, item 2; issue 28's budget).

A plan with the learned heuristic runs a short list of *stages* over one :class:`LearnedRun`.
Every stage is an incumbent source or a phase, with one protocol: it returns a
:class:`~sbomp.plan.Plan` with its proven status (the planning ends), an :class:`Incumbent`
(a feasible plan from the start, handed to the stages after it), or None (nothing).

1. :func:`certificate_stage` -- the start certificate (CONVENTIONS 19, 20): its walk is the
   plan where it is proven, an infeasible start ends at once; else its lower bound LB stays.
2. :func:`situation_stage` -- a phase: the situation tables and the lazy field.
3. :func:`rollout_stage` -- the learned rollout (CONVENTIONS 23): its plan where U <= eps LB,
   else the incumbent.
4. :func:`search_stage` -- the learned search (the focal policy with the incumbent, walk
   probes; CONVENTIONS 20-26): always a plan.

All stages share one :class:`Deadline` (monotonic time) made from ``options.max_seconds``:
each search gets what is left, and where it is spent between two stages the run ends with a
``budget`` plan (the incumbent's, where one is known). The stats of every exit are built in
one place, :meth:`LearnedRun.finish`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from sbomp.plan import Plan
from sbomp.search_types import IncumbentRule


class Deadline:
    """A wall-clock deadline on the monotonic clock, ``seconds`` [s] from now. Time numba
    spends compiling meanwhile (a cold cache: the first plan of a process that finds no cached
    machine code) moves the deadline back by as much: the budget is the planner's, not the
    JIT compiler's, and a kernel's own timer starts after its compilation too."""

    def __init__(self, seconds: float) -> None:
        self.end = time.monotonic() + max(float(seconds), 0.0)
        self.compiled_before = _compile_seconds()

    def left(self) -> float:
        """Seconds left (0 when spent)."""
        compiled = _compile_seconds() - self.compiled_before
        return max(self.end + compiled - time.monotonic(), 0.0)

    def spent(self) -> bool:
        return self.left() <= 0.0


_COMPILE_TIMER: Any = None


def _compile_seconds() -> float:
    """Seconds numba has spent compiling in this process (its ``numba:compile`` events)."""
    global _COMPILE_TIMER
    if _COMPILE_TIMER is None:
        from numba.core import event

        _COMPILE_TIMER = event.TimingListener()
        event.register("numba:compile", _COMPILE_TIMER)
    t = _COMPILE_TIMER
    if t._depth > 0:  # (a compilation under way: counted up to now)
        return float(getattr(t, "_duration", 0.0) + time.perf_counter() - t._ts)
    return float(getattr(t, "_duration", 0.0))


class Incumbent(NamedTuple):
    """A feasible plan from the start found by a stage: its cost [J] and its steps (the
    learned rollout's result, :class:`sbomp.learning.rollout.RolloutResult`)."""

    cost: float
    roll: Any


@dataclass
class LearnedRun:
    """What the stages of one h_ML plan share: the instance, the config, the checkpoint, the
    budgets left (``options``, ``deadline``), the anchor walks, the lower bound LB [J] (the
    start certificate's; 0: none), the incumbent, the field once built, and the figures the
    stats report."""

    inst: Any
    cfg: Any
    ck: Any
    options: Any
    deadline: Deadline
    walks: Any
    t0: float
    built_before: float
    lower_bound: float = 0.0
    incumbent: Incumbent | None = None
    field: Any = None
    situation_built: bool = False
    setup_seconds: float = 0.0  # making the field (counted as inference)
    rollout_seconds: float = 0.0
    rollout_evaluations: int = 0
    stage_seconds: float = 0.0  # the certificate's and the rollout's
    flags: dict[str, int] = dataclasses.field(default_factory=dict)

    def offer(self, inc: Incumbent) -> None:
        """Keep ``inc`` as the incumbent where it is cheaper than the one held."""
        if self.incumbent is None or inc.cost < self.incumbent.cost:
            self.incumbent = inc

    def search_options(self) -> Any:
        """The search options with the budgets left (the deadline's seconds)."""
        return dataclasses.replace(self.options, max_seconds=self.deadline.left())

    def budget_plan(self) -> Plan:
        """The plan of a run whose deadline passed between stages: ``budget``, with the
        incumbent's steps where one is known (its cost an upper bound of C*)."""
        from sbomp.learning.rollout import rollout_plan

        if self.incumbent is not None:
            plan = rollout_plan(self.inst, self.incumbent.roll, self.cfg.label, self.lower_bound)
            plan = dataclasses.replace(plan, status="budget", epsilon=self.cfg.epsilon)
        else:
            stats = {"expanded": 0, "generated": 0, "reopened": 0, "nodes": 0, "seconds": 0.0}
            plan = Plan(
                "budget",
                math.inf,
                self.lower_bound,
                self.cfg.label,
                self.cfg.epsilon,
                (),
                (),
                stats,
            )
        plan.stats["seconds"] = 0.0
        return plan

    def finish(
        self, plan: Plan, search_seconds: float = 0.0, inference: float = 0.0, exclude: float = 0.0
    ) -> Plan:
        """``plan`` with h_ML's stats (the one place they are built): every stage's seconds,
        the tables this run used, the flags.
        ``search_seconds``: the learned search's wall time; ``inference``: the part of it
        spent evaluating the model; ``exclude``: seconds not counted in the wall time (the
        re-timing that measured ``inference``)."""
        inst, cfg = self.inst, self.cfg
        stats = plan.stats
        seconds = self.stage_seconds + search_seconds
        table_s = inst.heuristic_build_seconds("weighted", cfg.anchor)
        if self.situation_built:
            from sbomp.learning.heuristic import situation_key

            table_s += inst.build_seconds[situation_key(self.ck.representation)]
        n_eval = self.field.evaluations if self.field is not None else 0
        inference_s = inference + self.setup_seconds + self.rollout_seconds
        stats.update(
            seconds=seconds,
            table_seconds=table_s,
            inference_seconds=inference_s,
            search_seconds=max(seconds - inference - self.rollout_seconds, 0.0),
            evaluations=n_eval + self.rollout_evaluations,
            rollout_seconds=self.rollout_seconds,
            wall_seconds=wall_since(inst, self.t0, self.built_before) - exclude,
        )
        for flag in ("certified_start", "incumbent", "rollout"):
            stats[flag] = self.flags.get(flag, 0)
        return plan


def wall_since(inst: Any, t0: float, built_before: float) -> float:
    """Seconds since t0 spent planning: tables built meanwhile are not counted (they are
    charged in ``table_seconds``)."""
    return time.perf_counter() - t0 - (sum(inst.build_seconds.values()) - built_before)


#: a stage: a plan (the end), an incumbent, or None
Stage = Callable[[LearnedRun], "Plan | Incumbent | None"]


def run_stages(run: LearnedRun, stages: tuple[Stage, ...]) -> Plan:
    """Run ``stages`` in order until one gives a plan (the last one always does); a deadline
    spent between two stages ends the run with :meth:`LearnedRun.budget_plan`."""
    for stage in stages:
        if run.deadline.spent():
            return run.finish(run.budget_plan())
        got = stage(run)
        if isinstance(got, Plan):
            return got
        if got is not None:
            run.offer(got)
    raise RuntimeError("the learned search's last stage gave no plan")


# -------------------------------------------------------------------------------- stages


def certificate_stage(run: LearnedRun) -> Plan | None:
    """The start certificate (CONVENTIONS 19; with the focal policy also U <= eps LB,
    CONVENTIONS 20): its plan where it settles the instance, ``infeasible`` where no first
    step has a finite anchor value, else None with LB kept."""
    from sbomp.learning.certificate import start_certificate
    from sbomp.learning.heuristic import certified_plan, infeasible_plan, settles

    cfg = run.cfg
    if not cfg.certify_start or cfg.dense:
        return None
    t = time.perf_counter()
    eps = cfg.epsilon if cfg.incumbent else 1.0
    cert = start_certificate(run.inst.lattice, run.walks.ctx, eps)
    plan = None
    if settles(cert, eps):
        plan = certified_plan(run.inst, cfg.label, cert, cfg.epsilon)
    elif not cert.lower < math.inf:
        # no first step with a finite anchor value (or an unsafe start): C* = inf, the plan the
        # anchor's A* reports after expanding the start (which generates nothing)
        plan = infeasible_plan(run.inst, cfg.label)
    run.stage_seconds += time.perf_counter() - t
    if plan is None:
        run.lower_bound = float(cert.lower)
        return None
    run.flags["certified_start"] = 1
    return run.finish(plan)


def situation_stage(run: LearnedRun) -> None:
    """A phase: the situation tables (cached per instance) and the lazy field of the run."""
    from sbomp.learning.heuristic import make_field, situation_of

    cfg = run.cfg
    sit = situation_of(run.inst, run.ck.representation)
    run.situation_built = True
    t = time.perf_counter()
    run.field = make_field(run.inst, run.ck, cfg.anchor, cfg.epsilon, sit, walks=run.walks)
    run.setup_seconds += time.perf_counter() - t


def rollout_stage(run: LearnedRun) -> Plan | Incumbent | None:
    """The learned rollout (CONVENTIONS 23), with the focal policy: its plan where its cost
    U <= eps LB (LB the start certificate's), else the incumbent (None: it found no plan)."""
    from sbomp.learning.rollout import learned_rollout, rollout_plan
    from sbomp.learning.search_config import rollout_budget

    cfg, inst = run.cfg, run.inst
    if not (cfg.rollout and cfg.incumbent and run.field.keep[0].walks) or cfg.dense:
        return None
    t = time.perf_counter()
    budget = rollout_budget(cfg, inst.lattice.i_horizon)
    roll = learned_rollout(run.field.field, inst.free_cost_to_go(), budget)
    run.rollout_seconds = time.perf_counter() - t
    run.rollout_evaluations = int(roll.evaluations)
    run.stage_seconds += run.rollout_seconds
    if roll.cost <= cfg.epsilon * run.lower_bound:
        plan = rollout_plan(inst, roll, cfg.label, run.lower_bound, cfg.epsilon)
        run.flags["rollout"] = 1
        return run.finish(plan)
    return Incumbent(float(roll.cost), roll) if roll.cost < math.inf else None


def search_stage(run: LearnedRun) -> Plan:
    """The learned search: A* ordered by the lazy field (read when a node reaches the top of
    OPEN), with the focal policy's incumbent rule (cleanup share, the incumbent, walk
    probes) where the config asks for it."""
    from sbomp.learning.heuristic import inference_seconds, walk_tail

    cfg, inst, fld = run.cfg, run.inst, run.field
    rule = None
    if cfg.incumbent and fld.keep[0].walks:
        initial = math.inf if run.incumbent is None else run.incumbent.cost
        rule = IncumbentRule(
            fld.plan_memo,
            cfg.epsilon,
            cfg.cleanup,
            initial,
            probe_every=cfg.probe_every,
        )
    h_bound = inst.table(cfg.anchor)
    res = inst.search(fld.field, h_bound, 1.0, run.search_options(), defer=True, rule=rule)
    c = res.counts
    from_incumbent = bool(c.incumbent_walk) and res.goal == 0  # the start holds it
    tail = None
    if from_incumbent and run.incumbent is not None:
        r = run.incumbent.roll
        tail = (r.states, r.acc, float(r.cost), r.lcs)
    elif c.incumbent_walk:
        tail = walk_tail(inst.lattice, run.walks.ctx, res)
    plan = inst.plan_of_result(res, cfg.label, cfg.epsilon, False, tail)
    run.flags.update(incumbent=c.incumbent_walk, rollout=int(from_incumbent))
    inference, retime_s = inference_seconds(fld)
    return run.finish(plan, res.seconds, min(inference, res.seconds), retime_s)


#: the stages of the learned search, in order
STAGES: tuple[Stage, ...] = (
    certificate_stage,
    situation_stage,
    rollout_stage,
    search_stage,
)

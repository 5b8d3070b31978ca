"""The planner: one interface for every heuristic over one planning instance.

>>> inst = PlanningInstance(scenario)          # lattice arrays, built once
>>> plan = inst.plan("st")                      # A* with h_ST; tables cached per instance

Heuristic names: ``zero`` (Dijkstra), ``dp`` (h_DP = V_free), ``mb`` (h_MB), ``st`` (h_ST),
``oracle`` (h_*), ``weighted`` (epsilon * anchor), ``clamped-oracle`` (h_* clamped to
[anchor, epsilon * anchor]) and ``table`` (any caller-given table clamped to the band, which is
how the learned heuristic enters the search). Admissible heuristics give status ``optimal``;
epsilon-bounded ones give ``bounded`` with a certified lower bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sbomp.astar import (
    STATUS_BUDGET,
    STATUS_FOUND,
    SearchTables,
    astar,
    search_spec,
    state_index_size,
)
from sbomp.heuristics import (
    OracleCone,
    free_cost_to_go,
    model_based_bound,
    oracle_cone,
    spatiotemporal_cost_to_go,
)
from sbomp.interrupt import run_interruptibly, table_seconds
from sbomp.kernels import start_safe
from sbomp.lattice import (
    SECONDS_PER_OP,
    Lattice,
    build_lattice,
    check_size,
    estimate_table_work,
    lattice_states,
)
from sbomp.memory_limit import resolve_memory_limit
from sbomp.plan import Plan, PlanAction, PlanState, search_stats
from sbomp.registry import strategy
from sbomp.scenario import Scenario
from sbomp.search_types import IncumbentRule, SearchResult, search_result
from sbomp.selection import DPS
from sbomp.state_index import (
    DEFAULT_CAPACITY,
    DENSE_AFTER_SEARCHES,
    choose_index_kind,
    clear_hash_index,
    hash_capacity_for,
    new_hash_index,
)

ADMISSIBLE = ("zero", "dp", "mb", "st", "oracle")
BOUNDED = ("weighted", "dps", "clamped-oracle", "table", "ml")
HEURISTICS = ADMISSIBLE + BOUNDED
ANCHORS = ("dp", "st")


#: the kernel's incumbent rule when there is none (its ``plan_memo`` is never read)


@dataclass(frozen=True)
class SearchOptions:
    """A* options: reopening closed nodes (needed for the epsilon bound with inconsistent
    heuristics), expansion and wall-time budgets [s]."""

    reopen: bool = True
    max_expansions: int = 5_000_000
    max_seconds: float = 60.0


class PlanningInstance:
    """A scenario's lattice and its heuristic tables, each computed once on first use."""

    def __init__(
        self,
        scenario: Scenario,
        memory_limit: int | None = None,
        state_index: str = "auto",
        lattice: Lattice | None = None,
    ) -> None:
        """``lattice``: the scenario's lattice, built already (a closed loop builds it from
        its shared start-free arrays: :mod:`sbomp.replan`); None: built here."""
        t = time.perf_counter()
        self.scenario = scenario
        #: bytes the instance's tables may take (None: ``--memory-limit`` /
        #: ``SBOMP_MEMORY_LIMIT``, else 2 GiB: :mod:`sbomp.memory_limit`)
        self.memory_limit = resolve_memory_limit(memory_limit)
        #: the state index of the instance's searches once it has searched
        #: :data:`~sbomp.state_index.DENSE_AFTER_SEARCHES` times, ``dense`` or ``hash``
        #: (``auto``: by the dense index's size, :func:`sbomp.state_index.choose_index_kind`);
        #: :attr:`index_kind` is the next search's
        self.steady_index_kind = choose_index_kind(
            state_index, lattice_states(scenario), self.memory_limit
        )
        self._auto_index = state_index == "auto"
        self._searches = 0
        if lattice is None:
            lattice = build_lattice(scenario, self.memory_limit, self.steady_index_kind)
        self.lattice: Lattice = lattice
        self.build_seconds: dict[str, float] = {"lattice": time.perf_counter() - t}
        self._tables: dict[str, Any] = {}
        self._index: Any = None
        self._hash_capacity = DEFAULT_CAPACITY

    # ------------------------------------------------------------------ search index
    @property
    def index_kind(self) -> str:
        """The state index of the next search: ``hash`` or ``dense``. With ``auto``, the hash
        index for the first :data:`~sbomp.state_index.DENSE_AFTER_SEARCHES` searches (a
        fresh dense index costs more than they save), then :attr:`steady_index_kind`."""
        if self._auto_index and self._searches < DENSE_AFTER_SEARCHES:
            return "hash"
        return self.steady_index_kind

    def take_state_index(self) -> Any:
        """An empty state index for one A* run: the dense int32 array (one cell per lattice
        state) or a :class:`sbomp.state_index.HashIndex`, as :attr:`index_kind` says.

        Allocated once per instance and handed back by :meth:`return_state_index`, which
        clears only the cells the search used: a fresh 10-20 MB allocation costs more than a
        short search (about 1 ms against 0.4 ms for a typical h_ST plan)."""
        idx, self._index = self._index, None
        dense = self.index_kind == "dense"
        if idx is None or isinstance(idx, np.ndarray) != dense:
            if dense:
                idx = np.zeros(state_index_size(self.lattice), dtype=np.int32)
            else:
                idx = new_hash_index(self._hash_capacity)
        return idx

    def warm_state_index(self) -> None:
        """Map every page of the state index now (allocating it if needed), so that no search
        pays page faults for it (benchmarks time searches warm). With ``auto``, the instance
        is taken to search many times: its searches use :attr:`steady_index_kind` from now."""
        self._searches = max(self._searches, DENSE_AFTER_SEARCHES)
        index = self.take_state_index()
        if isinstance(index, np.ndarray):
            index[:] = 0
        else:
            clear_hash_index(index)
        self._index = index

    def return_state_index(self, index: Any, keys: np.ndarray) -> None:
        """Give back the index of a finished search; ``keys`` are the state keys it stored.
        A hash index is cleared (the kernel may have grown a copy: the next one is allocated
        at the size this search reached)."""
        if isinstance(index, np.ndarray):
            index[keys[keys >= 0]] = 0
        else:
            need = hash_capacity_for(int(np.count_nonzero(keys >= 0)))
            if need > index.keys.shape[0]:
                self._hash_capacity = need
                return  # dropped: the next search allocates the larger table
            clear_hash_index(index)
        self._index = index

    # ------------------------------------------------------------------ tables
    def cached(self, name: str, fn: Any) -> Any:
        """``fn()`` computed once per instance under ``name``; its build time [s] is kept in
        ``build_seconds[name]`` (heuristic tables, h_ML's situation tables)."""
        if name not in self._tables:
            t = time.perf_counter()
            expected = table_seconds(self.scenario, name)  # None: not a kernel table (h_ML's)
            self._tables[name] = fn() if expected is None else run_interruptibly(fn, expected)
            self.build_seconds[name] = time.perf_counter() - t
        return self._tables[name]

    def seed_table(self, name: str, value: Any, seconds: float = 0.0) -> None:
        """Give the instance table ``name`` computed elsewhere (a closed loop's V_free, equal
        to the one this instance would build: :mod:`sbomp.replan`); ``seconds`` [s] its cost."""
        self._tables[name] = value
        self.build_seconds[name] = seconds

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        L = self.lattice
        return (L.i_horizon, L.n_lanes, L.n_lc, L.j_goal, L.n_k)

    def free_cost_to_go(self) -> np.ndarray:
        """V_free[j, k] [J] (h_DP and the time-horizon terminal cost)."""
        return self.cached("dp", lambda: free_cost_to_go(self.lattice))  # type: ignore[no-any-return]

    def model_based(self) -> np.ndarray:
        """h_MB[j, k] [J]."""
        return self.cached("mb", lambda: model_based_bound(self.lattice, self.scenario.vehicle))  # type: ignore[no-any-return]

    def spatiotemporal(self) -> tuple[np.ndarray, float]:
        """(h_ST[i, j, k], h_ST(start)) [J]."""
        vfree = self.free_cost_to_go()
        return self.cached("st", lambda: spatiotemporal_cost_to_go(self.lattice, vfree))  # type: ignore[no-any-return]

    def oracle_cone(self) -> OracleCone:
        """h_* [J], exact, on every state of the start's forward-reachable cone (every state a
        search from the start can generate), stored sparsely, and C*
        (:class:`sbomp.heuristics.OracleCone`). Refused (ScenarioError) when its estimate
        exceeds the memory limit."""
        check_size(self.scenario, self.memory_limit, oracle=True, index_kind=self.steady_index_kind)
        vfree = self.free_cost_to_go()
        return self.cached("oracle", lambda: oracle_cone(self.lattice, vfree))  # type: ignore[no-any-return]

    def c_star(self) -> float:
        """C* [J]: the optimal cost-to-horizon of the start (inf: no plan exists), from
        :meth:`oracle_cone` (no dense table)."""
        return self.oracle_cone().c_star

    def oracle(self) -> tuple[np.ndarray, float]:
        """(h_*[i, lane, c, j, k], C*) [J]: exact optimal cost-to-horizon with all rules, as
        the dense table of :meth:`oracle_cone` (inf outside the cone, 8 bytes per cell of
        the box: refused when that does not fit in the memory limit)."""
        check_size(
            self.scenario,
            self.memory_limit,
            oracle=True,
            index_kind=self.steady_index_kind,
            oracle_dense=True,
        )
        cone = self.oracle_cone()
        return self.cached("oracle_dense", lambda: (cone.dense(), cone.c_star))  # type: ignore[no-any-return]

    def table(self, name: str) -> np.ndarray:
        """The 5-D view [i, lane, c, j, k] of an admissible heuristic's table."""
        L = self.lattice
        shape = self.shape
        if name == "zero":
            return np.broadcast_to(np.zeros(1), shape)
        if name == "dp":
            return np.broadcast_to(self.free_cost_to_go()[None, None, None, : L.j_goal], shape)
        if name == "mb":
            return np.broadcast_to(self.model_based()[None, None, None, : L.j_goal], shape)
        if name == "st":
            return np.broadcast_to(self.spatiotemporal()[0][:, None, None], shape)
        if name == "oracle":
            return self.oracle()[0]
        raise ValueError(f"heuristic: unknown admissible heuristic {name!r}")

    # ------------------------------------------------------------------ search
    def plan(
        self,
        heuristic: str = "st",
        *,
        epsilon: float = 1.0,
        anchor: str = "st",
        order_table: np.ndarray | None = None,
        options: SearchOptions | None = None,
        exhaust: bool = False,
        label: str | None = None,
        checkpoint: str | None = None,
        learned: Any = None,
        diagnose: bool = True,
    ) -> Plan:
        """Plan with a heuristic; ``epsilon`` and ``anchor`` for the bounded ones.

        An ``infeasible`` plan carries its ``reason`` (:func:`sbomp.diagnosis.diagnose`)
        unless ``diagnose`` is False.

        ``ml`` without an ``order_table`` is the learned heuristic of ``checkpoint`` (None:
        the shipped one), see :func:`sbomp.learning.heuristic.plan_with_learned_heuristic`:
        the ``ml`` strategy of :mod:`sbomp.registry`, registered by ``import sbomp.learning``
        (a ValueError saying so when it is not). ``learned``: its search's configuration, a
        :class:`sbomp.learning.search_config.LearnedSearchConfig` (then it must name the same
        epsilon, anchor and checkpoint) or a mapping of its fields that differ from the
        checkpoint's presets (None: the presets).
        """
        options = options or SearchOptions()
        t_start = time.perf_counter()
        built_before = sum(self.build_seconds.values())
        over = self._over_budget(heuristic, anchor, options, epsilon)
        if over is not None:
            return self.finish(over, heuristic, anchor, t_start, built_before)
        if heuristic == "ml" and order_table is None:
            ml_plan = strategy("ml")(
                self,
                checkpoint=checkpoint,
                epsilon=epsilon,
                anchor=anchor,
                options=options,
                config=learned,
            )
            ml_plan = self.finish(ml_plan, heuristic, anchor, t_start, built_before)
            return self._with_reason(ml_plan, diagnose)
        if heuristic not in HEURISTICS:
            raise ValueError(f"heuristic: unknown {heuristic!r} (one of {', '.join(HEURISTICS)})")
        if heuristic in BOUNDED and anchor not in ANCHORS:
            raise ValueError(f"anchor: unknown {anchor!r} (one of {', '.join(ANCHORS)})")
        if not epsilon >= 1.0:
            raise ValueError(f"epsilon: must be >= 1, got {epsilon}")
        weight = 1.0
        if heuristic in ADMISSIBLE:
            h_bound = self.table(heuristic)
            h_order = h_bound
            eps = 1.0
        else:
            h_bound = self.table(anchor)
            eps = float(epsilon)
            if heuristic in ("weighted", "dps"):
                h_order = h_bound
                weight = eps if heuristic == "weighted" else 1.0
            elif heuristic == "clamped-oracle":
                h_order = clamp_to_band(self.table("oracle"), h_bound, eps)
            else:
                if order_table is None:
                    raise ValueError("order_table: required for heuristic 'table'/'ml'")
                h_order = clamp_to_band(order_table, h_bound, eps)
        if h_order.dtype != np.float64 or h_bound.dtype != np.float64:
            raise ValueError("heuristic tables must be float64")
        # the time budget covers the tables: the search gets what their building left
        left = options.max_seconds - (time.perf_counter() - t_start)
        options = replace(options, max_seconds=max(left, 0.0))
        if heuristic == "dps":  # Dynamic Potential Search: its bound is the incumbent rule's
            if not options.reopen or exhaust:
                raise ValueError("heuristic: 'dps' needs reopening and no exhaustive search")
            rule = IncumbentRule(np.zeros((1, 1, 1, 1, 1)), eps)
            res = self.search(h_order, h_bound, 1.0, options, rule=rule, policy=DPS())
        else:
            res = self.search(h_order, h_bound, weight, options, exhaust=exhaust)
        plan = self.plan_of_result(res, label or heuristic, eps, heuristic in ADMISSIBLE)
        plan = self.finish(plan, heuristic, anchor, t_start, built_before)
        return self._with_reason(plan, diagnose)

    def finish(
        self,
        plan: Plan,
        heuristic: str,
        anchor: str = "st",
        t_start: float | None = None,
        built_before: float = 0.0,
    ) -> Plan:
        """``plan`` with its full :class:`sbomp.plan.SearchStats` (the same keys on every
        path): what its stats lack is filled in, ``lattice_seconds`` from this instance,
        ``table_seconds`` the build time of the tables ``heuristic`` uses (:meth:`tables_used`,
        charged in full when cached), ``wall_seconds`` the time since ``t_start`` less the
        tables built since (``built_before``: the sum of :attr:`build_seconds` then)."""
        defaults = {
            "lattice_seconds": self.build_seconds["lattice"],
            "table_seconds": self.heuristic_build_seconds(heuristic, anchor),
        }
        if t_start is not None:
            built = sum(self.build_seconds.values()) - built_before
            defaults["wall_seconds"] = time.perf_counter() - t_start - built
        return replace(plan, stats=search_stats(plan.stats, **defaults))

    def _with_reason(self, plan: Plan, diagnose: bool) -> Plan:
        """``plan``, with its reason when it is infeasible (and ``diagnose``)."""
        if not diagnose or plan.status != "infeasible" or plan.reason is not None:
            return plan
        from sbomp.diagnosis import diagnose as diagnose_instance

        t = time.perf_counter()
        reason = diagnose_instance(self)
        stats = {**plan.stats, "diagnosis_seconds": time.perf_counter() - t}
        return replace(plan, reason=reason, stats=stats)

    def _over_budget(
        self, heuristic: str, anchor: str, options: SearchOptions, epsilon: float
    ) -> Plan | None:
        """A ``budget`` plan (nothing built) when the tables the heuristic still needs are
        estimated to take longer than ``options.max_seconds`` (:func:`estimate_table_work`
        times :data:`SECONDS_PER_OP`); None when they fit."""
        if heuristic not in HEURISTICS or (heuristic in BOUNDED and anchor not in ANCHORS):
            return None  # plan() names the bad option
        missing = tuple(n for n in self.tables_used(heuristic, anchor) if n not in self._tables)
        seconds = estimate_table_work(self.scenario, missing) * SECONDS_PER_OP
        if seconds <= options.max_seconds:
            return None
        stats = {"expanded": 0, "generated": 0, "reopened": 0, "nodes": 0, "seconds": 0.0}
        stats.update(table_estimate_seconds=seconds, table_seconds=0.0, wall_seconds=0.0)
        stats["lattice_seconds"] = self.build_seconds["lattice"]
        eps = 1.0 if heuristic in ADMISSIBLE else float(epsilon)
        return Plan("budget", float("inf"), 0.0, heuristic, eps, (), (), stats)

    def plan_order_table(
        self,
        order_table: np.ndarray,
        *,
        anchor: str = "dp",
        epsilon: float = 1.0,
        options: SearchOptions | None = None,
        label: str = "table",
    ) -> Plan:
        """A* ordered by ``order_table`` as it is (not clamped to a band: a heuristic under
        test, :mod:`verification.heuristic_check`), ``anchor``'s admissible table pruning dead
        ends and certifying the lower bound; the plan's status is ``bounded`` (``epsilon`` is
        the claim it records)."""
        if anchor not in ANCHORS:
            raise ValueError(f"anchor: unknown {anchor!r} (one of {', '.join(ANCHORS)})")
        if order_table.shape != self.shape or order_table.dtype != np.float64:
            raise ValueError(f"order_table: float64 of shape {self.shape} required")
        options = options or SearchOptions()
        t_start = time.perf_counter()
        built_before = sum(self.build_seconds.values())
        res = self.search(order_table, self.table(anchor), 1.0, options)
        plan = self.plan_of_result(res, label, float(epsilon), False)
        return self.finish(plan, "table", anchor, t_start, built_before)

    def search(
        self,
        h_order: Any,
        h_bound: np.ndarray,
        weight: float,
        options: SearchOptions,
        *,
        exhaust: bool = False,
        defer: bool = False,
        rule: IncumbentRule | None = None,
        policy: Any = None,
    ) -> SearchResult:
        """One run of the A* kernel (:func:`sbomp.astar.astar`), its :class:`SearchResult`
        (also kept as ``last_search``). ``h_order`` is anything the kernel can index like a
        table (an array, or h_ML's lazy field with ``defer=True``). ``rule`` (with ``defer``):
        the incumbent rule (:class:`sbomp.search_types.IncumbentRule`; ``h_order`` must lie in
        [h_bound, epsilon * h_bound]): the search stops as soon as a known plan is proven
        within epsilon times the optimum; None: A* (weighted by ``weight``). ``policy``: the
        selection policy (:mod:`sbomp.selection`; None: best-first, or the focal policy where
        the rule has a cleanup share)."""
        spec = search_spec(weight, options, exhaust=exhaust, defer=defer, rule=rule, policy=policy)
        tables = SearchTables(self.free_cost_to_go(), h_order, h_bound)
        index = self.take_state_index()
        t = time.perf_counter()
        raw = astar(self.lattice, tables, index, spec)
        res = search_result(raw, time.perf_counter() - t)
        self.return_state_index(index, res.keys)  # (not on an exception: then it is dropped)
        self._searches += 1
        self.last_search = res
        return res

    def tables_used(self, heuristic: str, anchor: str = "st") -> list[str]:
        """Names of the tables a heuristic needs (V_free always: it is the terminal cost)."""
        need = ["dp"]
        if heuristic in ("mb", "st", "oracle"):
            need.append(heuristic)
        elif heuristic in BOUNDED:
            need.append(anchor)
            if heuristic == "clamped-oracle":
                need.append("oracle")
        return list(dict.fromkeys(need))

    def heuristic_build_seconds(self, heuristic: str, anchor: str = "st") -> float:
        """Seconds spent building the tables a heuristic needs (lattice excluded)."""
        return float(
            sum(self.build_seconds.get(n, 0.0) for n in self.tables_used(heuristic, anchor))
        )

    def plan_of_result(
        self,
        res: SearchResult,
        name: str,
        eps: float,
        admissible: bool,
        tail: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None,
    ) -> Plan:
        """The plan of a search result (its ``seconds`` the plan's). ``tail``: where the goal
        is not terminal (the incumbent rule, ``counts.incumbent_walk`` = 1), the walk that
        continues it to the horizon: the states reached (int [n, 5]: i, lane, code, j, k),
        their accelerations [m/s^2], the walk's cost [J] (its steps and terminal cost) and the
        lane change each step starts (int [n])."""
        status_code, goal, keys, g, parent, acc, lcs, term = res[:8]
        counts, lb = res.counts, res.lower_bound
        if (tail is None) != (counts.incumbent_walk == 0):
            raise ValueError("tail: required exactly when the goal is an incumbent's node")
        L = self.lattice
        stats_d: dict[str, float] = {
            "expanded": counts.expanded,
            "generated": counts.generated,
            "reopened": counts.reopened,
            "nodes": counts.nodes,
            "seconds": res.seconds,
        }
        if goal < 0:
            status = "budget" if status_code == STATUS_BUDGET else "infeasible"
            lb_out = float(lb) if status == "budget" else float("inf")
            return Plan(status, float("inf"), lb_out, name, eps, (), (), stats_d)
        path = []
        n = int(goal)
        while n >= 0:
            path.append(n)
            n = int(parent[n])
        path.reverse()
        states = [PlanState(L.t0, L.s0, L.v0, L.lane0, L.lane0)]
        actions = []
        for n in path[1:]:
            states.append(plan_state(L, *decode_state(L, int(keys[n]))))
            actions.append(PlanAction(float(acc[n]), int(lcs[n])))
        if tail is None:
            cost = float(g[goal] + term[goal])
        else:
            walk_states, walk_acc, walk_cost, walk_lcs = tail
            rows = zip(walk_states.tolist(), walk_acc.tolist(), walk_lcs.tolist(), strict=True)
            for row, a, lc in rows:
                states.append(plan_state(L, *row))
                actions.append(PlanAction(float(a), int(lc)))
            cost = float(g[goal] + walk_cost)
        if status_code == STATUS_FOUND:
            status = "optimal" if admissible else "bounded"
        else:
            status = "budget"
        lower = float(min(lb, cost))
        return Plan(status, cost, lower, name, eps, tuple(states), tuple(actions), stats_d)

    def start_is_safe(self) -> bool:
        return bool(start_safe(self.lattice))


def plan_state(L: Lattice, i: int, lane: int, c: int, j: int, k: int) -> PlanState:
    """The plan state of lattice state (i, lane, lane-change code c, j, k): t [s], s [m],
    v [m/s], lane and target lane."""
    d = 0 if c == 0 else (-1 if c < L.lc_steps else 1)
    return PlanState(L.t0 + i * L.dt, L.s_base + j * L.ds, k * L.dv, lane, lane + d)


def decode_state(L: Lattice, key: int) -> tuple[int, int, int, int, int]:
    """(i, lane, c, j, k) of a state key."""
    k = key % L.n_k
    key //= L.n_k
    j = key % L.n_j
    key //= L.n_j
    c = key % L.n_lc
    key //= L.n_lc
    lane = key % L.n_lanes
    return key // L.n_lanes, lane, c, j, k


def clamp_to_band(table: np.ndarray, anchor: np.ndarray, epsilon: float) -> np.ndarray:
    """Clamp a heuristic table to [anchor, epsilon * anchor] (inf anchors stay inf)."""
    out = np.minimum(np.maximum(table, anchor), epsilon * anchor)
    return np.ascontiguousarray(np.where(np.isinf(anchor), np.inf, out))


def plan_scenario(scenario: Scenario, heuristic: str = "st", **options: Any) -> Plan:
    """Build the instance and plan in one call (:meth:`PlanningInstance.plan`'s ``options``;
    the stats' ``lattice_seconds`` and ``table_seconds`` give the build times)."""
    return PlanningInstance(scenario).plan(heuristic, **options)

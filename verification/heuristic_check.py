"""Users' heuristics under test: :func:`check_heuristic` runs the property battery on any
heuristic and returns a :class:`HeuristicReport` with the worst counterexample, shrunk.

A heuristic is either

* a **callable over states** ``h(scenario, states) -> array``: ``scenario`` is the
  :class:`~sbomp.scenario.Scenario` and ``states`` a :class:`States` (equal-length arrays,
  one entry per lattice state, both as lattice indices and as physical values); it returns
  one estimate of the cost-to-horizon [J] per state (float array of ``len(states)``). It is
  called once per scenario, on every state reachable from the start (the only states a
  search can generate); or
* a **table**: a float array of shape ``PlanningInstance(scenario).shape`` =
  ``(i_horizon, lanes, lane-change codes, j_goal, n_k)`` indexed ``[i, lane, c, j, k]`` as
  :mod:`sbomp.lattice` describes; a table belongs to one scenario, so ``scenarios`` must be
  that one scenario (or its :class:`~sbomp.planner.PlanningInstance`).

``inf`` means "no way to the horizon from here" (the search never expands such a state); NaN
counts as ``inf``. Values at unreachable states are never read.

The claims checked (``epsilon`` >= 1, ``anchor`` None, ``"dp"`` or ``"st"``):

``admissibility``     h <= eps h_* on every reachable state with finite h_* (h_* the exact
                      oracle; eps = 1: admissible), relative tolerance 1e-9
``consistency``       h(n) <= eps c(n, n') + h(n') on every feasible edge (eps = 1:
                      consistent; h(n') is eps times the terminal cost at terminal states),
                      tolerance 1e-6 J + 1e-9 C*; the condition under which A* without
                      reopening keeps its eps bound
``band``              (with an anchor) h_A <= h <= eps h_A on every reachable state, relative
                      tolerance 1e-9 (the clamp of a learned heuristic, DESIGN.md)
``search``            A* ordered by h (unclamped, reopening closed nodes) returns a plan of
                      cost <= eps C* that the independent checker accepts, with a certified
                      lower bound <= C* (status ``infeasible`` exactly when C* = inf)
``search_no_reopen``  the same without reopening

The default battery is every property (``band`` only with an anchor). A band heuristic is
generally inconsistent: check it with ``properties=("admissibility", "band", "search")``.

Scenarios: a hypothesis strategy (of scenario dicts or :class:`Scenario`; default
:func:`default_scenarios`) is searched with :func:`hypothesis.find` per property, the
violation's size given to :func:`hypothesis.target` so that the search hunts for large
violations; the first failing scenario is then shrunk by hypothesis to a minimal one that
still fails, and the counterexample is that scenario with its worst state. A fixed list of
scenarios (``Scenario``, dicts, files, instances) is checked whole; its counterexample is the
worst state of the scenario with the largest violation (not shrunk).
"""

from __future__ import annotations

import functools
import json
import math
import random as _random
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, find, settings, target
from hypothesis import strategies as st
from hypothesis.errors import NoSuchExample

from sbomp.graph import admissibility_violation, consistency_violation, reachable_states
from sbomp.lattice import Lattice
from sbomp.planner import ANCHORS, PlanningInstance, SearchOptions
from sbomp.scenario import Scenario, load_scenario, scenario_from_dict, scenario_to_dict
from verification import strategies
from verification.properties import ABS_TOL, REL_TOL, bound_problems

#: the properties of the battery, in the order they run
PROPERTIES = ("admissibility", "consistency", "band", "search", "search_no_reopen")
#: scenarios the hypothesis search tries per property (a failure stops it earlier)
DEFAULT_EXAMPLES = 25
#: planning instances kept between properties (each holds its oracle table)
_CACHE_SIZE = 6

Heuristic = Callable[[Scenario, "States"], Any] | np.ndarray


class HeuristicError(ValueError):
    """A heuristic or an option of :func:`check_heuristic` is unusable (the message names the
    field and the rule it breaks)."""


# ============================================================================ states


@dataclass(frozen=True)
class States:
    """Lattice states, one entry per state (all arrays of the same length).

    Indices: ``i`` time layer, ``lane`` the lane (the source lane during a change), ``c`` the
    lane-change code (0: none; :mod:`sbomp.lattice`), ``j`` station index, ``k`` speed index.
    Physical values: ``t`` [s], ``s`` [m] (front bumper), ``v`` [m/s], ``to_lane`` the target
    lane of a change under way (else ``lane``), ``progress`` the steps of that change already
    done (0: none). ``distance`` [m] is what is left to the goal station ``s0 + horizon_s``
    and ``time_left`` [s] to the time horizon. ``instance`` is the planning instance the
    states belong to (its lattice and the project's tables, e.g. ``instance.table("dp")``
    for a heuristic that clamps to an anchor).
    """

    i: np.ndarray
    lane: np.ndarray
    c: np.ndarray
    j: np.ndarray
    k: np.ndarray
    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    to_lane: np.ndarray
    progress: np.ndarray
    distance: np.ndarray
    time_left: np.ndarray
    instance: PlanningInstance = field(repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.i.size)


def lattice_states(inst: PlanningInstance, mask: np.ndarray) -> States:
    """The :class:`States` of the cells of ``mask`` (boolean, shape ``inst.shape``)."""
    L: Lattice = inst.lattice
    i, lane, c, j, k = (x.astype(np.int64) for x in np.nonzero(mask))
    n = L.lc_steps
    direction = np.where(c == 0, 0, np.where(c < n, -1, 1))
    progress = np.where(c == 0, 0, np.where(c < n, c, c - n + 1))
    s = L.s_base + j * L.ds
    t = L.t0 + i * L.dt
    pl = inst.scenario.planning
    return States(
        i=i,
        lane=lane,
        c=c,
        j=j,
        k=k,
        t=t,
        s=s,
        v=k * L.dv,
        to_lane=lane + direction,
        progress=progress,
        distance=np.maximum(inst.scenario.ego.s + pl.horizon_s - s, 0.0),
        time_left=np.maximum(inst.scenario.ego.t + pl.horizon_t - t, 0.0),
        instance=inst,
    )


@dataclass(frozen=True)
class State:
    """One lattice state of a counterexample: indices ``[i, lane, c, j, k]`` and its physical
    ``t`` [s], ``s`` [m], ``v`` [m/s], ``lane``, ``to_lane``, ``progress``."""

    i: int
    lane: int
    c: int
    j: int
    k: int
    t: float
    s: float
    v: float
    to_lane: int
    progress: int

    def __str__(self) -> str:
        change = f" -> lane {self.to_lane} (step {self.progress})" if self.c else ""
        return (
            f"t = {self.t:g} s, s = {self.s:g} m, v = {self.v:g} m/s, lane {self.lane}{change} "
            f"[i, lane, c, j, k] = [{self.i}, {self.lane}, {self.c}, {self.j}, {self.k}]"
        )


def _state(inst: PlanningInstance, where: Sequence[int]) -> State:
    mask = np.zeros(inst.shape, dtype=bool)
    mask[tuple(int(x) for x in where[:5])] = True
    x = lattice_states(inst, mask)
    return State(
        int(x.i[0]),
        int(x.lane[0]),
        int(x.c[0]),
        int(x.j[0]),
        int(x.k[0]),
        float(x.t[0]),
        float(x.s[0]),
        float(x.v[0]),
        int(x.to_lane[0]),
        int(x.progress[0]),
    )


# ============================================================================ results


@dataclass(frozen=True)
class Finding:
    """One property on one scenario: ``value`` the violation measure (> ``bound``: broken;
    relative for admissibility and band, J for consistency, cost / C* for the searches),
    ``state`` where it is worst (None for the searches: the start is the counterexample),
    ``details`` the values there (h, h_*, anchor, edge cost, plan cost, C*...)."""

    name: str
    ok: bool
    value: float
    bound: float
    message: str = ""
    state: State | None = None
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def margin(self) -> float:
        """(value - bound) / max(|bound|, 1), within +-1e12: > 0 where the bound is broken
        (what the hypothesis search maximises, so that it moves towards violations)."""
        if math.isnan(self.value):
            return 1e12
        m = (self.value - self.bound) / max(abs(self.bound), 1.0)
        return float(min(max(m, -1e12), 1e12))

    @property
    def excess(self) -> float:
        """How far the bound is broken, relative (0 where it holds; ranks counterexamples)."""
        return 0.0 if self.ok else max(self.margin, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready object (non-finite numbers as strings)."""
        return {
            "name": self.name,
            "ok": self.ok,
            "value": _json_num(self.value),
            "bound": _json_num(self.bound),
            "message": self.message,
            "state": None if self.state is None else asdict(self.state),
            "details": {k: _json_num(v) for k, v in self.details.items()},
        }


def _json_num(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    return x


@dataclass(frozen=True)
class Counterexample:
    """The scenario (``scenario``, also as the JSON object ``scenario_dict``) and the finding
    on it; ``shrunk``: hypothesis shrank the scenario (False for a fixed list)."""

    scenario: Scenario
    scenario_dict: dict[str, Any]
    finding: Finding
    shrunk: bool

    def save(self, path: str | Path) -> Path:
        """Write the scenario as a `sbomp.scenario/1` file (e.g. a regression case)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.scenario_dict, indent=1) + "\n")
        tmp.replace(path)
        return path

    def __str__(self) -> str:
        f = self.finding
        sc = self.scenario
        where = f" at {f.state}" if f.state is not None else ""
        how = "shrunk" if self.shrunk else "as given"
        return (
            f"{f.message}{where}; scenario ({how}): {sc.road.lanes} lane(s), "
            f"{len(sc.others)} other vehicle(s), {len(sc.traffic_lights)} light(s), "
            f"horizon {sc.planning.horizon_s:g} m / {sc.planning.horizon_t:g} s"
        )


@dataclass(frozen=True)
class PropertyOutcome:
    """One property over all scenarios: ``scenarios`` checked, ``largest`` violation measure
    seen (``Finding.value``; -inf when no state was checked), and the counterexample."""

    name: str
    ok: bool
    scenarios: int
    largest: float
    bound: float
    counterexample: Counterexample | None = None


@dataclass(frozen=True)
class HeuristicReport:
    """The outcome of :func:`check_heuristic`: one :class:`PropertyOutcome` per property."""

    epsilon: float
    anchor: str | None
    outcomes: tuple[PropertyOutcome, ...]

    @property
    def ok(self) -> bool:
        return all(o.ok for o in self.outcomes)

    @property
    def failures(self) -> tuple[PropertyOutcome, ...]:
        return tuple(o for o in self.outcomes if not o.ok)

    def outcome(self, name: str) -> PropertyOutcome:
        for o in self.outcomes:
            if o.name == name:
                return o
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The report as a JSON-ready object (counterexamples with their scenario objects)."""
        return {
            "epsilon": self.epsilon,
            "anchor": self.anchor,
            "ok": self.ok,
            "outcomes": [
                {
                    "name": o.name,
                    "ok": o.ok,
                    "scenarios": o.scenarios,
                    "largest": _json_num(o.largest),
                    "bound": _json_num(o.bound),
                    "counterexample": None
                    if o.counterexample is None
                    else {
                        "shrunk": o.counterexample.shrunk,
                        "scenario": o.counterexample.scenario_dict,
                        "finding": o.counterexample.finding.to_dict(),
                    },
                }
                for o in self.outcomes
            ],
        }

    @property
    def worst(self) -> Counterexample | None:
        """The counterexample of the property broken by the most (relative excess)."""
        bad = [o.counterexample for o in self.failures if o.counterexample is not None]
        return max(bad, key=lambda c: c.finding.excess, default=None)

    def __str__(self) -> str:
        claim = f"eps = {self.epsilon:g}" + (f", anchor h_{self.anchor}" if self.anchor else "")
        lines = [f"heuristic check ({claim}): {'ok' if self.ok else 'FAILED'}"]
        for o in self.outcomes:
            verdict = "ok" if o.ok else "FAILED"
            lines.append(
                f"  {o.name}: {verdict} on {o.scenarios} scenario(s), largest "
                f"{o.largest:.6g} (bound {o.bound:.6g})"
            )
            if o.counterexample is not None:
                lines.append(f"    counterexample: {o.counterexample}")
        return "\n".join(lines)


# ============================================================================ the properties


def heuristic_table(h: Heuristic, inst: PlanningInstance) -> np.ndarray:
    """The table [i, lane, c, j, k] of ``h`` on ``inst`` (float64, NaN as inf; inf on the
    states no search reaches, where a callable is not evaluated)."""
    shape = inst.shape
    if isinstance(h, np.ndarray):
        if h.shape != shape:
            raise HeuristicError(f"h: a table must have the lattice's shape {shape}, got {h.shape}")
        table = np.array(h, dtype=np.float64)
    elif callable(h):
        reach = _reach(inst)
        states = lattice_states(inst, reach)
        values = np.asarray(h(inst.scenario, states), dtype=np.float64)
        if values.shape != (len(states),):
            raise HeuristicError(
                f"h: must return one value per state, shape ({len(states)},), got {values.shape}"
            )
        table = np.full(shape, np.inf)
        table[reach] = values
    else:
        raise HeuristicError(f"h: must be a callable h(scenario, states) or an array, got {h!r}")
    return np.where(np.isnan(table), np.inf, table)


def _reach(inst: PlanningInstance) -> np.ndarray:
    return inst.cached("reach", lambda: reachable_states(inst.lattice))  # type: ignore[no-any-return]


def _values(inst: PlanningInstance, table: np.ndarray, where: Sequence[int]) -> dict[str, float]:
    idx = tuple(int(x) for x in where[:5])
    out = {"h": float(table[idx]), "h_star": float(inst.oracle()[0][idx])}
    return out


def check_admissibility(inst: PlanningInstance, table: np.ndarray, epsilon: float) -> Finding:
    """h <= eps h_* (relative 1e-9) on every reachable state with finite h_*."""
    h_star, _ = inst.oracle()
    viol, where = admissibility_violation(table / epsilon, h_star, _reach(inst))
    if not where:
        return Finding("admissibility", True, -math.inf, REL_TOL, "no reachable state")
    ok = viol <= REL_TOL
    d = _values(inst, table, where)
    what = "h_*" if epsilon == 1.0 else f"{epsilon:g} h_*"
    msg = "" if ok else f"h = {d['h']:.9g} J > {what} = {epsilon * d['h_star']:.9g} J"
    return Finding("admissibility", ok, viol, REL_TOL, msg, _state(inst, where), d)


def check_consistency(inst: PlanningInstance, table: np.ndarray, epsilon: float) -> Finding:
    """h(n) <= eps c(n, n') + h(n') on every feasible edge from a reachable state with finite
    h_* (eps times the terminal cost standing for h(n') at terminal states)."""
    h_star, c_star = inst.oracle()
    vfree = inst.free_cost_to_go()
    viol, n_edges, where = consistency_violation(
        inst.lattice, vfree, np.ascontiguousarray(table / epsilon), h_star
    )
    tol = ABS_TOL + REL_TOL * (c_star if math.isfinite(c_star) else 0.0)
    if n_edges == 0:
        return Finding("consistency", True, -math.inf, tol, "no edge", details={"edges": 0})
    viol = float(viol) * epsilon
    ok = viol <= tol
    d: dict[str, Any] = {**_values(inst, table, where), "edges": int(n_edges)}
    d["acceleration"] = float(where[5] * inst.lattice.da)
    msg = "" if ok else f"h(n) exceeds {epsilon:g} c(n, n') + h(n') by {viol:.6g} J"
    if not ok:
        msg += f" on the step with a = {d['acceleration']:g} m/s^2"
    return Finding("consistency", ok, viol, tol, msg, _state(inst, where), d)


def check_band(inst: PlanningInstance, table: np.ndarray, epsilon: float, anchor: str) -> Finding:
    """h_A <= h <= eps h_A (relative 1e-9) on every reachable state with finite h_A."""
    from verification.audit import band_violation

    h_a = inst.table(anchor)
    viol, where = band_violation(table, h_a, epsilon, _reach(inst))
    if not where:
        return Finding("band", True, -math.inf, REL_TOL, "no reachable state")
    ok = viol <= REL_TOL
    d = _values(inst, table, where)
    d["anchor"] = float(h_a[tuple(where)])
    side = "above" if d["h"] > d["anchor"] else "below"
    msg = (
        ""
        if ok
        else f"h = {d['h']:.9g} J {side} its band [h_{anchor}, {epsilon:g} h_{anchor}] = "
        f"[{d['anchor']:.9g}, {epsilon * d['anchor']:.9g}] J"
    )
    return Finding("band", ok, viol, REL_TOL, msg, _state(inst, where), d)


def check_search(
    inst: PlanningInstance,
    table: np.ndarray,
    epsilon: float,
    anchor: str | None,
    reopen: bool,
    options: SearchOptions | None = None,
) -> Finding:
    """A* ordered by the table (unclamped) returns cost <= eps C*, a plan the checker accepts
    and a certified lower bound <= C* (the anchor, or h_DP, is the admissible ``h_bound``)."""
    name = "search" if reopen else "search_no_reopen"
    c_star = inst.oracle()[1]
    opts = SearchOptions(reopen=reopen) if options is None else options
    if opts.reopen != reopen:
        opts = SearchOptions(reopen, opts.max_expansions, opts.max_seconds)
    plan = inst.plan_order_table(
        np.ascontiguousarray(table), anchor=anchor or "dp", epsilon=epsilon, options=opts
    )
    r, within, problems = bound_problems(inst, plan, c_star, epsilon)
    d = {
        "cost": plan.cost,
        "c_star": c_star,
        "lower_bound": plan.lower_bound,
        "status": plan.status,
        "expanded": int(plan.stats.get("expanded", 0)),
    }
    value = math.inf if problems and within else r  # a broken plan or status: the worst
    return Finding(name, not problems, value, epsilon, "; ".join(problems), None, d)


def check_scenario(
    h: Heuristic,
    source: Scenario | PlanningInstance,
    *,
    epsilon: float = 1.0,
    anchor: str | None = None,
    properties: Sequence[str] | None = None,
    options: SearchOptions | None = None,
) -> list[Finding]:
    """Every property of the battery on one scenario (see the module docstring)."""
    props = _properties(properties, anchor)
    _check_claim(epsilon, anchor)
    inst = source if isinstance(source, PlanningInstance) else PlanningInstance(source)
    table = heuristic_table(h, inst)
    return [_run(p, inst, table, epsilon, anchor, options) for p in props]


def _run(
    prop: str,
    inst: PlanningInstance,
    table: np.ndarray,
    epsilon: float,
    anchor: str | None,
    options: SearchOptions | None,
) -> Finding:
    if prop == "admissibility":
        return check_admissibility(inst, table, epsilon)
    if prop == "consistency":
        return check_consistency(inst, table, epsilon)
    if prop == "band":
        assert anchor is not None
        return check_band(inst, table, epsilon, anchor)
    return check_search(inst, table, epsilon, anchor, prop == "search", options)


# ============================================================================ the driver


def default_scenarios() -> st.SearchStrategy[dict[str, Any]]:
    """The default scenarios of :func:`check_heuristic`: :func:`strategies.scenario_dicts`
    with 1-3 lanes, up to 4 other vehicles, 2 lights, 6 time layers, 60 m of horizon (a
    lattice of well under a million states, so the oracle takes a fraction of a second)."""
    return strategies.scenario_dicts(
        max_lanes=3, max_vehicles=4, max_lights=2, max_layers=6, max_horizon_s=60.0
    )


def _properties(properties: Sequence[str] | None, anchor: str | None) -> tuple[str, ...]:
    if properties is None:
        return tuple(p for p in PROPERTIES if p != "band" or anchor is not None)
    props = tuple(properties)
    for p in props:
        if p not in PROPERTIES:
            raise HeuristicError(f"properties: unknown {p!r} (one of {', '.join(PROPERTIES)})")
    if "band" in props and anchor is None:
        raise HeuristicError("properties: 'band' needs an anchor ('dp' or 'st')")
    if not props:
        raise HeuristicError("properties: at least one property is required")
    return props


def _check_claim(epsilon: float, anchor: str | None) -> None:
    if not (isinstance(epsilon, int | float) and math.isfinite(epsilon) and epsilon >= 1.0):
        raise HeuristicError(f"epsilon: must be a finite number >= 1, got {epsilon!r}")
    if anchor is not None and anchor not in ANCHORS:
        raise HeuristicError(f"anchor: must be one of {', '.join(ANCHORS)} or None, got {anchor!r}")


class _Instances:
    """A small LRU cache of planning instances (and the heuristic's table on each) by the
    scenario's JSON, shared by the properties' hypothesis searches."""

    def __init__(self, h: Heuristic) -> None:
        self.h = h
        self.items: OrderedDict[str, tuple[PlanningInstance, np.ndarray]] = OrderedDict()

    def get(self, d: dict[str, Any]) -> tuple[PlanningInstance, np.ndarray]:
        key = json.dumps(d, sort_keys=True)
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        inst = PlanningInstance(scenario_from_dict(d))
        item = (inst, heuristic_table(self.h, inst))
        self.items[key] = item
        while len(self.items) > _CACHE_SIZE:
            self.items.popitem(last=False)
        return item


def _as_dict(x: Any) -> dict[str, Any]:
    if isinstance(x, Scenario):
        return scenario_to_dict(x)
    if isinstance(x, dict):
        return x
    raise HeuristicError(
        f"scenarios: the strategy must draw scenario dicts or Scenarios, got {x!r}"
    )


def _search_property(
    prop: str,
    strategy: st.SearchStrategy[Any],
    cache: _Instances,
    run: Callable[[PlanningInstance, np.ndarray], Finding],
    max_examples: int,
    seed: int,
    shrink: bool,
) -> PropertyOutcome:
    """hypothesis' search for a scenario breaking ``prop``, shrunk; the outcome."""
    seen: dict[str, Any] = {"n": 0, "largest": -math.inf, "bound": math.nan}

    def fails(x: Any) -> bool:
        d = _as_dict(x)
        inst, table = cache.get(d)
        f = run(inst, table)
        seen["n"] += 1
        seen["largest"] = max(seen["largest"], f.value)
        seen["bound"] = f.bound
        target(f.margin, label=prop)
        return not f.ok

    phases = [Phase.generate, Phase.target] + ([Phase.shrink] if shrink else [])
    config = settings(
        max_examples=max_examples,
        database=None,
        deadline=None,
        phases=phases,
        suppress_health_check=list(HealthCheck),
    )
    try:
        found = find(strategy, fails, settings=config, random=_random.Random(seed))
    except NoSuchExample:
        return PropertyOutcome(prop, True, seen["n"], seen["largest"], seen["bound"])
    d = _as_dict(found)
    inst, table = cache.get(d)
    finding = run(inst, table)
    cx = Counterexample(inst.scenario, d, finding, shrink)
    return PropertyOutcome(prop, False, seen["n"], seen["largest"], finding.bound, cx)


def _fixed_property(
    prop: str,
    sources: list[tuple[Scenario | PlanningInstance, dict[str, Any]]],
    cache: dict[int, tuple[PlanningInstance, np.ndarray]],
    h: Heuristic,
    run: Callable[[PlanningInstance, np.ndarray], Finding],
) -> PropertyOutcome:
    worst: tuple[Finding, int] | None = None
    largest, bound = -math.inf, math.nan
    for n, (src, _) in enumerate(sources):
        if n not in cache:
            inst = src if isinstance(src, PlanningInstance) else PlanningInstance(src)
            cache[n] = (inst, heuristic_table(h, inst))
        inst, table = cache[n]
        f = run(inst, table)
        largest, bound = max(largest, f.value), f.bound
        if not f.ok and (worst is None or f.excess > worst[0].excess):
            worst = (f, n)
    if worst is None:
        return PropertyOutcome(prop, True, len(sources), largest, bound)
    f, n = worst
    inst = cache[n][0]
    cx = Counterexample(inst.scenario, sources[n][1], f, False)
    return PropertyOutcome(prop, False, len(sources), largest, bound, cx)


def _fixed_sources(
    scenarios: Iterable[Any],
) -> list[tuple[Scenario | PlanningInstance, dict[str, Any]]]:
    out: list[tuple[Scenario | PlanningInstance, dict[str, Any]]] = []
    for x in scenarios:
        if isinstance(x, PlanningInstance):
            out.append((x, scenario_to_dict(x.scenario)))
        elif isinstance(x, Scenario):
            out.append((x, scenario_to_dict(x)))
        elif isinstance(x, dict):
            out.append((scenario_from_dict(x), x))
        elif isinstance(x, str | Path):
            sc = load_scenario(x)
            out.append((sc, scenario_to_dict(sc)))
        else:
            raise HeuristicError(f"scenarios: cannot use {x!r} as a scenario")
    if not out:
        raise HeuristicError("scenarios: at least one scenario is required")
    return out


def check_heuristic(
    h: Heuristic,
    scenarios: st.SearchStrategy[Any] | Iterable[Any] | Scenario | PlanningInstance | None = None,
    *,
    epsilon: float = 1.0,
    anchor: str | None = None,
    properties: Sequence[str] | None = None,
    max_examples: int = DEFAULT_EXAMPLES,
    seed: int = 0,
    shrink: bool = True,
    options: SearchOptions | None = None,
) -> HeuristicReport:
    """Run the property battery on a heuristic (module docstring: the heuristic, the claims).

    ``h``: a callable ``h(scenario, states) -> array`` (:class:`States`) or a table (one
    scenario). ``scenarios``: a hypothesis strategy of scenario dicts or Scenarios (None:
    :func:`default_scenarios`), or scenarios (a Scenario, dict, file path or PlanningInstance,
    or a list of them). ``epsilon`` >= 1 and ``anchor`` (None, ``"dp"``, ``"st"``): the claim.
    ``properties``: a subset of :data:`PROPERTIES` (None: all that apply). ``max_examples``:
    scenarios the hypothesis search tries per property, from ``seed`` (reproducible);
    ``shrink``: shrink the failing scenario. ``options``: the searches' budgets.

    Returns a :class:`HeuristicReport`; raises :class:`HeuristicError` on bad options.
    """
    _check_claim(epsilon, anchor)
    props = _properties(properties, anchor)
    if not (isinstance(max_examples, int) and max_examples >= 1):
        raise HeuristicError(f"max_examples: must be an integer >= 1, got {max_examples!r}")
    eps = float(epsilon)

    def runner(p: str) -> Callable[[PlanningInstance, np.ndarray], Finding]:
        return functools.partial(_run_on, p, eps, anchor, options)

    if isinstance(h, np.ndarray) and (
        scenarios is None or isinstance(scenarios, st.SearchStrategy)
    ):
        raise HeuristicError("scenarios: a table heuristic needs its own scenario, not a strategy")
    outcomes: list[PropertyOutcome] = []
    if scenarios is None or isinstance(scenarios, st.SearchStrategy):
        strategy = default_scenarios() if scenarios is None else scenarios
        cache = _Instances(h)
        for p in props:
            outcomes.append(
                _search_property(p, strategy, cache, runner(p), max_examples, seed, shrink)
            )
    else:
        many = (
            [scenarios]
            if isinstance(scenarios, Scenario | PlanningInstance | dict | str | Path)
            else list(scenarios)
        )
        sources = _fixed_sources(many)
        fixed: dict[int, tuple[PlanningInstance, np.ndarray]] = {}
        for p in props:
            outcomes.append(_fixed_property(p, sources, fixed, h, runner(p)))
    return HeuristicReport(eps, anchor, tuple(outcomes))


def _run_on(
    prop: str,
    epsilon: float,
    anchor: str | None,
    options: SearchOptions | None,
    inst: PlanningInstance,
    table: np.ndarray,
) -> Finding:
    return _run(prop, inst, table, epsilon, anchor, options)


__all__ = [
    "Counterexample",
    "DEFAULT_EXAMPLES",
    "Finding",
    "Heuristic",
    "HeuristicError",
    "HeuristicReport",
    "PROPERTIES",
    "PropertyOutcome",
    "State",
    "States",
    "check_admissibility",
    "check_band",
    "check_consistency",
    "check_heuristic",
    "check_scenario",
    "check_search",
    "default_scenarios",
    "heuristic_table",
    "lattice_states",
]

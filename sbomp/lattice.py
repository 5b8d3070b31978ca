"""The planning instance: a scenario compiled into plain numpy arrays for the numba kernels.

State of the search graph (after the first step): ``(i, lane, c, j, k)`` with time layer ``i``
(t = t0 + i dt), ``lane`` the lane (the source lane during a change), lane-change code ``c``
(0: none; 1..N-1: changing to lane-1 with progress c; N..2N-2: to lane+1 with progress
c-N+1), station index ``j`` (s = s_base + j ds, s_base = s0 + v0 dt/2) and speed index ``k``
(v = k dv). Accelerations are ``m da`` for ``m_lo <= m <= m_hi``. The start state is exact and
off the lattice; its successors are listed in ``first_*``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numba
import numpy as np

from sbomp.memory_limit import DEFAULT_MEMORY_LIMIT as DEFAULT_MEMORY_LIMIT
from sbomp.memory_limit import resolve_memory_limit
from sbomp.model import dissipated_energy_nb
from sbomp.prediction import positions
from sbomp.scenario import Scenario, ScenarioError
from sbomp.state_index import index_bytes

EPS = 1e-9


class Lattice(NamedTuple):
    """Arrays and scalars of one planning instance (a numba-friendly named tuple)."""

    dt: float
    da: float
    dv: float
    ds: float
    t0: float
    s0: float
    v0: float
    lane0: int
    s_base: float
    s_goal: float
    j_goal: int  # first station index that reaches the goal
    n_j: int  # station indices 0..n_j-1 (goal overshoot included)
    n_k: int  # speed indices 0..n_k-1
    m_lo: int
    m_hi: int
    n_lanes: int
    n_lc: int  # lane-change codes 0..n_lc-1 (2N-1)
    lc_steps: int  # N
    lc_cost: float
    substeps: int
    i_horizon: int  # time layer of the time horizon
    gap_min: float
    headway: float
    ego_length: float
    cost_table: (
        np.ndarray
    )  # (n_k, n_m) step cost from speed k with m = m_lo + col [J]; inf if invalid
    kcap: np.ndarray  # (n_lanes, n_j) highest speed index allowed at station j in a lane
    kcap_relaxed: np.ndarray  # (n_j,) max over lanes
    obs_s: np.ndarray  # (n_instants, n_obs) front-bumper stations of other vehicles
    obs_mask: np.ndarray  # (n_instants, n_obs) lane bitmasks of other vehicles
    obs_len: np.ndarray  # (n_obs,)
    light_s: np.ndarray
    light_cycle: np.ndarray
    light_green: np.ndarray
    light_offset: np.ndarray
    light_ptr: np.ndarray  # (n_lights+1,) into closed_lo/closed_hi
    closed_lo: np.ndarray
    closed_hi: np.ndarray
    ban_mask: np.ndarray  # lane bitmasks of ban zones
    ban_lo: np.ndarray
    ban_hi: np.ndarray
    first_k: np.ndarray  # speed index after the first step, one per first action
    first_a: np.ndarray  # its acceleration [m/s^2]
    first_cost: np.ndarray  # its dissipated energy [J] (without lane-change cost)


def _largest(ok: Callable[[int], bool], guess: float) -> int:
    """The largest integer n with ok(n) (ok monotone decreasing), searched near ``guess``."""
    n = int(math.floor(guess)) + 2
    while not ok(n):
        n -= 1
    while ok(n + 1):
        n += 1
    return n


def lattice_dimensions(sc: Scenario) -> dict[str, int]:
    """Sizes of the lattice of a scenario, without allocating anything."""
    p, veh = sc.planning, sc.vehicle
    dv = p.da * p.dt
    ds = 0.5 * p.da * p.dt * p.dt
    # tolerances in physical units (CONVENTIONS 1, 3, 5): 1e-9 m/s^2, m/s, m
    n_k = _largest(lambda k: k * dv <= veh.v_max + EPS, veh.v_max / dv) + 1
    m_lo = -_largest(lambda m: -m * p.da >= veh.a_min - EPS, -veh.a_min / p.da)
    m_hi = _largest(lambda m: m * p.da <= veh.a_max + EPS, veh.a_max / p.da)
    s_base = sc.ego.s + 0.5 * sc.ego.v * p.dt
    s_goal = sc.ego.s + p.horizon_s - EPS
    j_goal = max(0, _largest(lambda j: s_base + j * ds < s_goal, (s_goal - s_base) / ds) + 1)
    n_j = j_goal + 2 * (n_k - 1) + max(m_hi, 0) + 2
    i_horizon = max(1, int(math.ceil(p.horizon_t / p.dt - EPS)))
    n_lc = 2 * p.lane_change_steps - 1
    return {
        "n_k": n_k,
        "m_lo": m_lo,
        "m_hi": m_hi,
        "j_goal": j_goal,
        "n_j": n_j,
        "i_horizon": i_horizon,
        "n_lc": n_lc,
        "n_lanes": sc.road.lanes,
    }


def lattice_states(sc: Scenario) -> int:
    """Number of lattice states, terminal layer included (the dense state index's cells)."""
    d = lattice_dimensions(sc)
    return (d["i_horizon"] + 1) * d["n_lanes"] * d["n_lc"] * d["n_j"] * d["n_k"]


def estimate_memory(
    sc: Scenario, full_tables: bool = True, index_kind: str = "dense", oracle_dense: bool = False
) -> int:
    """Bytes of the tables of one planning instance (h_ST, and the oracle over the cone if
    ``full_tables``, and its dense table if ``oracle_dense``)."""
    return int(sum(_memory_terms(sc, full_tables, index_kind, oracle_dense).values()))


def oracle_cone_slots(sc: Scenario) -> int:
    """Upper estimate of the (t, s, v) slots of the oracle's cone storage
    (:class:`sbomp.heuristics.OracleCone`): per layer i >= 1, the stations one can reach in i
    steps (at most j_goal) times the speeds, halved (every lattice state has j - k even)."""
    d = lattice_dimensions(sc)
    reach_step = 2 * (d["n_k"] - 1) + max(d["m_hi"], 0) + 1  # stations one step can advance
    stations = _sum_min(d["j_goal"], reach_step, d["n_k"], d["i_horizon"])
    return (stations * d["n_k"]) // 2 + d["i_horizon"] * d["n_k"]


def _memory_terms(
    sc: Scenario, full_tables: bool, index_kind: str = "dense", oracle_dense: bool = False
) -> dict[str, float]:
    """The estimate's parts [bytes]: h_ST, the oracle over the cone (per slot and lane code
    a reached flag, grown by doubling, and its value; the next layer's marks; the bands) and
    its dense table, the search index (dense or hash: :func:`sbomp.state_index.index_bytes`),
    the other vehicles' positions at every check instant and the per-station tables."""
    d = lattice_dimensions(sc)
    layer = d["j_goal"] * d["n_k"]
    n_inst = d["i_horizon"] * sc.planning.substeps + 1
    codes = d["n_lanes"] * d["n_lc"]
    n_diag = d["j_goal"] // 2 + 2
    bands = n_diag * (d["n_k"] * codes + 24 * d["i_horizon"])  # next layer's marks, bands
    cone = oracle_cone_slots(sc) * codes * (8 + 3) + bands
    return {
        "st": d["i_horizon"] * layer * (8 + 2 + 1),
        "oracle": cone if full_tables else 0,
        "oracle_dense": d["i_horizon"] * codes * layer * 8 if oracle_dense else 0,
        # the search's state index: dense, int32 per lattice state (lazily zeroed pages), or
        # the hash table's first capacity
        "index": index_bytes(index_kind, lattice_states(sc)),
        "others": n_inst * len(sc.others) * 16,
        "stations": d["n_j"] * d["n_k"] * 8 * 4 + d["n_lanes"] * d["n_j"] * 16,
    }


#: the tables of the memory estimate, as a refusal names them
TABLE_NAMES = {
    "st": "the h_ST table",
    "oracle": "the oracle's h_* table over the reachable cone",
    "oracle_dense": "the oracle's dense h_* table",
    "index": "the state index",
    "others": "the other vehicles' positions",
    "stations": "the per-station tables",
}

#: the field that sets each lattice dimension, and the advice to shrink it
_FACTORS = {
    "i_horizon": ("planning.horizon_t", "time layers", "shorten horizon_t or increase dt"),
    "j_goal": ("planning.horizon_s", "stations", "shorten horizon_s or increase da/dt"),
    "n_k": ("vehicle.v_max", "speeds", "lower v_max or increase da/dt"),
    "n_lc": ("planning.lane_change_steps", "lane-change codes", "use fewer lane_change_steps"),
    "n_lanes": ("road.lanes", "lanes", "use fewer lanes"),
    "instants": ("planning.substeps", "check instants", "use fewer substeps or a shorter horizon"),
    "others": ("others", "other vehicles", "list fewer other vehicles"),
}
#: a dimension's size in the default scenario (what "large" is measured against)
_TYPICAL = {
    "i_horizon": 20,
    "j_goal": 1600,
    "n_k": 60,
    "n_lc": 3,
    "n_lanes": 2,
    "instants": 81,
    "others": 4,
}


def _dominant(sc: Scenario, term: str) -> tuple[str, str, str]:
    """(field, dimension, advice) of the dimension that makes a memory term large: the one
    furthest above its size in the default scenario."""
    d = lattice_dimensions(sc)
    dims = {
        "st": ("i_horizon", "j_goal", "n_k"),
        "oracle": ("i_horizon", "j_goal", "n_k", "n_lc", "n_lanes"),
        "oracle_dense": ("i_horizon", "j_goal", "n_k", "n_lc", "n_lanes"),
        "index": ("i_horizon", "j_goal", "n_k", "n_lc", "n_lanes"),
        "others": ("instants", "others"),
        "stations": ("j_goal", "n_k"),
    }[term]
    size = {**d, "instants": d["i_horizon"] * sc.planning.substeps + 1, "others": len(sc.others)}
    best = max(dims, key=lambda n: size[n] / _TYPICAL[n])
    return _FACTORS[best][0], f"{size[best]} {_FACTORS[best][1]}", _FACTORS[best][2]


def check_size(
    sc: Scenario,
    memory_limit: int | None = None,
    oracle: bool = True,
    index_kind: str = "dense",
    oracle_dense: bool = False,
) -> None:
    """Refuse a lattice whose tables would not fit in memory: a ScenarioError naming the
    dominant table, the field behind its dominant dimension (e.g.
    ``planning.lane_change_steps``) and how to shrink it. ``memory_limit`` [bytes]: None
    for the configured one (:func:`sbomp.memory_limit.configured_memory_limit`).
    ``oracle``: count the oracle over the reachable cone; ``oracle_dense``: its dense
    [i, lane, c, j, k] table too."""
    memory_limit = resolve_memory_limit(memory_limit)
    terms = _memory_terms(sc, oracle, index_kind, oracle_dense)
    need = sum(terms.values())
    if need > memory_limit:
        d = lattice_dimensions(sc)
        top = max(terms, key=lambda n: terms[n])
        field, dim, advice = _dominant(sc, top)
        table = TABLE_NAMES[top] if top != "index" else f"the {index_kind} state index"
        raise ScenarioError(
            f"{field}: lattice too large for memory: about {need / 2**20:.0f} MiB needed "
            f"(limit {memory_limit / 2**20:.0f} MiB), mostly {table} "
            f"({terms[top] / 2**20:.0f} MiB) for {dim} "
            f"({d['i_horizon']} time layers x {d['j_goal']} stations x {d['n_k']} speeds x "
            f"{d['n_lanes']} lanes x {d['n_lc']} lane-change codes); {advice}"
        )


#: seconds per elementary operation of the table builders: the slowest of the built-in
#: scenarios with 0 / 50 / 300 extra vehicles and 4 / 20 substeps measured 5.9e-10 s per
#: operation of :func:`estimate_table_work` (h_ST, 2-core machine), rounded up
SECONDS_PER_OP = 1e-9


def _sum_min(cap: int, slope: int, start: int, n: int) -> int:
    """sum over i = 1 .. n-1 of min(cap, slope i + start), in closed form."""
    if n <= 1:
        return 0
    # i < i_c: below the cap
    i_c = min(n, max(1, -(-(cap - start) // slope)))
    below = slope * (i_c - 1) * i_c // 2 + start * (i_c - 1)
    return int(below + cap * (n - i_c))


def estimate_table_work(sc: Scenario, tables: tuple[str, ...] = ("dp", "st")) -> float:
    """Elementary operations of building heuristic tables (names as in
    :meth:`sbomp.planner.PlanningInstance.tables_used`: ``dp``, ``mb``, ``st``, ``oracle``), an
    upper estimate: every reachable (t, s, v) state times its accelerations times the safety
    checks of a step (lanes x substeps x other vehicles), and for the oracle the lanes x
    lane-change codes too."""
    d = lattice_dimensions(sc)
    n_m = d["m_hi"] - d["m_lo"] + 1
    reach_step = 2 * (d["n_k"] - 1) + max(d["m_hi"], 0) + 1  # stations one step can advance
    states = _sum_min(d["j_goal"], reach_step, d["n_k"], d["i_horizon"]) * d["n_k"]
    checks = d["n_lanes"] * (sc.planning.substeps + 1) * max(len(sc.others), 1)
    # h_ST over the cone tests only the vehicles of one lane (bisected: CONVENTIONS 58): at
    # most the most vehicles any lane ever holds, plus the bisection
    per_lane = [0] * sc.road.lanes
    for o in sc.others:
        lanes = {x.lane for x in o.trajectory} if o.trajectory else {o.lane}
        for lane in range(min(lanes), max(lanes) + 1):
            per_lane[lane] += 1
    busy = max(per_lane, default=0)
    tests = min(max(len(sc.others), 1), busy + math.log2(1 + busy))
    st_checks = d["n_lanes"] * (sc.planning.substeps + 1) * max(tests, 1.0)
    per_table = {
        "dp": d["n_j"] * d["n_k"] * n_m,
        "mb": d["n_j"] * d["n_k"],
        "st": states * n_m * st_checks,
        "oracle": states * n_m * checks * d["n_lanes"] * d["n_lc"],
    }
    return float(sum(per_table.get(name, 0) for name in tables))


@numba.njit(cache=True)
def _cost_table(
    n_k: int, m_lo: int, m_hi: int, dv: float, da: float, dt: float, params: tuple
) -> np.ndarray:  # type: ignore[type-arg]
    out = np.full((n_k, m_hi - m_lo + 1), np.inf)
    for k in range(n_k):
        for col in range(m_hi - m_lo + 1):
            m = m_lo + col
            if k + m < 0 or k + m >= n_k:
                continue
            out[k, col] = dissipated_energy_nb(k * dv, m * da, dt, *params)
    return out


def start_free_arrays(sc: Scenario) -> dict[str, np.ndarray]:
    """The lattice arrays that do not depend on the start (ego state, start time): the step
    cost table (speeds x accelerations: vehicle, dt, da), the lights' stations, cycles and
    closed intervals (absolute times) and the ban zones. A closed loop computes them once
    (:mod:`sbomp.replan`) and passes them to :func:`build_lattice` as ``shared``."""
    p, veh = sc.planning, sc.vehicle
    d = lattice_dimensions(sc)
    dv = p.da * p.dt
    cost_table = _cost_table(d["n_k"], d["m_lo"], d["m_hi"], dv, p.da, p.dt, veh.energy_args())
    lights = sc.traffic_lights
    ptr = [0]
    lo: list[float] = []
    hi: list[float] = []
    for tl in lights:
        for a, b in tl.closed:
            lo.append(a)
            hi.append(b)
        ptr.append(len(lo))
    bans = sc.road.no_lane_change
    f64 = np.float64
    return {
        "cost_table": cost_table,
        "light_s": np.array([tl.s for tl in lights], dtype=f64),
        "light_cycle": np.array([tl.cycle for tl in lights], dtype=f64),
        "light_green": np.array([tl.green for tl in lights], dtype=f64),
        "light_offset": np.array([tl.offset for tl in lights], dtype=f64),
        "light_ptr": np.array(ptr, dtype=np.int64),
        "closed_lo": np.array(lo, dtype=f64),
        "closed_hi": np.array(hi, dtype=f64),
        "ban_mask": np.array([sum(1 << lane for lane in z.lanes) for z in bans], dtype=np.int64),
        "ban_lo": np.array([z.start for z in bans], dtype=f64),
        "ban_hi": np.array([z.end for z in bans], dtype=f64),
    }


def build_lattice(
    sc: Scenario,
    memory_limit: int | None = None,
    index_kind: str = "dense",
    shared: dict[str, np.ndarray] | None = None,
) -> Lattice:
    """Compile a scenario into the arrays of its planning instance (``index_kind``: the state
    index the searches will use, for the memory estimate). ``shared``: the start-free arrays
    (:func:`start_free_arrays`) of a scenario that differs from ``sc`` at most in its ego state
    and its other vehicles (None: computed here)."""
    check_size(sc, memory_limit, oracle=False, index_kind=index_kind)
    p, veh, ego = sc.planning, sc.vehicle, sc.ego
    d = lattice_dimensions(sc)
    dv = p.da * p.dt
    ds = 0.5 * p.da * p.dt * p.dt
    n_k, n_j, m_lo, m_hi = d["n_k"], d["n_j"], d["m_lo"], d["m_hi"]
    s_base = ego.s + 0.5 * ego.v * p.dt
    s_goal = ego.s + p.horizon_s
    fixed = start_free_arrays(sc) if shared is None else shared
    cost_table = fixed["cost_table"]

    # speed caps per lane and station (front bumper in [from, to))
    stations = s_base + ds * np.arange(n_j)
    vcap = np.full((sc.road.lanes, n_j), veh.v_max)
    for z in sc.road.speed_limits:
        inside = (stations >= z.start) & (stations < z.end)
        for lane in z.lanes:
            vcap[lane] = np.where(inside, np.minimum(vcap[lane], z.v_max), vcap[lane])
    kcap = np.floor((vcap + EPS) / dv).astype(np.int64)
    kcap -= (kcap * dv > vcap + EPS).astype(np.int64)
    kcap += ((kcap + 1) * dv <= vcap + EPS).astype(np.int64)
    kcap = np.minimum(kcap, n_k - 1)
    kcap_relaxed = kcap.max(axis=0)

    # other vehicles at every safety-check instant t0 + (i*Q + q) dt/Q
    n_inst = d["i_horizon"] * p.substeps + 1
    times = ego.t + np.arange(n_inst) * (p.dt / p.substeps)
    n_obs = len(sc.others)
    obs_s = np.zeros((n_inst, n_obs))
    obs_mask = np.zeros((n_inst, n_obs), dtype=np.int64)
    for o_i, o in enumerate(sc.others):
        obs_s[:, o_i], obs_mask[:, o_i] = positions(o, times, ego.t)
    obs_len = np.array([o.length for o in sc.others], dtype=np.float64)

    # first step: exact start onto the speed grid
    ks = np.arange(n_k)
    a_first = (ks * dv - ego.v) / p.dt
    ok = (a_first >= veh.a_min - EPS) & (a_first <= veh.a_max + EPS)
    first_k = ks[ok].astype(np.int64)
    first_a = a_first[ok]
    from sbomp.model import dissipated_energy_np

    first_cost = dissipated_energy_np(np.full(first_a.shape, ego.v), first_a, p.dt, veh)

    f64 = np.float64
    return Lattice(
        dt=float(p.dt),
        da=float(p.da),
        dv=float(dv),
        ds=float(ds),
        t0=float(ego.t),
        s0=float(ego.s),
        v0=float(ego.v),
        lane0=int(ego.lane),
        s_base=float(s_base),
        s_goal=float(s_goal),
        j_goal=int(d["j_goal"]),
        n_j=int(n_j),
        n_k=int(n_k),
        m_lo=int(m_lo),
        m_hi=int(m_hi),
        n_lanes=int(sc.road.lanes),
        n_lc=int(d["n_lc"]),
        lc_steps=int(p.lane_change_steps),
        lc_cost=float(p.lane_change_cost),
        substeps=int(p.substeps),
        i_horizon=int(d["i_horizon"]),
        gap_min=float(p.gap_min),
        headway=float(p.time_headway),
        ego_length=float(veh.length),
        cost_table=cost_table,
        kcap=np.ascontiguousarray(kcap),
        kcap_relaxed=np.ascontiguousarray(kcap_relaxed),
        obs_s=np.ascontiguousarray(obs_s),
        obs_mask=np.ascontiguousarray(obs_mask),
        obs_len=obs_len,
        light_s=fixed["light_s"],
        light_cycle=fixed["light_cycle"],
        light_green=fixed["light_green"],
        light_offset=fixed["light_offset"],
        light_ptr=fixed["light_ptr"],
        closed_lo=fixed["closed_lo"],
        closed_hi=fixed["closed_hi"],
        ban_mask=fixed["ban_mask"],
        ban_lo=fixed["ban_lo"],
        ban_hi=fixed["ban_hi"],
        first_k=first_k,
        first_a=np.asarray(first_a, dtype=f64),
        first_cost=np.asarray(first_cost, dtype=f64),
    )

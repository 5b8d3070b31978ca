"""The discrete choices an OCP keeps fixed, read off a seed trajectory (usually the plan).

A continuous trajectory of the same problem differs from the plan in its accelerations; what
makes the problem combinatorial is fixed here, so that every constraint is smooth (linear in
the nodes and accelerations, in fact):

* the **lane sequence** (lanes per node, lane-change intervals) and its lane-change cost;
* the **order** of the ego and every other vehicle at every check instant where they share a
  lane: ``ahead`` (the other is ahead: headway rule) or behind, as in the seed;
* the **crossing window** of every traffic light (a maximal interval of allowed crossing
  times, or *not crossed* within the horizon), as in the seed;
* the **side** of every lane-change ban zone on which each lane change happens;
* the **speed-limit cell** of every node: the largest station interval around the seed's node
  on which the node's limit is at least the limit at the seed's node, which is then the
  node's cap (sound, CONVENTIONS 5; the node may not move into a stricter zone);
* the **termination**: the goal (``s_N >= s_goal``, every earlier node short of it) or the
  time horizon (every node short of the goal, terminal cost at the end).

Every constraint is one the seed itself satisfies, so the seed is a feasible point of the OCP
(up to the traffic-light margins :data:`LIGHT_MARGINS` and :data:`LIGHT_PAST`, which matter
only when the seed crosses a stop line within a microsecond of its window's ends). :func:`changes`
enumerates other windows and orders (a bounded number, screened by a kinematic reachability
test) and :func:`with_steps` gives other step counts of a goal-reaching seed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ocp_reference.trajectory import FloatArray, IntArray, Trajectory
from sbomp.prediction import positions
from sbomp.scenario import Scenario, TrafficLight

BoolArray = NDArray[np.bool_]

#: the light windows are shrunk by this much at both ends [s], first the small margin, then
#: (when the solution's crossing instant still falls outside its window) the large one: a
#: position error e of the solver at a standstill before the line moves the crossing instant by
#: sqrt(2 e / a), and the checker compares crossing instants exactly
LIGHT_MARGINS = (1e-6, 1e-3)
LIGHT_MARGIN = LIGHT_MARGINS[0]
#: at the end of its crossing window the ego is at least this far past the stop line [m]
LIGHT_PAST = 1e-6
#: nodes before the end stay this far short of the goal [m] (CONVENTIONS 3 uses 1e-9)
GOAL_MARGIN = 2e-9
#: a node may come this close to a stricter speed-limit zone [m]
CELL_MARGIN = 1e-7
#: which instants and nodes the rules apply to, see :func:`build_structure`
CHECKS = ("planner", "control")


@dataclass(frozen=True)
class GapRows:
    """One row per (check instant, other vehicle) sharing a lane with the ego."""

    interval: IntArray  # control interval of the instant
    tau: FloatArray  # offset into the interval [s]
    time: FloatArray  # absolute time [s]
    vehicle: IntArray  # index into scenario.others
    s_other: FloatArray  # other's front bumper [m]
    length_other: FloatArray  # [m]
    ahead: BoolArray  # True: the other vehicle is ahead (gap_min + headway * v rule)
    run: IntArray  # episode: a maximal run of consecutive shared instants of one vehicle

    @property
    def size(self) -> int:
        return int(self.interval.shape[0])


@dataclass(frozen=True)
class LightChoice:
    """The crossing window [lo, hi] [s] of one light, or ``None``: not crossed in the horizon."""

    light: int
    s: float  # stop line [m]
    window: tuple[float, float] | None


@dataclass(frozen=True)
class BanSide:
    """Lane change on nodes [start, end] keeps to one side of a ban zone (from, to)."""

    start: int
    end: int
    zone_from: float
    zone_to: float
    before: bool  # True: s[end] <= from; False: s[start] >= to


@dataclass(frozen=True)
class Cells:
    """Per-node speed cap [m/s] valid on the station interval [lo, hi] [m] (node 0 unused)."""

    lo: FloatArray
    hi: FloatArray
    cap: FloatArray


@dataclass(frozen=True)
class Tail:
    """Obstacle-free continuation after the time horizon (the continuous V_free)."""

    seed: Trajectory  # the lattice V_free path from the seed's last state (h = dt)
    cells: Cells  # relaxed speed limits (max over lanes) at its nodes


@dataclass(frozen=True)
class Structure:
    """Everything the OCP keeps fixed; see the module docstring."""

    seed: Trajectory
    refine: int
    goal: bool  # True: ends at the goal; False: at the time horizon
    s_goal: float
    gaps: GapRows
    lights: tuple[LightChoice, ...]
    bans: tuple[BanSide, ...]
    cells: Cells
    lane_change_cost: float  # total [J]
    tail: Tail | None
    checks: str = "planner"
    light_margin: float = LIGHT_MARGIN  # [s]
    label: str = "seed"

    @property
    def n(self) -> int:
        return self.seed.n


# --------------------------------------------------------------------------- speed limits


def _limit_pieces(
    sc: Scenario, lanes: tuple[int, ...], relaxed: bool
) -> tuple[FloatArray, FloatArray]:
    """Breakpoints e (len m+1, from -inf to inf) and the cap on each piece [e_p, e_p+1).

    The cap of a state occupying ``lanes`` is the minimum over them of each lane's limit
    (the minimum of the zones covering it and the vehicle's v_max); ``relaxed`` takes the
    maximum over all lanes instead (V_free's rule, CONVENTIONS 4).
    """
    pts = sorted({z.start for z in sc.road.speed_limits} | {z.end for z in sc.road.speed_limits})
    edges = np.array([-math.inf, *pts, math.inf])
    caps = np.empty(len(edges) - 1)
    for p in range(len(caps)):
        x = edges[p] if math.isfinite(edges[p]) else edges[p + 1] - 1.0
        if not math.isfinite(x):
            x = 0.0

        def lane_cap(lane: int, x: float = x) -> float:
            cap = sc.vehicle.v_max
            for z in sc.road.speed_limits:
                if lane in z.lanes and z.start <= x < z.end:
                    cap = min(cap, z.v_max)
            return cap

        pool = range(sc.road.lanes) if relaxed else lanes
        values = [lane_cap(lane) for lane in pool]
        caps[p] = max(values) if relaxed else min(values)
    return edges, caps


def speed_cells(sc: Scenario, traj: Trajectory, relaxed: bool = False, every: int = 1) -> Cells:
    """The speed-limit cell of every ``every``-th node of ``traj`` after the start (see the
    module docstring); the other nodes get the vehicle's v_max only."""
    n1 = traj.n + 1
    lo, hi, cap = np.full(n1, -math.inf), np.full(n1, math.inf), np.full(n1, sc.vehicle.v_max)
    cache: dict[tuple[int, ...], tuple[FloatArray, FloatArray]] = {}
    for i in range(every, n1, every):
        lanes = tuple(sorted({int(traj.lane[i]), int(traj.to_lane[i])}))
        key = () if relaxed else lanes
        if key not in cache:
            cache[key] = _limit_pieces(sc, lanes, relaxed)
        edges, caps = cache[key]
        p = int(np.searchsorted(edges, traj.s[i], side="right") - 1)
        c = caps[p]
        left, right = p, p
        while left > 0 and caps[left - 1] >= c:
            left -= 1
        while right < len(caps) - 1 and caps[right + 1] >= c:
            right += 1
        lo[i], hi[i], cap[i] = edges[left], edges[right + 1], c
    return Cells(lo, hi, cap)


# ----------------------------------------------------------------------------- lights


def light_windows(tl: TrafficLight, t_lo: float, t_hi: float) -> list[tuple[float, float]]:
    """Maximal intervals [lo, hi] [s] of allowed crossing times meeting [t_lo, t_hi].

    Cyclic: green on [n cycle - offset, n cycle - offset + green); ``closed`` intervals are
    removed (CONVENTIONS 10). Ends are returned closed; :data:`LIGHT_MARGINS` make them safe.
    """
    if tl.cyclic:
        n_lo = math.floor((t_lo + tl.offset) / tl.cycle) - 1
        n_hi = math.ceil((t_hi + tl.offset) / tl.cycle) + 1
        base = [
            (n * tl.cycle - tl.offset, n * tl.cycle - tl.offset + tl.green)
            for n in range(n_lo, n_hi + 1)
            if tl.green > 0.0
        ]
    else:
        base = [(-math.inf, math.inf)]
    out: list[tuple[float, float]] = []
    for lo, hi in base:
        pieces = [(lo, hi)]
        for a, b in tl.closed:
            nxt = []
            for x, y in pieces:
                if b < x or a > y:
                    nxt.append((x, y))
                    continue
                if a > x:
                    nxt.append((x, a))
                if b < y:
                    nxt.append((b, y))
            pieces = nxt
        out.extend(p for p in pieces if p[1] > p[0])
    return sorted(p for p in out if p[1] >= t_lo and p[0] <= t_hi)


def crossing_offset(s: float, v: float, a: float, s_light: float, h: float) -> float:
    """The offset tau in [0, h] [s] into a step from station s [m] at speed v [m/s] with
    acceleration a [m/s^2] at which the front bumper reaches the stop line s_light [m]
    (CONVENTIONS 10: the smallest root of s + v tau + a tau^2 / 2 = s_light; 0 when s = s_light).

    This package's own version (DESIGN.md: not the planner's kernel). The roots of
    (a/2) tau^2 + v tau - d = 0 with d = s_light - s > 0 are taken in the cancellation-free
    form q = -(v + sqrt(v^2 + 2 a d)) / 2, tau = -d / q and tau = 2 q / a (Numerical Recipes
    5.6; v >= 0); a step that does not reach the line within h gives h.
    """
    d = s_light - s
    if d <= 0.0:
        return 0.0
    disc = max(v * v + 2.0 * a * d, 0.0)
    q = -0.5 * (v + math.sqrt(disc))
    roots = [-d / q] if q < 0.0 else []
    if a != 0.0 and q != 0.0:
        roots.append(2.0 * q / a)
    inside = [r for r in roots if 0.0 <= r <= h]
    return min(inside) if inside else h


def seed_crossing(traj: Trajectory, s_light: float) -> float | None:
    """The seed's crossing instant [s] of a stop line (CONVENTIONS 10), or None."""
    for i in range(traj.n):
        if traj.s[i] <= s_light < traj.s[i + 1]:
            s, v, a = float(traj.s[i]), float(traj.v[i]), float(traj.a[i])
            return float(traj.t0 + i * traj.h + crossing_offset(s, v, a, s_light, traj.h))
    return None


def lights_valid(sc: Scenario, traj: Trajectory) -> bool:
    """Every stop line ``traj`` crosses is crossed while allowed (CONVENTIONS 10, exactly)."""
    for tl in sc.traffic_lights:
        t_c = seed_crossing(traj, tl.s)
        if t_c is None:
            continue
        if tl.cyclic and not (t_c + tl.offset) % tl.cycle < tl.green:
            return False
        if any(a <= t_c <= b for a, b in tl.closed):
            return False
    return True


def _light_choices(sc: Scenario, traj: Trajectory) -> tuple[LightChoice, ...]:
    out = []
    t_end = traj.t0 + traj.n * traj.h
    for n_l, tl in enumerate(sc.traffic_lights):
        if tl.s < traj.s[0]:
            continue  # already behind the ego
        t_c = seed_crossing(traj, tl.s)
        if t_c is None:
            out.append(LightChoice(n_l, tl.s, None))
            continue
        wins = light_windows(tl, traj.t0, t_end)
        inside = [w for w in wins if w[0] <= t_c <= w[1]]
        if not inside:
            raise ValueError(f"seed crosses light {tl.id!r} at t = {t_c} s outside green")
        out.append(LightChoice(n_l, tl.s, inside[0]))
    return tuple(out)


# ------------------------------------------------------------------------------ safety


def gap_rows(
    sc: Scenario, traj: Trajectory, instants: Trajectory | None = None
) -> tuple[GapRows, float]:
    """The order constraints of ``traj`` and its largest safety shortfall [m] (0 if safe).

    The check instants and the ego's lanes at them are those of ``instants`` (a trajectory
    with the same motion, coarser or equal; default ``traj`` itself), located in ``traj``.
    """
    pl, veh = sc.planning, sc.vehicle
    _, _, times, mask = (instants if instants is not None else traj).check_instants(pl.substeps)
    idx, tau = traj.at(times)
    s_e, v_e = traj.position(times)
    cols: dict[str, list[NDArray[np.generic]]] = {k: [] for k in GapRows.__dataclass_fields__}
    worst = 0.0
    run_id = 0
    for o_i, o in enumerate(sc.others):
        s_o, m_o = positions(o, times, sc.ego.t)
        shared = (m_o & mask) != 0
        if not shared.any():
            continue
        short_ahead = (pl.gap_min + pl.time_headway * v_e) - ((s_o - o.length) - s_e)
        short_behind = pl.gap_min - ((s_e - veh.length) - s_o)
        # the rule the seed satisfies; if neither (an unsafe seed), the nearer one
        ahead = np.where(
            short_ahead <= 0.0,
            True,
            np.where(short_behind <= 0.0, False, short_ahead <= short_behind),
        )
        worst = max(
            worst, float(np.max(np.where(shared, np.minimum(short_ahead, short_behind), 0)))
        )
        sel = np.flatnonzero(shared)
        # runs of consecutive shared instants
        starts = np.concatenate([[True], np.diff(sel) > 1])
        runs = run_id + np.cumsum(starts) - 1
        run_id = int(runs[-1]) + 1
        cols["interval"].append(idx[sel])
        cols["tau"].append(tau[sel])
        cols["time"].append(times[sel])
        cols["vehicle"].append(np.full(sel.size, o_i, dtype=np.int64))
        cols["s_other"].append(s_o[sel])
        cols["length_other"].append(np.full(sel.size, o.length))
        cols["ahead"].append(ahead[sel].astype(bool))
        cols["run"].append(runs.astype(np.int64))
    dtypes = {"interval": np.int64, "vehicle": np.int64, "run": np.int64, "ahead": bool}

    def cat(name: str) -> NDArray[np.generic]:
        dt = dtypes.get(name, np.float64)
        return np.concatenate(cols[name]).astype(dt) if cols[name] else np.zeros(0, dtype=dt)

    rows = GapRows(
        interval=cat("interval").astype(np.int64),
        tau=cat("tau").astype(np.float64),
        time=cat("time").astype(np.float64),
        vehicle=cat("vehicle").astype(np.int64),
        s_other=cat("s_other").astype(np.float64),
        length_other=cat("length_other").astype(np.float64),
        ahead=cat("ahead").astype(bool),
        run=cat("run").astype(np.int64),
    )
    return rows, max(worst, 0.0)


# -------------------------------------------------------------------------- lane changes


def _ban_sides(sc: Scenario, traj: Trajectory, refine: int) -> tuple[BanSide, ...]:
    out = []
    n_change = sc.planning.lane_change_steps * refine
    for i in np.flatnonzero(traj.lane_change).tolist():
        pair = {int(traj.lane[i]), int(traj.lane[i] + traj.lane_change[i])}
        end = min(i + n_change, traj.n)
        for z in sc.road.no_lane_change:
            if not pair <= set(z.lanes):
                continue
            before = bool(traj.s[end] <= z.start)
            if not before and not traj.s[i] >= z.end:
                raise ValueError(f"seed changes lanes inside the no_lane_change zone {z}")
            out.append(BanSide(i, end, z.start, z.end, before))
    return tuple(out)


# ---------------------------------------------------------------------------- building


def build_structure(
    sc: Scenario,
    seed: Trajectory,
    *,
    refine: int = 1,
    goal: bool | None = None,
    tail: Trajectory | None = None,
    checks: str = "planner",
) -> tuple[Structure, float]:
    """The structure of a seed given per planner step (``seed.h == dt``), refined ``refine``
    times; returns it and the seed's largest safety shortfall [m] at the check instants.

    ``checks``: ``"planner"`` keeps the problem's own rules whatever ``refine`` is (safety at
    the planner's instants ``t0 + n dt / substeps``, speed limits at the planner's states), so
    that refining only enlarges the control space (nested problems, J_OCP(k) non-increasing,
    the plan feasible for every k); ``"control"`` applies them per control interval (safety
    at ``substeps`` instants of every control interval, limits at every node), which is what
    the checker's continuous mode checks, a stricter problem for ``refine > 1``.
    ``goal`` defaults to whether the seed ends at the goal. ``tail`` is the obstacle-free
    continuation for a time-horizon end (None: terminal lower bound instead).
    """
    if checks not in CHECKS:
        raise ValueError(f"checks: must be one of {CHECKS}, got {checks!r}")
    s_goal = sc.ego.s + sc.planning.horizon_s
    if goal is None:
        goal = bool(seed.s[-1] >= s_goal - 1e-9)
    traj = seed.refined(refine)
    planner = checks == "planner"
    gaps, worst = gap_rows(sc, traj, seed if planner else None)
    lc_cost = float(np.count_nonzero(traj.lane_change)) * sc.planning.lane_change_cost
    tail_spec = None
    if not goal and tail is not None:
        tail_spec = Tail(tail, speed_cells(sc, tail, relaxed=True))
    st = Structure(
        seed=traj,
        refine=refine,
        goal=goal,
        s_goal=s_goal,
        gaps=gaps,
        lights=_light_choices(sc, traj),
        bans=_ban_sides(sc, traj, refine),
        cells=speed_cells(sc, traj, every=refine if planner else 1),
        lane_change_cost=lc_cost,
        tail=tail_spec,
        checks=checks,
    )
    return st, worst


# --------------------------------------------------------------------------- enumeration


def _reach(sc: Scenario, times: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Kinematic bounds on the ego's station at ``times`` [s]: full braking and full throttle."""
    veh, ego = sc.vehicle, sc.ego
    tau = np.maximum(np.asarray(times) - ego.t, 0.0)
    t_stop = ego.v / -veh.a_min
    tb = np.minimum(tau, t_stop)
    s_min = ego.s + ego.v * tb + 0.5 * veh.a_min * tb * tb
    t_top = max(veh.v_max - ego.v, 0.0) / veh.a_max
    ta = np.minimum(tau, t_top)
    s_max = ego.s + ego.v * ta + 0.5 * veh.a_max * ta * ta + (tau - ta) * max(veh.v_max, ego.v)
    return s_min, s_max


def plausible(sc: Scenario, st: Structure) -> bool:
    """Necessary conditions of the kinematic envelope (screens hopeless combinations)."""
    g = st.gaps
    if g.size:
        s_min, s_max = _reach(sc, g.time)
        ahead_ok = s_min <= g.s_other - g.length_other - sc.planning.gap_min
        behind_ok = s_max >= g.s_other + sc.vehicle.length + sc.planning.gap_min
        if not np.all(np.where(g.ahead, ahead_ok, behind_ok)):
            return False
    t_end = st.seed.t0 + st.n * st.seed.h
    for lc in st.lights:
        if lc.window is None:
            if _reach(sc, np.array([t_end]))[0][0] > lc.s:
                return False
            if st.goal and lc.s < st.s_goal:
                return False
            continue
        lo, hi = lc.window[0] + st.light_margin, lc.window[1] - st.light_margin
        if hi < lo or hi <= st.seed.t0:
            return False
        if lo > st.seed.t0 and _reach(sc, np.array([lo]))[0][0] > lc.s:
            return False
        if hi < t_end and _reach(sc, np.array([hi]))[1][0] < lc.s:
            return False
    return True


@dataclass(frozen=True)
class Change:
    """A change of the seed's combinatorial choices: light windows (by the light's index in
    ``scenario.traffic_lights``; ``None``: not crossed) and reversed runs of shared instants
    (keyed by the vehicle's index and the run's first instant [s])."""

    label: str
    lights: tuple[tuple[int, tuple[float, float] | None], ...] = ()
    flips: frozenset[tuple[int, float]] = frozenset()


def _run_keys(g: GapRows) -> list[tuple[int, float]]:
    """(vehicle, first instant of its run [s]) of every row."""
    first: dict[int, float] = {}
    for r, t in zip(g.run.tolist(), g.time.tolist(), strict=True):
        first.setdefault(r, t)
    return [
        (v, round(first[r], 9)) for v, r in zip(g.vehicle.tolist(), g.run.tolist(), strict=True)
    ]


def apply_change(st: Structure, change: Change) -> Structure:
    """The structure with ``change`` applied (unknown lights and runs are ignored)."""
    windows = dict(change.lights)
    lights = tuple(
        LightChoice(lc.light, lc.s, windows[lc.light]) if lc.light in windows else lc
        for lc in st.lights
    )
    gaps = st.gaps
    if change.flips and gaps.size:
        hit = np.array([k in change.flips for k in _run_keys(gaps)], dtype=bool)
        gaps = replace(gaps, ahead=np.where(hit, ~gaps.ahead, gaps.ahead))
    return replace(st, lights=lights, gaps=gaps, label=change.label)


def with_lights(st: Structure, lights: tuple[LightChoice, ...]) -> Structure:
    """The structure with the light choices of another one (matched by light index)."""
    by_index = {lc.light: lc for lc in lights}
    return replace(st, lights=tuple(by_index.get(lc.light, lc) for lc in st.lights))


def with_steps(seed: Trajectory, n: int) -> Trajectory | None:
    """The seed cut to ``n`` steps, or continued at constant speed in its last lane up to
    ``n`` steps (None when it ends mid-lane-change and would have to be continued)."""
    if n < 1:
        return None
    if n <= seed.n:
        return Trajectory(
            seed.t0,
            seed.h,
            seed.s[: n + 1],
            seed.v[: n + 1],
            seed.a[:n],
            seed.lane[: n + 1],
            seed.to_lane[: n + 1],
            seed.lane_change[:n],
        )
    if seed.lane[-1] != seed.to_lane[-1]:
        return None
    extra = n - seed.n
    steps = np.arange(1, extra + 1, dtype=np.float64)
    return Trajectory(
        seed.t0,
        seed.h,
        np.concatenate([seed.s, seed.s[-1] + seed.v[-1] * seed.h * steps]),
        np.concatenate([seed.v, np.full(extra, seed.v[-1])]),
        np.concatenate([seed.a, np.zeros(extra)]),
        np.concatenate([seed.lane, np.full(extra, seed.lane[-1])]),
        np.concatenate([seed.to_lane, np.full(extra, seed.to_lane[-1])]),
        np.concatenate([seed.lane_change, np.zeros(extra, dtype=np.int64)]),
    )


def changes(sc: Scenario, st: Structure, max_count: int = 8) -> list[Change]:
    """Up to ``max_count`` changes of the seed's light windows and vehicle orders.

    Single changes first (each light's other windows, *not crossed*, then each run of a
    vehicle's shared instants reversed, nearest approach first), then pairs of single changes;
    every one must pass the kinematic screen :func:`plausible` on ``st``.
    """
    t_end = st.seed.t0 + st.n * st.seed.h
    singles: list[Change] = []
    for lc in st.lights:
        tl = sc.traffic_lights[lc.light]
        options: list[tuple[float, float] | None] = list(light_windows(tl, st.seed.t0, t_end))
        options.append(None)
        for w in options:
            if w == lc.window:
                continue
            name = "not crossed" if w is None else f"[{w[0]:.6g}, {w[1]:.6g}]"
            singles.append(Change(f"light {tl.id} {name}", lights=((lc.light, w),)))
    g = st.gaps
    if g.size:
        s_e, _ = st.seed.position(g.time)
        dist = np.abs(g.s_other - s_e)
        keys = _run_keys(g)
        nearest: dict[tuple[int, float], float] = {}
        for k, d in zip(keys, dist.tolist(), strict=True):
            nearest[k] = min(nearest.get(k, math.inf), d)
        for k in sorted(nearest, key=nearest.__getitem__):
            label = f"order {sc.others[k[0]].id} from t = {k[1]:.6g} s reversed"
            singles.append(Change(label, flips=frozenset({k})))
    out: list[Change] = []
    for size in (1, 2):
        for combo in itertools.combinations(singles, size):
            if len(out) >= max_count:
                return out
            touched = [n for c in combo for n, _ in c.lights]
            if len(touched) != len(set(touched)):
                continue
            change = Change(
                "; ".join(c.label for c in combo),
                lights=tuple(x for c in combo for x in c.lights),
                flips=frozenset().union(*(c.flips for c in combo)),
            )
            if plausible(sc, apply_change(st, change)):
                out.append(change)
    return out

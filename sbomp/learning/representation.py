"""Situation representation (paper §3.1): a lane x s x t grid of the planning horizon, plus the
node's "virtual obstacle".

The grid is computed once per planning instance from the lattice arrays, in physical units:
cells of ``cell_s`` metres by ``cell_t`` seconds, from ``behind`` metres behind the start to
``ahead`` metres beyond the goal, and from t0 to the time horizon plus the longest look-ahead.
Its channels (``uint8``, shape ``[4, lanes, n_t, n_s]``):

* ``VEHICLE``  -- cells where the ego's *front bumper* would be unsafe next to another vehicle
  (its body plus the speed-independent safety envelope ``[s_o - L_o - gap_min, s_o + L_e +
  gap_min]``; the speed-dependent headway is added per node from the node's own speed);
* ``RED``      -- the stop-line cell of a traffic light while it may not be crossed (all lanes);
* ``BAN``      -- row ``l``: a lane change between lanes ``l`` and ``l + 1`` is banned here;
* ``SPEED``    -- the speed limit of the lane at the cell in units of 0.5 m/s (vehicle v_max
  included).

The node-specific part is the virtual obstacle: the node continuing at its speed ``v`` from its
station ``s`` at time ``t``. :func:`situation_features` samples the grid along it, in the
node's own lane and its neighbours, at the look-ahead times of :class:`RepresentationConfig`,
giving dimensionless numbers (:func:`situation_feature_names`). Nothing depends on the
lattice's indices: a scenario on another lattice gets the same features for the same physical
situation. :func:`build_situation` derives the O(1) look-up tables (free distance ahead and
behind, time to green, ban extents, speed limits ahead) from a stored grid (training);
:func:`situation_of_lattice` computes the same tables for a live instance (planning) without
writing the grid, deciding every cell with the same functions (CONVENTIONS 25), so that
features are computed the same way in both.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np

from sbomp.lattice import Lattice

#: bump when the meaning of a feature changes (part of the config hash)
FEATURE_VERSION = 2

VEHICLE, RED, BAN, SPEED = 0, 1, 2, 3
N_CHANNELS = 4
SPEED_UNIT = 0.5  # m/s per unit of the SPEED channel
#: the largest gap_cap / cell_s (the distance tables' free-cell counts are uint16)
MAX_CAP_CELLS = 65_000


@dataclass(frozen=True)
class RepresentationConfig:
    """Resolution and extent of the situation grid and of the node features (SI units).

    cell_s [m] and cell_t [s] the grid resolution; behind [m] the extent behind the start and
    ahead [m] beyond the goal; lookahead [s] the virtual obstacle's sample times for the gaps
    ahead (own and neighbouring lanes), lookbehind [s] those for the gaps behind (neighbouring
    lanes); gap_cap [m] the distance at which a lane counts as free; speed_window [m] the
    distance ahead over which the lowest speed limit is taken; walks: add the anchor's
    own-lane walks (:mod:`sbomp.learning.features`) to the node features.
    """

    cell_s: float = 2.0
    cell_t: float = 0.5
    behind: float = 60.0
    ahead: float = 100.0
    lookahead: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0, 8.0)
    lookbehind: tuple[float, ...] = (0.0, 1.0, 2.0)
    gap_cap: float = 100.0
    speed_window: float = 50.0
    walks: bool = True
    version: int = FEATURE_VERSION

    def __post_init__(self) -> None:
        def finite(x: Any, low: float, strict: bool) -> bool:
            ok = isinstance(x, int | float) and math.isfinite(x)
            return ok and (x > low if strict else x >= low)

        for name in ("cell_s", "cell_t", "gap_cap", "speed_window", "behind", "ahead"):
            value, strict = getattr(self, name), name not in ("behind", "ahead")
            if not finite(value, 0.0, strict):
                rule = "> 0" if strict else ">= 0"
                raise ValueError(f"representation: {name} must be finite and {rule}, got {value!r}")
        for name in ("lookahead", "lookbehind"):
            taus = getattr(self, name)
            if not all(finite(x, 0.0, False) for x in taus):
                raise ValueError(f"representation: {name} must hold times >= 0 [s], got {taus!r}")
        if self.gap_cap / self.cell_s > MAX_CAP_CELLS:
            raise ValueError(
                f"representation: gap_cap / cell_s must be <= {MAX_CAP_CELLS} (the distance "
                f"tables count free cells in 16 bits), got {self.gap_cap} / {self.cell_s}"
            )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["lookahead"] = list(self.lookahead)
        d["lookbehind"] = list(self.lookbehind)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RepresentationConfig:
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"representation: unknown field(s) {', '.join(sorted(unknown))}")
        kw = dict(d)
        for key in ("lookahead", "lookbehind"):
            if key in kw:
                kw[key] = tuple(float(x) for x in kw[key])
        return cls(**kw)

    def hash(self) -> str:
        """A short stable hash of the configuration (16 hex digits)."""
        return _config_hash_of(self)


@lru_cache(maxsize=64)
def _config_hash_of(cfg: RepresentationConfig) -> str:
    return config_hash(cfg.to_dict())


def config_hash(obj: Any) -> str:
    """sha256 (first 16 hex digits) of the canonical JSON of ``obj``."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def config_difference(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Names of the fields in which two configuration dictionaries differ."""
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def situation_feature_names(cfg: RepresentationConfig) -> list[str]:
    """Names of the situation features, in order (see :func:`situation_features`)."""
    names = [
        "v",
        "time_left",
        "dist_left",
        "anchor_per_metre",
        "anchor_over_dp",
        "lc_cost_over_anchor",
        "lc_duration",
        "lc_direction",
        "lc_remaining",
        "lanes_right",
        "lanes_left",
        "stop_distance",
        "headway_gap",
    ]
    for r in ("right", "own", "left"):
        names += [f"gap_ahead_{r}_{tau:g}s" for tau in cfg.lookahead]
    for r in ("right", "left"):
        names += [f"gap_behind_{r}_{tau:g}s" for tau in cfg.lookbehind]
    names += ["light_dist", "light_wait_now", "light_wait_arrival", "light_arrival_time"]
    names += ["ban_len_right", "ban_next_right", "ban_len_left", "ban_next_left"]
    names += ["limit_margin", "limit_margin_ahead"]
    return names


# --------------------------------------------------------------------------------- the grid


class SituationGrid(NamedTuple):
    """The grid of one planning instance and where it lies: cell 0 starts at ``origin_s`` [m]
    and is centred at ``origin_t`` [s] (both absolute)."""

    channels: np.ndarray  # uint8 [N_CHANNELS, lanes, n_t, n_s]
    origin_s: float
    origin_t: float
    cell_s: float
    cell_t: float


def grid_shape(L: Lattice, cfg: RepresentationConfig) -> tuple[int, int, int, int]:
    """Shape of the grid of a lattice (without building it)."""
    t_span = L.i_horizon * L.dt + max(cfg.lookahead + cfg.lookbehind + (0.0,))
    n_t = int(math.ceil(t_span / cfg.cell_t - 1e-9)) + 1
    n_s = int(math.ceil((L.s_goal - L.s0 + cfg.behind + cfg.ahead) / cfg.cell_s - 1e-9))
    return (N_CHANNELS, L.n_lanes, n_t, max(n_s, 1))


# The cells of each channel are decided by the functions below, which both the grid
# (:func:`build_grid`: plots, datasets) and the planner's direct look-up tables
# (:func:`situation_of_lattice`, no grid) call, so that the two cannot differ.


@numba.njit(cache=True, inline="always")
def _mark_vehicles(L, t_rel, origin_s, cell_s, occ):  # type: ignore[no-untyped-def]
    """Set occ[lane, c] = 1 on the VEHICLE cells at t0 + t_rel [s] (occ: [lanes, n_s])."""
    n_lanes, n_s = occ.shape
    n_inst = L.obs_s.shape[0]
    q_dt = L.dt / L.substeps
    # other vehicles: interpolate the lattice's check instants, extrapolate linearly after
    x = t_rel / q_dt
    a = int(math.floor(x))
    if a >= n_inst - 1:
        a = max(n_inst - 2, 0)
    b = min(a + 1, n_inst - 1)
    w = x - a
    near = a if w < 0.5 else b
    for o in range(L.obs_len.shape[0]):
        if n_inst == 1:
            so = L.obs_s[0, o]
        else:
            so = L.obs_s[a, o] + w * (L.obs_s[b, o] - L.obs_s[a, o])
        mask = L.obs_mask[min(near, n_inst - 1), o]
        lo = so - L.obs_len[o] - L.gap_min
        hi = so + L.ego_length + L.gap_min
        c_lo = int(math.floor((lo - origin_s) / cell_s))
        c_hi = int(math.floor((hi - origin_s) / cell_s))
        if c_hi < 0 or c_lo >= n_s:
            continue
        c_lo = max(c_lo, 0)
        c_hi = min(c_hi, n_s - 1)
        for lane in range(n_lanes):
            if mask & (np.int64(1) << lane):
                for c in range(c_lo, c_hi + 1):
                    occ[lane, c] = 1


@numba.njit(cache=True, inline="always")
def _red_cell(L, m, t_abs, origin_s, cell_s, n_s):  # type: ignore[no-untyped-def]
    """The RED cell of light m at time t_abs [s], or -1 (crossable, or off the grid)."""
    red = False
    if L.light_cycle[m] > 0.0:
        phase = (t_abs + L.light_offset[m]) % L.light_cycle[m]
        if not phase < L.light_green[m]:
            red = True
    for r in range(L.light_ptr[m], L.light_ptr[m + 1]):
        if L.closed_lo[r] <= t_abs <= L.closed_hi[r]:
            red = True
    c = int(math.floor((L.light_s[m] - origin_s) / cell_s))
    return c if red and 0 <= c < n_s else -1


@numba.njit(cache=True, inline="always")
def _mark_lanes(L, origin_s, cell_s, ban, speed):  # type: ignore[no-untyped-def]
    """The time-invariant channels' row: ban[l, c] = 1 where a lane change between l and l + 1
    is banned, speed[l, c] the limit in SPEED_UNIT (ban, speed: zeroed [lanes, n_s])."""
    n_lanes, n_s = speed.shape
    for c in range(n_s):
        s_lo = origin_s + c * cell_s
        s_hi = s_lo + cell_s
        s_mid = s_lo + 0.5 * cell_s
        for lane in range(n_lanes - 1):
            pair = (np.int64(1) << lane) | (np.int64(1) << (lane + 1))
            banned = False
            for z in range(L.ban_lo.shape[0]):
                if (L.ban_mask[z] & pair) == pair and s_lo < L.ban_hi[z] and s_hi > L.ban_lo[z]:
                    banned = True
            if banned:
                ban[lane, c] = 1
        j = int(round((s_mid - L.s_base) / L.ds))
        j = min(max(j, 0), L.n_j - 1)
        for lane in range(n_lanes):
            speed[lane, c] = min(int(math.floor(L.kcap[lane, j] * L.dv / SPEED_UNIT + 1e-9)), 255)


@numba.njit(cache=True)
def _fill_grid(L, out, origin_s, cell_s, cell_t):  # type: ignore[no-untyped-def]
    _, n_lanes, n_t, n_s = out.shape
    for n in range(n_t):
        t_rel = n * cell_t
        _mark_vehicles(L, t_rel, origin_s, cell_s, out[VEHICLE, :, n, :])
        # traffic lights: the stop-line cell while the light may not be crossed
        for m in range(L.light_s.shape[0]):
            c = _red_cell(L, m, L.t0 + t_rel, origin_s, cell_s, n_s)
            if c >= 0:
                for lane in range(n_lanes):
                    out[RED, lane, n, c] = 1
    # lane-change bans (row l: between l and l + 1) and speed limits; time-invariant: the
    # first time row is computed, then copied to the others (row by row, in memory order)
    if n_t > 0:
        _mark_lanes(L, origin_s, cell_s, out[BAN, :, 0, :], out[SPEED, :, 0, :])
    for ch in range(BAN, SPEED + 1):
        for lane in range(n_lanes):
            for n in range(1, n_t):
                for c in range(n_s):
                    out[ch, lane, n, c] = out[ch, lane, 0, c]


def build_grid(L: Lattice, cfg: RepresentationConfig) -> SituationGrid:
    """The situation grid of a planning instance (see the module docstring)."""
    out = np.zeros(grid_shape(L, cfg), dtype=np.uint8)
    origin_s = L.s0 - cfg.behind
    _fill_grid(L, out, origin_s, cfg.cell_s, cfg.cell_t)
    return SituationGrid(out, origin_s, L.t0, cfg.cell_s, cfg.cell_t)


# ------------------------------------------------------------------ look-up tables, features


class Situation(NamedTuple):
    """What :func:`situation_features` reads: grid look-up tables and the instance scalars."""

    # free cells from the cell on (ahead) and back from it (behind), uint16 [lanes, rows,
    # n_s], counted up to free_cells_cap (a lane free beyond gap_cap), at the time rows that
    # can be read (row_of[n]: the row of time row n; every other maps to the last row, that
    # of an empty lane); in metres by _metres
    dist_ahead: np.ndarray
    dist_behind: np.ndarray
    row_of: np.ndarray  # int64 [n_t]
    light_next: np.ndarray  # float32 [n_s]: distance to the next stop line from the cell start
    wait_green: np.ndarray  # float32 [n_t, n_s]: time until the stop line is crossable [s]
    ban_len: np.ndarray  # float32 [lanes, n_s]: banned distance left from the cell start [m]
    ban_next: np.ndarray  # float32 [lanes, n_s]: distance to the next banned cell [m]
    vlim: np.ndarray  # float32 [lanes, n_s]: speed limit [m/s]
    vlim_ahead: np.ndarray  # float32 [lanes, n_s]: lowest limit over speed_window ahead [m/s]
    lookahead: np.ndarray  # float64 [n_a] [s]
    lookbehind: np.ndarray  # float64 [n_b] [s]
    origin_s: float
    origin_t: float
    cell_s: float
    cell_t: float
    gap_cap: float
    n_lanes: int
    walks: bool
    # lattice and vehicle scalars
    t0: float
    dt: float
    s_base: float
    ds: float
    dv: float
    s_goal: float
    t_end: float
    lc_steps: int
    lc_cost: float
    headway: float
    brake: float  # |a_min| [m/s^2]
    e_ref: float  # lowest dissipated energy per metre [J/m]


#: scalars a Situation needs beyond the grid (stored with each dataset scenario)
SCALAR_FIELDS = (
    "t0",
    "dt",
    "s_base",
    "ds",
    "dv",
    "s_goal",
    "t_end",
    "lc_steps",
    "lc_cost",
    "headway",
    "brake",
    "e_ref",
)


def instance_scalars(L: Lattice, e_ref: float) -> dict[str, float]:
    """The scalars of :class:`Situation` for a lattice; ``e_ref`` [J/m] from the vehicle."""
    return {
        "t0": L.t0,
        "dt": L.dt,
        "s_base": L.s_base,
        "ds": L.ds,
        "dv": L.dv,
        "s_goal": L.s_goal,
        "t_end": L.t0 + L.i_horizon * L.dt,
        "lc_steps": L.lc_steps,
        "lc_cost": L.lc_cost,
        "headway": L.headway,
        "brake": max(-L.m_lo * L.da, 1e-3),
        "e_ref": float(e_ref),
    }


@numba.njit(cache=True, inline="always")
def _time_cell(origin_t, cell_t, n_t, t):  # type: ignore[no-untyped-def]
    """The grid's time row of time t [s] (clamped to the grid)."""
    n = int(round((t - origin_t) / cell_t))
    return min(max(n, 0), n_t - 1)


@numba.njit(cache=True)
def _read_rows(origin_t, cell_t, n_t, t0, dt, n_i, taus):  # type: ignore[no-untyped-def]
    """row_of[n] for the time rows n situation_features can read the distance tables at (the
    time cells of t0 + i dt + tau, i = 0 .. n_i, tau in the lookahead and lookbehind times,
    computed by the same expressions as there): their rows 0, 1, ... in time order; every
    other row maps to the last row, which holds the free distance of an empty lane. Returns
    (row_of int64 [n_t], number of rows read)."""
    read = np.zeros(n_t, dtype=np.bool_)
    for i in range(n_i + 1 if n_t > 0 else 0):
        t = t0 + i * dt
        for tau in taus:
            read[_time_cell(origin_t, cell_t, n_t, t + tau)] = True
    n_read = 0
    for n in range(n_t):
        n_read += read[n]
    row_of = np.full(n_t, n_read, dtype=np.int64)
    r = 0
    for n in range(n_t):
        if read[n]:
            row_of[n] = r
            r += 1
    return row_of, n_read


@numba.njit(cache=True, inline="always")
def _free_cells(occ, cap_cells, ahead, behind):  # type: ignore[no-untyped-def]
    """Free cells from each cell on (ahead) and back from it (behind) along one lane's row
    (occ [n_s] nonzero: VEHICLE), counted as integers up to cap_cells."""
    n_s = occ.shape[0]
    free = cap_cells
    for c in range(n_s - 1, -1, -1):
        free = 0 if occ[c] else min(free + 1, cap_cells)
        ahead[c] = free
    free = cap_cells
    for c in range(n_s):
        free = 0 if occ[c] else min(free + 1, cap_cells)
        behind[c] = free


@numba.njit(cache=True, inline="always")
def _light_tables(red, cell_s, cell_t, gap_cap):  # type: ignore[no-untyped-def]
    """light_next [n_s] and wait_green [n_t, n_s] from red [n_t, n_s] (nonzero: RED)."""
    n_t, n_s = red.shape
    line = np.zeros(n_s, dtype=np.bool_)
    for n in range(n_t):
        for c in range(n_s):
            if red[n, c]:
                line[c] = True
    light_next = np.empty(n_s, dtype=np.float32)
    d = gap_cap
    for c in range(n_s - 1, -1, -1):
        d = 0.0 if line[c] else min(d + cell_s, gap_cap)
        light_next[c] = d
    wait = np.zeros((n_t, n_s), dtype=np.float32)
    for c in range(n_s):
        if not line[c]:
            continue
        w = 0.0
        for n in range(n_t - 1, -1, -1):
            w = w + cell_t if red[n, c] else 0.0
            wait[n, c] = w
    return light_next, wait


@numba.njit(cache=True, inline="always")
def _lane_tables(ban, speed, cell_s, gap_cap, window):  # type: ignore[no-untyped-def]
    """ban_len, ban_next, vlim, vlim_ahead [lanes, n_s] from the BAN and SPEED row [lanes,
    n_s] (the channels are time-invariant)."""
    n_lanes, n_s = speed.shape
    ban_len = np.zeros((n_lanes, n_s), dtype=np.float32)
    ban_next = np.zeros((n_lanes, n_s), dtype=np.float32)
    vlim = np.empty((n_lanes, n_s), dtype=np.float32)
    vlim_ahead = np.empty((n_lanes, n_s), dtype=np.float32)
    w_cells = max(int(round(window / cell_s)), 1)
    for lane in range(n_lanes):
        run = 0.0
        nxt = gap_cap
        for c in range(n_s - 1, -1, -1):
            if lane < n_lanes - 1 and ban[lane, c]:
                run = min(run + cell_s, gap_cap)
                nxt = 0.0
            else:
                run = 0.0
                nxt = min(nxt + cell_s, gap_cap)
            ban_len[lane, c] = run
            ban_next[lane, c] = nxt
        for c in range(n_s):
            vlim[lane, c] = speed[lane, c] * SPEED_UNIT
        for c in range(n_s):
            m = vlim[lane, c]
            for e in range(c, min(c + w_cells, n_s)):
                if vlim[lane, e] < m:
                    m = vlim[lane, e]
            vlim_ahead[lane, c] = m
    return ban_len, ban_next, vlim, vlim_ahead


def free_cells_cap(gap_cap: float, cell_s: float) -> int:
    """The free-cell count [cells] at which a lane counts as free (gap_cap [m] reached with
    cells of cell_s [m]; see :class:`Situation`): one more than gap_cap / cell_s, so that
    the count times cell_s exceeds gap_cap."""
    if gap_cap / cell_s > MAX_CAP_CELLS:  # (as RepresentationConfig checks its own cells)
        raise ValueError(f"representation: gap_cap / cell_s must be <= {MAX_CAP_CELLS}")
    return int(math.ceil(gap_cap / cell_s)) + 1


class TableSpec(NamedTuple):
    """What the look-up tables of a grid are computed for, besides its cells: the times
    ``taus`` [s] the features read the distance tables at (lookahead, then lookbehind), the
    free-cell count ``cap_cells`` that means a free lane (:func:`free_cells_cap`), the cells'
    length ``cell_s`` [m] and duration ``cell_t`` [s], ``gap_cap`` [m] and the speed limits'
    ``window`` [m] (:class:`RepresentationConfig`)."""

    taus: np.ndarray
    cap_cells: int
    cell_s: float
    cell_t: float
    gap_cap: float
    window: float


def table_spec(cfg: RepresentationConfig, cell_s: float, cell_t: float) -> TableSpec:
    """The :class:`TableSpec` of ``cfg`` for a grid of cells ``cell_s`` [m] x ``cell_t`` [s]."""
    return TableSpec(
        _taus(cfg),
        free_cells_cap(cfg.gap_cap, cell_s),
        float(cell_s),
        float(cell_t),
        float(cfg.gap_cap),
        float(cfg.speed_window),
    )


@numba.njit(cache=True, inline="always")
def _distance_tables(n_lanes, n_read, n_s, cap_cells):  # type: ignore[no-untyped-def]
    """The distance tables ahead and behind [lanes, n_read + 1, n_s], their last row that of
    an empty lane (the row every unread time row maps to)."""
    ahead = np.empty((n_lanes, n_read + 1, n_s), dtype=np.uint16)
    behind = np.empty((n_lanes, n_read + 1, n_s), dtype=np.uint16)
    ahead[:, n_read, :] = cap_cells
    behind[:, n_read, :] = cap_cells
    return ahead, behind


@numba.njit(cache=True)
def _tables(ch, origin_t, t0, dt, n_i, spec):  # type: ignore[no-untyped-def]
    """The look-up tables of a grid (channels ch [4, lanes, n_t, n_s], its first time row at
    ``origin_t`` [s]) read by a lattice of n_i layers of dt [s] from t0 [s] (``spec``: a
    :class:`TableSpec`), row_of first."""
    taus, cap_cells, cell_s, cell_t, gap_cap, window = spec
    _, n_lanes, n_t, n_s = ch.shape
    row_of, n_read = _read_rows(origin_t, cell_t, n_t, t0, dt, n_i, taus)
    ahead, behind = _distance_tables(n_lanes, n_read, n_s, cap_cells)
    for n in range(n_t):
        r = row_of[n]
        if r < n_read:
            for lane in range(n_lanes):
                _free_cells(ch[VEHICLE, lane, n], cap_cells, ahead[lane, r], behind[lane, r])
    red = np.zeros((n_t, n_s), dtype=np.uint8)  # (RED marks every lane alike)
    ban = np.zeros((n_lanes, n_s), dtype=np.uint8)
    speed = np.zeros((n_lanes, n_s), dtype=np.uint8)
    if n_lanes > 0 and n_t > 0:  # (not the empty grid of no cells)
        red[:] = ch[RED, 0]
        ban[:] = ch[BAN, :, 0, :]
        speed[:] = ch[SPEED, :, 0, :]
    light_next, wait = _light_tables(red, cell_s, cell_t, gap_cap)
    lanes = _lane_tables(ban, speed, cell_s, gap_cap, window)
    return (row_of, ahead, behind, light_next, wait) + lanes


@numba.njit(cache=True)
def _tables_of_lattice(L, origin_s, n_t, n_s, spec):  # type: ignore[no-untyped-def]
    """The look-up tables of the grid of a lattice (n_t x n_s cells from ``origin_s`` [m];
    ``spec``: a :class:`TableSpec`), row_of first, computed without the grid (the same cells:
    the same marking functions as :func:`_fill_grid`)."""
    taus, cap_cells, cell_s, cell_t, gap_cap, window = spec
    n_lanes = L.n_lanes
    row_of, n_read = _read_rows(L.t0, cell_t, n_t, L.t0, L.dt, L.i_horizon, taus)
    ahead, behind = _distance_tables(n_lanes, n_read, n_s, cap_cells)
    occ = np.zeros((n_lanes, n_s), dtype=np.uint8)
    red = np.zeros((n_t, n_s), dtype=np.uint8)
    for n in range(n_t):
        t_rel = n * cell_t
        r = row_of[n]
        if r < n_read:
            occ[:] = 0
            _mark_vehicles(L, t_rel, origin_s, cell_s, occ)
            for lane in range(n_lanes):
                _free_cells(occ[lane], cap_cells, ahead[lane, r], behind[lane, r])
        for m in range(L.light_s.shape[0]):
            c = _red_cell(L, m, L.t0 + t_rel, origin_s, cell_s, n_s)
            if c >= 0:
                red[n, c] = 1
    light_next, wait = _light_tables(red, cell_s, cell_t, gap_cap)
    ban = np.zeros((n_lanes, n_s), dtype=np.uint8)
    speed = np.zeros((n_lanes, n_s), dtype=np.uint8)
    _mark_lanes(L, origin_s, cell_s, ban, speed)
    lanes = _lane_tables(ban, speed, cell_s, gap_cap, window)
    return (row_of, ahead, behind, light_next, wait) + lanes


def _taus(cfg: RepresentationConfig) -> np.ndarray:
    return np.asarray(tuple(cfg.lookahead) + tuple(cfg.lookbehind), dtype=np.float64)


def _situation(
    tabs: tuple[np.ndarray, ...],
    origin_s: float,
    origin_t: float,
    cell_s: float,
    cell_t: float,
    n_lanes: int,
    scalars: dict[str, float],
    cfg: RepresentationConfig,
) -> Situation:
    row_of, ahead, behind, light_next, wait_green, ban_len, ban_next, vlim, vlim_ahead = tabs
    return Situation(
        dist_ahead=ahead,
        dist_behind=behind,
        row_of=row_of,
        light_next=light_next,
        wait_green=wait_green,
        ban_len=ban_len,
        ban_next=ban_next,
        vlim=vlim,
        vlim_ahead=vlim_ahead,
        lookahead=np.asarray(cfg.lookahead, dtype=np.float64),
        lookbehind=np.asarray(cfg.lookbehind, dtype=np.float64),
        origin_s=float(origin_s),
        origin_t=float(origin_t),
        cell_s=float(cell_s),
        cell_t=float(cell_t),
        gap_cap=float(cfg.gap_cap),
        n_lanes=int(n_lanes),
        walks=bool(cfg.walks),
        t0=float(scalars["t0"]),
        dt=float(scalars["dt"]),
        s_base=float(scalars["s_base"]),
        ds=float(scalars["ds"]),
        dv=float(scalars["dv"]),
        s_goal=float(scalars["s_goal"]),
        t_end=float(scalars["t_end"]),
        lc_steps=int(scalars["lc_steps"]),
        lc_cost=float(scalars["lc_cost"]),
        headway=float(scalars["headway"]),
        brake=float(scalars["brake"]),
        e_ref=float(scalars["e_ref"]),
    )


def _layers(scalars: dict[str, float]) -> int:
    """The lattice's last layer index i_horizon, from the scalars (0 for an empty grid's)."""
    t0, dt = float(scalars["t0"]), float(scalars["dt"])
    return int(round((float(scalars["t_end"]) - t0) / dt)) if dt > 0.0 else 0


def build_situation(
    grid: SituationGrid, scalars: dict[str, float], cfg: RepresentationConfig
) -> Situation:
    """The look-up tables of a grid, with the instance's scalars (see :data:`SCALAR_FIELDS`)."""
    ch = np.ascontiguousarray(grid.channels, dtype=np.uint8)
    cell_s, cell_t = float(grid.cell_s), float(grid.cell_t)
    tabs = _tables(
        ch,
        float(grid.origin_t),
        float(scalars["t0"]),
        float(scalars["dt"]),
        _layers(scalars),
        table_spec(cfg, cell_s, cell_t),
    )
    return _situation(tabs, grid.origin_s, grid.origin_t, cell_s, cell_t, ch.shape[1], scalars, cfg)


def situation_of_lattice(
    L: Lattice, scalars: dict[str, float], cfg: RepresentationConfig
) -> Situation:
    """The look-up tables of a lattice's grid, computed without building the grid (the
    planner's; the same tables as :func:`build_situation` of :func:`build_grid`, in less
    time: no grid written and read back, CONVENTIONS 25)."""
    _, n_lanes, n_t, n_s = grid_shape(L, cfg)
    origin_s = L.s0 - cfg.behind
    spec = table_spec(cfg, cfg.cell_s, cfg.cell_t)
    tabs = _tables_of_lattice(L, float(origin_s), n_t, n_s, spec)
    return _situation(tabs, origin_s, L.t0, cfg.cell_s, cfg.cell_t, n_lanes, scalars, cfg)


@numba.njit(cache=True, inline="always")
def _tcell(S, t):  # type: ignore[no-untyped-def]
    return _time_cell(S.origin_t, S.cell_t, S.row_of.shape[0], t)


@numba.njit(cache=True, inline="always")
def _metres(S, cells):  # type: ignore[no-untyped-def]
    """A free-cell count of the distance tables in metres, capped at gap_cap (float32, as the
    features were trained on)."""
    return np.float64(np.float32(min(cells * S.cell_s, S.gap_cap)))


@numba.njit(cache=True, inline="always")
def _scell(S, s):  # type: ignore[no-untyped-def]
    x = (s - S.origin_s) / S.cell_s
    c = int(math.floor(x))
    if c < 0:
        return 0, 0.0
    if c >= S.dist_ahead.shape[2]:
        return S.dist_ahead.shape[2] - 1, S.cell_s
    return c, (x - c) * S.cell_s


# inlined into the field's value function (see sbomp.learning.heuristic: a call that takes a
# named tuple of arrays passes every array's words as arguments)
@numba.njit(cache=True, inline="always")
def situation_features(S, state, h_anchor, h_dp, out):  # type: ignore[no-untyped-def]
    """Write the situation features of lattice ``state`` = (i, lane, c, j, k) into
    ``out[0:]``.

    ``h_anchor`` and ``h_dp`` [J] are the anchor heuristic and h_DP at the state. The names
    are :func:`situation_feature_names`; all are dimensionless (metres / 100, seconds / 10,
    m/s / 10).
    """
    i, lane, c, j, k = state
    N = S.lc_steps
    t = S.t0 + i * S.dt
    s = S.s_base + j * S.ds
    v = k * S.dv
    d = 0
    p = 0
    if c != 0:
        if c < N:
            d = -1
            p = c
        else:
            d = 1
            p = c - N + 1
    own = lane + d
    cap = S.gap_cap
    dist_left = max(S.s_goal - s, 0.0)
    out[0] = v / 10.0
    out[1] = (S.t_end - t) / 10.0
    out[2] = dist_left / 100.0
    out[3] = h_anchor / (S.e_ref * max(dist_left, 10.0))
    out[4] = h_anchor / h_dp if h_dp > 0.0 else 1.0
    out[5] = 10.0 * S.lc_cost / h_anchor if h_anchor > 0.0 else 0.0
    out[6] = N * S.dt / 4.0
    out[7] = d
    out[8] = (N - p) / N if d != 0 else 0.0
    out[9] = min(own, 2) / 2.0
    out[10] = min(S.n_lanes - 1 - own, 2) / 2.0
    out[11] = v * v / (2.0 * S.brake) / 100.0
    hw = S.headway * v
    out[12] = hw / 10.0
    q = 13
    n_a = S.lookahead.shape[0]
    for r in range(-1, 2):
        ln = own + r
        for a in range(n_a):
            tau = S.lookahead[a]
            if ln < 0 or ln >= S.n_lanes:
                out[q] = -1.0
            else:
                tc = _tcell(S, t + tau)
                sc, off = _scell(S, s + v * tau)
                g = _metres(S, S.dist_ahead[ln, S.row_of[tc], sc])
                if g > 0.0:
                    g = g - off
                out[q] = (min(g, cap) - hw) / cap
            q += 1
    n_b = S.lookbehind.shape[0]
    for r in (-1, 1):
        ln = own + r
        for b in range(n_b):
            tau = S.lookbehind[b]
            if ln < 0 or ln >= S.n_lanes:
                out[q] = -1.0
            else:
                tc = _tcell(S, t + tau)
                sc, off = _scell(S, s + v * tau)
                g = _metres(S, S.dist_behind[ln, S.row_of[tc], sc])
                if g > 0.0:
                    g = g - (S.cell_s - off)
                out[q] = min(max(g, 0.0), cap) / cap
            q += 1
    # traffic lights along the virtual obstacle
    sc, off = _scell(S, s)
    raw = S.light_next[sc]
    dl = max(raw - off, 0.0) if raw > 0.0 else 0.0
    if raw < cap:
        out[q] = dl / cap
        sl = s + dl
        lc, _ = _scell(S, sl)
        out[q + 1] = S.wait_green[_tcell(S, t), lc] / 10.0
        t_arr = dl / max(v, 0.5)
        out[q + 2] = S.wait_green[_tcell(S, t + t_arr), lc] / 10.0
        out[q + 3] = min(t_arr, 30.0) / 10.0
    else:
        out[q] = 1.0
        out[q + 1] = 0.0
        out[q + 2] = 0.0
        out[q + 3] = 3.0
    q += 4
    # lane-change bans towards the right (pair own-1, own) and the left (pair own, own+1)
    for pair in (own - 1, own):
        if pair < 0 or pair >= S.n_lanes - 1:
            out[q] = 1.0
            out[q + 1] = 0.0
        else:
            bl = S.ban_len[pair, sc]
            bn = S.ban_next[pair, sc]
            out[q] = max(bl - off, 0.0) / cap if bl > 0.0 else 0.0
            out[q + 1] = max(bn - off, 0.0) / cap if bn > 0.0 else 0.0
        q += 2
    own_c = min(max(own, 0), S.n_lanes - 1)
    out[q] = (S.vlim[own_c, sc] - v) / 10.0
    out[q + 1] = (S.vlim_ahead[own_c, sc] - v) / 10.0


# ------------------------------------------------------------------------------------ plot


def plot_situation(
    grid: SituationGrid,
    path: str | Path,
    *,
    title: str = "",
    node: tuple[float, float, float, int] | None = None,
    horizon_t: float | None = None,
) -> None:
    """Write the grid as per-lane s-t images (top = leftmost lane) to a PNG at ``path``.

    Grey: other vehicles with their safety envelope; red: stop lines while closed; blue hatch:
    lane-change ban towards the lane above; background shade: the speed limit. ``node`` =
    (t [s], s [m], v [m/s], lane) draws that node's virtual obstacle (continuing at v).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    ch = grid.channels
    _, n_lanes, n_t, n_s = ch.shape
    t_lo = grid.origin_t - 0.5 * grid.cell_t
    t_hi = t_lo + n_t * grid.cell_t
    s_lo = grid.origin_s
    s_hi = s_lo + n_s * grid.cell_s
    extent = (t_lo, t_hi, s_lo, s_hi)
    fig, axes = plt.subplots(n_lanes, 1, figsize=(7.5, 2.4 * n_lanes), sharex=True, squeeze=False)
    for row, lane in enumerate(range(n_lanes - 1, -1, -1)):
        ax = axes[row, 0]
        speed = ch[SPEED, lane].T.astype(float) * SPEED_UNIT
        ax.imshow(
            speed,
            origin="lower",
            aspect="auto",
            extent=extent,
            cmap="Greens",
            alpha=0.35,
            vmin=0.0,
            vmax=max(float(speed.max()), 1.0),
        )
        veh = np.ma.masked_where(ch[VEHICLE, lane].T == 0, ch[VEHICLE, lane].T)
        ax.imshow(
            veh,
            origin="lower",
            aspect="auto",
            extent=extent,
            cmap=ListedColormap(["0.35"]),
            interpolation="nearest",
        )
        red = np.ma.masked_where(ch[RED, lane].T == 0, ch[RED, lane].T)
        ax.imshow(
            red,
            origin="lower",
            aspect="auto",
            extent=extent,
            cmap=ListedColormap(["red"]),
            interpolation="nearest",
        )
        ban = ch[BAN, lane, 0] > 0
        if ban.any():
            s_cells = s_lo + grid.cell_s * np.arange(n_s)
            ax.fill_between(
                [t_lo, t_hi],
                s_cells[ban].min(),
                s_cells[ban].max() + grid.cell_s,
                color="tab:blue",
                alpha=0.12,
                hatch="//",
                label="no lane change (up)",
            )
        if node is not None:
            t_n, s_n, v_n, lane_n = node
            if lane_n == lane:
                tt = np.linspace(t_n, t_hi, 50)
                ax.plot(
                    tt,
                    s_n + v_n * (tt - t_n),
                    "--",
                    color="tab:orange",
                    lw=1.5,
                    label="virtual obstacle",
                )
        if horizon_t is not None:
            ax.axvline(horizon_t, color="k", lw=0.8, ls=":")
        ax.set_ylabel(f"lane {lane}\ns [m]")
        ax.set_ylim(s_lo, s_hi)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left")
    axes[0, 0].set_title(title or "situation grid")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)


def _save_figure(fig: Any, path: str | Path) -> None:
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    from sbomp.scenario import readable_mode

    readable_mode(fd)  # 0666 less the umask, not mkstemp's 0600
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise

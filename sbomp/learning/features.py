"""Node features of h_ML: the situation features plus the anchor's own-lane walks.

The anchor's walks give upper bounds on h_* that h_A cannot: from a state, follow the anchor's
greedy policy (at each step the first *feasible* action in the order of step cost + h_A of the
successor) without starting a lane change (finishing one under way), with every rule checked:

* ``U_own``   -- the cost of that walk to the horizon (inf when it runs into a dead end);
* ``U_left``, ``U_right`` -- start a lane change towards the left / right on the first step
  (paying the lane-change cost), then walk.

Each is the cost of a real feasible plan, so h_A <= h_* <= U_min = min(U_own, U_left, U_right).
Where U_min equals h_A the state is *certified*: h_* = h_A exactly, and the learned heuristic
returns h_A without asking the model. Otherwise the model's estimate is capped at U_min.
Walks are memoised per state (the greedy policy is memoryless, so walks from neighbouring
states merge and each state is walked once per instance).

:func:`node_features` writes :func:`feature_names` (the situation features of
:mod:`sbomp.learning.representation` and six walk features: for each of own/left/right, whether
the walk is feasible and (U - h_A) in units of ``e_scale`` = the energy of 10 m at the lowest
energy per metre, capped at 20).
"""

from __future__ import annotations

import math
import mmap
import threading
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from sbomp.kernels import (
    NO_REFCOUNT,
    LaneMove,
    Motion,
    Origin,
    ban_ok,
    lane_mask,
    lc_code,
    lc_dir,
    lc_progress,
    safe_instant,
    speed_ok,
    step_feasible,
    step_target,
    terminal_cost,
)
from sbomp.lattice import Lattice
from sbomp.learning.representation import (
    RepresentationConfig,
    situation_feature_names,
    situation_features,
)

INF = np.inf
#: relative tolerance of the certificate U_min <= h_A
CERT_TOL = 1e-9
#: cap of the walk features and of the learned excess, in units of e_scale
EXCESS_CAP = 20.0

WALK_FEATURES = (
    "own_walk_ok",
    "own_walk_excess",
    "left_walk_ok",
    "left_walk_excess",
    "right_walk_ok",
    "right_walk_excess",
)


def feature_names(cfg: RepresentationConfig) -> list[str]:
    """All node features, in order."""
    return situation_feature_names(cfg) + (list(WALK_FEATURES) if cfg.walks else [])


class AnchorContext(NamedTuple):
    """What the walks read besides the lattice: the anchor tables, their memo and buffers.

    (The lattice is passed separately to every kernel: binding a named tuple of arrays held in
    another one to a variable costs numba a reference-count update per array.)"""

    vfree: np.ndarray  # [n_j, n_k] [J]
    h_st: np.ndarray  # [i, j, k] [J] (1x1x1 when the anchor is h_DP)
    use_st: bool
    walk_memo: np.ndarray  # [i, lane, c, j, k]: U_own + 1 (0: not walked yet)
    walk_log: np.ndarray  # int64 [cap]: flat indices of the walk_memo cells written
    walk_count: np.ndarray  # int64 [1]: cells written (may exceed cap: then not all logged)
    path: np.ndarray  # int64 [i_horizon + 1, 5] buffer
    accs: np.ndarray  # float64 [i_horizon + 1] buffer
    costs: np.ndarray  # float64 [i_horizon + 1] buffer
    vals: np.ndarray  # float64 [n_actions] buffer
    targets: np.ndarray  # int64 [n_actions, 2] buffer: (j1, k1) of each action
    e_scale: float  # [J]


def lazy_zeros(shape: tuple[int, ...]) -> np.ndarray:
    """A float64 array of zeros whose pages are mapped only when touched (4 KiB pages, unlike
    large NumPy allocations, which ask for 2 MiB huge pages: a sparse first touch then costs
    ~0.3 ms per page)."""
    n = math.prod(shape)
    mm = mmap.mmap(-1, max(8 * n, 8), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    return np.frombuffer(mm, dtype=np.float64, count=n).reshape(shape)


@dataclass
class Memo:
    """A zeroed float64 memo array and the log of the cells written into it.

    Kernels append the flat index of every cell they write to (:func:`log_write`), so that
    :class:`MemoPool` can zero just those cells and hand the same memory to the next plan:
    its pages are then already mapped, where a fresh memo pays a page fault (about 2 us) for
    every 4 KiB page the search touches first.
    """

    array: np.ndarray  # the memo, shape as asked (a view of ``base``)
    log: np.ndarray  # int64 [cap]
    count: np.ndarray  # int64 [1]
    base: np.ndarray  # float64 [capacity]


#: cells logged per memo before a reset zeroes the whole array instead
MEMO_LOG_CAP = 1 << 16


class MemoPool:
    """Recycled :class:`Memo` arrays (process-wide, thread-safe): ``take`` a zeroed memo of a
    shape, ``give_back`` when no kernel reads it any more (it is then zeroed: the logged cells,
    or all of it when the log overflowed). At most ``max_bytes`` are kept; a memo larger than
    half of that is never kept."""

    def __init__(self, max_bytes: int = 1 << 28) -> None:
        self.max_bytes = max_bytes
        self._free: list[tuple[np.ndarray, np.ndarray]] = []  # (base, log)
        self._bytes = 0  # held in _free
        self._lock = threading.Lock()

    def take(self, shape: tuple[int, ...], log_cap: int = MEMO_LOG_CAP) -> Memo:
        n = math.prod(shape)
        got = None
        with self._lock:
            fits = [q for q, (b, _) in enumerate(self._free) if n <= b.shape[0] <= 2 * n]
            if fits:
                q = min(fits, key=lambda q: self._free[q][0].shape[0])
                got = self._free.pop(q)
                self._bytes -= got[0].nbytes + got[1].nbytes
        if got is None:
            base, log = lazy_zeros((max(n + n // 4, 1),)), None
        else:
            base, log = got
        if log is None or log.shape[0] != log_cap:
            # (the log is kept with the memo: a fresh 512 KiB array on every plan is an mmap)
            log = np.empty(log_cap, dtype=np.int64)
        return Memo(base[:n].reshape(shape), log, np.zeros(1, dtype=np.int64), base)

    def reserve(self, shape: tuple[int, ...], count: int = 3) -> None:
        """Hold ``count`` memos that fit ``shape`` with every page mapped (written once), so
        that the plans which take them pay no page faults (a few microseconds per 4 KiB page
        touched first; an h_ML plan takes three: walks, field, plans). For benchmarks, which
        time plans warm; what stays mapped is counted in ``max_bytes`` as any memo held."""
        memos = [self.take(shape) for _ in range(count)]
        for m in memos:
            m.base[:] = 0.0
        for m in memos:
            self.give_back(m)

    def give_back(self, memo: Memo) -> None:
        n_written = int(memo.count[0])
        if n_written <= memo.log.shape[0]:
            memo.base[memo.log[:n_written]] = 0.0
        else:
            memo.base[: memo.array.size] = 0.0
        memo.count[0] = 0
        nbytes = memo.base.nbytes + memo.log.nbytes
        with self._lock:
            if 2 * nbytes > self.max_bytes:
                return
            self._free.append((memo.base, memo.log))
            self._bytes += nbytes
            while self._bytes > self.max_bytes:
                b, lg = self._free.pop(0)
                self._bytes -= b.nbytes + lg.nbytes


#: the memos of h_ML's fields and walks (:func:`sbomp.learning.heuristic.make_field`)
MEMO_POOL = MemoPool()


def fresh_memo(shape: tuple[int, ...]) -> Memo:
    """A memo that is not recycled (its writes are counted, not logged)."""
    n = math.prod(shape)
    base = lazy_zeros((max(n, 1),))
    return Memo(base[:n].reshape(shape), np.empty(0, dtype=np.int64), np.zeros(1, np.int64), base)


@numba.njit(cache=True, inline="always")
def log_write(memo, log, count, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """Record that cell (i, lane, c, j, k) of the 5-D C-ordered ``memo`` was written."""
    sh = memo.shape
    n = count[0]
    if n < log.shape[0]:
        log[n] = (((i * sh[1] + lane) * sh[2] + c) * sh[3] + j) * sh[4] + k
    count[0] = n + 1


def anchor_context(
    L: Lattice,
    vfree: np.ndarray,
    h_st: np.ndarray | None,
    e_ref: float,
    memo: Memo | None = None,
) -> AnchorContext:
    """A fresh context (``h_st`` None: the anchor is h_DP). ``memo``: the walk memo to use
    (zeroed, shape [i_horizon, lanes, n_lc, j_goal, n_k]; default a fresh one)."""
    shape = (L.i_horizon, L.n_lanes, L.n_lc, L.j_goal, L.n_k)
    use_st = h_st is not None
    hs = np.ascontiguousarray(h_st) if h_st is not None else np.zeros((1, 1, 1))
    memo = memo if memo is not None else fresh_memo(shape)
    if memo.array.shape != shape:
        raise ValueError(f"memo: shape {memo.array.shape} is not the lattice's {shape}")
    return AnchorContext(
        np.ascontiguousarray(vfree),
        hs,
        use_st,
        memo.array,
        memo.log,
        memo.count,
        np.zeros((L.i_horizon + 1, 5), dtype=np.int64),
        np.zeros(L.i_horizon + 1),
        np.zeros(L.i_horizon + 1),
        np.zeros(L.m_hi - L.m_lo + 1),
        np.zeros((L.m_hi - L.m_lo + 1, 2), dtype=np.int64),
        10.0 * e_ref,
    )


@numba.njit(cache=True, inline="always")
def _anchor_of(use_st, h_st, vfree, i, j, k):  # type: ignore[no-untyped-def]
    """h_A of layer i, station j, speed k [J]: h_ST, or h_DP (vfree) when not ``use_st``."""
    if use_st:
        return h_st[i, j, k]
    return vfree[j, k]


@numba.njit(cache=True, inline="always")
def anchor_value(A, i, j, k):  # type: ignore[no-untyped-def]
    return _anchor_of(A.use_st, A.h_st, A.vfree, i, j, k)


@numba.njit(cache=True, inline="always")
def _greedy_step(L, A, i, lane, c, j, k, start_dir):  # type: ignore[no-untyped-def]
    """First feasible action in the anchor's order: (col, next lane, next code, j1, k1, cost);
    col = -1 when none is feasible."""
    if c == 0:
        if start_dir == 0:
            nl, nc = lane, 0
        else:
            if not 0 <= lane + start_dir < L.n_lanes:
                return -1, 0, 0, 0, 0, INF
            if L.lc_steps == 1:
                nl, nc = lane + start_dir, 0
            else:
                nl, nc = lane, lc_code(L, start_dir, 1)
    else:
        d = lc_dir(L, c)
        p = lc_progress(L, c)
        if p + 1 == L.lc_steps:
            nl, nc = lane + d, 0
        else:
            nl, nc = lane, lc_code(L, d, p + 1)
    s = L.s_base + j * L.ds
    d = start_dir if start_dir != 0 else lc_dir(L, c)
    if d != 0 and not ban_ok(L, lane, lane + d, s, s):
        # the step starts inside a ban zone of its lane change: every step meets it (s1 >= s)
        return -1, 0, 0, 0, 0, INF
    n_m = L.m_hi - L.m_lo + 1
    # the arrays read in the loops, bound once: each read of an array held in a named tuple
    # costs numba a reference-count update (about 0.1 us per action tried when the second loop
    # called step_target again)
    vals = A.vals
    targets = A.targets
    vfree = A.vfree
    h_st = A.h_st
    use_st = A.use_st
    cost_table = L.cost_table
    for col in range(n_m):
        vals[col] = INF
        j1, k1, ok = step_target(L, j, k, col)
        if not ok:
            continue
        targets[col, 0] = j1
        targets[col, 1] = k1
        tc = terminal_cost(L, i + 1, j1, k1, vfree)
        rest = tc if tc >= 0.0 else _anchor_of(use_st, h_st, vfree, i + 1, j1, k1)
        vals[col] = cost_table[k, col] + rest
    origin = Origin(i, lane, c, s, k * L.dv)
    move = LaneMove(nl, nc, start_dir)
    for _ in range(n_m):
        best = -1
        bv = INF
        for col in range(n_m):
            if vals[col] < bv:
                bv = vals[col]
                best = col
        if best < 0:
            break
        vals[best] = INF
        j1 = targets[best, 0]  # its value is finite: the target is in range
        k1 = targets[best, 1]
        motion = Motion((L.m_lo + best) * L.da, L.s_base + j1 * L.ds, j1, k1)
        if step_feasible(L, origin, motion, move):
            cost = cost_table[k, best] + (L.lc_cost if start_dir != 0 else 0.0)
            return best, nl, nc, j1, k1, cost
    return -1, 0, 0, 0, 0, INF


@numba.njit(cache=True, inline="always")
def memo_put(A, i, lane, c, j, k, u):  # type: ignore[no-untyped-def]
    """Memoise U_own = u of a state (a state already walked keeps its value: the same)."""
    if A.walk_memo[i, lane, c, j, k] == 0.0:
        A.walk_memo[i, lane, c, j, k] = u + 1.0
        log_write(A.walk_memo, A.walk_log, A.walk_count, i, lane, c, j, k)


@numba.njit(**NO_REFCOUNT)
def walk_steps(L, A, start, stop_at_memo, states, acc, cost):  # type: ignore[no-untyped-def]
    """The own-lane greedy walk from a non-terminal state ``start`` = (i, lane, c, j, k),
    memoising U_own of every non-terminal state on it (summed from the end). Writes per step
    the state reached (i, lane, c, j, k) into ``states`` [>= i_horizon - i, 5], its
    acceleration [m/s^2] into ``acc`` and its cost [J] into ``cost``. ``stop_at_memo``: end at
    the first state already walked and take its memoised value (:func:`own_walk`); else walk
    to the end (the steps are then the whole plan). Returns (steps, the value the walk ended
    on [J]: a terminal cost, a memoised U_own, or inf at a dead end, and U_own of the start
    [J])."""
    i, lane, c, j, k = start
    n = 0
    tail = INF
    ci, cl, cc, cj, ck = i, lane, c, j, k
    while True:
        if stop_at_memo:
            mem = A.walk_memo[ci, cl, cc, cj, ck]
            if mem != 0.0:
                tail = mem - 1.0
                break
        col, nl, nc, j1, k1, step_cost = _greedy_step(L, A, ci, cl, cc, cj, ck, 0)
        if col < 0:  # a dead end
            memo_put(A, ci, cl, cc, cj, ck, INF)
            break
        states[n, 0] = ci + 1
        states[n, 1] = nl
        states[n, 2] = nc
        states[n, 3] = j1
        states[n, 4] = k1
        acc[n] = (L.m_lo + col) * L.da
        cost[n] = step_cost
        n += 1
        tc = terminal_cost(L, ci + 1, j1, k1, A.vfree)
        if tc >= 0.0:
            tail = tc
            break
        ci, cl, cc, cj, ck = ci + 1, nl, nc, j1, k1
    u = tail
    for q in range(n - 1, -1, -1):
        u = cost[q] + u
        if q == 0:
            memo_put(A, i, lane, c, j, k, u)
        else:
            memo_put(
                A,
                states[q - 1, 0],
                states[q - 1, 1],
                states[q - 1, 2],
                states[q - 1, 3],
                states[q - 1, 4],
                u,
            )
    return n, tail, u


@numba.njit(cache=True, inline="always")
def own_walk(L, A, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """U_own of a non-terminal state [J] (memoised; inf: the walk meets a dead end)."""
    return walk_steps(L, A, (i, lane, c, j, k), True, A.path, A.accs, A.costs)[2]


@numba.njit(cache=True, inline="always")
def _change_walk(L, A, i, lane, c, j, k, d):  # type: ignore[no-untyped-def]
    """U_left (d = 1) / U_right (d = -1) of a non-terminal state [J] (inf: none)."""
    if c != 0:
        return INF
    col, nl, nc, j1, k1, cost = _greedy_step(L, A, i, lane, c, j, k, d)
    if col < 0:
        return INF
    tc = terminal_cost(L, i + 1, j1, k1, A.vfree)
    if tc >= 0.0:
        return cost + tc
    return cost + walk_value(L, A, i + 1, nl, nc, j1, k1)


@numba.njit(cache=True, inline="always")
def walk_value(L, A, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """U_own from the memo, walking only when it is not there yet."""
    mem = A.walk_memo[i, lane, c, j, k]
    if mem != 0.0:
        return mem - 1.0
    return own_walk(L, A, i, lane, c, j, k)


@numba.njit(cache=True, inline="always")
def walk_bounds(L, A, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """(U_own, U_left, U_right) of a non-terminal state [J]: the costs of its anchor walks
    (own lane; a lane change to the left / right first), inf where there is none."""
    u_own = walk_value(L, A, i, lane, c, j, k)
    return u_own, _change_walk(L, A, i, lane, c, j, k, 1), _change_walk(L, A, i, lane, c, j, k, -1)


@numba.njit(cache=True)
def cheapest_walk(L, A, start, states, acc, cost):  # type: ignore[no-untyped-def]
    """The cheapest of the walks from a non-terminal state ``start`` = (i, lane, c, j, k)
    (own, left, right: the plan of cost U_min), written step by step as :func:`walk_steps`
    writes them. Returns (steps, its cost [J]: steps and terminal cost, inf when every walk
    meets a dead end, the lane change its first step starts: 0, +1 left, -1 right)."""
    i, lane, c, j, k = start
    u_best = walk_value(L, A, i, lane, c, j, k)
    d_best = 0
    for d in (1, -1):
        u = _change_walk(L, A, i, lane, c, j, k, d)
        if u < u_best:
            u_best = u
            d_best = d
    if not u_best < INF:
        return 0, INF, 0
    if d_best == 0:
        n, tail, _ = walk_steps(L, A, start, False, states, acc, cost)
    else:
        col, nl, nc, j1, k1, step_cost = _greedy_step(L, A, i, lane, c, j, k, d_best)
        states[0, 0] = i + 1
        states[0, 1] = nl
        states[0, 2] = nc
        states[0, 3] = j1
        states[0, 4] = k1
        acc[0] = (L.m_lo + col) * L.da
        cost[0] = step_cost
        tail = terminal_cost(L, i + 1, j1, k1, A.vfree)
        n = 1
        if tail < 0.0:
            state1 = (i + 1, nl, nc, j1, k1)
            m, tail, _ = walk_steps(L, A, state1, False, states[1:], acc[1:], cost[1:])
            n += m
    total = tail
    for q in range(n):
        total += cost[q]
    return n, total, d_best


@numba.njit(cache=True, inline="always")
def node_features(S, L, A, state, out):  # type: ignore[no-untyped-def]
    """Write all features of ``state`` = (i, lane, c, j, k) into ``out``; return (h_A, h_DP,
    U_min).

    When h_A is inf nothing is written. The walks run (memoised) on every call.
    """
    i, lane, c, j, k = state
    h_a = anchor_value(A, i, j, k)
    h_dp = A.vfree[j, k]
    if not h_a < INF:
        return h_a, h_dp, INF
    situation_features(S, state, h_a, h_dp, out)
    if not S.walks:
        return h_a, h_dp, INF
    q = out.shape[0] - 6
    u_own, u_left, u_right = walk_bounds(L, A, i, lane, c, j, k)
    u_min = min(u_own, min(u_left, u_right))
    for u in (u_own, u_left, u_right):
        if u < INF:
            out[q] = 1.0
            out[q + 1] = min((u - h_a) / A.e_scale, EXCESS_CAP) / EXCESS_CAP
        else:
            out[q] = 0.0
            out[q + 1] = 1.0
        q += 2
    return h_a, h_dp, u_min


@numba.njit(**NO_REFCOUNT)
def state_ok(L, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """The state itself keeps its lanes' speed limits and is safe at its own instant (no step
    into it can be feasible otherwise, so the search never uses its value)."""
    mask = lane_mask(L, lane, c)
    if not speed_ok(L, mask, j, k):
        return False
    return safe_instant(L, i * L.substeps, mask, L.s_base + j * L.ds, k * L.dv)


@numba.njit(cache=True, inline="always")
def certified(h_a, u_min):  # type: ignore[no-untyped-def]
    """h_* = h_A is proven (a feasible walk costs no more than h_A)."""
    return u_min <= h_a * (1.0 + CERT_TOL)


@numba.njit(**NO_REFCOUNT)
def _node_features_call(S, L, A, state, out):  # type: ignore[no-untyped-def]
    """:func:`node_features` as a function of its own, compiled without reference counting:
    :func:`batch_features` allocates, so it counts references, and inlined there every read
    of a named tuple's array would update one."""
    return node_features(S, L, A, state, out)


@numba.njit(cache=True)
def batch_features(S, L, A, idx, n_features):  # type: ignore[no-untyped-def]
    """Features of many states: idx int [n, 5] -> (X float32 [n, F], h_A, h_DP, U_min)."""
    n = idx.shape[0]
    X = np.zeros((n, n_features), dtype=np.float32)
    h_a = np.empty(n)
    h_dp = np.empty(n)
    u_min = np.empty(n)
    buf = np.zeros(n_features)
    for r in range(n):
        state = (idx[r, 0], idx[r, 1], idx[r, 2], idx[r, 3], idx[r, 4])
        ha, hd, um = _node_features_call(S, L, A, state, buf)
        h_a[r] = ha
        h_dp[r] = hd
        u_min[r] = um
        if ha < INF:
            for f in range(n_features):
                X[r, f] = buf[f]
    return X, h_a, h_dp, u_min

"""The plain-Python peer: A* over the same lattice with heapq and a dict, written the way a user
would write it first (tuples as states, a dict of g values, a heapq OPEN list). It reads the
same precomputed arrays (lattice, h_DP table) so that only the search differs."""

from __future__ import annotations

import heapq
import math
import time
from typing import Any

from sbomp.lattice import Lattice

#: a search node's (time layer i, lane, lane-change code c, station s [m], speed v [m/s])
Node = tuple[int, int, int, float, float]
#: an action's (station index j1, speed index k1, acceleration a [m/s^2], step cost [J])
Action = tuple[int, int, float, float]
#: a lane move's (lane, lane-change code, side of a change starting now: -1, 0, 1)
Move = tuple[int, int, int]


def _lane_moves(L: Lattice, lane: int, c: int) -> list[tuple[int, int, int]]:
    n = L.lc_steps
    if c == 0:
        moves = [(lane, 0, 0)]
        for d in (-1, 1):
            if 0 <= lane + d < L.n_lanes:
                moves.append((lane + d, 0, d) if n == 1 else (lane, (d > 0) * (n - 1) + 1, d))
        return moves
    d = -1 if c < n else 1
    p = c if c < n else c - n + 1
    if p + 1 == n:
        return [(lane + d, 0, 0)]
    return [(lane, c + 1, 0)]


def _lanes(L: Lattice, lane: int, c: int) -> int:
    if c == 0:
        return 1 << lane
    d = -1 if c < L.lc_steps else 1
    return (1 << lane) | (1 << (lane + d))


def _safe(L: Lattice, inst: int, mask: int, se: float, ve: float) -> bool:
    for o in range(len(L.obs_len)):
        if int(L.obs_mask[inst, o]) & mask:
            so = float(L.obs_s[inst, o])
            ahead = (so - L.obs_len[o]) - se >= L.gap_min + L.headway * ve
            behind = (se - L.ego_length) - so >= L.gap_min
            if not (ahead or behind):
                return False
    return True


def _feasible(L: Lattice, node: Node, action: Action, move: Move) -> bool:
    """Whether the edge from ``node`` by ``action`` with lane ``move`` keeps every rule:
    speed caps, lane-change bans, traffic lights and the gaps to the other vehicles."""
    i, lane, c, s, v = node
    j1, k1, a, _cost = action
    nl, nc, sd = move
    s1 = L.s_base + j1 * L.ds
    m1 = _lanes(L, nl, nc)
    for ln in range(L.n_lanes):
        if m1 >> ln & 1 and k1 > L.kcap[ln, j1]:
            return False
    d = sd if sd else (0 if c == 0 else (-1 if c < L.lc_steps else 1))
    if d:
        pair = (1 << lane) | (1 << (lane + d))
        for z in range(len(L.ban_lo)):
            if int(L.ban_mask[z]) & pair == pair and s < L.ban_hi[z] and s1 > L.ban_lo[z]:
                return False
    t = L.t0 + i * L.dt
    for n in range(len(L.light_s)):
        sl = L.light_s[n]
        if s <= sl < s1:
            dist = sl - s
            tc = t
            if dist > 0:
                den = v + math.sqrt(max(v * v + 2 * a * dist, 0.0))
                tc = t + (2 * dist / den if den > 0 else 0.0)
            if (
                L.light_cycle[n] > 0
                and not (tc + L.light_offset[n]) % L.light_cycle[n] < L.light_green[n]
            ):
                return False
            for r in range(L.light_ptr[n], L.light_ptr[n + 1]):
                if L.closed_lo[r] <= tc <= L.closed_hi[r]:
                    return False
    m0 = _lanes(L, lane, c)
    q_n = L.substeps
    for q in range(1, q_n + 1):
        tau = q * L.dt / q_n
        if not _safe(
            L,
            i * q_n + q,
            (m0 | m1) if q < q_n else m1,
            s + v * tau + 0.5 * a * tau * tau,
            v + a * tau,
        ):
            return False
    return True


def python_astar(L: Lattice, vfree: Any, h: Any, max_seconds: float = 120.0) -> dict[str, Any]:
    """A* from the start with heuristic table ``h[j, k]`` (2-D, e.g. h_DP). Returns cost and
    counts (expanded, generated) and seconds."""
    t_start = time.perf_counter()
    vf = vfree.tolist()
    ht = h.tolist()
    cost_table = L.cost_table.tolist()
    start = ("start",)
    g: dict[Any, float] = {start: 0.0}
    closed: set[Any] = set()
    open_list: list[tuple[float, float, Any]] = [(0.0, 0.0, start)]
    expanded = generated = 0
    n_m = L.m_hi - L.m_lo + 1
    while open_list:
        f, neg_g, state = heapq.heappop(open_list)
        if state in closed or -neg_g != g[state]:
            continue
        if state[0] == "goal":
            return {
                "cost": -neg_g,
                "expanded": expanded,
                "generated": generated,
                "seconds": time.perf_counter() - t_start,
            }
        closed.add(state)
        expanded += 1
        if time.perf_counter() - t_start > max_seconds:
            break
        if state == start:
            i, lane, c, s, v = 0, L.lane0, 0, L.s0, L.v0
            actions: list[Action] = [
                (int(L.first_k[n]), int(L.first_k[n]), float(L.first_a[n]), float(L.first_cost[n]))
                for n in range(len(L.first_k))
            ]
        else:
            i, lane, c, j, k = state
            s, v = L.s_base + j * L.ds, k * L.dv
            actions = []
            for col in range(n_m):
                m = L.m_lo + col
                k1 = k + m
                if 0 <= k1 < L.n_k and k1 <= L.kcap_relaxed[j + 2 * k + m]:
                    actions.append((j + 2 * k + m, k1, m * L.da, cost_table[k][col]))
        node = (i, lane, c, s, v)
        for action in actions:
            j1, k1, _a, step_cost = action
            for move in _lane_moves(L, lane, c):
                if not _feasible(L, node, action, move):
                    continue
                nl, nc, sd = move
                generated += 1
                g1 = g[state] + step_cost + (L.lc_cost if sd else 0.0)
                if j1 >= L.j_goal:
                    child, hval = ("goal", i + 1, nl, nc, j1, k1), 0.0
                elif i + 1 >= L.i_horizon:
                    child, hval = ("goal", i + 1, nl, nc, j1, k1), vf[j1][k1]
                    g1 += hval
                    hval = 0.0
                else:
                    child, hval = (i + 1, nl, nc, j1, k1), ht[j1][k1]
                if child in closed and g1 >= g[child]:
                    continue
                if g1 < g.get(child, math.inf):
                    g[child] = g1
                    closed.discard(child)
                    heapq.heappush(open_list, (g1 + hval, -g1, child))
    return {
        "cost": math.inf,
        "expanded": expanded,
        "generated": generated,
        "seconds": time.perf_counter() - t_start,
    }

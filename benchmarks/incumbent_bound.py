"""How far better incumbents could take h_ML's incumbent-rule search (validation seeds).

The h_ML search ends when its incumbent (the cheapest path + walk known) costs no more than
eps times the lower bound LB = min over OPEN of g + h_A (CONVENTIONS 20). With the h_DP anchor
LB rises slowly, so the incumbent's quality decides how long the search runs. This script
measures, on the validation seeds of ``h_ml_tuning.py`` (never the benchmark's):

1. the **exact-incumbent bound**: the same kernel with every state's known plan set to its
   exact cost-to-go h_* (``plan_memo`` = h_* + 1), so the first node read holds an optimal
   incumbent; with the shipped cleanup share and with cleanup 1 (every expansion after the
   first incumbent raises LB). No walk or rollout can do better than this row (kernel time
   only; its model evaluations are the deferred reads, which cleanup 1 nearly removes);
2. a **learned greedy rollout** from the start (not used by the planner): at every step the
   feasible successor of least step cost + h_hat, where h_hat is the model's *unclamped*
   estimate capped by the walks' U_min (the terminal cost at the horizon), without
   backtracking. Per instance the start certificate does not settle: its cost / C*, whether
   it would settle the plan at the start (U <= eps LB with the certificate's LB) and its time
   (its walks computed afresh: the certificate's memo is not shared with it).

    .venv/bin/python benchmarks/incumbent_bound.py --scenarios 60

Weighted A* and the shipped h_ML (``plan_with_learned_heuristic``) run beside them; times are
wall seconds of the call (h_ML's tables and certificate included, as in ``h_ml_tuning.py``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.h_ml_tuning import VALIDATION_SEED_BASE, validation_scenarios  # noqa: E402
from benchmarks.heuristics import EPSILONS, prepare  # noqa: E402
from sbomp.astar import lookup  # noqa: E402
from sbomp.kernels import lane_transitions, step_feasible, step_target, terminal_cost  # noqa: E402
from sbomp.learning.features import certified, node_features  # noqa: E402
from sbomp.learning.heuristic import (  # noqa: E402
    CLEANUP,
    certified_start,
    load_checkpoint,
    make_field,
    mlp_forward,
    plan_with_learned_heuristic,
    situation_of,
    warm_up,
)
from sbomp.planner import PlanningInstance, SearchOptions  # noqa: E402

INF = np.inf


@numba.njit
def _estimate_unclamped(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """The model's estimate of h_* [J] at a non-terminal state, capped by the walks' U_min
    (inf: the anchor is inf, or the dead-end head fires and no walk is known)."""
    h_a, _h_dp, u_min = node_features(V.sit, V.lat, V.ctx, i, lane, c, j, k, V.buf)
    if not h_a < INF:
        return INF
    if certified(h_a, u_min):
        return h_a
    z, logit = mlp_forward(V.W1, V.b1, V.W2, V.b2, V.W3, V.b3, V.buf, V.h1, V.h2)
    if logit > V.dead_threshold and not u_min < INF:
        return INF
    return min(h_a + V.ctx.e_scale * max(z, 0.0), u_min)


@numba.njit
def greedy_rollout(F, vfree):  # type: ignore[no-untyped-def]
    """(cost [J] of the learned greedy rollout from the start, inf when it meets a dead end;
    model evaluations). The successors are the search's own (step_target, lane_transitions,
    step_feasible, terminal_cost)."""
    V = lookup(F)
    L = V.lat
    out_lane = np.zeros(3, dtype=np.int64)
    out_c = np.zeros(3, dtype=np.int64)
    out_start = np.zeros(3, dtype=np.int64)
    n_m = L.m_hi - L.m_lo + 1
    i, lane, c, j, k = 0, L.lane0, 0, 0, 0
    total = 0.0
    evals = 0
    while True:
        at_start = i == 0
        s = L.s0 if at_start else L.s_base + j * L.ds
        v = L.v0 if at_start else k * L.dv
        n_act = L.first_k.shape[0] if at_start else n_m
        n_tr = lane_transitions(L, lane, c, out_lane, out_c, out_start)
        best, b_step, b_term = INF, 0.0, False
        bl, bc, bj, bk = 0, 0, 0, 0
        for col in range(n_act):
            if at_start:
                k1 = L.first_k[col]
                j1 = k1
                a = L.first_a[col]
                step_cost = L.first_cost[col]
            else:
                j1, k1, ok = step_target(L, j, k, col)
                if not ok:
                    continue
                a = (L.m_lo + col) * L.da
                step_cost = L.cost_table[k, col]
            tc = terminal_cost(L, i + 1, j1, k1, vfree)
            if tc == INF:
                continue
            for q in range(n_tr):
                nl, nc, sd = out_lane[q], out_c[q], out_start[q]
                s1 = L.s_base + j1 * L.ds
                if not step_feasible(L, i, lane, c, s, v, a, s1, nl, nc, sd, j1, k1):
                    continue
                sc = step_cost + (L.lc_cost if sd != 0 else 0.0)
                if tc >= 0.0:
                    val = sc + tc
                else:
                    evals += 1
                    val = sc + _estimate_unclamped(V, i + 1, nl, nc, j1, k1)
                if val < best:
                    best, b_step, b_term = val, sc, tc >= 0.0
                    bl, bc, bj, bk = nl, nc, j1, k1
        if not best < INF:
            return INF, evals
        if b_term:
            return total + best, evals
        total += b_step
        i, lane, c, j, k = i + 1, bl, bc, bj, bk


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=60)
    p.add_argument("--seed-base", type=int, default=VALIDATION_SEED_BASE)
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    ck = load_checkpoint(None)
    rep = ck.representation
    anchor = "dp"
    cleanups = (CLEANUP[anchor], 1.0)
    rows = ["weighted", "h_ML"] + [f"exact incumbent, cleanup {cl:g}" for cl in cleanups]
    exp: dict[tuple[str, float], int] = {(r, e): 0 for r in rows for e in EPSILONS}
    secs: dict[tuple[str, float], float] = {(r, e): 0.0 for r in rows for e in EPSILONS}
    roll: list[tuple[int, float, float, float]] = []  # (scenario, U / C*, LB / C*, s)
    scen = validation_scenarios(args.scenarios, args.seed_base)
    t0 = time.perf_counter()
    for q, sc in enumerate(scen):
        inst = PlanningInstance(sc)
        prepare(inst, rep)
        if q == 0:  # compile (or load) the kernels before anything is timed
            warm_up(inst, None, (anchor,))
            greedy_rollout(make_field(inst, ck, anchor, 1.0).field, inst.free_cost_to_go())
        h_star, c_star = inst.oracle()
        known = np.where(np.isfinite(h_star), h_star + 1.0, 0.0)  # plan_memo: U + 1
        sit = situation_of(inst, rep)
        anchor_s = inst.heuristic_build_seconds("weighted", anchor)
        for e in EPSILONS:
            t = time.perf_counter()
            w = inst.plan("weighted", epsilon=e, anchor=anchor)
            secs[("weighted", e)] += time.perf_counter() - t
            exp[("weighted", e)] += int(w.stats["expanded"])
            m = plan_with_learned_heuristic(inst, epsilon=e, anchor=anchor)
            secs[("h_ML", e)] += m.stats["wall_seconds"] + m.stats["table_seconds"] - anchor_s
            exp[("h_ML", e)] += int(m.stats["expanded"])
            for cl, row in zip(cleanups, rows[2:], strict=True):
                field = make_field(inst, ck, anchor, e, sit)
                res, s = inst.search(
                    field.field,
                    inst.table(anchor),
                    1.0,
                    SearchOptions(),
                    defer=True,
                    plan_memo=known,
                    epsilon=e,
                    cleanup=cl,
                )
                secs[(row, e)] += s
                exp[(row, e)] += int(res[9][0])
                del field
        cert = certified_start(inst, anchor)
        if not cert.certified:
            field = make_field(inst, ck, anchor, 1.0, sit)
            t = time.perf_counter()
            u, _n = greedy_rollout(field.field, inst.free_cost_to_go())
            dt = time.perf_counter() - t
            roll.append((q, u / c_star, cert.lower_bound / c_star, dt))
            del field
        sys.stderr.write(f"\r{q + 1}/{len(scen)} scenarios  {time.perf_counter() - t0:6.1f}s")
    sys.stderr.write("\n")
    print(f"anchor {anchor}, {len(scen)} scenarios from seed {args.seed_base}")
    print(f"{'':32s}" + "".join(f"{f'eps {e:g}':>22s}" for e in EPSILONS))
    for r in rows:
        cells = "".join(f"{exp[(r, e)]:>12d} {secs[(r, e)]:8.3f}s" for e in EPSILONS)
        print(f"{r:32s}{cells}")
    ok = [x for x in roll if math.isfinite(x[1])]
    print(
        f"\nlearned greedy rollout on the {len(roll)} instances the start certificate does not "
        f"settle: {len(roll) - len(ok)} meet a dead end; cost / C* of the others: "
        + (
            f"median {np.median([x[1] for x in ok]):.4f}, max {max(x[1] for x in ok):.4f}"
            if ok
            else "none"
        )
        + f"; {sum(x[3] for x in roll) * 1e3:.1f} ms in all"
    )
    cells = "".join(f"  eps {e:g}: {sum(1 for x in ok if x[1] <= e * x[2])}" for e in EPSILONS)
    print("instances the rollout would settle at the start (U <= eps LB):" + cells)
    return 0


if __name__ == "__main__":
    sys.exit(main())

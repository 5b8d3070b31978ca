"""How far better incumbents could take h_ML's incumbent-rule search (validation seeds).

The h_ML search ends when its incumbent (the cheapest path + walk known) costs no more than
eps times the lower bound LB = min over OPEN of g + h_A (CONVENTIONS 20). With the h_DP anchor
LB rises slowly, so the incumbent's quality decides how long the search runs. This script
measures, on the validation seeds of ``h_ml_tuning.py`` (never the benchmark's):

1. the **exact-incumbent bound**: the same kernel with every state's known plan set to its
   exact cost-to-go h_* (``plan_memo`` = h_* + 1), so the first node read holds an optimal
   incumbent; with cleanup 0.75 (h_DP's share before the learned rollout) and 1 (every
   expansion after the first incumbent raises LB: h_DP's share now, CONVENTIONS 23). No walk
   or rollout can do better than this row (kernel time only; its model evaluations are the
   deferred reads, which cleanup 1 nearly removes);
2. the planner's **learned rollout** (:mod:`sbomp.learning.rollout`, CONVENTIONS 23; with
   ``--budget`` states expanded per step of the horizon, 1: no backtracking beyond the
   budget). Per instance the start certificate does not settle: its cost / C*, whether it
   settles the plan at the start (U <= eps LB with the certificate's LB) and its time (its
   walks computed afresh: the certificate's memo is not shared with it).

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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.h_ml_tuning import VALIDATION_SEED_BASE, validation_scenarios  # noqa: E402
from benchmarks.heuristics import EPSILONS, prepare  # noqa: E402
from sbomp.learning.heuristic import (  # noqa: E402
    certified_start,
    load_checkpoint,
    make_field,
    plan_with_learned_heuristic,
    situation_of,
    warm_up,
)
from sbomp.learning.rollout import learned_rollout  # noqa: E402
from sbomp.learning.search_config import presets_for  # noqa: E402
from sbomp.planner import PlanningInstance, SearchOptions  # noqa: E402
from sbomp.search_types import IncumbentRule  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=60)
    p.add_argument("--seed-base", type=int, default=VALIDATION_SEED_BASE)
    p.add_argument(
        "--budget",
        type=int,
        default=presets_for(None)["dp"].rollout_budget_per_step,
        help="the rollout's expanded states per step of the horizon",
    )
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    ck = load_checkpoint(None)
    rep = ck.representation
    anchor = "dp"
    cleanups = (0.75, 1.0)  # (h_DP's share before the rollout, and its share now)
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
            learned_rollout(make_field(inst, ck, anchor, 1.0).field, inst.free_cost_to_go(), 1)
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
                rule = IncumbentRule(known, e, cl)
                res = inst.search(
                    field.field, inst.table(anchor), 1.0, SearchOptions(), defer=True, rule=rule
                )
                secs[(row, e)] += res.seconds
                exp[(row, e)] += res.counts.expanded
                del field
        cert = certified_start(inst, anchor)
        if not cert.certified:
            field = make_field(inst, ck, anchor, 1.0, sit)
            t = time.perf_counter()
            budget = args.budget * int(inst.lattice.i_horizon)
            u = learned_rollout(field.field, inst.free_cost_to_go(), budget).cost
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
        f"\nlearned rollout ({args.budget} states per step) on the {len(roll)} instances the "
        f"start certificate does not settle: {len(roll) - len(ok)} without a plan; cost / C* "
        "of the others: "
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

"""Cost of building the heuristic tables in an interruptible worker thread (CONVENTIONS 66).

For each scenario (the built-in suite and random scenarios at the default lattice), h_DP, h_ST
and (where it fits) the oracle h_* are built ``--repeats`` times by a direct kernel call and by
:func:`sbomp.interrupt.run_interruptibly` (with the table's work estimate, as the planner
calls it: tables estimated under 0.25 s run directly), alternating (direct, wrapped,
direct, ...) so that both see the same machine load. Prints per table kind the summed
median times and the ratio.

    .venv/bin/python benchmarks/interrupt_overhead.py
    .venv/bin/python benchmarks/interrupt_overhead.py --random 20 --repeats 7
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

from sbomp.heuristics import free_cost_to_go, oracle_cone, spatiotemporal_cost_to_go
from sbomp.interrupt import DIRECT_BELOW_S, run_interruptibly, table_seconds
from sbomp.lattice import build_lattice
from sbomp.suite import builtin_scenarios, random_scenarios


def _time(fn: Callable[[], Any]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=10, help="random scenarios (default 10)")
    ap.add_argument("--repeats", type=int, default=5, help="timings per variant (default 5)")
    ap.add_argument("--seed", type=int, default=5, help="seed of the random scenarios (default 5)")
    args = ap.parse_args()
    scenarios = builtin_scenarios() + random_scenarios(args.random, args.seed)
    totals: dict[str, list[float]] = {"dp": [0.0, 0.0], "st": [0.0, 0.0], "oracle": [0.0, 0.0]}
    threaded = {name: 0 for name in totals}
    for sc in scenarios:
        L = build_lattice(sc)
        vfree = free_cost_to_go(L)
        kinds: dict[str, Callable[[], Any]] = {
            "dp": lambda L=L: free_cost_to_go(L),
            "st": lambda L=L, vfree=vfree: spatiotemporal_cost_to_go(L, vfree),
        }
        if L.i_horizon * L.n_lanes * L.n_lc * L.j_goal * L.n_k < 30_000_000:
            kinds["oracle"] = lambda L=L, vfree=vfree: oracle_cone(L, vfree)
        for name, fn in kinds.items():
            fn()  # compiled and warm
            direct, wrapped = [], []
            expected = table_seconds(sc, name)  # as PlanningInstance.cached passes it
            for n in range(args.repeats):
                for first in (n % 2 == 0, n % 2 == 1):  # each variant first in every other pair
                    if first:
                        direct.append(_time(fn))
                    else:
                        wrapped.append(_time(lambda fn=fn, e=expected: run_interruptibly(fn, e)))  # type: ignore[misc]
            threaded[name] += expected is None or expected >= DIRECT_BELOW_S
            totals[name][0] += statistics.median(direct)
            totals[name][1] += statistics.median(wrapped)
    print(f"{len(scenarios)} scenarios, median of {args.repeats} per variant, summed")
    print("| table | built in a thread | direct ms | interruptible ms | ratio |")
    print("|---|--:|--:|--:|--:|")
    for name, (d, w) in totals.items():
        print(f"| {name} | {threaded[name]} | {1e3 * d:.1f} | {1e3 * w:.1f} | {w / d:.4f} |")
    d_all = sum(v[0] for v in totals.values())
    w_all = sum(v[1] for v in totals.values())
    print(f"| all | {sum(threaded.values())} | {1e3 * d_all:.1f} | {1e3 * w_all:.1f} |", end="")
    print(f" {w_all / d_all:.4f} |")
    d_def, w_def = totals["dp"][0] + totals["st"][0], totals["dp"][1] + totals["st"][1]
    print(
        f"| dp + st (what a default plan builds) | | {1e3 * d_def:.1f} | {1e3 * w_def:.1f} |",
        end="",
    )
    print(f" {w_def / d_def:.4f} |")


if __name__ == "__main__":
    main()

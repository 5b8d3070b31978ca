"""Closed-loop benchmark (issue 32 item 3): ``sbomp simulate`` at 10 Hz on the built-in suite.

Per scenario and variant: the closed loop's status, planning cycles, per-cycle planning wall
time p50 / p95 / max [ms] (instance, tables, search; a strict replan included), strict replans,
violations (the independent checker in its timed mode, and the loop's own margins to the true
motion) and the executed energy [kJ]; then the pooled cycles of the whole suite. Variants, run
back to back per scenario in one process (warm: numba compiled first):

* ``rebuild``: every cycle builds a fresh planning instance (lattice, V_free, h_ST): the
  baseline;
* ``reuse``: the start-free tables (step costs, lights, bans, V_free) reused across cycles
  (:class:`sbomp.replan.CycleTables`); same plans, so the same energy;
* ``window``: ``reuse`` with h_ST over the first ``--window`` seconds, V_free after
  (:func:`sbomp.replan.windowed_st`; exact plans, full h_ST after 5000 expansions).

Usage::

    python benchmarks/closed_loop.py                        # 10 Hz, whole suite, 60 s at most
    python benchmarks/closed_loop.py --period 0.1 --duration 30 --scenarios free_road dense_3_lane
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from typing import Any

import numpy as np

VARIANTS = ("rebuild", "reuse", "window")


def _options(variant: str, period: float, duration: float, window: float) -> Any:
    from sbomp.simulate import SimulationOptions

    return SimulationOptions(
        replan_every=period,
        duration=duration,
        heuristic="st",
        hindsight=False,
        reuse=variant != "rebuild",
        st_window=window if variant == "window" else None,
    )


def _run(sc: Any, variant: str, args: argparse.Namespace) -> dict[str, Any]:
    from sbomp.simulate import simulate
    from verification.checker import check_plan, check_timed_plan

    opt = _options(variant, args.period, args.duration, args.window)
    r = simulate(sc, opt, check=check_plan, check_timed=check_timed_plan)
    ms = [1e3 * c.plan_seconds for c in r.cycles]
    return {
        "base": [1e3 * c.base_seconds for c in r.cycles],
        "status": r.status,
        "ms": ms,
        "strict": sum(c.strict for c in r.cycles),
        "fallbacks": sum(c.fallback not in ("", "none") for c in r.cycles),
        "violations": len(r.violations),
        "energy": r.energy / 1e3,
    }


def _pct(ms: list[float]) -> str:
    if not ms:
        return "– / – / –"
    a = np.array(ms)
    return f"{np.percentile(a, 50):.1f} / {np.percentile(a, 95):.1f} / {a.max():.1f}"


def _p50(ms: list[float]) -> str:
    return f"{np.percentile(np.array(ms), 50):.2f}" if ms else "–"


def main(argv: list[str] | None = None) -> int:
    from sbomp.simulate import SimulationOptions, simulate
    from sbomp.suite import builtin_names, builtin_scenario
    from verification.checker import check_plan, check_timed_plan

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--period", type=float, default=0.1, help="replan period [s] (default 0.1)")
    ap.add_argument("--duration", type=float, default=60.0, help="at most [s] (default 60)")
    ap.add_argument("--window", type=float, default=10.0, help="h_ST window [s] (default 10)")
    ap.add_argument("--scenarios", nargs="*", default=None, help="built-in names (default all)")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    args = ap.parse_args(argv)
    names = args.scenarios or builtin_names()

    # compile the kernels (planner, windowed h_ST, the strict grid, an infeasible start's
    # diagnosis, the checker's) before timing anything
    for warm in ("receding_vehicle", "no_collision_free_plan"):
        for window in (None, 5.0):
            opt = SimulationOptions(
                replan_every=args.period, duration=1.0, hindsight=False, st_window=window
            )
            sc = builtin_scenario(warm)
            simulate(sc, opt, check=check_plan, check_timed=check_timed_plan)
            simulate(sc.with_planning(substeps=5 * sc.planning.substeps), opt)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"Closed-loop benchmark (issue 32 item 3), {time.strftime('%Y-%m-%d %H:%M')}, "
        f"replan every {args.period:g} s, at most {args.duration:g} s, h_ST window "
        f"{args.window:g} s; {os.cpu_count()} cores, {platform.python_version()}, "
        f"load average at start {load:.2f}"
    )
    print(f"$ python benchmarks/closed_loop.py {' '.join(argv or sys.argv[1:])}".rstrip())
    print()
    print(
        "| scenario | variant | status | cycles | plan ms p50 / p95 / max | lattice + V_free ms "
        "p50 | strict | fallbacks | violations | energy kJ |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    pooled: dict[str, list[float]] = {v: [] for v in args.variants}
    base: dict[str, list[float]] = {v: [] for v in args.variants}
    bad: dict[str, int] = {v: 0 for v in args.variants}
    for name in names:
        sc = builtin_scenario(name)
        for v in args.variants:
            row = _run(sc, v, args)
            pooled[v] += row["ms"]
            base[v] += row["base"]
            bad[v] += row["violations"]
            print(
                f"| {name} | {v} | {row['status']} | {len(row['ms'])} | {_pct(row['ms'])} | "
                f"{_p50(row['base'])} | {row['strict']} | {row['fallbacks']} | "
                f"{row['violations']} | {row['energy']:.2f} |",
                flush=True,
            )
    for v in args.variants:
        print(
            f"| **suite, pooled** | {v} | | {len(pooled[v])} | {_pct(pooled[v])} | "
            f"{_p50(base[v])} | | | {bad[v]} | |"
        )
    end = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average at the end {end:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

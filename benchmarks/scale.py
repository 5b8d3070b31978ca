"""Scale benchmark (issue 32): the whole plan (lattice, tables, search) with h_ST on long
horizons and fine lattices; issue 32's implementation against today's dense one, side by side.

Rows = horizon x lattice x lanes (vehicles, lights); each row plans N random traffic scenarios
(deterministic seeds 0..N-1, the same for every implementation) warm (numba compiled) and
in-process, one subprocess per row and implementation, so that the peak RSS is that run's
alone. Columns: tables ms (V_free + h_ST, p50), search ms (p50), whole plan p50 / p95 ms
(lattice + tables + search), expansions (p50), peak RSS [MB], statuses. Implementations:

* ``today``: the dense state index and h_ST over the whole box (the code before issue 32);
* ``issue32``: ``state_index="auto"`` (dense while <= 64 MiB, else the hash table) and h_ST
  over the reachable cone;
* ``hash``: the hash index forced, h_ST over the cone (where ``auto`` picks dense: what the
  dense index buys there).

Every implementation must return the same cost on every scenario (checked: the last column).

Usage::

    python benchmarks/scale.py                       # every row, 20 scenarios each
    python benchmarks/scale.py --rows default long-600 --scenarios 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from sbomp.traffic import ROWS, Row, traffic_scenario

IMPLS = ("today", "issue32", "hash")


def _plan_one(sc: Any, impl: str) -> dict[str, Any]:
    """Build and plan one scenario with h_ST; times [ms] and the result."""
    from sbomp.heuristics import spatiotemporal_cost_to_go_box
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import ScenarioError

    kind = {"today": "dense", "issue32": "auto", "hash": "hash"}[impl]
    t0 = time.perf_counter()
    try:
        inst = PlanningInstance(sc, state_index=kind)
    except ScenarioError as e:
        return {"refused": str(e)}
    t1 = time.perf_counter()
    vfree = inst.free_cost_to_go()
    if impl == "today":
        inst.cached("st", lambda: spatiotemporal_cost_to_go_box(inst.lattice, vfree))
    inst.spatiotemporal()
    t2 = time.perf_counter()
    plan = inst.plan("st", diagnose=False)
    t3 = time.perf_counter()
    return {
        "lattice_ms": 1e3 * (t1 - t0),
        "tables_ms": 1e3 * (t2 - t1),
        "search_ms": 1e3 * (t3 - t2),
        "total_ms": 1e3 * (t3 - t0),
        "expanded": int(plan.stats["expanded"]),
        "status": plan.status,
        "cost": plan.cost,
        "index": inst.index_kind,
    }


def run_row(row: Row, impl: str, n: int) -> dict[str, Any]:
    """One row and implementation in this process: warm-up, then N scenarios."""
    from sbomp.suite import builtin_scenario

    _plan_one(builtin_scenario("dense_3_lane"), impl)  # load the compiled kernels
    _plan_one(traffic_scenario(Row("warm", 60.0, 6.0, row.dt, row.da, row.lanes, 2, 1), 0), impl)
    runs = [_plan_one(traffic_scenario(row, seed), impl) for seed in range(n)]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"row": asdict(row), "impl": impl, "runs": runs, "peak_rss_mb": peak_mb}


def _row_in_subprocess(name: str, impl: str, n: int, timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--one", name, impl, str(n)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"impl": impl, "error": f"over {timeout:.0f} s"}
    if out.returncode != 0:
        return {"impl": impl, "error": (out.stderr.strip().splitlines() or ["?"])[-1]}
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _auto_kind(row: Row) -> str:
    """The index ``auto`` picks for a row (its first scenario's lattice)."""
    from sbomp.lattice import lattice_states
    from sbomp.memory_limit import configured_memory_limit
    from sbomp.state_index import choose_index_kind

    states = lattice_states(traffic_scenario(row, 0))
    return choose_index_kind("auto", states, configured_memory_limit())


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def _cells(res: dict[str, Any]) -> list[str]:
    if "error" in res:
        return [f"error: {res['error']}"] + [""] * 6
    runs = res["runs"]
    refused = [r for r in runs if "refused" in r]
    if refused:
        return [f"refused ({len(refused)}/{len(runs)}): {refused[0]['refused'][:150]}"] + [""] * 6
    statuses: dict[str, int] = {}
    for r in runs:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    index = "/".join(sorted({r["index"] for r in runs}))
    total = [r["total_ms"] for r in runs]
    return [
        f"{_pct([r['tables_ms'] for r in runs], 50):.1f}",
        f"{_pct([r['search_ms'] for r in runs], 50):.1f}",
        f"{_pct(total, 50):.1f} / {_pct(total, 95):.1f}",
        f"{_pct([r['expanded'] for r in runs], 50):.0f}",
        f"{res['peak_rss_mb']:.0f}",
        index,
        " ".join(f"{k} {v}" for k, v in sorted(statuses.items())),
    ]


def _same_costs(results: list[dict[str, Any]]) -> str:
    costs = [
        [r.get("cost") for r in res["runs"]]
        for res in results
        if "runs" in res and not any("refused" in r for r in res["runs"])
    ]
    if len(costs) < 2:
        return "-"
    return "yes" if all(c == costs[0] for c in costs[1:]) else "NO"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--impls", nargs="*", default=list(IMPLS), choices=list(IMPLS))
    ap.add_argument("--scenarios", type=int, default=20, help="scenarios per row (default 20)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per row and impl")
    ap.add_argument("--one", nargs=3, metavar=("ROW", "IMPL", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        name, impl, n = args.one
        print(json.dumps(run_row(ROWS[name], impl, int(n))))
        return 0
    print(f"# benchmarks/scale.py --scenarios {args.scenarios} --rows {' '.join(args.rows)}")
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; heuristic h_ST, epsilon 1, warm, in-process; "
        "peak RSS per row and implementation (own subprocess)"
    )
    head = "| row | horizon, lattice | lanes, vehicles, lights | impl | tables ms | search ms "
    head += "| total p50 / p95 ms | expansions | peak RSS MB | index | statuses |"
    print(head)
    print("|" + "---|" * 11)
    for name in args.rows:
        row = ROWS[name]
        results = []
        for impl in args.impls:
            if impl == "hash" and _auto_kind(row) == "hash":
                continue  # the same as issue32 there
            res = _row_in_subprocess(name, impl, args.scenarios, args.timeout)
            results.append(res)
            lattice = f"{row.horizon_s:g} m / {row.horizon_t:g} s, dt {row.dt:g}, da {row.da:g}"
            traffic = f"{row.lanes}, {row.vehicles}, {row.lights}"
            print(f"| {name} | {lattice} | {traffic} | {impl} | " + " | ".join(_cells(res)) + " |")
            sys.stdout.flush()
        print(f"| {name} | costs equal across implementations: {_same_costs(results)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

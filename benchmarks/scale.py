"""Scale benchmark (issue 32): the whole plan (lattice, tables, search) with h_ST on long
horizons and fine lattices; issue 32's implementation against today's dense one, side by side,
and the learned heuristic h_ML beside them.

Rows = horizon x lattice x lanes (vehicles, lights); each row plans N random traffic scenarios
(deterministic seeds 0..N-1, the same for every implementation) warm (numba compiled) and
in-process, one subprocess per row and implementation, so that the peak RSS is that run's
alone. Columns: tables ms (V_free + h_ST, p50), search ms (p50), whole plan p50 / p95 ms
(lattice + tables + search), expansions (p50), peak RSS [MB], statuses, and on the rows of
``--oracle-rows`` the oracle's build time (h_* over the reachable cone, p50, not part of the
whole plan) and the C* check. Implementations:

* ``today``: the dense state index and h_ST over the whole box (the code before issue 32);
* ``issue32``: ``state_index="auto"`` (dense while <= 64 MiB, else the hash table) and h_ST
  over the reachable cone; on ``--oracle-rows`` it then builds the oracle over the cone and
  checks cost == C* (to 1e-9 relative; both infinite for an infeasible start);
* ``hash``: the hash index forced, h_ST over the cone (where ``auto`` picks dense: what the
  dense index buys there);
* ``ml``: the shipped learned heuristic, ``--heuristic ml --anchor st`` at epsilon 1.1 (tables
  = V_free, h_ST and the situation tables); its check is cost <= 1.1 C* with C* the oracle's
  (``issue32`` on an oracle row) or the optimal h_ST cost of ``issue32``/``today``/``hash``.

Every admissible implementation must return the same cost on every scenario (checked: the
last line of each row).

Usage::

    python benchmarks/scale.py                       # every row, 20 scenarios each
    python benchmarks/scale.py --rows default long-600 --scenarios 5
    python benchmarks/scale.py --rows long-1000 --impls issue32 ml --scenarios 5
"""

from __future__ import annotations

import argparse
import json
import math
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

IMPLS = ("today", "issue32", "hash", "ml")
#: rows whose issue32 run also builds the oracle (C* check) by default
ORACLE_ROWS = ("default", "default-3", "long-600", "long-1000")
#: the learned heuristic's bound and anchor
ML_EPSILON, ML_ANCHOR = 1.1, "st"
#: relative tolerance of the C* checks
REL_TOL = 1e-9


def _plan_one(sc: Any, impl: str, oracle: bool = False) -> dict[str, Any]:
    """Build and plan one scenario with h_ST (h_ML for ``ml``); times [ms] and the result;
    with ``oracle``, then the oracle over the cone (its build time and C*)."""
    from sbomp.heuristics import spatiotemporal_cost_to_go_box
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import ScenarioError

    kind = {"today": "dense", "issue32": "auto", "hash": "hash", "ml": "auto"}[impl]
    t0 = time.perf_counter()
    try:
        inst = PlanningInstance(sc, state_index=kind)
    except ScenarioError as e:
        return {"refused": str(e)}
    t1 = time.perf_counter()
    if impl == "ml":
        plan = inst.plan("ml", epsilon=ML_EPSILON, anchor=ML_ANCHOR, diagnose=False)
        t3 = time.perf_counter()
        tables = sum(v for k, v in inst.build_seconds.items() if k != "lattice")
        t2 = t1 + tables
    else:
        vfree = inst.free_cost_to_go()
        if impl == "today":
            inst.cached("st", lambda: spatiotemporal_cost_to_go_box(inst.lattice, vfree))
        inst.spatiotemporal()
        t2 = time.perf_counter()
        plan = inst.plan("st", diagnose=False)
        t3 = time.perf_counter()
    out = {
        "lattice_ms": 1e3 * (t1 - t0),
        "tables_ms": 1e3 * (t2 - t1),
        "search_ms": 1e3 * (t3 - t2),
        "total_ms": 1e3 * (t3 - t0),
        "expanded": int(plan.stats["expanded"]),
        "status": plan.status,
        "cost": plan.cost,
        "index": inst.index_kind,
        "heuristic": plan.heuristic,
    }
    if oracle:
        t4 = time.perf_counter()
        try:
            c_star = inst.c_star()
        except ScenarioError as e:
            out["oracle_refused"] = str(e)
        else:
            out["oracle_ms"] = 1e3 * (time.perf_counter() - t4)
            out["c_star"] = c_star if np.isfinite(c_star) else None
    return out


def run_row(row: Row, impl: str, n: int, oracle: bool = False) -> dict[str, Any]:
    """One row and implementation in this process: warm-up, then N scenarios."""
    from sbomp.suite import builtin_scenario

    if impl == "ml":
        import sbomp.learning  # noqa: F401  (registers the ml strategy)
    _plan_one(builtin_scenario("dense_3_lane"), impl, oracle)  # load the compiled kernels
    warm = Row("warm", 60.0, 6.0, row.dt, row.da, row.lanes, 2, 1)
    _plan_one(traffic_scenario(warm, 0), impl, oracle)
    runs = [_plan_one(traffic_scenario(row, seed), impl, oracle) for seed in range(n)]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"row": asdict(row), "impl": impl, "runs": runs, "peak_rss_mb": peak_mb}


def _row_in_subprocess(
    name: str, impl: str, n: int, timeout: float, oracle: bool = False
) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--one", name, impl, str(n), "1" if oracle else "0"]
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


def _cells(res: dict[str, Any], check: str) -> list[str]:
    if "error" in res:
        return [f"error: {res['error']}"] + [""] * 8
    runs = res["runs"]
    refused = [r for r in runs if "refused" in r]
    if refused:
        return [f"refused ({len(refused)}/{len(runs)}): {refused[0]['refused'][:150]}"] + [""] * 8
    statuses: dict[str, int] = {}
    for r in runs:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        if str(r.get("heuristic", "")).endswith("(fallback)"):
            statuses["(anchor fallback)"] = statuses.get("(anchor fallback)", 0) + 1
    index = "/".join(sorted({r["index"] for r in runs}))
    total = [r["total_ms"] for r in runs]
    oracle = [r["oracle_ms"] for r in runs if "oracle_ms" in r]
    return [
        f"{_pct([r['tables_ms'] for r in runs], 50):.1f}",
        f"{_pct([r['search_ms'] for r in runs], 50):.1f}",
        f"{_pct(total, 50):.1f} / {_pct(total, 95):.1f}",
        f"{_pct([r['expanded'] for r in runs], 50):.0f}",
        f"{res['peak_rss_mb']:.0f}",
        index,
        " ".join(f"{k} {v}" for k, v in sorted(statuses.items())),
        f"{_pct(oracle, 50):.0f}" if oracle else "-",
        check,
    ]


def _finite(x: float | None) -> float | None:
    """A cost or C*, None when there is none (no plan: None or inf)."""
    return None if x is None or not math.isfinite(x) else float(x)


def _close(a: float | None, b: float | None) -> bool:
    """The same optimum (1e-9 relative), or no plan on both sides."""
    a, b = _finite(a), _finite(b)
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= REL_TOL * max(abs(b), 1.0)


def _within(cost: float | None, c_star: float | None) -> bool:
    """h_ML's guarantee: no plan exactly where none exists, else cost <= eps C*."""
    cost, c_star = _finite(cost), _finite(c_star)
    if cost is None or c_star is None:
        return cost is None and c_star is None
    return cost <= ML_EPSILON * c_star * (1 + REL_TOL)


def _reference(results: list[dict[str, Any]], n: int) -> tuple[list[float | None], str]:
    """C* per scenario: the oracle's where an issue32 run built it, else the optimal h_ST
    cost of an admissible run; and where it came from."""
    for res in results:
        runs = res.get("runs", [])
        if len(runs) == n and all("c_star" in r or "oracle_ms" in r for r in runs):
            return [r.get("c_star") for r in runs], "oracle"
    for res in results:
        runs = res.get("runs", [])
        if res["impl"] != "ml" and len(runs) == n and all("status" in r for r in runs):
            return [r["cost"] for r in runs], "h_ST optimum"
    return [], ""


def _check(res: dict[str, Any], ref: list[float | None], source: str) -> str:
    """The C* check of one implementation's runs: cost == C* (admissible h_ST) or
    cost <= 1.1 C* (h_ML), counted over the scenarios."""
    runs = res.get("runs", [])
    if not ref or len(runs) != len(ref) or any("status" not in r for r in runs):
        return "-"
    if res["impl"] == "ml":
        ok = sum(_within(r["cost"], c) for r, c in zip(runs, ref, strict=True))
        return f"cost <= {ML_EPSILON:g} C* ({source}): {ok}/{len(runs)}"
    if source != "oracle" or not any("oracle_ms" in r for r in runs):
        return "-"
    ok = sum(_close(r["cost"], c) for r, c in zip(runs, ref, strict=True))
    return f"cost = C* (oracle): {ok}/{len(runs)}"


def _same_costs(results: list[dict[str, Any]]) -> str:
    costs = [
        [r.get("cost") for r in res["runs"]]
        for res in results
        if "runs" in res and res["impl"] != "ml" and not any("refused" in r for r in res["runs"])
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
    ap.add_argument(
        "--oracle-rows",
        nargs="*",
        default=list(ORACLE_ROWS),
        choices=list(ROWS),
        help="rows whose issue32 run builds the oracle and checks C* (default: %(default)s)",
    )
    ap.add_argument(
        "--one", nargs=4, metavar=("ROW", "IMPL", "N", "ORACLE"), help=argparse.SUPPRESS
    )
    args = ap.parse_args(argv)
    if args.one:
        name, impl, n, oracle = args.one
        print(json.dumps(run_row(ROWS[name], impl, int(n), oracle == "1")))
        return 0
    print(
        f"# benchmarks/scale.py --scenarios {args.scenarios} --rows {' '.join(args.rows)} "
        f"--impls {' '.join(args.impls)} --oracle-rows {' '.join(args.oracle_rows)}"
    )
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; heuristic h_ST (ml: h_ML, eps {ML_EPSILON:g}, "
        f"anchor {ML_ANCHOR}), warm, in-process; peak RSS per row and implementation (own "
        "subprocess); oracle ms: h_* over the reachable cone, after the plan, not in its total"
    )
    head = "| row | horizon, lattice | lanes, vehicles, lights | impl | tables ms | search ms "
    head += "| total p50 / p95 ms | expansions | peak RSS MB | index | statuses | oracle ms "
    head += "| C* check |"
    print(head)
    print("|" + "---|" * 13)
    for name in args.rows:
        row = ROWS[name]
        results = []
        for impl in args.impls:
            if impl == "hash" and _auto_kind(row) == "hash":
                continue  # the same as issue32 there
            oracle = impl == "issue32" and name in args.oracle_rows
            results.append(_row_in_subprocess(name, impl, args.scenarios, args.timeout, oracle))
        ref, source = _reference(results, args.scenarios)
        lattice = f"{row.horizon_s:g} m / {row.horizon_t:g} s, dt {row.dt:g}, da {row.da:g}"
        traffic = f"{row.lanes}, {row.vehicles}, {row.lights}"
        for res in results:
            cells = _cells(res, _check(res, ref, source))
            print(f"| {name} | {lattice} | {traffic} | {res['impl']} | " + " | ".join(cells) + " |")
        print(f"| {name} | costs equal across admissible implementations: {_same_costs(results)} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

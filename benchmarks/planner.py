"""Planner benchmark over the built-in suite (run: ``python benchmarks/planner.py``).

Prints one table: expansions for h_0, h_MB, h_DP, h_ST and the oracle, the optimal path length,
heuristic build and search times after JIT warm-up, generated successors per second of the
numba search (h_0, the largest search), and the plain-Python A* peer (heapq + dict, h_DP) side
by side in the same run; then the whole-plan time with h_ST (95th percentile), peak memory, the
cached-JIT start of ``sbomp plan`` and a breakdown of where the search spends its time.
Options: ``--json FILE`` also writes the rows (for tools), ``--peer-seconds S`` caps the peer.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from python_astar import python_astar  # noqa: E402

from sbomp.planner import PlanningInstance  # noqa: E402
from sbomp.suite import builtin_scenarios  # noqa: E402

HEURISTICS = ("zero", "mb", "dp", "st", "oracle")


def _best_of(fn, repeat: int = 3) -> tuple[float, object]:  # type: ignore[no-untyped-def]
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run(peer_seconds: float) -> list[dict[str, object]]:
    rows = []
    scenarios = builtin_scenarios()
    # warm-up: JIT (cached) for every kernel specialisation used below
    warm = PlanningInstance(scenarios[0])
    for h in HEURISTICS:
        warm.plan(h)
    for sc in scenarios:
        row: dict[str, object] = {"scenario": sc.name}
        inst = PlanningInstance(sc)
        t_dp, _ = _best_of(lambda: PlanningInstance(sc).free_cost_to_go())  # noqa: B023
        inst.free_cost_to_go()

        def build_st() -> object:
            fresh = PlanningInstance(sc)  # noqa: B023
            fresh.free_cost_to_go()
            t = time.perf_counter()
            fresh.spatiotemporal()
            return time.perf_counter() - t

        t_st = min(float(build_st()) for _ in range(3))  # type: ignore[arg-type]
        row["dp_build_ms"] = 1e3 * t_dp
        row["st_build_ms"] = 1e3 * t_st
        t = time.perf_counter()
        inst.oracle()
        row["oracle_build_ms"] = 1e3 * (time.perf_counter() - t)
        for h in HEURISTICS:
            secs, plan = _best_of(lambda: inst.plan(h), repeat=2)  # noqa: B023
            row[f"{h}_expanded"] = plan.stats["expanded"]  # type: ignore[attr-defined]
            row[f"{h}_search_ms"] = 1e3 * plan.stats["seconds"]  # type: ignore[attr-defined]
            if h == "zero":
                row["zero_generated"] = plan.stats["generated"]  # type: ignore[attr-defined]
                row["zero_seconds"] = plan.stats["seconds"]  # type: ignore[attr-defined]
                row["gen_per_s"] = plan.stats["generated"] / max(plan.stats["seconds"], 1e-9)  # type: ignore[attr-defined]
            if h == "dp":
                row["dp_generated"] = plan.stats["generated"]  # type: ignore[attr-defined]
            if h == "oracle":
                row["path_len"] = max(len(plan.states) - 1, 0)  # type: ignore[attr-defined]
                row["cost_kJ"] = plan.cost / 1e3 if plan.states else float("inf")  # type: ignore[attr-defined]

        def whole_plan_st() -> object:
            fresh = PlanningInstance(sc)  # noqa: B023
            return fresh.plan("st")

        row["plan_st_ms"] = 1e3 * _best_of(whole_plan_st)[0]
        # the plain-Python peer, h_DP, same lattice arrays
        dp = inst.free_cost_to_go()
        peer = python_astar(inst.lattice, dp, dp[: inst.lattice.j_goal], max_seconds=peer_seconds)
        row["py_expanded"] = peer["expanded"]
        row["py_seconds"] = peer["seconds"]
        row["py_gen_per_s"] = peer["generated"] / max(peer["seconds"], 1e-9)
        row["py_generated"] = peer["generated"]
        row["py_cost_ok"] = bool(
            (np.isinf(peer["cost"]) and not plan.states)  # type: ignore[attr-defined]
            or abs(peer["cost"] - plan.cost) <= 1e-6 * max(1.0, plan.cost)  # type: ignore[attr-defined]
        )
        numba_dp_rate = row["dp_expanded"] / max(row["dp_search_ms"] / 1e3, 1e-9)  # type: ignore[operator]
        row["speedup"] = numba_dp_rate / max(peer["expanded"] / max(peer["seconds"], 1e-9), 1e-9)
        row["peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        rows.append(row)
        print(f"  done {sc.name}", file=sys.stderr, flush=True)
    return rows


def breakdown() -> list[str]:
    """Where the search spends its time: h_0 on a 3-lane scenario, with and without the
    collision/light checks (other vehicles and lights removed), nodes per second."""
    from sbomp.suite import builtin_scenario

    sc = builtin_scenario("dense_3_lane")
    lines = []
    for label, s in (("with traffic", sc), ("no traffic", replace(sc, others=()))):
        inst = PlanningInstance(s)
        inst.plan("zero")
        secs, plan = _best_of(lambda: inst.plan("zero"))  # noqa: B023
        st = plan.stats  # type: ignore[attr-defined]
        lines.append(
            f"  h_0 {label:13s}: {st['expanded']:>8d} expanded, {st['generated']:>9d} generated, "
            f"{secs * 1e3:8.1f} ms, {1e9 * secs / max(st['generated'], 1):6.1f} ns/successor, "
            f"{st['nodes']} nodes"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--peer-seconds", type=float, default=20.0)
    args = ap.parse_args()
    rows = run(args.peer_seconds)
    head = (
        f"{'scenario':22s} {'len':>3s} {'h0':>7s} {'hMB':>7s} {'hDP':>7s} {'hST':>6s} {'h*':>4s}"
        f" {'DPms':>5s} {'STms':>5s} {'*ms':>5s} {'srchST':>6s} {'planST':>6s}"
        f" {'Mgen/s':>6s} {'py exp':>7s} {'py s':>5s} {'pyMg/s':>6s} {'x':>5s} {'ok':>3s}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['scenario']:22s} {r['path_len']:>3d} {r['zero_expanded']:>7d} "
            f"{r['mb_expanded']:>7d} {r['dp_expanded']:>7d} {r['st_expanded']:>6d} "
            f"{r['oracle_expanded']:>4d} {r['dp_build_ms']:5.1f} {r['st_build_ms']:5.1f} "
            f"{r['oracle_build_ms']:5.0f} {r['st_search_ms']:6.2f} {r['plan_st_ms']:6.1f} "
            f"{r['gen_per_s'] / 1e6:6.2f} {r['py_expanded']:>7d} {r['py_seconds']:5.1f} "
            f"{r['py_gen_per_s'] / 1e6:6.3f} {r['speedup']:5.0f} "
            f"{'yes' if r['py_cost_ok'] else 'NO':>3s}"
        )
    plan_ms = np.array([r["plan_st_ms"] for r in rows], dtype=float)
    st_ms = np.array([r["st_build_ms"] for r in rows], dtype=float)
    gen = np.array([r["zero_generated"] for r in rows], dtype=float)
    gen_s = np.array([r["zero_seconds"] for r in rows], dtype=float)
    print()
    print(f"numba search, h_0, all scenarios: {gen.sum() / gen_s.sum() / 1e6:.2f} M generated/s")
    # the same h_DP searches on both sides; a search of a few dozen expansions measures the
    # call overhead (~0.5 ms: argument unboxing, the state index), not the search
    nb_gen = sum(float(r["dp_generated"]) for r in rows)  # type: ignore[arg-type]
    nb_s = sum(float(r["dp_search_ms"]) for r in rows) / 1e3  # type: ignore[arg-type]
    py_gen = sum(float(r["py_generated"]) for r in rows)  # type: ignore[arg-type]
    py_s = sum(float(r["py_seconds"]) for r in rows)  # type: ignore[arg-type]
    big = [float(r["speedup"]) for r in rows if int(r["py_expanded"]) >= 1000]  # type: ignore[call-overload]
    print(
        f"speed-up over the plain-Python peer (same h_DP searches): all searches together "
        f"{nb_gen / max(nb_s, 1e-9) / max(py_gen / max(py_s, 1e-9), 1e-9):.0f}x in generated/s; "
        f"searches with >= 1000 expansions: median {np.median(big) if big else float('nan'):.0f}x, "
        f"min {min(big) if big else float('nan'):.0f}x in expansions/s; "
        f"all searches: median {np.median([r['speedup'] for r in rows]):.0f}x"
    )
    print(
        f"h_ST build: max {st_ms.max():.1f} ms; whole plan with h_ST (build + search): "
        f"p95 {np.percentile(plan_ms, 95):.1f} ms, max {plan_ms.max():.1f} ms"
    )
    print(f"peak memory (process RSS): {max(float(r['peak_rss_MB']) for r in rows):.0f} MB")  # type: ignore[arg-type]
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "sbomp.cli", "plan", "builtin:dense_3_lane"],
        check=True,
        capture_output=True,
    )
    print(f"cached-JIT start of `sbomp plan builtin:dense_3_lane`: {time.perf_counter() - t:.2f} s")
    print("where the search spends its time:")
    for line in breakdown():
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""OCP reference benchmark over the built-in suite (run: ``python benchmarks/ocp.py``).

Per scenario (seed: the optimal h_DP plan; default options: refine 1, 2 drive/regen
sub-intervals, tail terminal, planner checks): the plan's cost, the reference's exact cost,
the gap ``(J_plan - J_OCP) / J_plan`` in %, the relaxation gap (exact minus the OCP's own
optimum), IPOPT's iterations, the CasADi build time, IPOPT's solve time and the whole
reference (build + solve + seed audit + exact evaluation, planner excluded; best of
``--repeat``). Then the refinement series k = 1, 2, 4 (J_OCP(k) and its increments) and,
with ``--enumerate``, the enumeration of light windows, vehicle orders and step counts.
``--json FILE`` also writes the rows.

``--lattice DT DA`` (repeatable) plans and references every scenario on that lattice instead
(its own dt [s] and da [m/s^2]; the reference has the plan's steps); with several, the main
table is printed per lattice and then the gaps side by side, with their median and max per
lattice (the refinement series and the enumeration stay on the scenarios' own lattice), e.g.
``python benchmarks/ocp.py --lattice 1 0.5 --lattice 0.5 0.25 --no-refinement --repeat 1
--seed-heuristic st``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ocp_reference.reference import compute_reference, refinement_series  # noqa: E402
from sbomp.planner import PlanningInstance, SearchOptions  # noqa: E402
from sbomp.suite import builtin_scenarios  # noqa: E402


def _main_table(
    scenarios: list[Any], repeat: int, title: str, seed: str = "dp"
) -> list[dict[str, Any]]:
    """Plan and reference every scenario; print one line each and the summary."""
    rows: list[dict[str, Any]] = []
    print(f"\n# {title}")
    print(
        f"{'scenario':24s} {'plan kJ':>9s} {'OCP kJ':>9s} {'gap %':>6s} {'relax J':>7s} "
        f"{'iter':>4s} {'build s':>7s} {'solve s':>7s} {'total s':>7s}  status"
    )
    totals: list[float] = []
    for sc in scenarios:
        inst = PlanningInstance(sc)
        # no wall-time budget for the seed (a fine lattice's tables take tens of seconds)
        plan = inst.plan(seed, options=SearchOptions(max_seconds=float("inf")))
        best_t, ref = float("inf"), None
        for _ in range(max(repeat, 1)):
            t = time.perf_counter()
            ref = compute_reference(sc, plan, instance=inst)
            best_t = min(best_t, time.perf_counter() - t)
        assert ref is not None
        row: dict[str, Any] = {
            "scenario": sc.name,
            "dt": sc.planning.dt,
            "da": sc.planning.da,
            "status": ref.status,
            "solver_status": ref.solver_status,
            "plan_cost": ref.plan_cost,
            "reference_cost": ref.reference_cost,
            "gap": ref.gap,
            "relaxation_gap": ref.relaxation_gap,
            "iterations": ref.iterations,
            "build_seconds": ref.build_seconds,
            "solve_seconds": ref.solve_seconds,
            "total_seconds": best_t,
            "plan_seconds": plan.stats["seconds"],
        }
        rows.append(row)
        if not ref.ok:
            print(
                f"{sc.name:24s} {'-':>9s} {'-':>9s} {'-':>6s} {'-':>7s} {'-':>4s} "
                f"{'-':>7s} {'-':>7s} {'-':>7s}  {ref.status} ({ref.solver_status})"
            )
            continue
        totals.append(best_t)
        print(
            f"{sc.name:24s} {ref.plan_cost / 1e3:9.3f} {ref.reference_cost / 1e3:9.3f} "
            f"{100 * ref.gap:6.2f} {ref.relaxation_gap:7.2f} {ref.iterations:4d} "
            f"{ref.build_seconds:7.3f} {ref.solve_seconds:7.3f} {best_t:7.3f}  "
            f"{ref.solver_status}"
        )
        sys.stdout.flush()
    gaps = [r["gap"] for r in rows if r["status"] == "optimal"]
    if gaps:
        print(
            f"\nmedian reference time {statistics.median(totals):.3f} s (max {max(totals):.3f}"
            f" s) over {len(totals)} references; gap: median "
            f"{100 * statistics.median(gaps):.2f} %, range {100 * min(gaps):.2f} .. "
            f"{100 * max(gaps):.2f} %"
        )
    return rows


def _side_by_side(lattices: list[tuple[float, float]], tables: list[list[dict[str, Any]]]) -> None:
    """The gaps of every lattice per scenario, then their median and max."""
    names = [f"dt {dt:g} da {da:g}" for dt, da in lattices]
    print("\n# discretization gap (J_plan - J_OCP) / J_plan [%] per lattice")
    print(f"{'scenario':24s} " + " ".join(f"{n:>16s}" for n in names))
    for n, row in enumerate(tables[0]):
        cells = []
        for table in tables:
            r = table[n]
            cells.append(f"{100 * r['gap']:16.2f}" if r["status"] == "optimal" else f"{'-':>16s}")
        print(f"{row['scenario']:24s} " + " ".join(cells))
    for name, table in zip(names, tables, strict=True):
        gaps = [r["gap"] for r in table if r["status"] == "optimal"]
        if gaps:
            print(
                f"{name}: median {100 * statistics.median(gaps):.2f} %, max "
                f"{100 * max(gaps):.2f} % over {len(gaps)} of {len(table)} scenarios"
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="best of N timings per reference")
    ap.add_argument("--enumerate", action="store_true", help="also run the enumeration")
    ap.add_argument("--json", default=None, help="write the rows here")
    ap.add_argument(
        "--lattice",
        nargs=2,
        type=float,
        action="append",
        metavar=("DT", "DA"),
        help="plan on this lattice (dt [s], da [m/s^2]); repeat to compare lattices",
    )
    ap.add_argument("--no-refinement", action="store_true", help="skip the refinement series")
    ap.add_argument(
        "--seed-heuristic",
        choices=("dp", "st"),
        default="dp",
        help="the optimal seed plan's heuristic (st: the same optimum with fewer expansions on "
        "fine lattices; ties may pick another optimal plan); default dp",
    )
    args = ap.parse_args(argv)

    warm = builtin_scenarios()[0]
    compute_reference(warm)  # JIT and CasADi warm-up
    lattices = [(float(dt), float(da)) for dt, da in (args.lattice or [])]
    if lattices:
        tables = [
            _main_table(
                [sc.with_planning(dt=dt, da=da) for sc in builtin_scenarios()],
                args.repeat,
                f"lattice dt {dt:g} s, da {da:g} m/s^2, seed plan h_{args.seed_heuristic}",
                args.seed_heuristic,
            )
            for dt, da in lattices
        ]
        rows = [r for table in tables for r in table]
        _side_by_side(lattices, tables)
    else:
        title = f"the scenarios' own lattice, seed plan h_{args.seed_heuristic}"
        rows = _main_table(builtin_scenarios(), args.repeat, title, args.seed_heuristic)

    if not args.no_refinement:
        _refinement(rows)
    if args.enumerate:
        _enumeration(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


def _refinement(rows: list[dict[str, Any]]) -> None:
    print(
        f"\n{'refinement':24s} {'J(1) kJ':>10s} {'J(2) kJ':>10s} {'J(4) kJ':>10s} "
        f"{'J1-J2 J':>8s} {'J2-J4 J':>8s} {'gap1 %':>6s} {'gap4 %':>6s}"
    )
    for sc in builtin_scenarios():
        series = refinement_series(sc)
        if not all(r.ok for r in series):
            print(f"{sc.name:24s} {series[0].status} ({series[0].solver_status})")
            continue
        j = [r.reference_cost for r in series]
        print(
            f"{sc.name:24s} {j[0] / 1e3:10.4f} {j[1] / 1e3:10.4f} {j[2] / 1e3:10.4f} "
            f"{j[0] - j[1]:8.1f} {j[1] - j[2]:8.1f} {100 * series[0].gap:6.2f} "
            f"{100 * series[2].gap:6.2f}"
        )
        for row in rows:
            if row["scenario"] == sc.name:
                row["refinement"] = {str(r.refine): r.reference_cost for r in series}


def _enumeration(rows: list[dict[str, Any]]) -> None:
    print(
        f"\n{'enumeration':24s} {'seed kJ':>9s} {'best kJ':>9s} {'gap %':>6s} "
        f"{'solves':>6s} {'time s':>7s}  choice"
    )
    for sc in builtin_scenarios():
        t = time.perf_counter()
        ref = compute_reference(sc, enumerate_combinations=True)
        el = time.perf_counter() - t
        if not ref.ok:
            continue
        print(
            f"{sc.name:24s} {ref.candidates[0].reference_cost / 1e3:9.3f} "
            f"{ref.reference_cost / 1e3:9.3f} {100 * ref.gap:6.2f} "
            f"{len(ref.candidates):6d} {el:7.3f}  {ref.choice}"
        )
        for row in rows:
            if row["scenario"] == sc.name:
                row["enumeration"] = {"cost": ref.reference_cost, "choice": ref.choice}


if __name__ == "__main__":
    sys.exit(main())

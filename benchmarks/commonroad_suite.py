"""Every real CommonRoad file at the default lattice and at dt 0.5 s (GitHub issue 29).

For each file: import (or the refusal and its code), plan with h_ST, the independent check,
the infeasible plan's reason and the single relaxation that makes it feasible (re-planned,
``--explain-seconds`` per file). Prints a markdown table; times are of this machine.

    python benchmarks/commonroad_suite.py [FOLDER ...] [--dt 0.5] [--explain-seconds 20]

Default folders: ../shared/scenarios/commonroad (when present) and tests/fixtures/commonroad.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FOLDERS = (
    REPO.parent / "shared" / "scenarios" / "commonroad",
    REPO / "tests" / "fixtures" / "commonroad",
)


def run_file(path: Path, dt: float | None, explain_s: float) -> dict[str, Any]:
    """One row: import, plan, check, reason and relaxation."""
    from sbomp.commonroad import CommonRoadImportError, import_commonroad
    from sbomp.diagnosis import explain
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import scenario_to_dict
    from verification.checker import check_plan

    source = (
        "shared" if "shared" in path.parts else "fixtures" if "fixtures" in path.parts
        else path.parent.name
    )  # fmt: skip
    row: dict[str, Any] = {"file": path.name, "source": source, "dt": dt or 1.0}
    try:
        sc, rep = import_commonroad(path, planning_overrides={"dt": dt} if dt else None)
    except CommonRoadImportError as e:
        row.update(status="refused", reason=e.code, note=str(e).split(": ", 1)[-1])
        return row
    row.update(lanes=rep.lanes, vehicles=len(sc.others), lights=len(sc.traffic_lights))
    t = time.perf_counter()
    inst = PlanningInstance(sc)
    plan = inst.plan("st")
    row["ms"] = 1e3 * (time.perf_counter() - t)
    row.update(status=plan.status, expanded=int(plan.stats["expanded"]))
    if plan.states:
        row["cost"] = plan.cost / 1e3
        row["checker"] = check_plan(scenario_to_dict(sc), plan.to_dict()).ok
    if plan.reason is not None:
        reason = explain(sc, plan.reason, budget_s=explain_s)
        row["reason"] = reason["code"]
        found = reason["details"].get("relaxation", {}).get("found")
        row["note"] = f"feasible {found['description']}" if found else "no single relaxation"
        d = reason["details"]
        if reason["code"] == "search_exhausted":
            top = d["blocked_by"][0] if d["blocked_by"] else None
            what = f"{top['kind']} {top.get('id', '')}".strip() if top else "?"
            row["note"] = f"blocked at t={d['t_blocked']:g} s by {what}; {row['note']}"
        elif reason["code"] == "unsafe_start":
            c = d["conflicts"][0]
            row["note"] = (
                f"vehicle {c['vehicle']} {c['gap']:.2f} m {c['side']}, needs"
                f" {c['required_gap']:.2f} m; {row['note']}"
            )
    return row


def _fmt(x: Any, spec: str = "") -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return "ok" if x else "FAIL"
    return format(x, spec) if spec else str(x)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", type=Path)
    ap.add_argument(
        "--dt", type=float, nargs="+", default=[0.5], help="lattices besides the default"
    )
    ap.add_argument("--explain-seconds", type=float, default=20.0)
    args = ap.parse_args(argv)
    folders = args.folders or [f for f in DEFAULT_FOLDERS if f.is_dir()]
    files = [p for f in folders for p in sorted(f.glob("*.xml"))]
    from sbomp.planner import PlanningInstance
    from sbomp.suite import builtin_scenario

    PlanningInstance(builtin_scenario("overtake_2_lanes")).plan("st")  # compile once
    print(
        "| file | source | dt [s] | lanes | vehicles | lights | status | reason | cost [kJ] |"
        " expansions | ms | check | note |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | --- | --- |")
    for dt in [None, *args.dt]:
        for path in files:
            r = run_file(path, dt, args.explain_seconds)
            print(
                f"| {r['file']} | {r['source']} | {r['dt']:g} | {_fmt(r.get('lanes'))} |"
                f" {_fmt(r.get('vehicles'))} | {_fmt(r.get('lights'))} | {r['status']} |"
                f" {_fmt(r.get('reason'))} | {_fmt(r.get('cost'), '.3f')} |"
                f" {_fmt(r.get('expanded'))} | {_fmt(r.get('ms'), '.0f')} |"
                f" {_fmt(r.get('checker'))} | {_fmt(r.get('note'))} |",
                flush=True,
            )


if __name__ == "__main__":
    main()

"""Folders of scenarios for ``sbomp plan DIR`` and ``sbomp simulate DIR`` (GitHub issue 29).

A folder's scenarios are its ``*.json`` scenario files and its ``*.xml`` CommonRoad files
(``solution_*`` skipped), sorted by name. A file that cannot be loaded or imported is reported
with its reason (a CommonRoad refusal code, ``invalid`` for a scenario file) and skipped.

``sbomp plan DIR --json OUT``: each scenario is planned, one line per file (status, cost,
expansions, the reason of an infeasible plan and its single relaxation within
``--explain-seconds``); plans go to ``OUT/<file stem>.plan.json``, the scenario to
``OUT/<file stem>.scenario.json`` (what the plan is checked against), and ``OUT/index.json``
lists every file with its key (hash of the scenario and the options): a rerun reuses the
finished files (resumable). The exit code is 0 when every file was planned, 1 otherwise.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from sbomp.scenario import Scenario, ScenarioError


def folder_files(folder: str | Path) -> list[Path]:
    """The scenario and CommonRoad files of a folder, sorted."""
    p = Path(folder)
    return sorted(
        f
        for f in p.iterdir()
        if f.is_file()
        and f.suffix.lower() in (".json", ".xml")
        and not f.name.startswith(("solution_", "."))
    )


def load_file(path: Path) -> tuple[Scenario, list[str]]:
    """A scenario of a folder's file and the import warnings (ScenarioError on a refusal;
    a CommonRoad refusal carries its ``code``)."""
    if path.suffix.lower() == ".xml":
        from sbomp.commonroad import import_commonroad

        sc, rep = import_commonroad(path)
        return sc, list(rep.warnings)
    from sbomp.scenario import load_scenario

    return load_scenario(path), []


def load_folder(
    folder: str | Path,
) -> tuple[list[tuple[Path, Scenario, list[str]]], list[dict[str, str]]]:
    """(loaded: (file, scenario, warnings), refused: {file, code, message})."""
    loaded, refused = [], []
    for f in folder_files(folder):
        try:
            sc, warns = load_file(f)
        except ScenarioError as e:
            refused.append(
                {"file": f.name, "code": getattr(e, "code", "invalid"), "message": str(e)}
            )
            continue
        loaded.append((f, sc, warns))
    return loaded, refused


def _key(sc: Scenario, opts: dict[str, Any]) -> str:
    from sbomp.scenario import scenario_to_dict

    blob = json.dumps({"scenario": scenario_to_dict(sc), "options": opts}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def plan_folder(args: Any) -> int:
    """``sbomp plan DIR``: plan every scenario of the folder (module docstring)."""
    from sbomp.diagnosis import explain
    from sbomp.plan import load_plan, save_plan
    from sbomp.planner import PlanningInstance, SearchOptions
    from sbomp.scenario import save_scenario, write_json_atomic

    if not Path(args.scenario).is_dir():
        raise ScenarioError(f"{args.scenario}: not a folder")
    loaded, refused = load_folder(args.scenario)
    if not loaded and not refused:
        raise ScenarioError(f"{args.scenario}: no *.json or *.xml files")
    out = Path(args.json) if args.json else None
    index_path = out / "index.json" if out else None
    old: dict[str, Any] = {}
    if index_path is not None and index_path.is_file():
        try:
            old = json.loads(index_path.read_text())
        except (OSError, ValueError):
            old = {}
    opts = {"heuristic": args.heuristic, "epsilon": args.epsilon, "anchor": args.anchor,
            "explain_seconds": args.explain_seconds}  # fmt: skip
    index: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for r in refused:
        print(f"{r['file']}: refused ({r['code']}): {r['message']}")
        index[r["file"]] = {"status": "refused", "code": r["code"], "message": r["message"]}
        counts[f"refused:{r['code']}"] = counts.get(f"refused:{r['code']}", 0) + 1
    for f, sc, warns in loaded:
        key = _key(sc, opts)
        plan_file = out / f"{f.stem}.plan.json" if out else None
        prev = old.get(f.name)
        if prev and prev.get("key") == key and plan_file is not None and plan_file.is_file():
            plan = load_plan(plan_file)
            reused = " (reused)"
        else:
            inst = PlanningInstance(sc)
            options = SearchOptions(
                max_expansions=args.max_expansions, max_seconds=args.max_seconds
            )
            plan = inst.plan(args.heuristic, epsilon=args.epsilon, anchor=args.anchor,
                             options=options, checkpoint=args.checkpoint)  # fmt: skip
            if plan.reason is not None and args.explain_seconds > 0:
                plan = replace(plan, reason=explain(sc, plan.reason, budget_s=args.explain_seconds))
            if out is not None and plan_file is not None:
                save_scenario(sc, out / f"{f.stem}.scenario.json")
                save_plan(plan, plan_file)
            reused = ""
        cost = f"{plan.cost / 1e3:.3f} kJ" if plan.states else "-"
        expanded = plan.stats.get("expanded", 0)
        print(f"{f.name}: {plan.status}  cost {cost}  expanded {expanded}{reused}")
        for w in warns:
            print(f"  warning: {w}")
        label = plan.status
        if plan.reason is not None:
            print(f"  reason: {plan.reason['code']}: {plan.reason['message']}")
            label = f"infeasible:{plan.reason['code']}"
        counts[label] = counts.get(label, 0) + 1
        index[f.name] = {"key": key, "status": plan.status,
                         "reason": plan.reason["code"] if plan.reason else None}  # fmt: skip
    if index_path is not None:
        write_json_atomic(index_path, index)
    print("counts: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    ok = all(v.get("status") in ("optimal", "bounded") for v in index.values())
    return 0 if ok else 1


def folder_scenarios(folder: str | Path) -> list[Scenario]:
    """The loadable scenarios of a folder; refusals are printed to stderr (``simulate DIR``)."""
    loaded, refused = load_folder(folder)
    for r in refused:
        print(f"{r['file']}: refused ({r['code']}): {r['message']}", file=sys.stderr)
    if not loaded:
        raise ScenarioError(f"{folder}: no scenario could be loaded")
    return [sc for _f, sc, _w in loaded]

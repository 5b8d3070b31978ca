"""Suites of real CommonRoad files: ``sbomp audit --suite commonroad:DIR[:KEY=VALUE,...]``
(GitHub issue 29, CONVENTIONS 31).

Every ``*.xml`` file of DIR (sorted; solution files ``solution_*`` skipped) is imported with
:func:`sbomp.commonroad.import_commonroad` (the options after the second colon: ``dt``, ``da``,
``time_headway``, ``gap_min`` and the other planning settings, ``horizon_s``, ``horizon_t``,
``sample_dt``), in parallel processes. An imported file is a scenario of the audit; a refused
one is counted by its refusal code (``CommonRoadImportError.code``; an exception that is not an
import error is code ``importer_error`` with its type: a bug to fix, never a traceback). The
audit then adds ``audit["commonroad"]``: per file its import (lanes, vehicles, lights, warnings,
lanelets left out) or its refusal, the status of its plan (the ``st`` row, else the first) and
the reason of an infeasible one with its single relaxation (``explain_s`` seconds per file,
default 20, 0: none; cached in ``OUT/commonroad_relaxations.json``); and the counts planned /
infeasible by reason / refused by reason. Imports are cached per process by (file, size, mtime,
options).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
from pathlib import Path
from typing import Any

PREFIX = "commonroad:"
IMPORT_KEYS = ("horizon_s", "horizon_t", "sample_dt")
#: suite options that are not import options: the relaxation search's budget per file [s]
SUITE_KEYS = ("explain_s",)
DEFAULT_EXPLAIN_S = 20.0

_CACHE: dict[tuple[Any, ...], dict[str, Any]] = {}


def parse_spec(spec: str) -> tuple[Path, dict[str, float]]:
    """(folder, options) of ``commonroad:DIR[:KEY=VALUE,...]``; ValueError naming ``--suite``."""
    from sbomp.scenario import Planning

    body = spec[len(PREFIX) :]
    opts: dict[str, float] = {}
    head, sep, tail = body.rpartition(":")
    if sep and "=" in tail:
        body = head
        for item in tail.split(","):
            key, eq, value = item.partition("=")
            key = key.strip().replace("-", "_")
            if not eq:
                raise ValueError(f"--suite: expected KEY=VALUE, got {item!r}")
            known = (*Planning.__dataclass_fields__, *IMPORT_KEYS, *SUITE_KEYS)
            if key not in known:
                raise ValueError(f"--suite: unknown import option {key!r} in {spec!r}")
            try:
                opts[key] = float(value)
            except ValueError:
                raise ValueError(f"--suite: {key}: not a number ({value!r})") from None
    path = Path(body)
    if not path.is_dir():
        raise ValueError(f"--suite: {body!r} is not a folder of CommonRoad files")
    return path, opts


def _files(folder: Path) -> list[Path]:
    return sorted(
        p for p in folder.glob("*.xml") if p.is_file() and not p.name.startswith("solution_")
    )


def import_one(path: str, opts: dict[str, float]) -> dict[str, Any]:
    """Import one file: {file, ok, scenario (JSON object), report fields} or {file, ok False,
    code, message}. Never raises (a worker's answer)."""
    from sbomp.commonroad import CommonRoadImportError, import_commonroad
    from sbomp.scenario import ScenarioError, scenario_to_dict

    kw: dict[str, Any] = {k: opts[k] for k in IMPORT_KEYS if k in opts}
    planning = {k: v for k, v in opts.items() if k not in IMPORT_KEYS and k not in SUITE_KEYS}
    for k in ("substeps", "lane_change_steps"):
        if k in planning:
            planning[k] = int(planning[k])
    if planning:
        kw["planning_overrides"] = planning
    name = Path(path).name
    try:
        sc, rep = import_commonroad(path, **kw)
    except CommonRoadImportError as e:
        return {"file": name, "ok": False, "code": e.code, "message": str(e)}
    except ScenarioError as e:  # a planning override the scenario refuses
        return {"file": name, "ok": False, "code": "invalid_scenario", "message": str(e)}
    except Exception as e:  # noqa: BLE001 - an importer bug: reported, never a traceback
        return {
            "file": name,
            "ok": False,
            "code": "importer_error",
            "message": f"{type(e).__name__}: {e}",
        }
    return {
        "file": name,
        "ok": True,
        "name": sc.name,
        "scenario": scenario_to_dict(sc),
        "lanes": rep.lanes,
        "vehicles": len(rep.vehicles_kept),
        "crossing": len(rep.crossing),
        "lights": len(sc.traffic_lights),
        "warnings": list(rep.warnings),
        "left_out": [list(x) for x in rep.left_out],
        "import_ms": round(1e3 * rep.seconds, 1),
    }


def import_folder(spec: str, jobs: int = 0) -> list[dict[str, Any]]:
    """The imports of every file of the suite (cached), in file order."""
    folder, opts = parse_spec(spec)
    files = _files(folder)
    if not files:
        raise ValueError(f"--suite: no *.xml CommonRoad files in {folder}")
    out: dict[str, dict[str, Any]] = {}
    todo = []
    imp_opts = {k: v for k, v in opts.items() if k not in SUITE_KEYS}
    for f in files:
        st = f.stat()
        key = (str(f.resolve()), st.st_size, st.st_mtime_ns, tuple(sorted(imp_opts.items())))
        if key in _CACHE:
            out[str(f)] = _CACHE[key]
        else:
            todo.append((f, key))
    n = jobs or min(os.cpu_count() or 1, len(todo))
    if n <= 1 or len(todo) <= 1:
        for f, key in todo:
            out[str(f)] = _CACHE[key] = import_one(str(f), imp_opts)
    else:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            futs = {pool.submit(import_one, str(f), imp_opts): (f, key) for f, key in todo}
            for fut in cf.as_completed(futs):
                f, key = futs[fut]
                try:
                    res = fut.result()
                except Exception as e:  # noqa: BLE001 - the worker died
                    res = {"file": f.name, "ok": False, "code": "importer_error",
                           "message": f"{type(e).__name__}: {e}"}  # fmt: skip
                out[str(f)] = _CACHE[key] = res
    return [out[str(f)] for f in files]


def suite_entries(spec: str) -> list[tuple[str, dict[str, Any], str]]:
    """(name, scenario JSON, source) of every imported file, for the audit's suite."""
    folder, _opts = parse_spec(spec)
    return [
        (r["name"], r["scenario"], str(folder / r["file"])) for r in import_folder(spec) if r["ok"]
    ]


def _plan_of(result: dict[str, Any]) -> dict[str, Any]:
    rows = result.get("rows", [])
    row = next((r for r in rows if r.get("heuristic") == "st"), rows[0] if rows else None)
    if row is None:
        return {"status": "none"}
    out: dict[str, Any] = {
        "status": row.get("status"),
        "heuristic": row.get("label"),
        "cost": row.get("cost"),
        "expanded": row.get("expanded"),
        "search_ms": None if row.get("search_seconds") is None else 1e3 * row["search_seconds"],
        "checker_ok": (row.get("checker") or {}).get("ok"),
    }
    reason = row.get("reason")
    if reason:
        out["reason"] = reason.get("code")
        out["reason_message"] = reason.get("message")
        out["_reason"] = reason
    return out


def _relaxation(
    imp: dict[str, Any], reason: dict[str, Any], budget: float, cache: dict[str, Any]
) -> dict[str, Any] | None:
    """The single relaxation of an infeasible file (``sbomp.diagnosis.find_relaxation``),
    cached in ``cache`` by the scenario's and the budget's hash (the audit's resume)."""
    import hashlib
    import json

    from sbomp.diagnosis import find_relaxation
    from sbomp.scenario import scenario_from_dict

    key = hashlib.sha256(
        json.dumps([imp["scenario"], reason.get("code"), budget], sort_keys=True).encode()
    ).hexdigest()[:16]
    if key not in cache:
        rel = find_relaxation(scenario_from_dict(imp["scenario"]), reason, budget_s=budget)
        cache[key] = {
            "found": rel["found"],
            "tried": len(rel["tried"]),
            "untried": rel["untried"],
            "seconds": rel["seconds"],
        }
    return cache[key]  # type: ignore[no-any-return]


def suite_report(
    spec: str, results: list[dict[str, Any]], out: Path | None = None
) -> dict[str, Any]:
    """``audit["commonroad"]``: the files, their imports and plans (with the single relaxation
    of an infeasible one, cached under ``out``), and the counts."""
    import json

    from sbomp.scenario import write_json_atomic

    folder, opts = parse_spec(spec)
    budget = float(opts.get("explain_s", DEFAULT_EXPLAIN_S))
    cache_file = out / "commonroad_relaxations.json" if out is not None else None
    cache: dict[str, Any] = {}
    if cache_file is not None and cache_file.is_file():
        try:
            cache = json.loads(cache_file.read_text())
        except (OSError, ValueError):
            cache = {}
    by_source = {r["scenario"]["source"]: r for r in results}
    files = []
    counts: dict[str, Any] = {"files": 0, "imported": 0, "planned": 0, "infeasible": {},
                              "refused": {}, "other": {}}  # fmt: skip
    for imp in import_folder(spec):
        counts["files"] += 1
        entry = {k: v for k, v in imp.items() if k != "scenario"}
        if not imp["ok"]:
            counts["refused"][imp["code"]] = counts["refused"].get(imp["code"], 0) + 1
            files.append(entry)
            continue
        counts["imported"] += 1
        res = by_source.get(str(folder / imp["file"]))
        plan: dict[str, Any] = _plan_of(res) if res is not None else {"status": "not run"}
        entry["plan"] = plan
        if plan["status"] in ("optimal", "bounded"):
            counts["planned"] += 1
        elif plan["status"] == "infeasible":
            code = plan.get("reason", "unknown")
            counts["infeasible"][code] = counts["infeasible"].get(code, 0) + 1
            if budget > 0 and "_reason" in plan:
                plan["relaxation"] = _relaxation(imp, plan["_reason"], budget, cache)
        else:
            counts["other"][str(plan["status"])] = counts["other"].get(str(plan["status"]), 0) + 1
        plan.pop("_reason", None)
        files.append(entry)
    if cache_file is not None and cache:
        write_json_atomic(cache_file, cache)
    return {"folder": str(folder), "options": opts, "counts": counts, "files": files}


def report_markdown(rep: dict[str, Any]) -> str:
    """The CommonRoad section of ``summary.md``."""
    c = rep["counts"]

    def fmt(d: dict[str, int]) -> str:
        return ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "none"

    lines = [
        "",
        f"## CommonRoad files ({rep['folder']})",
        "",
        f"{c['files']} files: {c['imported']} imported, {c['planned']} planned; infeasible:"
        f" {fmt(c['infeasible'])}; refused by the importer: {fmt(c['refused'])}; other:"
        f" {fmt(c['other'])}.",
        "",
        "| file | lanes | vehicles | lights | status | reason | cost [kJ] | expanded | warnings |",
        "| --- | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: |",
    ]
    for f in rep["files"]:
        if not f["ok"]:
            lines.append(f"| {f['file']} | | | | refused | {f['code']} | | | |")
            continue
        p = f["plan"]
        cost = "" if p.get("cost") is None else f"{p['cost'] / 1e3:.3f}"
        lines.append(
            f"| {f['file']} | {f['lanes']} | {f['vehicles']} | {f['lights']} | {p['status']} |"
            f" {p.get('reason', '')} | {cost} | {p.get('expanded') or ''} | {len(f['warnings'])} |"
        )
    lines += ["", "### Import warnings and refusals", ""]
    for f in rep["files"]:
        if not f["ok"]:
            lines.append(f"- **{f['file']}** refused ({f['code']}): {f['message']}")
        for w in f.get("warnings", ()):
            lines.append(f"- {f['file']}: {w}")
        p = f.get("plan", {})
        if p.get("reason_message"):
            rel = p.get("relaxation")
            tail = ""
            if rel is not None:
                found = rel["found"]
                tail = (
                    f"; feasible {found['description']}"
                    if found
                    else f"; no single relaxation found ({rel['tried']} tried, {rel['untried']}"
                    " not)"
                )
            lines.append(f"- {f['file']}: infeasible: {p['reason_message']}{tail}")
    return "\n".join(lines) + "\n"

"""The audit's reports: rows grouped per heuristic, group statistics, violations per row,
``summary.md``, and the validation of ``audit.json`` against ``docs/audit-schema.json``.

Used by :func:`verification.audit.run_audit`, the external audit (:mod:`verification.external`)
and ``report.html`` (:mod:`verification.report_html`). Moved out of :mod:`verification.audit`
unchanged (issue 33: the audit's report helpers in their own module).
"""

from __future__ import annotations

import json
from typing import Any

from verification.audit import AUDIT_SCHEMA, SCHEMA_PATH, AuditConfig


def _fnum(x: float | None, scale: float = 1.0, fmt: str = ".3f") -> str:
    return "–" if x is None else format(x / scale, fmt)


# ============================================================================ summary.md


def _median(xs: list[float]) -> float | None:
    if not xs:
        return None
    ys = sorted(xs)
    n = len(ys)
    return ys[n // 2] if n % 2 else 0.5 * (ys[n // 2 - 1] + ys[n // 2])


def group_rows(audit: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Rows by heuristic group (``st``, ``ml[dp] 1.1``, ...), in configuration order."""
    scenario_index = {sc["id"]: n for n, sc in enumerate(audit["scenarios"])}
    groups: dict[str, list[dict[str, Any]]] = {}
    order: dict[str, int] = {}
    for row in sorted(audit["rows"], key=lambda r: scenario_index.get(r["scenario"], 0)):
        g = row["label"] if row["anchor"] is None else f"{row['label']} {row['epsilon']:g}"
        groups.setdefault(g, []).append(row)
        order.setdefault(g, len(order))
    specs = [
        s.group
        for s in AuditConfig(
            heuristics=tuple(audit["config"]["heuristics"]),
            epsilons=tuple(audit["config"]["epsilons"]),
            anchors=tuple(audit["config"]["anchors"]),
            plant_violation=audit["config"]["plant_violation"],
        ).specs()
    ]
    rank = {g: i for i, g in enumerate(specs)}
    return dict(sorted(groups.items(), key=lambda kv: rank.get(kv[0], 1000 + order[kv[0]])))


def group_stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregates of one heuristic group (for the summary and the report)."""
    done = [r for r in rows if r["status"] not in ("unavailable", "error")]
    ratios = [r["ratio"] for r in done if r["ratio"] is not None]
    cert = [r["certified_ratio"] for r in done if r["certified_ratio"] is not None]
    exp = [float(r["expanded"]) for r in done if r["expanded"] is not None]
    eps = [r["expansions_per_step"] for r in done if r["expansions_per_step"] is not None]
    adm = [
        r["guarantee"][k]
        for r in done
        for k in ("admissibility", "band")
        if r["guarantee"][k] is not None
    ]
    return {
        "rows": len(rows),
        "run": len(done),
        "unavailable": sum(r["status"] == "unavailable" for r in rows),
        "solved": sum(r["cost"] is not None for r in done),
        "max_ratio": max(ratios) if ratios else None,
        "max_certified": max(cert) if cert else None,
        "median_expanded": _median(exp),
        "max_expanded": max(exp) if exp else None,
        "median_per_step": _median(eps),
        "max_per_step": max(eps) if eps else None,
        "max_guarantee_violation": max(adm) if adm else None,
        "checker_failures": sum(r["checker"] is not None and not r["checker"]["ok"] for r in done),
        "violations": sum(len(r["violations"]) for r in rows),
        "search_seconds": sum(r["search_seconds"] or 0.0 for r in done),
        "build_seconds": sum(r["build_seconds"] or 0.0 for r in done),
    }


def violations_by_row(
    audit: dict[str, Any],
) -> list[tuple[dict[str, Any], list[dict[str, Any]]]]:
    """The violations grouped by row, in the order of each row's most serious violation."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for v in audit["violations"]:
        groups.setdefault(v["row"], []).append(v)
    return [(g[0], g) for g in groups.values()]


def summary_markdown(audit: dict[str, Any]) -> str:
    """``summary.md``: the verdict, the violations (first) and per-heuristic aggregates."""
    s = audit["summary"]
    c = audit["config"]
    verdict = "PASS" if s["ok"] else "FAIL"
    lines = [f"# SBOMP audit: {verdict}", ""]
    lines.append(
        f"Suite `{c['suite']}`: {s['scenarios']} scenarios, {s['rows']} rows "
        f"({s['rows_unavailable']} unavailable), **{s['violations']} violations** "
        f"in {s['rows_with_violations']} rows; {s['seconds']:.1f} s with {c['jobs']} processes"
        f" ({s['warm_up_seconds']:.0f} s of it compiling)"
        + (f" ({s['reused_scenarios']} scenarios reused)" if s["reused_scenarios"] else "")
        + "."
    )
    lines.append(
        f"Heuristics {', '.join(c['heuristics'])}; epsilons "
        f"{', '.join(f'{e:g}' for e in c['epsilons'])}"
        f" for anchors {', '.join(c['anchors'])}"
        + ("; with OCP references" if c["with_ocp"] else "")
        + "."
    )
    if audit.get("command"):
        lines.append(f"Command: `{audit['command']}`")
    lines.append("")
    lines.append(f"## Violations ({s['violations']})")
    lines.append("")
    if not audit["violations"]:
        lines.append("None: every plan passed the independent checker, every cost/C* <= epsilon, ")
        lines.append("every certified lower bound <= C*, every heuristic within its guarantee.")
    for n, (first, group) in enumerate(violations_by_row(audit), 1):
        eps = f" eps={first['epsilon']:g}" if first["anchor"] is not None else ""
        kinds = ", ".join(dict.fromkeys(v["kind"] for v in group))
        lines.append(f"{n}. **{kinds}**: `{first['scenario']}` {first['label']}{eps}")
        for v in group:
            lines.append(f"   - {v['kind']}: {v['message']}")
        lines.append(f"   - scenario file: `{first['scenario_file']}`; reproduce:")
        for cmd in first["reproduce"]:
            lines.append(f"     `{cmd}`")
    lines += ["", "## Heuristics", ""]
    lines.append(
        "| heuristic | eps | rows | solved | max cost/C* | max certified | median exp. | "
        "max exp. | median exp./path | max exp./path | max guarantee viol. | checker fails | "
        "search s | tables s |"
    )
    lines.append("|" + "---|" * 14)
    for g, rows in group_rows(audit).items():
        st = group_stats(rows)
        eps = rows[0]["epsilon"]
        if st["run"] == 0:
            lines.append(f"| {g} | {eps:g} | {st['rows']} | unavailable | | | | | | | | | | |")
            continue
        lines.append(
            f"| {g} | {eps:g} | {st['run']} | {st['solved']} | "
            f"{_fnum(st['max_ratio'], fmt='.4f')} | {_fnum(st['max_certified'], fmt='.4f')} | "
            f"{_fnum(st['median_expanded'], fmt='.0f')} | "
            f"{_fnum(st['max_expanded'], fmt='.0f')} | {_fnum(st['median_per_step'], fmt='.2f')} | "
            f"{_fnum(st['max_per_step'], fmt='.1f')} | "
            f"{_fnum(st['max_guarantee_violation'], fmt='.2e')} | {st['checker_failures']} | "
            f"{st['search_seconds']:.2f} | {st['build_seconds']:.2f} |"
        )
    groups = list(group_rows(audit))
    lines += ["", "## Expansions per scenario (path length = the limit)", ""]
    lines.append("| scenario | C* kJ | path | " + " | ".join(groups) + " |")
    lines.append("|" + "---|" * (3 + len(groups)))
    by_id = {(r["scenario"], g): r for g, rows in group_rows(audit).items() for r in rows}
    for sc in audit["scenarios"]:
        paths = [
            r["path_length"]
            for r in audit["rows"]
            if r["scenario"] == sc["id"] and r["path_length"] is not None
        ]
        cells = []
        for g in groups:
            r = by_id.get((sc["id"], g))
            if r is None or r["status"] in ("unavailable",):
                cells.append("–")
            elif r["expanded"] is None:
                cells.append(r["status"])
            else:
                mark = " ⚠" if r["violations"] else ""
                cells.append(f"{r['expanded']}{mark}")
        path = str(min(paths)) if paths else "–"
        lines.append(
            f"| {sc['id']} | {_fnum(sc['c_star'], 1e3)} | {path} | " + " | ".join(cells) + " |"
        )
    if audit["notes"]:
        lines += ["", "## Notes", ""]
        lines += [f"- {n}" for n in audit["notes"]]
    out = audit["summary"]["out"]
    lines += [
        "",
        f"Report: `{out}/report.html`; data: `{out}/audit.json` (schema `{AUDIT_SCHEMA}`, "
        "docs/audit-schema.json).",
        "",
    ]
    return "\n".join(lines)


# ============================================================================ schema check


def validate_json(
    instance: Any, schema: dict[str, Any], root: dict[str, Any] | None = None, path: str = "$"
) -> list[str]:
    """Validate ``instance`` against the subset of JSON Schema 2020-12 the audit schema uses.

    Supported: ``type`` (string or list), ``properties``, ``required``,
    ``additionalProperties`` (bool or schema), ``items``, ``enum``, ``const``, ``minimum``,
    ``maximum``, ``$ref`` to ``#/$defs/...``, ``anyOf``. Returns the error messages (empty: valid).
    (The full ``jsonschema`` package is used by the tests when it is installed.)
    """
    root = root if root is not None else schema
    errors: list[str] = []
    if "$ref" in schema:
        ref = schema["$ref"]
        if not ref.startswith("#/$defs/"):
            return [f"{path}: unsupported $ref {ref!r}"]
        return validate_json(instance, root["$defs"][ref[len("#/$defs/") :]], root, path)
    if "anyOf" in schema:
        if not any(not validate_json(instance, s, root, path) for s in schema["anyOf"]):
            errors.append(f"{path}: matches none of anyOf")
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else list(types)
        if not any(_is_type(instance, t) for t in types):
            return [f"{path}: expected {'/'.join(types)}, got {type(instance).__name__}"]
    if "const" in schema and instance != schema["const"]:
        errors.append(f"{path}: expected {schema['const']!r}")
    if "enum" in schema and instance not in schema["enum"]:
        errors.append(f"{path}: {instance!r} not in {schema['enum']}")
    if isinstance(instance, int | float) and not isinstance(instance, bool):
        if "minimum" in schema and instance < schema["minimum"]:
            errors.append(f"{path}: {instance} < minimum {schema['minimum']}")
        if "maximum" in schema and instance > schema["maximum"]:
            errors.append(f"{path}: {instance} > maximum {schema['maximum']}")
    if isinstance(instance, dict):
        props = schema.get("properties", {})
        for k in schema.get("required", []):
            if k not in instance:
                errors.append(f"{path}: missing required {k!r}")
        extra = schema.get("additionalProperties", True)
        for k, v in instance.items():
            if k in props:
                errors += validate_json(v, props[k], root, f"{path}.{k}")
            elif extra is False:
                errors.append(f"{path}: unexpected property {k!r}")
            elif isinstance(extra, dict):
                errors += validate_json(v, extra, root, f"{path}.{k}")
    if isinstance(instance, list) and "items" in schema:
        for i, v in enumerate(instance):
            errors += validate_json(v, schema["items"], root, f"{path}[{i}]")
    return errors


def _is_type(x: Any, t: str) -> bool:
    if t == "null":
        return x is None
    if t == "boolean":
        return isinstance(x, bool)
    if t == "integer":
        return isinstance(x, int) and not isinstance(x, bool)
    if t == "number":
        return isinstance(x, int | float) and not isinstance(x, bool)
    if t == "string":
        return isinstance(x, str)
    if t == "array":
        return isinstance(x, list)
    if t == "object":
        return isinstance(x, dict)
    return False


def load_schema() -> dict[str, Any] | None:
    """The audit JSON Schema (docs/audit-schema.json), or None outside a source tree."""
    try:
        with open(SCHEMA_PATH) as f:
            obj: dict[str, Any] = json.load(f)
            return obj
    except OSError:
        return None


def validate_audit(audit: dict[str, Any]) -> list[str]:
    """Errors of ``audit`` against docs/audit-schema.json (empty when valid or no schema)."""
    schema = load_schema()
    if schema is None:
        return []
    return validate_json(json.loads(json.dumps(audit)), schema)


__all__ = [
    "group_rows",
    "group_stats",
    "load_schema",
    "summary_markdown",
    "validate_audit",
    "validate_json",
    "violations_by_row",
]

"""The CommonRoad section of ``report.html`` (``audit --suite commonroad:DIR``, issue 29).

From ``audit["commonroad"]`` (:func:`verification.commonroad_suite.suite_report`): the counts
(files, imported, planned; infeasible by reason; refused by the importer by reason; other
statuses), a sortable, filterable table of every file (lanes, vehicles, lights, status, reason,
single relaxation, cost, expansions, warnings; refused and infeasible files in red), and per
file its import warnings, the lanelets the importer left out with the reason, its refusal or
the reason of its infeasible plan, in a folding list.
"""

from __future__ import annotations

import html
from typing import Any

from verification.report_glance import filter_bar

_HEAD: tuple[str, ...] = ("file", "lanes", "vehicles", "lights", "status", "reason")
_HEAD += ("relaxation", "cost kJ", "expanded", "warnings", "left out")


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _counts(d: dict[str, int]) -> str:
    return ", ".join(f"{_e(k)} <b>{v}</b>" for k, v in sorted(d.items())) or "none"


def _relaxation(plan: dict[str, Any]) -> str:
    rel = plan.get("relaxation")
    if rel is None:
        return ""
    if rel.get("found"):
        return f"feasible {rel['found'].get('description', '')}"
    return f"none of {rel.get('tried', 0)} tried"


def _row(f: dict[str, Any]) -> str:
    left = f.get("left_out") or []
    if not f["ok"]:
        vals = [f["file"], "", "", "", "refused", f.get("code", ""), "", "", "", "", ""]
        bad = True
    else:
        p = f.get("plan", {})
        cost = "" if p.get("cost") is None else f"{p['cost'] / 1e3:.3f}"
        vals = [f["file"], f.get("lanes", ""), f.get("vehicles", ""), f.get("lights", "")]
        vals += [p.get("status", ""), p.get("reason", ""), _relaxation(p), cost]
        vals += [p.get("expanded") if p.get("expanded") is not None else ""]
        vals += [len(f.get("warnings", ())), len(left)]
        bad = p.get("status") not in ("optimal", "bounded")
    cells = "".join(
        f'<td class="{"l" if i in (0, 4, 5, 6) else ""}">{_e(v)}</td>' for i, v in enumerate(vals)
    )
    return f'<tr class="{"bad" if bad else ""}">{cells}</tr>'


def _details(f: dict[str, Any]) -> str:
    items: list[str] = []
    if not f["ok"]:
        items.append(f"refused ({_e(f.get('code'))}): {_e(f.get('message', ''))}")
    items += [f"warning: {_e(w)}" for w in f.get("warnings", ())]
    by_reason: dict[str, list[str]] = {}
    for lo in f.get("left_out") or []:
        lanelet, why = (lo[0], lo[1]) if isinstance(lo, (list, tuple)) else ("?", lo)
        by_reason.setdefault(str(why), []).append(str(lanelet))
    for why, ids in sorted(by_reason.items()):
        items.append(f"lanelets left out ({_e(why)}): {_e(', '.join(ids))}")
    p = f.get("plan", {})
    if p.get("reason_message"):
        items.append(f"infeasible: {_e(p['reason_message'])}; {_e(_relaxation(p) or '')}")
    if not items:
        return ""
    body = "".join(f"<li>{x}</li>" for x in items)
    return f'<details><summary>{_e(f["file"])}</summary><ul class="small">{body}</ul></details>'


def commonroad_section(audit: dict[str, Any]) -> list[str]:
    """HTML parts of the section; none when the audit has no ``commonroad`` object."""
    rep = audit.get("commonroad")
    if not rep:
        return []
    c = rep["counts"]
    parts = [
        '<h2 id="commonroad">CommonRoad files</h2>',
        f"<p>Folder <code>{_e(rep['folder'])}</code>: <b>{c['files']}</b> files, "
        f"<b>{c['imported']}</b> imported, <b>{c['planned']}</b> planned; "
        f"infeasible by reason: {_counts(c['infeasible'])}; refused by the importer by "
        f"reason: {_counts(c['refused'])}; other: {_counts(c['other'])}.</p>",
        filter_bar("commonroad-files"),
        '<table class="sortable" id="commonroad-files"><thead><tr>'
        + "".join(
            f'<th class="{"l" if i in (0, 4, 5, 6) else ""}">{h}</th>' for i, h in enumerate(_HEAD)
        )
        + "</tr></thead><tbody>",
    ]
    parts += [_row(f) for f in rep["files"]]
    parts.append("</tbody></table>")
    details = [d for d in (_details(f) for f in rep["files"]) if d]
    if details:
        parts.append("<h3>Import warnings, lanelets left out, refusals and reasons</h3>")
        parts += details
    return parts


__all__ = ["commonroad_section"]

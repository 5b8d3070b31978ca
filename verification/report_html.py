"""``report.html`` of an audit: one self-contained page (inline CSS, SVG and script, images as
data: URIs).

The first screen answers the question at a glance: the verdict, the violations in red (a
count per kind, each linked to its details), and strip plots per heuristic and epsilon
(:mod:`verification.report_glance`): cost / C* against its bound, expansions / path length,
cost / J_OCP. Below: the violations (each with the commands and the scenario file that
reproduce it), the heuristics table and the table of every row (violating rows first; both
sortable by a click on a header, the rows' table filterable), the matplotlib plots (realized
suboptimality against epsilon, expansions, wall time) and the per-scenario s-t diagrams (plan
and, with an OCP reference, the reference overlaid) in folding sections, open where a
scenario has a violation. No external references: no links, no fetched scripts.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from verification.audit_report import group_rows, group_stats, violations_by_row
from verification.report_commonroad import commonroad_section
from verification.report_glance import ERROR_SCRIPT, TABLE_SCRIPT, filter_bar, glance_svgs

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px; color: #222; }
h1 .pass { color: #1a7f37; } h1 .fail { color: #cf222e; }
table { border-collapse: collapse; font-size: 12px; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; vertical-align: top; }
th { background: #f3f3f3; position: sticky; top: 0; }
td.l, th.l { text-align: left; }
tr.bad td { background: #ffebe9; }
tr.na td { color: #888; }
code { font-size: 11px; background: #f6f8fa; padding: 1px 3px; }
.viol li { margin-bottom: 0.6em; }
.kind { font-weight: bold; color: #cf222e; }
.plots img { max-width: 48%; margin: 0.5%; border: 1px solid #ddd; }
.scen { display: inline-block; width: 49%; vertical-align: top; }
.scen img { width: 100%; border: 1px solid #ddd; }
.small { font-size: 12px; color: #555; }
.glance { display: flex; flex-wrap: wrap; gap: 8px; }
.glance svg { border: 1px solid #ddd; background: #fff; font-family: system-ui, sans-serif; }
.alarm { border: 2px solid #cf222e; background: #ffebe9; padding: 0.4em 1em; }
.alarm a { color: #cf222e; font-weight: bold; }
.okbox { border: 2px solid #1a7f37; background: #dafbe1; padding: 0.4em 1em; }
th { cursor: pointer; } th[data-dir=asc]::after { content: " \25B2"; }
th[data-dir=desc]::after { content: " \25BC"; }
.filter { font-size: 12px; margin: 0.3em 0; }
details.scen { display: block; width: auto; border: 1px solid #ddd; margin: 0.3em 0;
  padding: 0.2em 0.6em; }
details.scen summary { cursor: pointer; font-weight: bold; }
details.scen.bad summary { color: #cf222e; }
details.scen img { max-width: 900px; }
#script-errors { color: #cf222e; }
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _f(x: Any, scale: float = 1.0, fmt: str = ".3f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return format(x / scale, fmt)


def _png_uri(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _file_uri(path: str | None) -> str | None:
    if not path or not os.path.exists(path):
        return None
    with open(path, "rb") as f:
        return "data:image/png;base64," + base64.b64encode(f.read()).decode("ascii")


def _group_of(row: dict[str, Any]) -> str:
    return row["label"] if row["anchor"] is None else f"{row['label']} {row['epsilon']:g}"


def plots(audit: dict[str, Any]) -> list[tuple[str, str]]:
    """(title, data URI) of the report's summary plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = group_rows(audit)
    names = list(groups)
    out: list[tuple[str, str]] = []
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = sorted(
        {r["label"] for r in audit["rows"]},
        key=lambda x: names.index(next(g for g in names if groups[g][0]["label"] == x)),
    )
    color_of = {lab: colors[i % len(colors)] for i, lab in enumerate(labels)}

    # 1. realized suboptimality against epsilon, with the guarantee line (full range and zoom)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    eps_all = [float(r["epsilon"]) for r in audit["rows"]] or [1.0]
    e_max = max(eps_all + [1.0]) + 0.15
    ratios_all: list[float] = []
    for ax in axes:
        ax.plot([1.0, e_max], [1.0, e_max], "k--", lw=1, label="guarantee cost/C* = eps")
        ax.axhline(1.0, color="gray", lw=0.6)
        for lab in labels:
            rows = [r for r in audit["rows"] if r["label"] == lab and r["ratio"] is not None]
            if not rows:
                continue
            off = (labels.index(lab) - (len(labels) - 1) / 2) * 0.012
            x = np.array([r["epsilon"] for r in rows]) + off
            y = np.array([r["ratio"] for r in rows])
            ratios_all += [float(v) for v in y]
            bad = np.array([bool(r["violations"]) for r in rows])
            ax.scatter(x[~bad], y[~bad], s=16, color=color_of[lab], label=lab, alpha=0.8)
            if bad.any():
                ax.scatter(x[bad], y[bad], s=40, color=color_of[lab], edgecolors="red", lw=1.5)
        ax.set_xlim(0.95, e_max)
        ax.set_xlabel("claimed epsilon")
        ax.set_ylabel("realized cost / C*")
    top = max(ratios_all + [1.0])
    axes[0].set_ylim(0.98, max(e_max, top * 1.01))
    axes[0].set_title("Realized suboptimality and the guarantee")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[1].set_ylim(0.998, max(1.01, top * 1.002))
    axes[1].set_title("Zoom (red rims: violating rows)")
    fig.tight_layout()
    out.append(("Realized suboptimality against epsilon", _png_uri(fig)))
    plt.close(fig)

    def strip(key: str, title: str, ylabel: str, hline: float | None = None) -> None:
        fig, ax = plt.subplots(figsize=(max(6.5, 0.75 * len(names) + 2), 4.2))
        data = []
        for g in names:
            data.append([float(r[key]) for r in groups[g] if r[key] is not None and r[key] > 0])
        pos = np.arange(len(names))
        nonempty = [i for i, d in enumerate(data) if d]
        if nonempty:
            ax.boxplot(
                [data[i] for i in nonempty], positions=pos[nonempty], widths=0.5, showfliers=False
            )
        rng = np.random.default_rng(0)
        for i, d in enumerate(data):
            if d:
                lab = groups[names[i]][0]["label"]
                ax.scatter(
                    i + rng.uniform(-0.15, 0.15, len(d)),
                    d,
                    s=10,
                    alpha=0.7,
                    color=color_of.get(lab, "k"),
                )
        if hline is not None:
            ax.axhline(hline, color="k", ls="--", lw=1, label="the limit (A* with h_*)")
            ax.legend(fontsize=7)
        ax.set_yscale("log")
        ax.set_xticks(pos)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        fig.tight_layout()
        out.append((title, _png_uri(fig)))
        plt.close(fig)

    strip("expanded", "Expansions per heuristic", "node expansions")
    strip(
        "expansions_per_step",
        "Expansions as a multiple of the path length",
        "expansions / path length",
        hline=1.0,
    )
    for r in audit["rows"]:
        r["_wall"] = (
            (r["search_seconds"] or 0.0) + (r["build_seconds"] or 0.0)
            if r["search_seconds"] is not None
            else None
        )
    strip("_wall", "Wall time per heuristic (tables + search)", "seconds")
    for r in audit["rows"]:
        r.pop("_wall", None)
    return out


def _row_html(r: dict[str, Any]) -> str:
    cls = "bad" if r["violations"] else ("na" if r["status"] == "unavailable" else "")
    g = r["guarantee"]
    adm = [g[k] for k in ("admissibility", "band") if g[k] is not None]
    chk = r["checker"]
    chk_txt = "–" if chk is None else ("ok" if chk["ok"] else f"{len(chk['violations'])} viol.")
    ocp = r["ocp"] or {}
    kinds = ", ".join(sorted({v["kind"] for v in r["violations"]}))
    lb_ok = {True: "yes", False: "NO", None: "–"}[r["lower_bound_ok"]]
    cells = [
        f'<td class="l">{_e(r["scenario"])}</td>',
        f'<td class="l">{_e(r["label"])}</td>',
        f"<td>{_e(_f(r['epsilon'], fmt='g'))}</td>",
        f'<td class="l">{_e(r["status"])}</td>',
        f"<td>{_f(r['cost'], 1e3)}</td>",
        f"<td>{_f(r['c_star'], 1e3)}</td>",
        f"<td>{_f(r['ratio'], fmt='.5f')}</td>",
        f"<td>{_f(r['lower_bound'], 1e3)}</td>",
        f"<td>{lb_ok}</td>",
        f"<td>{_f(r['expanded'], fmt='.0f')}</td>",
        f"<td>{_f(r['path_length'], fmt='.0f')}</td>",
        f"<td>{_f(r['expansions_per_step'], fmt='.2f')}</td>",
        f"<td>{_f(r['build_seconds'], fmt='.3f')}</td>",
        f"<td>{_f(r['search_seconds'], fmt='.3f')}</td>",
        f"<td>{_e(chk_txt)}</td>",
        f"<td>{_f(max(adm) if adm else None, fmt='.2e')}</td>",
        f"<td>{_f(ocp.get('reference_cost'), 1e3)}</td>",
        f"<td>{_f(ocp.get('gap'), fmt='.2e')}</td>",
        f"<td>{_f(_ocp_ratio(r), fmt='.5f')}</td>",
        f'<td class="l">{_e(kinds or r["note"])}</td>',
    ]
    return f'<tr class="{cls}">' + "".join(cells) + "</tr>"


_HEAD = [
    "scenario",
    "heuristic",
    "eps",
    "status",
    "cost kJ",
    "C* kJ",
    "cost/C*",
    "lower bound kJ",
    "LB &le; C*",
    "expanded",
    "path",
    "exp./path",
    "tables s",
    "search s",
    "checker",
    "guarantee viol.",
    "OCP kJ",
    "OCP gap",
    "cost/J_OCP",
    "violations / note",
]


def _ocp_ratio(r: dict[str, Any]) -> float | None:
    ocp = r["ocp"] or {}
    if ocp.get("ratio") is not None:
        return float(ocp["ratio"])
    j = ocp.get("reference_cost")
    return r["cost"] / j if j and r["cost"] is not None else None


def _external_table(audit: dict[str, Any]) -> list[str]:
    """External plans (``sbomp audit --plans``): verdict, energy, C*, J_OCP and the ratios."""
    rows = [r for r in audit["rows"] if r.get("external")]
    if not rows:
        return []
    head = ["plan", "planner", "kind", "checker mode", "verdict", "cost kJ", "claimed kJ"]
    head += ["C* kJ", "cost/C*", "J_OCP kJ", "cost/J_OCP", "steps", "duration s"]
    parts = [
        "<h2>External plans</h2>",
        '<p class="small">Cost: the energy recomputed exactly (sbomp.model: steps, lane '
        "changes, V_free of the last state); C*: the lattice optimum (oracle); J_OCP: the "
        "continuous reference for the same discrete choices.</p>",
        filter_bar("external"),
        '<table class="sortable" id="external"><thead><tr>'
        + "".join(f'<th class="{"l" if i < 5 else ""}">{h}</th>' for i, h in enumerate(head))
        + "</tr></thead><tbody>",
    ]
    for r in rows:
        x = r["external"]
        ocp = r["ocp"] or {}
        verdict = ", ".join(dict.fromkeys(v["kind"] for v in r["violations"])) or "valid"
        vals = [x["file"], x["planner"], x["kind"], x["mode"], verdict]
        cells = "".join(f'<td class="l">{_e(v)}</td>' for v in vals)
        nums = [
            _f(r["cost"], 1e3),
            _f(x["claimed_cost"], 1e3),
            _f(r["c_star"], 1e3),
            _f(r["ratio"], fmt=".5f"),
            _f(ocp.get("reference_cost"), 1e3),
            _f(_ocp_ratio(r), fmt=".5f"),
            _f(r["path_length"], fmt=".0f"),
            _f(x["duration"], fmt=".2f"),
        ]
        cells += "".join(f"<td>{v}</td>" for v in nums)
        parts.append(f'<tr class="{"bad" if r["violations"] else ""}">{cells}</tr>')
    parts.append("</tbody></table>")
    return parts


def _first_screen(audit: dict[str, Any]) -> list[str]:
    """The answer at a glance: the violations in red (per kind, linked), then the strip plots."""
    s = audit["summary"]
    parts = ['<pre id="script-errors" hidden></pre>']
    if audit["violations"]:
        kinds = ", ".join(f"{n} {_e(k)}" for k, n in s["violations_by_kind"].items())
        rows = []
        for v, group in violations_by_row(audit)[:8]:
            eps = f" &epsilon;={v['epsilon']:g}" if v["anchor"] is not None else ""
            what = ", ".join(dict.fromkeys(x["kind"] for x in group))
            rows.append(
                f'<li><a href="#v-{_e(v["row"])}">{_e(v["scenario"])} {_e(v["label"])}{eps}</a>'
                f": {_e(what)}</li>"
            )
        more = len(violations_by_row(audit)) - 8
        parts.append(
            f'<div class="alarm"><b>{s["violations"]} violations</b> in '
            f"{s['rows_with_violations']} rows ({kinds}):<ul>{''.join(rows)}</ul>"
            + (f"<p>… {more} more rows below.</p>" if more > 0 else "")
            + "</div>"
        )
    else:
        parts.append(
            f'<div class="okbox">No violation in {s["rows"]} rows over {s["scenarios"]} '
            "scenarios.</div>"
        )
    order = list(group_rows(audit))
    svgs = glance_svgs(audit, order)
    if svgs:
        parts.append('<div class="glance">' + "".join(svgs) + "</div>")
        parts.append(
            '<p class="small">Boxes: quartiles and median; whiskers: extremes; dots: rows '
            "(red: with a violation; hover for the row). cost / C*: the lattice optimum's "
            "ratio, red dashes the claimed bound epsilon (none for external trajectories, "
            "which may beat the lattice); cost / J_OCP: against the continuous reference.</p>"
        )
    return parts


def _header(audit: dict[str, Any]) -> list[str]:
    """The page's head and its first paragraph: the verdict, the suite, the configuration."""
    s = audit["summary"]
    c = audit["config"]
    verdict = '<span class="pass">PASS</span>' if s["ok"] else '<span class="fail">FAIL</span>'
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>SBOMP audit: {'PASS' if s['ok'] else 'FAIL'}</title>",
        f"<style>{_CSS}</style><script>{ERROR_SCRIPT}</script></head><body>",
        f"<h1>SBOMP audit: {verdict}</h1>",
        '<p class="small">'
        f"Suite <code>{_e(c['suite'])}</code>: {s['scenarios']} scenarios, {s['rows']} rows "
        f"({s['rows_unavailable']} unavailable), <b>{s['violations']} violations</b> in "
        f"{s['rows_with_violations']} rows; {s['seconds']:.1f} s with {c['jobs']} processes. "
        + (
            f"External plans from <code>{_e(c['plans'])}</code>"
            if c.get("plans") is not None
            else f"Heuristics {_e(', '.join(c['heuristics']))}; epsilons "
            f"{_e(', '.join(f'{e:g}' for e in c['epsilons']))}; anchors "
            f"{_e(', '.join(c['anchors']))}"
        )
        + f"{'; with OCP references' if c['with_ocp'] else ''}. Created {_e(audit['created'])}, "
        f"sbomp {_e(audit['sbomp_version'])}, Python {_e(audit['python'])}.</p>",
    ]
    if audit.get("command"):
        parts.append(f'<p class="small">Command: <code>{_e(audit["command"])}</code></p>')
    return parts


def _violations_section(audit: dict[str, Any]) -> list[str]:
    """Every violation, grouped by row, with the scenario file and the commands reproducing it."""
    s = audit["summary"]
    parts = [f'<h2 id="violations">Violations ({s["violations"]})</h2>']
    if not audit["violations"]:
        parts.append(
            "<p>None: every plan passed the independent checker, every cost/C* &le; epsilon, "
            "every certified lower bound &le; C*, every heuristic within its guarantee"
            f"{', every OCP reference at or below its plan' if audit['config']['with_ocp'] else ''}"
            ".</p>"
        )
        return parts
    parts.append('<ol class="viol">')
    for v, group in violations_by_row(audit):
        eps = f" &epsilon;={v['epsilon']:g}" if v["anchor"] is not None else ""
        msgs = "".join(
            f'<li><span class="kind">{_e(x["kind"])}</span>: {_e(x["message"])}</li>' for x in group
        )
        cmds = "".join(f"<li><code>{_e(x)}</code></li>" for x in v["reproduce"])
        plan = f"; plan file <code>{_e(v['plan_file'])}</code>" if v["plan_file"] else ""
        parts.append(
            f'<li id="v-{_e(v["row"])}"><b>{_e(v["scenario"])}</b> {_e(v["label"])}{eps}'
            f"<ul>{msgs}</ul>"
            f'<span class="small">scenario file <code>{_e(v["scenario_file"])}</code>{plan};'
            f' reproduce:</span><ul class="small">{cmds}</ul></li>'
        )
    parts.append("</ol>")
    return parts


_GROUP_HEAD = [
    "heuristic",
    "eps",
    "rows",
    "solved",
    "max cost/C*",
    "max certified",
    "median exp.",
    "max exp.",
    "median exp./path",
    "max exp./path",
    "max guarantee viol.",
    "checker fails",
    "violations",
    "search s",
    "tables s",
]


def _heuristics_table(audit: dict[str, Any]) -> list[str]:
    """One row per heuristic and epsilon: the group's statistics (:func:`group_stats`)."""
    parts = ['<h2>Heuristics</h2><table class="sortable" id="groups"><thead><tr>']
    parts.append("".join(f"<th>{h}</th>" for h in _GROUP_HEAD) + "</tr></thead><tbody>")
    for g, rows in group_rows(audit).items():
        st = group_stats(rows)
        cls = "bad" if st["violations"] else ("na" if st["run"] == 0 else "")
        vals = [
            g,
            _f(rows[0]["epsilon"], fmt="g"),
            st["run"],
            st["solved"],
            _f(st["max_ratio"], fmt=".5f"),
            _f(st["max_certified"], fmt=".5f"),
            _f(st["median_expanded"], fmt=".0f"),
            _f(st["max_expanded"], fmt=".0f"),
            _f(st["median_per_step"], fmt=".2f"),
            _f(st["max_per_step"], fmt=".1f"),
            _f(st["max_guarantee_violation"], fmt=".2e"),
            st["checker_failures"],
            st["violations"],
            f"{st['search_seconds']:.2f}",
            f"{st['build_seconds']:.2f}",
        ]
        if st["run"] == 0:
            vals[3:] = ["unavailable"] + [""] * (len(vals) - 4)
        parts.append(
            f'<tr class="{cls}">'
            + "".join(
                f'<td class="{"l" if i == 0 else ""}">{_e(x)}</td>' for i, x in enumerate(vals)
            )
            + "</tr>"
        )
    parts.append("</tbody></table>")
    return parts


def _rows_table(audit: dict[str, Any]) -> list[str]:
    """The summary table: every row of the audit (:func:`_row_html`), filterable."""
    parts = ["<h2>Summary table</h2>"]
    parts.append(
        '<p class="small">Every scenario &times; heuristic &times; &epsilon;; rows with '
        "violations first (red). Costs in kJ; guarantee violation: the largest "
        "relative excess of the heuristic over h_* (admissible) or over its band / "
        "&epsilon;&middot;h_* (bounded), &le; 0 when it holds.</p>"
    )
    parts.append(filter_bar("rows"))
    parts.append(
        '<table class="sortable" id="rows"><thead><tr>'
        + "".join(
            f'<th class="{"l" if i in (0, 1, 3, len(_HEAD) - 1) else ""}">{h}</th>'
            for i, h in enumerate(_HEAD)
        )
        + "</tr></thead><tbody>"
    )
    for r in audit["rows"]:
        parts.append(_row_html(r))
    parts.append("</tbody></table>")
    return parts


def _scenarios_section(audit: dict[str, Any]) -> list[str]:
    """Per scenario a folding section: C*, the oracle, the s-t diagram, the notes (open where
    the scenario has a violation)."""
    parts = ["<h2>Scenarios</h2>"]
    for sc in audit["scenarios"]:
        img = _file_uri(sc.get("plot"))
        bad = sum(len(r["violations"]) for r in audit["rows"] if r["scenario"] == sc["id"])
        desc = _e(sc.get("description") or "")
        parts.append(
            f'<details class="scen{" bad" if bad else ""}"{" open" if bad else ""}>'
            f"<summary>{_e(sc['id'])}{f' &#9888; {bad} violations' if bad else ''} "
            f'<span class="small">C* = {_f(sc["c_star"], 1e3)} kJ</span></summary>'
            f'<p class="small">{desc} C* = {_f(sc["c_star"], 1e3)} kJ; oracle '
            f"{_e(sc['oracle_status'])}; plotted plan: {_e(sc.get('plot_plan') or '–')}; "
            f"file <code>{_e(sc['file'])}</code></p>"
        )
        if img:
            parts.append(f'<img alt="s-t diagram of {_e(sc["id"])}" src="{img}">')
        for n in sc["notes"]:
            parts.append(f'<p class="small">{_e(n)}</p>')
        parts.append("</details>")
    return parts


def _closing(audit: dict[str, Any]) -> list[str]:
    """The audit's notes, where its data lie, and the table script."""
    parts = []
    if audit["notes"]:
        parts.append("<h2>Notes</h2><ul>")
        parts += [f"<li>{_e(n)}</li>" for n in audit["notes"]]
        parts.append("</ul>")
    parts.append(
        '<p class="small">Data: <code>audit.json</code> (schema '
        f"<code>{_e(audit['schema'])}</code>, docs/audit-schema.json); "
        "<code>summary.md</code>.</p>"
    )
    parts.append(f"<script>{TABLE_SCRIPT}</script></body></html>")
    return parts


def render_report(audit: dict[str, Any]) -> str:
    """The report as one HTML string."""
    parts = _header(audit)
    parts += _first_screen(audit)
    parts += _violations_section(audit)
    parts += _external_table(audit)
    parts += _heuristics_table(audit)
    parts += commonroad_section(audit)  # audit --suite commonroad:DIR (issue 29)
    parts += _rows_table(audit)
    parts.append('<h2>Plots</h2><div class="plots">')
    for title, uri in plots(audit):
        parts.append(f'<img alt="{_e(title)}" title="{_e(title)}" src="{uri}">')
    parts.append("</div>")
    parts += _scenarios_section(audit)
    parts += _closing(audit)
    return "\n".join(parts)


def write_report(audit: dict[str, Any], path: str | Path) -> None:
    """Write ``report.html`` atomically."""
    text = render_report(audit)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".report.", suffix=".html", dir=path.parent)
    from sbomp.scenario import readable_mode

    readable_mode(fd)  # 0666 less the umask, not mkstemp's 0600
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise

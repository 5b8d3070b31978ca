"""The first screen of ``report.html``: strip plots as inline SVG, and the tables' script.

:func:`glance_svgs` draws, per heuristic group (heuristic and epsilon, or an external plan's
planner), the distribution of ``cost / C*`` against its bound epsilon, of expansions / path
length (log scale, the limit 1 of A* with h_*), and of ``cost / J_OCP`` where OCP references
exist: a box (quartiles, whiskers at the extremes) and every row as a dot, violating rows red
and drawn last. Each dot carries a ``<title>`` (its row and value). Plain SVG, no library, so
the page stays one self-contained file.

:data:`TABLE_SCRIPT` makes every ``table.sortable`` sortable (click a header; numbers sort
numerically, a dash last) and filterable (the text box above it; "violations only" keeps the
red rows); :data:`ERROR_SCRIPT` (in the head) records any script error of the page in
``#script-errors``, and the table script marks ``<body data-script="ok">`` when it has run
(the browser test reads both).
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from typing import Any

W, H = 560, 260  # SVG size [px]
ML, MR, MT, MB = 58, 12, 30, 74  # margins: room for the axis labels and the group names
RED, INK, GREY, BLUE = "#cf222e", "#222", "#999", "#0969da"


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _quartiles(xs: list[float]) -> tuple[float, float, float]:
    ys = sorted(xs)

    def q(p: float) -> float:
        k = (len(ys) - 1) * p
        lo, hi = math.floor(k), math.ceil(k)
        return ys[lo] + (ys[hi] - ys[lo]) * (k - lo)

    return q(0.25), q(0.5), q(0.75)


def _ticks(lo: float, hi: float, log: bool) -> list[float]:
    if log:
        a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
        mult = (1, 2, 5) if b - a <= 3 else (1,)
        return [m * 10.0**e for e in range(a, b + 1) for m in mult]
    span = hi - lo
    step = 10 ** math.floor(math.log10(span / 4)) if span > 0 else 1.0
    for m in (1, 2, 5, 10):
        if span / (step * m) <= 6:
            step *= m
            break
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def strip_svg(
    title: str,
    groups: list[tuple[str, list[tuple[float, bool, str]]]],
    *,
    log: bool = False,
    bounds: dict[str, float] | None = None,
    limit: float | None = None,
    ylabel: str = "",
) -> str:
    """One strip plot: ``groups`` = [(name, [(value, violating, tooltip)])]; ``bounds`` a
    red dashed line per group (its epsilon), ``limit`` a line across the plot."""
    vals = [v for _, pts in groups for v, _, _ in pts if math.isfinite(v) and (v > 0 or not log)]
    extra = list((bounds or {}).values()) + ([limit] if limit is not None else [])
    if not vals:
        return ""
    lo, hi = min(vals + extra), max(vals + extra)
    if log:
        lo, hi = lo / 1.5, hi * 1.5
    else:
        pad = max((hi - lo) * 0.08, 1e-3)
        lo, hi = lo - pad, hi + pad
    iw, ih = W - ML - MR, H - MT - MB

    def y(v: float) -> float:
        if log:
            f = (math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
        else:
            f = (v - lo) / (hi - lo)
        return MT + ih * (1 - f)

    n = max(len(groups), 1)
    slot = iw / n
    out = [
        f'<svg class="glance" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" '
        f'width="{W}" height="{H}" role="img" aria-label="{_e(title)}">',
        f'<text x="{W / 2}" y="18" text-anchor="middle" font-size="13" font-weight="bold">'
        f"{_e(title)}</text>",
        f'<rect x="{ML}" y="{MT}" width="{iw}" height="{ih}" fill="none" stroke="{GREY}"/>',
    ]
    for t in _ticks(lo, hi, log):
        if lo <= t <= hi:
            yy = y(t)
            label = f"{t:.6g}"
            out.append(
                f'<line x1="{ML}" x2="{ML + iw}" y1="{yy:.1f}" y2="{yy:.1f}" stroke="#eee"/>'
                f'<text x="{ML - 4}" y="{yy + 4:.1f}" text-anchor="end" font-size="10">'
                f"{label}</text>"
            )
    out.append(
        f'<text x="12" y="{MT + ih / 2}" font-size="11" text-anchor="middle" '
        f'transform="rotate(-90 12 {MT + ih / 2})">{_e(ylabel)}</text>'
    )
    if limit is not None and lo <= limit <= hi:
        yy = y(limit)
        out.append(
            f'<line x1="{ML}" x2="{ML + iw}" y1="{yy:.1f}" y2="{yy:.1f}" stroke="{INK}" '
            f'stroke-dasharray="2,3"><title>limit {limit:g}</title></line>'
        )
    for gi, (name, pts) in enumerate(groups):
        cx = ML + slot * (gi + 0.5)
        out.append(
            f'<text x="{cx:.1f}" y="{MT + ih + 12}" font-size="10" text-anchor="end" '
            f'transform="rotate(-30 {cx:.1f} {MT + ih + 12})">{_e(name)}</text>'
        )
        if bounds and name in bounds:
            yy = y(bounds[name])
            out.append(
                f'<line x1="{cx - slot * 0.42:.1f}" x2="{cx + slot * 0.42:.1f}" y1="{yy:.1f}" '
                f'y2="{yy:.1f}" stroke="{RED}" stroke-width="1.5" stroke-dasharray="5,3">'
                f"<title>{_e(name)}: bound {bounds[name]:g}</title></line>"
            )
        good = [v for v, bad, _ in pts if math.isfinite(v) and (v > 0 or not log)]
        if len(good) >= 2:
            q1, med, q3 = _quartiles(good)
            bw = min(slot * 0.5, 40)
            out.append(
                f'<line x1="{cx:.1f}" x2="{cx:.1f}" y1="{y(max(good)):.1f}" '
                f'y2="{y(min(good)):.1f}" stroke="{GREY}"/>'
                f'<rect x="{cx - bw / 2:.1f}" y="{y(q3):.1f}" width="{bw:.1f}" '
                f'height="{max(y(q1) - y(q3), 0.5):.1f}" fill="#ddf4ff" stroke="{BLUE}"/>'
                f'<line x1="{cx - bw / 2:.1f}" x2="{cx + bw / 2:.1f}" y1="{y(med):.1f}" '
                f'y2="{y(med):.1f}" stroke="{BLUE}" stroke-width="2"/>'
            )
        ordered = sorted(enumerate(pts), key=lambda p: p[1][1])  # violating dots on top
        for k, (v, bad, tip) in ordered:
            if not math.isfinite(v) or (log and v <= 0):
                continue
            jx = cx + ((k * 0.618034) % 1.0 - 0.5) * min(slot * 0.5, 40)
            color = RED if bad else INK
            r = 4.5 if bad else 2.8
            out.append(
                f'<circle cx="{jx:.1f}" cy="{y(v):.1f}" r="{r}" fill="{color}" '
                f'fill-opacity="{0.95 if bad else 0.6}"><title>{_e(tip)}</title></circle>'
            )
    out.append("</svg>")
    return "".join(out)


def _group_name(r: dict[str, Any]) -> str:
    return r["label"] if r["anchor"] is None else f"{r['label']} {r['epsilon']:g}"


def _series(
    rows: list[dict[str, Any]], value: Callable[[dict[str, Any]], float | None]
) -> list[tuple[str, list[tuple[float, bool, str]]]]:
    out: dict[str, list[tuple[float, bool, str]]] = {}
    for r in rows:
        v = value(r)
        pts = out.setdefault(_group_name(r), [])
        if v is not None and math.isfinite(v):
            kinds = ", ".join(sorted({x["kind"] for x in r["violations"]}))
            tip = f"{r['id']}: {v:.6g}" + (f" ({kinds})" if kinds else "")
            pts.append((float(v), bool(r["violations"]), tip))
    return [(g, p) for g, p in out.items() if p]


def _ocp_ratio(r: dict[str, Any]) -> float | None:
    ocp = r.get("ocp") or {}
    if ocp.get("ratio") is not None:
        return float(ocp["ratio"])
    j, c = ocp.get("reference_cost"), r.get("cost")
    return c / j if j and c is not None else None


def glance_svgs(audit: dict[str, Any], order: list[str]) -> list[str]:
    """The first screen's plots (SVG strings), groups in ``order``."""
    rows = sorted(
        audit["rows"],
        key=lambda r: order.index(_group_name(r)) if _group_name(r) in order else len(order),
    )
    out = []
    ratio = _series(rows, lambda r: r["ratio"])
    bounds = {
        _group_name(r): float(r["epsilon"])
        for r in rows
        if not (r["heuristic"] == "external" and (r.get("external") or {}).get("kind") != "plan")
    }
    if ratio:
        out.append(
            strip_svg(
                "cost / C* against its bound (red dashes: epsilon)",
                ratio,
                bounds={g: b for g, b in bounds.items() if any(g == n for n, _ in ratio)},
                limit=1.0,
                ylabel="cost / C*",
            )
        )
    per_step = _series(rows, lambda r: r["expansions_per_step"])
    if per_step:
        out.append(
            strip_svg(
                "expansions / path length (1: A* with h_*)",
                per_step,
                log=True,
                limit=1.0,
                ylabel="expansions / path length",
            )
        )
    ocp = _series(rows, _ocp_ratio)
    if ocp:
        out.append(
            strip_svg(
                "cost / J_OCP (the continuous reference)",
                ocp,
                limit=1.0,
                ylabel="cost / J_OCP",
            )
        )
    return [s for s in out if s]


ERROR_SCRIPT = r"""
window.sbompErrors = [];
window.addEventListener('error', function (e) {
  window.sbompErrors.push(String(e.message));
  var box = document.getElementById('script-errors');
  if (box) { box.textContent = window.sbompErrors.join('\n'); box.hidden = false; }
});
"""

TABLE_SCRIPT = r"""
(function () {
  function key(td) {
    var t = td ? td.textContent.trim() : '';
    var x = parseFloat(t.replace(/[^0-9eE+.\-]/g, ''));
    return (t === '' || t === '\u2013' || isNaN(x) || !/^[-+0-9.]/.test(t)) ? [1, t] : [0, x];
  }
  function sortBy(table, col, th) {
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    var dir = th.getAttribute('data-dir') === 'asc' ? -1 : 1;
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (c) {
      c.removeAttribute('data-dir');
    });
    th.setAttribute('data-dir', dir === 1 ? 'asc' : 'desc');
    rows.sort(function (a, b) {
      var x = key(a.cells[col]), y = key(b.cells[col]);
      if (x[0] !== y[0]) { return x[0] - y[0]; }
      return (x[1] < y[1] ? -1 : x[1] > y[1] ? 1 : 0) * dir;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  function filter(table, box, bad) {
    var words = box.value.toLowerCase().split(/\s+/).filter(Boolean);
    Array.prototype.forEach.call(table.tBodies[0].rows, function (r) {
      var text = r.textContent.toLowerCase();
      var show = words.every(function (w) { return text.indexOf(w) >= 0; });
      if (bad.checked && !r.classList.contains('bad')) { show = false; }
      r.hidden = !show;
    });
  }
  document.querySelectorAll('table.sortable').forEach(function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      th.title = 'click to sort';
      th.addEventListener('click', function () { sortBy(table, col, th); });
    });
    var bar = document.getElementById(table.id + '-filter');
    if (bar) {
      var box = bar.querySelector('input[type=search]');
      var bad = bar.querySelector('input[type=checkbox]');
      box.addEventListener('input', function () { filter(table, box, bad); });
      bad.addEventListener('change', function () { filter(table, box, bad); });
    }
  });
  document.body.setAttribute('data-script', 'ok');
})();
"""


def filter_bar(table_id: str) -> str:
    """The text box and the violations-only switch above a sortable table."""
    return (
        f'<div class="filter" id="{table_id}-filter">filter: <input type="search" '
        f'placeholder="words in a row (all must match)" size="40"> '
        '<label><input type="checkbox"> violations only</label></div>'
    )


__all__ = ["ERROR_SCRIPT", "TABLE_SCRIPT", "filter_bar", "glance_svgs", "strip_svg"]

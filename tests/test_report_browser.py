"""report.html in a real browser (issue 30): headless Chromium from the Debian package.

The page of an audit with violations (a planted one, and an invalid external plan) is opened
with a test script appended: it waits for the load event, then records every script error
(the page's own ``#script-errors`` and ``window.sbompErrors``), whether every image decoded
(``naturalWidth > 0``), the inline SVG plots, and exercises the table script (a header click
sorts the rows, the filter hides rows). The browser writes the result into the DOM, and
``--dump-dom`` returns it. A screenshot of the first screen is kept under
``out/test-artifacts/``. Skipped, with the reason, where Chromium is not installed (``make
test`` installs it under CI: ``make browser``).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from sbomp.cli import main
from sbomp.scenario import write_json_atomic
from sbomp.suite import builtin_dict

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "out" / "test-artifacts"


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip(
        "headless Chromium is not installed (Debian: apt-get install -y chromium; "
        "`make browser` does it as root under CI): report.html not opened in a browser"
    )


FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--hide-scrollbars",
    "--mute-audio",
)

PROBE = r"""
<script>
window.addEventListener('load', function () {
  var r = {};
  try {
    var imgs = Array.prototype.slice.call(document.images);
    r.images = imgs.length;
    r.broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                   .map(function (i) { return i.alt; });
    r.svgs = document.querySelectorAll('svg.glance').length;
    r.svg_sizes = Array.prototype.map.call(document.querySelectorAll('svg.glance'),
      function (s) { var b = s.getBoundingClientRect(); return [b.width, b.height]; });
    r.red_dots = document.querySelectorAll('svg.glance circle[fill="#cf222e"]').length;
    r.script = document.body.getAttribute('data-script');
    r.errors = (window.sbompErrors || []).slice();
    var box = document.getElementById('script-errors');
    r.error_box = box ? box.textContent : null;
    var t = document.getElementById('rows');
    var head = Array.prototype.map.call(t.tHead.rows[0].cells, function (c) {
      return c.textContent; });
    var col = head.indexOf('cost/C*');
    r.first_row_bad = t.tBodies[0].rows[0].classList.contains('bad');
    t.tHead.rows[0].cells[col].click();
    var vals = Array.prototype.map.call(t.tBodies[0].rows, function (row) {
      return row.cells[col].textContent.trim(); });
    r.sorted = vals;
    var bar = document.getElementById('rows-filter');
    var cb = bar.querySelector('input[type=checkbox]');
    cb.checked = true; cb.dispatchEvent(new Event('change'));
    r.visible_bad = Array.prototype.filter.call(t.tBodies[0].rows, function (row) {
      return !row.hidden; }).length;
    cb.checked = false; cb.dispatchEvent(new Event('change'));
    var box2 = bar.querySelector('input[type=search]');
    box2.value = 'no-such-word-anywhere'; box2.dispatchEvent(new Event('input'));
    r.visible_none = Array.prototype.filter.call(t.tBodies[0].rows, function (row) {
      return !row.hidden; }).length;
    r.rows = t.tBodies[0].rows.length;
    r.details = document.querySelectorAll('details.scen').length;
    r.details_open = document.querySelectorAll('details.scen[open]').length;
  } catch (e) { r.probe_error = String(e); }
  var pre = document.createElement('pre');
  pre.id = 'browser-probe';
  pre.textContent = JSON.stringify(r);
  document.body.appendChild(pre);
});
</script>
"""


def _run(browser: str, args: list[str], profile: Path) -> subprocess.CompletedProcess[str]:
    cmd = [browser, *FLAGS, f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def _planner_audit(tmp: Path) -> tuple[Path, dict[str, Any]]:
    """An audit of our planner with a planted violation."""
    suite = tmp / "suite"
    suite.mkdir()
    write_json_atomic(suite / "overtake_2_lanes.json", builtin_dict("overtake_2_lanes"))
    write_json_atomic(suite / "free_road.json", builtin_dict("free_road"))
    out = tmp / "audit"
    args = ["audit", "--suite", str(suite), "--heuristics", "dp", "st", "weighted"]
    args += ["--epsilons", "1.1", "1.5", "--anchors", "st", "--plant-violation", "--jobs", "1"]
    assert main([*args, "--quiet", "--out", str(out)]) == 1
    return out / "report.html", json.loads((out / "audit.json").read_text())


def _external_audit(tmp: Path) -> tuple[Path, dict[str, Any]]:
    """An audit of external plans: optimal plans, constant-speed trajectories (valid on the free
    road, through a red light on red_light_arrival)."""
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import scenario_from_dict

    d = tmp / "plans"
    d.mkdir()
    for name in ("free_road", "red_light_arrival"):
        sc = builtin_dict(name)
        write_json_atomic(d / f"{name}.scenario.json", sc)
        plan = PlanningInstance(scenario_from_dict(sc)).plan("st").to_dict()
        write_json_atomic(d / f"{name}.plan.json", plan)
        v = plan["states"][0]["v"]
        samples = [
            {"t": 0.5 * i, "s": plan["states"][0]["s"] + 0.5 * i * v, "v": v, "lane": 0}
            for i in range(math.ceil(200 / (0.5 * v) - 1e-9) + 1)
        ]
        write_json_atomic(
            d / f"{name}.trajectory.json",
            {"schema": "sbomp.trajectory/1", "planner": "constant-speed", "samples": samples},
        )
    out = tmp / "audit-plans"
    assert main(["audit", "--plans", str(d), "--out", str(out), "--jobs", "1", "--quiet"]) == 1
    audit = json.loads((out / "audit.json").read_text())
    assert [r["scenario"] for r in audit["rows"] if r["violations"]] == [
        "red_light_arrival.trajectory"
    ]
    return out / "report.html", audit


@pytest.fixture(scope="module", params=["planner", "external"])
def report(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, dict[str, Any]]:
    """The report of an audit with violations: of our planner, or of external plans."""
    tmp = tmp_path_factory.mktemp(request.param)
    make = _planner_audit if request.param == "planner" else _external_audit
    page, audit = make(tmp)
    return request.param, page, audit


def test_report_in_headless_chromium(
    report: tuple[str, Path, dict[str, Any]], tmp_path: Path
) -> None:
    browser = _chromium()
    kind, page, audit = report
    probe_page = tmp_path / "probe.html"
    text = page.read_text(encoding="utf-8")
    assert text.count("</body>") == 1
    probe_page.write_text(text.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    res = _run(
        browser,
        ["--virtual-time-budget=15000", "--dump-dom", probe_page.as_uri()],
        tmp_path / "profile-dom",
    )
    m = re.search(r'<pre id="browser-probe">(.*?)</pre>', res.stdout, re.S)
    assert m, f"no probe result (rc {res.returncode}): {res.stderr[-2000:]}"
    r = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert "probe_error" not in r, r["probe_error"]
    assert r["script"] == "ok", "the table script did not run to its end"
    assert r["errors"] == [] and not r["error_box"], r
    assert r["images"] >= (4 if kind == "planner" else 2) and r["broken"] == [], r["broken"]
    assert r["svgs"] >= 2 and all(w > 100 and h > 100 for w, h in r["svg_sizes"])
    assert r["red_dots"] >= 1  # the violating rows' dots
    assert r["first_row_bad"]  # violations first
    nums = [float(v) for v in r["sorted"] if v not in ("–", "")]
    assert nums == sorted(nums) and len(nums) >= 4 - 2 * (kind == "external")
    assert r["visible_bad"] == sum(bool(row["violations"]) for row in audit["rows"]) >= 1
    assert r["visible_none"] == 0 and r["rows"] == len(audit["rows"])
    assert r["details"] == len(audit["scenarios"]) and r["details_open"] >= 1

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / f"report-first-screen-{kind}.png"
    if shot.exists():
        shot.unlink()
    res = _run(
        browser,
        ["--window-size=1400,1000", f"--screenshot={shot}", page.as_uri()],
        tmp_path / "profile-shot",
    )
    assert shot.is_file() and shot.stat().st_size > 10_000, res.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] == 1000 and img.shape[1] == 1400
    assert img[..., :3].std() > 0.05  # not a blank page
    os.chmod(shot, 0o644)


CR_PROBE = r"""
<script>
window.addEventListener('load', function () {
  var r = {};
  try {
    r.script = document.body.getAttribute('data-script');
    r.errors = (window.sbompErrors || []).slice();
    var box = document.getElementById('script-errors');
    r.error_box = box ? box.textContent : null;
    var t = document.getElementById('commonroad-files');
    var head = Array.prototype.map.call(t.tHead.rows[0].cells, function (c) {
      return c.textContent; });
    var col = head.indexOf('file');
    t.tHead.rows[0].cells[col].click();
    r.sorted = Array.prototype.map.call(t.tBodies[0].rows, function (row) {
      return row.cells[col].textContent.trim(); });
    var bar = document.getElementById('commonroad-files-filter');
    var q = bar.querySelector('input[type=search]');
    q.value = 'refused no_planning_problem'; q.dispatchEvent(new Event('input'));
    r.visible = Array.prototype.filter.call(t.tBodies[0].rows, function (row) {
      return !row.hidden; }).length;
    r.details = document.querySelectorAll('#commonroad ~ details').length;
  } catch (e) { r.probe_error = String(e); }
  var pre = document.createElement('pre');
  pre.id = 'browser-probe';
  pre.textContent = JSON.stringify(r);
  document.body.appendChild(pre);
});
</script>
"""


def test_commonroad_section_in_headless_chromium(tmp_path: Path) -> None:
    """The CommonRoad section of an ``audit --suite commonroad:DIR`` report (issue 29): the
    table script sorts and filters it without a script error."""
    browser = _chromium()
    pytest.importorskip("commonroad")
    folder = REPO / "tests" / "fixtures" / "commonroad"
    out = tmp_path / "audit"
    args = ["audit", "--suite", f"commonroad:{folder}:explain_s=0", "--heuristics", "st"]
    assert main([*args, "--no-plots", "--jobs", "1", "--quiet", "--out", str(out)]) == 0
    audit = json.loads((out / "audit.json").read_text())
    page = out / "report.html"
    probe_page = tmp_path / "probe.html"
    probe_page.write_text(
        page.read_text(encoding="utf-8").replace("</body>", CR_PROBE + "</body>"), encoding="utf-8"
    )
    res = _run(
        browser,
        ["--virtual-time-budget=15000", "--dump-dom", probe_page.as_uri()],
        tmp_path / "profile-dom",
    )
    m = re.search(r'<pre id="browser-probe">(.*?)</pre>', res.stdout, re.S)
    assert m, f"no probe result (rc {res.returncode}): {res.stderr[-2000:]}"
    r = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert "probe_error" not in r, r["probe_error"]
    assert r["script"] == "ok" and r["errors"] == [] and not r["error_box"], r
    files = [f["file"] for f in audit["commonroad"]["files"]]
    assert sorted(r["sorted"]) == sorted(files) and r["sorted"] in (
        sorted(files),
        sorted(files)[::-1],
    )
    assert r["visible"] == audit["commonroad"]["counts"]["refused"]["no_planning_problem"] == 2
    assert r["details"] >= 3  # warnings of both imported files, the refusals

"""The audit (`sbomp audit`): schema, the violation gate, the self-contained HTML, resuming."""

from __future__ import annotations

import dataclasses
import json
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sbomp.cli import main
from sbomp.scenario import write_json_atomic
from sbomp.suite import builtin_dict
from verification.audit import (
    AUDIT_SCHEMA,
    SCHEMA_PATH,
    AuditConfig,
    band_violation,
    load_suite,
    run_audit,
)
from verification.audit_report import validate_json

SCENARIOS = ("receding_vehicle", "overtake_2_lanes")


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("suite")
    for name in SCENARIOS:
        write_json_atomic(d / f"{name}.json", builtin_dict(name))
    return d


@pytest.fixture(scope="module")
def planted(suite_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    """The CLI audit of the small suite with a planted violation (in-process, one job)."""
    out = tmp_path_factory.mktemp("planted")
    rc = main(
        [
            "audit",
            "--suite",
            str(suite_dir),
            "--heuristics",
            "dp",
            "st",
            "--epsilons",
            "1.1",
            "--anchors",
            "st",
            "--jobs",
            "1",
            "--plant-violation",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    return rc, out


def _schema() -> dict[str, Any]:
    with open(SCHEMA_PATH) as f:
        obj: dict[str, Any] = json.load(f)
    return obj


def _validate(audit: dict[str, Any]) -> None:
    schema = _schema()
    assert validate_json(audit, schema) == []
    try:
        import jsonschema
    except ImportError:
        return
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(audit)


def test_planted_violation_fails_and_is_listed_first(planted: tuple[int, Path]) -> None:
    rc, out = planted
    assert rc == 1
    audit = json.loads((out / "audit.json").read_text())
    assert audit["schema"] == AUDIT_SCHEMA
    assert not audit["summary"]["ok"]
    assert audit["violations"], "the planted heuristic must be caught"
    # every violation is the planted one's, and it comes first everywhere
    assert {v["heuristic"] for v in audit["violations"]} == {"planted"}
    assert audit["violations"][0]["kind"] in ("admissibility", "band")
    assert {"band"} <= {v["kind"] for v in audit["violations"]}
    assert audit["rows"][0]["heuristic"] == "planted"
    clean = [r for r in audit["rows"] if r["heuristic"] != "planted"]
    assert clean and all(not r["violations"] for r in clean)
    assert all(r["checker"]["ok"] for r in clean)
    v = audit["violations"][0]
    assert Path(v["scenario_file"]).exists() and Path(v["plan_file"]).exists()
    assert any(c.startswith("sbomp plan ") for c in v["reproduce"])
    assert any(c.startswith("sbomp check ") for c in v["reproduce"])

    summary = (out / "summary.md").read_text()
    assert summary.startswith("# SBOMP audit: FAIL")
    section = summary.split("## Violations", 1)[1]
    first = next(line for line in section.splitlines() if line.startswith("1. "))
    assert "planted" in first

    page = (out / "report.html").read_text()
    viol = page.split('id="violations"', 1)[1]
    assert viol.index("planted") < viol.index("<h2>")


def test_audit_json_validates_against_its_schema(planted: tuple[int, Path]) -> None:
    _, out = planted
    _validate(json.loads((out / "audit.json").read_text()))


def test_schema_validator_rejects_bad_audits(planted: tuple[int, Path]) -> None:
    _, out = planted
    schema = _schema()
    audit = json.loads((out / "audit.json").read_text())
    bad = json.loads(json.dumps(audit))
    del bad["rows"][0]["ratio"]
    assert any("ratio" in e for e in validate_json(bad, schema))
    bad = json.loads(json.dumps(audit))
    bad["rows"][0]["expanded"] = "many"
    assert validate_json(bad, schema)
    bad = json.loads(json.dumps(audit))
    bad["violations"][0]["kind"] = "oops"
    assert validate_json(bad, schema)
    bad = dict(audit, schema="sbomp.audit/0")
    assert validate_json(bad, schema)


class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.imgs: list[str] = []
        self.links: list[dict[str, str | None]] = []
        self.scripts: list[dict[str, str | None]] = []
        self.external: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src") or "")
        if tag == "link":
            self.links.append(a)
        if tag == "script":
            self.scripts.append(a)
        for key in ("src", "href"):
            val = a.get(key)
            if val is not None and not val.startswith(("data:", "#")):
                self.external.append((tag, val))


def test_html_parses_and_embeds_every_image(planted: tuple[int, Path]) -> None:
    _, out = planted
    p = _Refs()
    p.feed((out / "report.html").read_text())
    p.close()
    assert len(p.imgs) >= 4 + len(SCENARIOS)  # summary plots + one s-t diagram per scenario
    assert all(src.startswith("data:image/png;base64,") for src in p.imgs)
    assert not p.links
    assert all("src" not in s for s in p.scripts)
    assert not p.external


def test_clean_audit_passes_in_parallel_and_resumes(suite_dir: Path, tmp_path: Path) -> None:
    cfg = AuditConfig(
        suite=str(suite_dir),
        heuristics=("zero", "st", "weighted"),
        epsilons=(1.5,),
        anchors=("dp",),
        jobs=2,
        plots=False,
    )
    audit = run_audit(cfg, tmp_path, progress=None)
    assert audit["summary"]["ok"], audit["violations"]
    assert audit["summary"]["reused_scenarios"] == 0
    _validate(audit)
    rows = {r["id"]: r for r in audit["rows"]}
    for name in SCENARIOS:
        st, zero = rows[f"{name}/st"], rows[f"{name}/zero"]
        assert st["ratio"] == pytest.approx(1.0, abs=1e-9)
        assert zero["cost"] == pytest.approx(st["cost"], rel=1e-9)
        assert st["lower_bound_ok"] and st["guarantee"]["admissibility"] <= 1e-9
        w = rows[f"{name}/weighted-dp-eps1.5"]
        assert w["ratio"] <= 1.5 and w["guarantee"]["band"] <= 1e-9
        assert w["path_length"] and w["expansions_per_step"] >= 1.0 - 1e-9
    again = run_audit(cfg, tmp_path, progress=None)
    assert again["summary"]["reused_scenarios"] == len(SCENARIOS)
    assert [r["id"] for r in again["rows"]] == [r["id"] for r in audit["rows"]]
    assert [r["cost"] for r in again["rows"]] == [r["cost"] for r in audit["rows"]]
    changed = dataclasses.replace(cfg, epsilons=(1.2,))
    assert run_audit(changed, tmp_path, progress=None)["summary"]["reused_scenarios"] == 0


def test_unavailable_learned_heuristic_is_not_a_violation(suite_dir: Path, tmp_path: Path) -> None:
    cfg = AuditConfig(
        suite=str(suite_dir / f"{SCENARIOS[0]}.json"),
        heuristics=("st", "ml"),
        epsilons=(1.1,),
        anchors=("st",),
        jobs=1,
        plots=False,
        checkpoint=str(tmp_path / "no-such-checkpoint.pt"),
    )
    audit = run_audit(cfg, tmp_path / "out", progress=None)
    ml = [r for r in audit["rows"] if r["heuristic"] == "ml"]
    assert ml and all(r["status"] == "unavailable" for r in ml)
    assert audit["summary"]["ok"] and audit["summary"]["rows_unavailable"] == len(ml)
    assert any("unavailable" in n for n in audit["notes"])
    _validate(audit)


def test_cli_rejects_bad_options(tmp_path: Path) -> None:
    assert main(["audit", "--suite", "nowhere", "--out", str(tmp_path)]) == 2
    assert main(["audit", "--epsilons", "0.9", "--out", str(tmp_path)]) == 2
    assert main(["audit", "--checkpoint", "missing.pt", "--out", str(tmp_path)]) == 2


def test_random_suite_spec() -> None:
    entries = load_suite("random:3:7")
    assert len(entries) == 3 and len({e.sid for e in entries}) == 3
    with pytest.raises(ValueError, match="random:N:SEED"):
        load_suite("random:x")


def test_band_violation() -> None:
    anchor = np.array([[0.0, 1.0, 10.0, np.inf]])
    reach = np.ones((2, 4), dtype=bool)
    h = np.broadcast_to(np.array([0.0, 1.1, 11.0, np.inf]), (2, 4))
    assert band_violation(h, anchor, 1.1, reach)[0] <= 1e-12
    v, where = band_violation(2.0 * np.asarray(anchor), anchor, 1.5, reach)
    assert v == pytest.approx(0.5) and where == [1, 1]
    below = np.broadcast_to(np.array([0.0, 0.5, 10.0, np.inf]), (2, 4))
    assert band_violation(below, anchor, 1.1, reach)[0] == pytest.approx(0.5)


def test_learned_rows_are_checked_when_a_checkpoint_ships(tmp_path: Path) -> None:
    heuristic = pytest.importorskip("sbomp.learning.heuristic")
    if not Path(heuristic.DEFAULT_CHECKPOINT).exists():
        pytest.skip("no shipped h_ML checkpoint")
    cfg = AuditConfig(
        suite="builtin",
        heuristics=("ml",),
        epsilons=(1.1,),
        anchors=("dp", "st"),
        jobs=1,
        plots=False,
    )
    cfg = dataclasses.replace(cfg, suite=str(_export(tmp_path, "receding_vehicle")))
    audit = run_audit(cfg, tmp_path / "out", progress=None)
    assert audit["summary"]["ok"], audit["violations"]
    for r in audit["rows"]:
        assert r["status"] in ("bounded", "optimal") and r["ratio"] <= 1.1 + 1e-9
        assert r["guarantee"]["checked"] and r["guarantee"]["band"] <= 1e-9
    _validate(audit)


def _export(d: Path, name: str) -> Path:
    path = d / f"{name}.json"
    write_json_atomic(path, builtin_dict(name))
    return path

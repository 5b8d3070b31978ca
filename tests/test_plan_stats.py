"""Issue 33: one SearchStats key set on every plan's stats, documented in docs/plan-schema.json
and honest about the build times (the console prints what the JSON records)."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import jsonschema
import pytest

import sbomp.learning  # noqa: F401 - registers the "ml" strategy
from sbomp.cli import main
from sbomp.plan import STATS_KEYS, Plan, SearchStats, search_stats
from sbomp.planner import ADMISSIBLE, PlanningInstance, SearchOptions
from sbomp.suite import builtin_scenario

SCHEMA = json.loads((Path(__file__).resolve().parents[1] / "docs" / "plan-schema.json").read_text())


def _valid(plan: Plan) -> dict[str, float]:
    jsonschema.validate(plan.to_dict(), SCHEMA)
    assert tuple(plan.stats) == STATS_KEYS
    return plan.stats


def test_the_schema_documents_every_key() -> None:
    props = SCHEMA["properties"]["stats"]["properties"]
    assert tuple(props) == STATS_KEYS == tuple(SearchStats.__annotations__)
    assert SCHEMA["properties"]["stats"]["required"] == list(STATS_KEYS)
    with pytest.raises(ValueError, match="unknown key"):
        search_stats({"expandd": 3})


@pytest.mark.parametrize("name", ["queue_at_light", "overtake_2_lanes", "no_collision_free_plan"])
def test_every_heuristic_and_exit_has_the_same_stats(name: str) -> None:
    """Every heuristic (both anchors for the bounded ones), budget plans (expansions and the
    table estimate), infeasible plans and the order-table path: the full SearchStats, valid
    against the schema, with build times that are the instance's."""
    inst = PlanningInstance(builtin_scenario(name))
    plans = [inst.plan(h) for h in ADMISSIBLE]
    for anchor in ("dp", "st"):
        for h in ("weighted", "clamped-oracle", "ml"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                plans.append(inst.plan(h, epsilon=1.2, anchor=anchor))
    plans.append(inst.plan("st", options=SearchOptions(max_expansions=2)))
    plans.append(inst.plan_order_table(inst.table("dp"), anchor="dp"))
    for plan in plans:
        stats = _valid(plan)
        assert stats["lattice_seconds"] == inst.build_seconds["lattice"]
        base = plan.heuristic.split("(")[0]
        if base in ADMISSIBLE:
            want = sum(inst.build_seconds[t] for t in inst.tables_used(base))
            assert stats["table_seconds"] == pytest.approx(want)
        if base.startswith("ml-"):  # h_ML charges its anchor's tables (issue 33: was 0.0)
            anchor_s = inst.heuristic_build_seconds("weighted", base[3:])
            assert stats["table_seconds"] >= anchor_s > 0.0
        assert stats["expanded"] >= 0 and stats["seconds"] >= 0.0
    fresh = PlanningInstance(builtin_scenario(name))
    over = fresh.plan("oracle", options=SearchOptions(max_seconds=1e-9))
    assert over.status == "budget" and _valid(over)["table_estimate_seconds"] > 0.0


def test_h_ml_exits_have_the_same_stats() -> None:
    """The start certificate, the rollout and the learned search: each exit seen
    on the built-in suite gives the same keys (and the flags say which exit it was)."""
    seen = set()
    runs = (
        ("free_road", "dp", 1.05, {}),  # the start certificate
        ("red_light_arrival", "dp", 1.05, {}),  # the learned search
        ("lane_change_ban", "st", 1.1, {}),  # the rollout's plan
        ("no_collision_free_plan", "dp", 1.05, {}),  # infeasible
    )
    for name, anchor, eps, kw in runs:
        inst = PlanningInstance(builtin_scenario(name))
        plan = inst.plan("ml", epsilon=eps, anchor=anchor, learned=kw)
        stats = _valid(plan)
        flags = ("certified_start", "rollout")
        seen.add(next((f for f in flags if stats[f]), "search"))
        assert stats["table_seconds"] > 0.0
        assert stats["lattice_seconds"] == inst.build_seconds["lattice"]
    assert seen == {"certified_start", "search", "rollout"}


@pytest.mark.parametrize("heuristic", ["st", "ml"])
def test_the_console_prints_the_build_times_of_the_json(
    heuristic: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "plan.json"
    argv = ["plan", "builtin:queue_at_light", "--heuristic", heuristic, "--json", str(out)]
    assert main(argv) == 0
    printed = re.search(r"tables ([0-9.]+) ms", capsys.readouterr().out)
    assert printed is not None
    stats = json.loads(out.read_text())["stats"]
    jsonschema.validate(json.loads(out.read_text()), SCHEMA)
    ms = 1e3 * (stats["lattice_seconds"] + stats["table_seconds"])
    assert float(printed.group(1)) == pytest.approx(ms, abs=0.051)

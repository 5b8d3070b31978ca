"""The plans of A* (h_0, h_DP, h_MB, h_ST), weighted A* and the oracle on the built-in suite are
exactly those of the base commit of issue 33 (tests/fixtures/golden/builtin_plans.json, written
by ``python tests/test_golden_plans.py --write`` at 4f66e58): the search's redesign (named
parts, policies) must not change a model-free plan, its cost, actions or expansions."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

GOLDEN = Path(__file__).parent / "fixtures" / "golden" / "builtin_plans.json"
#: (heuristic, anchor, epsilon) of every plan compared
RUNS = (
    ("zero", "st", 1.0),
    ("dp", "st", 1.0),
    ("mb", "st", 1.0),
    ("st", "st", 1.0),
    ("oracle", "st", 1.0),
    ("weighted", "dp", 1.1),
    ("weighted", "dp", 1.5),
    ("weighted", "st", 1.1),
    ("weighted", "st", 1.5),
)


def plans() -> dict[str, Any]:
    """Status, cost, lower bound, actions and counts of every run on every built-in scenario."""
    from sbomp.planner import PlanningInstance
    from sbomp.suite import builtin_scenarios

    out: dict[str, Any] = {}
    for sc in builtin_scenarios():
        inst = PlanningInstance(sc)
        for h, anchor, eps in RUNS:
            p = inst.plan(h, anchor=anchor, epsilon=eps, diagnose=False)
            out[f"{sc.name}/{h}/{anchor}/{eps:g}"] = {
                "status": p.status,
                "cost": repr(p.cost),
                "lower_bound": repr(p.lower_bound),
                "actions": [[a.a, a.lane_change] for a in p.actions],
                "counts": [int(p.stats[k]) for k in ("expanded", "generated", "reopened", "nodes")],
            }
    return out


def test_model_free_plans_unchanged() -> None:
    if not GOLDEN.exists():
        pytest.skip("no golden file")
    want = json.loads(GOLDEN.read_text())
    got = plans()
    assert sorted(got) == sorted(want)
    for key in want:
        assert got[key] == want[key], key


if __name__ == "__main__" and "--write" in sys.argv:
    rows = [f"{json.dumps(k)}: {json.dumps(v)}" for k, v in sorted(plans().items())]
    GOLDEN.write_text("{\n" + ",\n".join(rows) + "\n}\n")

"""The learned search as parts (issue 33): one validated config with presets as data, stages
sharing one deadline (issue 28: ``--max-seconds`` covers the whole h_ML pipeline), named
results."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import pytest

from sbomp.cli import main
from sbomp.learning.heuristic import (
    DEFAULT_CHECKPOINT,
    anchor_walks,
    load_checkpoint,
    plan_with_learned_heuristic,
)
from sbomp.learning.search_config import (
    LearnedSearchConfig,
    PresetError,
    load_presets,
    preset,
    presets_for,
)
from sbomp.learning.stages import Deadline, Incumbent, LearnedRun, run_stages, search_stage
from sbomp.planner import PlanningInstance, SearchOptions
from sbomp.suite import builtin_scenario


@pytest.mark.parametrize(
    ("field", "value", "rule"),
    [
        ("anchor", "xy", "anchor: unknown"),
        ("epsilon", 0.9, "epsilon: must be >= 1"),
        ("epsilon", math.nan, "epsilon: must be >= 1"),
        ("policy", "greedy", "policy: unknown"),
        ("cleanup", -0.1, "cleanup: must lie in"),
        ("probe_every", 2.5, "probe_every: must be an integer"),
        ("rollout", 1, "rollout: must be true or false"),
    ],
)
def test_the_config_names_the_bad_field(field: str, value: Any, rule: str) -> None:
    with pytest.raises(ValueError, match=rule):
        LearnedSearchConfig(**{field: value})
    with pytest.raises(ValueError, match=rule):  # the presets with an override: the same rule
        preset(**{"anchor": "st", "epsilon": 1.1, field: value})


def test_presets_are_data_next_to_the_checkpoint(tmp_path: Path) -> None:
    """The shipped presets give the tuned stages; a checkpoint's own ``<name>_search.json``
    replaces them, and a bad one is refused naming the file and the field."""
    shipped = presets_for(None)
    cfg = preset("dp", 1.25)
    assert (cfg.cleanup, cfg.probe_every) == (shipped["dp"].cleanup, shipped["dp"].probe_every)
    assert preset("dp", 1.25, incumbent=False).policy == "astar"
    # (inherit, inflation, prelude and its stall rule: deleted by the knob ablation, issue 33)
    for gone in ("cleanups", "inherit", "inflation", "prelude", "stall"):
        with pytest.raises(ValueError, match=f"{gone}: unknown option"):
            preset("dp", 1.25, **{gone: 0.5})
    ck = tmp_path / "mine.json"
    shutil.copy(DEFAULT_CHECKPOINT, ck)
    raw = json.loads((DEFAULT_CHECKPOINT.parent / "h_ml_search.json").read_text())
    raw["anchors"]["st"]["probe_every"] = 7
    (tmp_path / "mine_search.json").write_text(json.dumps(raw))
    assert preset("st", 1.1, str(ck)).probe_every == 7
    raw["anchors"]["st"]["cleanup"] = 2.0
    bad = tmp_path / "bad_search.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(PresetError, match=r"bad_search.json: field 'anchors.st.cleanup"):
        load_presets(str(bad))


def test_the_planner_takes_one_config_object() -> None:
    """A config passed through the planner is the plan's (the same plan as its settings
    given one by one); one that disagrees with the plan's epsilon is refused, naming it."""
    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    cfg = preset("dp", 1.05, probe_every=0)
    via_config = inst.plan("ml", epsilon=1.05, anchor="dp", learned=cfg)
    via_fields = plan_with_learned_heuristic(inst, epsilon=1.05, anchor="dp", probe_every=0)
    assert via_config.actions == via_fields.actions
    assert via_config.stats["expanded"] == via_fields.stats["expanded"]
    with pytest.raises(ValueError, match="epsilon: the learned search's config has 1.05"):
        inst.plan("ml", epsilon=1.1, anchor="dp", learned=cfg)


def _warm_plan(name: str, anchor: str, eps: float) -> None:
    """Compile (or load) the kernels of a plan first: JIT time is no part of a budget."""
    PlanningInstance(builtin_scenario(name)).plan("ml", anchor=anchor, epsilon=eps)


def test_max_seconds_covers_the_whole_learned_pipeline(tmp_path: Path) -> None:
    """queue_at_light, h_DP, eps 1.05 takes about 0.1 s (40 000 expansions): with a budget of
    20 ms (above the estimate of its tables) the plan is ``budget``, it comes back promptly,
    and its tables and wall time sum to the budget plus a small slack (the kernel reads its
    clock every 4096 expansions)."""
    _warm_plan("queue_at_light", "dp", 1.05)
    out = tmp_path / "plan.json"
    argv = ["plan", "builtin:queue_at_light", "--heuristic", "ml", "--anchor", "dp"]
    argv += ["--epsilon", "1.05", "--max-seconds", "0.02", "--json", str(out)]
    t = time.perf_counter()
    code = main(argv)
    took = time.perf_counter() - t
    plan = json.loads(out.read_text())
    stats = plan["stats"]
    assert plan["status"] == "budget" and code == 1
    assert stats["table_seconds"] + stats["wall_seconds"] <= 0.02 + 0.1
    assert stats["expanded"] < 40_000
    assert took < 2.0  # (the lattice and the process's own start included)


def test_a_deadline_spent_between_stages_ends_the_run_with_the_incumbent() -> None:
    """The deadline is checked before every stage: a stage that overruns it ends the run with
    a ``budget`` plan, the incumbent's steps where a stage gave one (else none), and the search
    after it never runs."""
    inst = PlanningInstance(builtin_scenario("queue_at_light"))
    ck = load_checkpoint(None)
    cfg = preset("dp", 1.05)
    from sbomp.learning.rollout import rollout_from_start

    roll_plan = rollout_from_start(inst, "dp")
    assert roll_plan is not None and roll_plan.status != "infeasible"
    for with_incumbent in (False, True):
        walks = anchor_walks(inst, "dp")
        run = LearnedRun(inst, cfg, ck, SearchOptions(), Deadline(0.01), walks, 0.0, 0.0)
        ran = []

        def slow(run: LearnedRun, with_incumbent: bool = with_incumbent) -> Incumbent | None:
            time.sleep(0.02)
            if not with_incumbent:
                return None
            from sbomp.learning.heuristic import make_field
            from sbomp.learning.rollout import learned_rollout

            fld = make_field(inst, ck, "dp", 1.05)
            roll = learned_rollout(fld.field, inst.free_cost_to_go(), 10_000)
            return Incumbent(roll.cost, roll)

        def searched(run: LearnedRun, ran: list[int] = ran) -> Any:
            ran.append(1)
            return search_stage(run)

        t = time.perf_counter()
        plan = run_stages(run, (slow, searched))
        assert time.perf_counter() - t < 0.5 and not ran
        assert plan.status == "budget"
        if with_incumbent:
            assert plan.cost == pytest.approx(roll_plan.cost) and len(plan.states) > 1
        else:
            assert plan.cost == math.inf and plan.states == ()
        from sbomp.learning.heuristic import _give_back

        _give_back(walks.memo)


def test_the_cli_refuses_a_bad_learned_setting_naming_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["plan", "builtin:free_road", "--heuristic", "ml", "--probe", "-1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error: probe_every: must be an integer >= 0, got -1" in err and "Traceback" not in err

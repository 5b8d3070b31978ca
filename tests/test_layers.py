"""Issue 33: the layers (the planner without the learning package, ocp_reference's own light
crossings) and the public API."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from ocp_reference.structure import crossing_offset, lights_valid, seed_crossing
from ocp_reference.trajectory import trajectory_from_plan
from sbomp.kernels import crossing_time
from sbomp.planner import PlanningInstance
from sbomp.registry import register_strategy, strategy, unregister_strategy
from sbomp.suite import builtin_names, builtin_scenario

LIGHTS = [n for n in builtin_names() if builtin_scenario(n).traffic_lights]


def _kernel_lights_ok(sc, traj) -> bool:  # type: ignore[no-untyped-def]
    """The planner's rule (sbomp.kernels.crossing_time) on a trajectory's steps."""
    for tl in sc.traffic_lights:
        for i in range(traj.n):
            s, s1 = float(traj.s[i]), float(traj.s[i + 1])
            if s <= tl.s < s1:
                t_c = traj.t0 + i * traj.h + crossing_time(s, float(traj.v[i]), traj.a[i], tl.s)
                if tl.cyclic and not (t_c + tl.offset) % tl.cycle < tl.green:
                    return False
                if any(a <= t_c <= b for a, b in tl.closed):
                    return False
    return True


@pytest.mark.parametrize("name", LIGHTS)
def test_ocp_reference_crossings_match_the_planners(name: str) -> None:
    """On every step of the lattice of each built-in scenario with lights (every speed,
    acceleration and stop-line offset within one step), ocp_reference's own crossing instant
    is the planner kernel's; and on the plans of the suite both accept the same crossings."""
    sc = builtin_scenario(name)
    inst = PlanningInstance(sc)
    L = inst.lattice
    checked = 0
    for k in range(L.n_k):
        v = k * L.dv
        for m in range(L.m_lo, L.m_hi + 1):
            a = m * L.da
            if v + a * L.dt < 0.0:
                continue
            reach = v * L.dt + 0.5 * a * L.dt * L.dt
            for frac in (0.0, 1e-9, 0.25, 0.5, 0.999, 1.0 - 1e-12):
                s0 = 100.0
                s_light = s0 + frac * reach
                if not s_light < s0 + reach:
                    continue
                mine = crossing_offset(s0, v, a, s_light, L.dt)
                theirs = crossing_time(s0, v, a, s_light)
                assert mine == pytest.approx(theirs, rel=1e-12, abs=1e-12), (v, a, frac)
                checked += 1
    assert checked > 100
    for heuristic in ("st", "weighted"):
        plan = inst.plan(heuristic, epsilon=1.5)
        if len(plan.states) < 2:
            continue
        traj = trajectory_from_plan(plan)
        assert lights_valid(sc, traj) == _kernel_lights_ok(sc, traj) is True
        for tl in sc.traffic_lights:
            t_c = seed_crossing(traj, tl.s)
            if t_c is not None:
                i = int(np.searchsorted(traj.s, tl.s, side="right")) - 1
                s, v, a = float(traj.s[i]), float(traj.v[i]), float(traj.a[i])
                assert t_c == pytest.approx(traj.t0 + i * traj.h + crossing_time(s, v, a, tl.s))


def test_crossing_offset_edge_cases() -> None:
    assert crossing_offset(5.0, 3.0, 1.0, 5.0, 1.0) == 0.0  # at the line: 0
    assert crossing_offset(0.0, 0.0, 2.0, 1.0, 2.0) == pytest.approx(1.0)  # from rest
    assert crossing_offset(0.0, 4.0, 0.0, 2.0, 1.0) == pytest.approx(0.5)  # no acceleration
    # braking: the first root, not the second one (the turning point comes later)
    tau = crossing_offset(0.0, 10.0, -4.0, 12.0, 2.0)
    assert tau == pytest.approx((10.0 - np.sqrt(100.0 - 96.0)) / 4.0)
    assert crossing_offset(0.0, 1.0, -1.0, 10.0, 1.0) == 1.0  # never reached: h


def test_the_ml_strategy_comes_from_the_registry() -> None:
    """The planner asks sbomp.registry for "ml"; without it, a clear error naming the fix."""
    import sbomp.learning  # noqa: F401 - registers "ml"

    inst = PlanningInstance(builtin_scenario("free_road"))
    saved = unregister_strategy("ml")
    assert saved is not None
    try:
        with pytest.raises(
            ValueError, match="no strategy registered for 'ml': import sbomp.learning"
        ):
            inst.plan("ml", epsilon=1.1)
        calls = []

        def fake(inst_, **kw):  # type: ignore[no-untyped-def]
            calls.append(kw["epsilon"])
            return inst_.plan("st")

        register_strategy("ml", fake)
        assert inst.plan("ml", epsilon=1.3).status == "optimal" and calls == [1.3]
    finally:
        register_strategy("ml", saved)
    assert strategy("ml") is saved


def test_importing_the_planner_does_not_import_learning() -> None:
    code = (
        "import sys, sbomp.planner, sbomp.simulate, sbomp.batch, sbomp.diagnosis\n"
        "bad = sorted(m for m in sys.modules if m.startswith(('sbomp.learning', 'torch')))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_readme_example_runs(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The README's five-line example of the public API, as written, and its plan checks."""
    import json
    import re
    from pathlib import Path

    from sbomp.suite import builtin_dict
    from verification.checker import check_plan

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Python API", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None
    lines = [x for x in code.group(1).splitlines() if x.strip()]
    assert len(lines) <= 5 and lines[0] == "import sbomp"
    (tmp_path / "scenario.json").write_text(json.dumps(builtin_dict("queue_at_light")))
    monkeypatch.chdir(tmp_path)
    exec(compile(code.group(1), "README.md", "exec"), {})
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["status"] == "bounded" and plan["epsilon"] == 1.2
    report = check_plan(json.loads((tmp_path / "scenario.json").read_text()), plan)
    assert report.ok, report


def test_the_public_names_load_lazily() -> None:
    code = (
        "import sys, sbomp\n"
        "assert 'sbomp.planner' not in sys.modules and 'sbomp.scenario' not in sys.modules\n"
        "assert sbomp.Plan is __import__('sbomp.plan').plan.Plan\n"
        "p = sbomp.plan('builtin:free_road')\n"
        "assert isinstance(p, sbomp.Plan) and p.status == 'optimal', p\n"
        "assert sbomp.plan('builtin:free_road', 'dp').cost == p.cost\n"
        "try:\n"
        "    sbomp.no_such_name\n"
        "except AttributeError as e:\n"
        "    assert 'no_such_name' in str(e)\n"
        "else:\n"
        "    raise AssertionError\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_cli_names_every_heuristic_and_anchor_of_the_planner() -> None:
    """The CLI's shared choices (sbomp.cli_checks) are the planner's names but ``table``."""
    from sbomp.cli_checks import ANCHOR_CHOICES, HEURISTIC_CHOICES
    from sbomp.planner import ANCHORS, HEURISTICS

    assert HEURISTIC_CHOICES == tuple(h for h in HEURISTICS if h != "table")
    assert ANCHOR_CHOICES == ANCHORS

"""Replay every regression scenario under tests/regressions/ (issue 4 item 4).

Each ``NAME.json`` is a plain scenario file (``sbomp plan tests/regressions/NAME.json`` works);
``NAME.replay.json`` beside it names the property that failed on it and its parameters
(:func:`verification.properties.save_regression` writes both). Every case is replayed twice:

* its own property with its own parameters must hold (``expect: holds``); for a documented
  counterexample of the variant that is not guaranteed (``expect: breaks``: A* without
  reopening), the guaranteed variant of the same search (reopening on, the default) must hold
  on it, and a warning says so if the counterexample no longer breaks the bound;
* the whole default battery (:data:`verification.properties.DEFAULT_BATTERY`) must hold on it.

A case whose planner bug is still open carries ``xfail`` (the reason) and is a strict xfail:
once the bug is fixed the test fails until the ``xfail`` entry is removed.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from sbomp.planner import SearchOptions
from verification import properties as P

REGRESSIONS = Path(__file__).resolve().parent / "regressions"
CASES = P.load_regressions(REGRESSIONS)


def _param(case: P.RegressionCase) -> object:
    marks = [pytest.mark.xfail(strict=True, reason=case.xfail)] if case.xfail else []
    return pytest.param(case, id=case.name, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in CASES if c.property])
def test_regression_replay(case: P.RegressionCase) -> None:
    """The recorded property, with the recorded parameters."""
    res = P.replay(case)
    if case.expect == "holds":
        assert res.ok, str(res)
        return
    assert case.expect == "breaks", f"{case.name}: unknown expect {case.expect!r}"
    # a documented counterexample of the variant without reopening: the guaranteed variant
    # (reopening) holds on it, and it is the default ...
    assert case.params.get("reopen") is False, "only the no-reopening variant may break"
    guaranteed = P.PROPERTIES[case.property](case.scenario, **{**case.params, "reopen": True})
    assert guaranteed.ok, str(guaranteed)
    assert SearchOptions().reopen is True
    # ... and the search itself is still valid (a valid plan, a certified lower bound)
    assert res.details.get("lower_bound", 0.0) <= res.c_star * (1 + 1e-9) + 1e-6, str(res)
    if res.ok:  # tie-breaking changes may make a counterexample disappear: say so
        warnings.warn(
            f"{case.name}: no longer breaks the bound without reopening: {res}", stacklevel=2
        )


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_regression_battery(case: P.RegressionCase) -> None:
    """Every property of the default battery holds on every regression scenario."""
    failed = [str(r) for r in P.check_all(case.scenario) if not r.ok]
    assert not failed, "\n".join(failed)


def test_regression_files_are_valid() -> None:
    """Every file in tests/regressions/ is a scenario or a replay beside one."""
    names = {p.name for p in REGRESSIONS.glob("*.json")}
    for name in names:
        if name.endswith(".replay.json"):
            assert name.removesuffix(".replay.json") + ".json" in names, name

"""pytest plugin: users' heuristics under test in their own test files.

Registered as the ``pytest11`` entry point ``sbomp`` (loaded by every pytest run of an
environment where the project is installed; ``-p verification.pytest_plugin`` loads it
explicitly, ``-p no:sbomp`` turns it off). It gives

* the fixture ``sbomp_check``: a function ``sbomp_check(h, **options)`` that runs
  :func:`verification.heuristic_check.check_heuristic` on ``h`` and fails the test with the
  report when a property is broken (the counterexample scenarios are written to the test's
  ``tmp_path``, named in the failure); it returns the report when every property holds;
* the fixture ``sbomp_scenarios``: the default scenario strategy
  (:func:`verification.heuristic_check.default_scenarios`), and ``sbomp_strategies``, the
  module :mod:`verification.strategies`, for tests that build their own;
* the marker ``@pytest.mark.sbomp(**options)``: default options of ``sbomp_check`` in that
  test (``epsilon``, ``anchor``, ``properties``, ``max_examples``, ...; the call's own
  keywords win);
* the options ``--sbomp-examples N`` (scenarios per property, overriding every test's own)
  and ``--sbomp-seed N``.

Example (a user's ``test_mine.py``)::

    def test_mine(sbomp_check):
        sbomp_check(my_h, epsilon=1.2)
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("sbomp", "SBOMP heuristic checks")
    group.addoption(
        "--sbomp-examples",
        type=int,
        default=None,
        help="scenarios tried per property by sbomp_check (overrides the tests' own)",
    )
    group.addoption(
        "--sbomp-seed", type=int, default=None, help="seed of sbomp_check's scenario search"
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "sbomp(**options): default options of the sbomp_check fixture (epsilon, anchor, "
        "properties, max_examples, scenarios, seed, shrink)",
    )


def _options(request: pytest.FixtureRequest, kw: dict[str, Any]) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    for mark in reversed(list(request.node.iter_markers("sbomp"))):
        if mark.args:
            raise pytest.UsageError("@pytest.mark.sbomp takes keyword options only")
        opts.update(mark.kwargs)
    opts.update(kw)
    examples = request.config.getoption("--sbomp-examples")
    if examples is not None:
        opts["max_examples"] = examples
    seed = request.config.getoption("--sbomp-seed")
    if seed is not None:
        opts["seed"] = seed
    return opts


@pytest.fixture
def sbomp_check(request: pytest.FixtureRequest, tmp_path: Path) -> Callable[..., Any]:
    """``sbomp_check(h, **options)``: check a heuristic, fail the test on a broken property."""
    from verification.heuristic_check import check_heuristic

    def check(h: Any, scenarios: Any = None, **kw: Any) -> Any:
        opts = _options(request, kw)
        if scenarios is not None:
            opts["scenarios"] = scenarios
        report = check_heuristic(h, **opts)
        if not report.ok:
            saved = []
            for o in report.failures:
                if o.counterexample is not None:
                    saved.append(o.counterexample.save(tmp_path / f"{o.name}.scenario.json"))
            where = "".join(f"\n  counterexample scenario: {p}" for p in saved)
            pytest.fail(f"{report}{where}", pytrace=False)
        return report

    return check


@pytest.fixture
def sbomp_scenarios() -> Any:
    """The default scenario strategy of ``sbomp_check``."""
    from verification.heuristic_check import default_scenarios

    return default_scenarios()


@pytest.fixture
def sbomp_strategies() -> Any:
    """The module :mod:`verification.strategies` (composable scenario strategies)."""
    from verification import strategies

    return strategies

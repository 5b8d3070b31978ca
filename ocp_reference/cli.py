"""``sbomp reference SCENARIO|--suite builtin [--plan PLAN] --out DIR [--refine K] [--enumerate]``.

Writes ``DIR/<scenario name>.reference.json`` for every scenario (atomically), seeded by the
optimal h_DP plan unless ``--plan`` is given, and prints one summary line per scenario.
A failed solve is a result: its file carries ``status`` (``infeasible`` or ``budget``),
IPOPT's ``solver_status`` and the scenario's name, and the exit code is 1. Bad input raises
:class:`ValueError` (the front end prints it and exits with 2).

Exit codes: 0 every reference solved (a scenario without a seed plan, such as the suite's
``no_collision_free_plan``, is reported as ``infeasible``/``no_seed_plan`` and is not a
failure), 1 some solve failed (files written all the same).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TextIO

from ocp_reference.ocp import OCPOptions
from ocp_reference.reference import NO_SEED, Reference, compute_reference
from sbomp.plan import load_plan
from sbomp.scenario import Scenario, load_scenario, write_json_atomic

SUITES = ("builtin",)


def _scenarios(scenario: str | None, suite: str | None) -> list[Scenario]:
    if (scenario is None) == (suite is None):
        raise ValueError("reference: give either a SCENARIO or --suite builtin")
    if suite is not None:
        if suite not in SUITES:
            raise ValueError(f"--suite: unknown suite {suite!r} (one of {', '.join(SUITES)})")
        from sbomp.suite import builtin_scenarios

        return builtin_scenarios()
    assert scenario is not None
    if scenario.startswith("builtin:"):
        from sbomp.suite import builtin_scenario

        name = scenario.split(":", 1)[1]
        try:
            return [builtin_scenario(name)]
        except KeyError as e:
            raise ValueError(str(e.args[0])) from None
    return [load_scenario(scenario)]


def summary_line(ref: Reference) -> str:
    """One line per reference: costs in kJ, gap in %, IPOPT's status, iterations, time."""
    if not ref.ok:
        return (
            f"{ref.scenario}: {ref.status} ({ref.solver_status}) after {ref.iterations} "
            f"iterations; {ref.message}"
        )
    return (
        f"{ref.scenario}: plan {ref.plan_cost / 1e3:.3f} kJ  reference "
        f"{ref.reference_cost / 1e3:.3f} kJ  gap {100 * ref.gap:.3f} %  ({ref.solver_status}, "
        f"{ref.iterations} iterations, {ref.total_seconds:.3f} s, refine {ref.refine}, "
        f"{ref.choice})"
    )


def run_reference(
    scenario: str | None = None,
    suite: str | None = None,
    plan_path: str | None = None,
    out_dir: str = "out/reference",
    refine: int = 1,
    enumerate_combinations: bool = False,
    *,
    options: OCPOptions | None = None,
    stream: TextIO | None = None,
) -> int:
    """Compute and write references; returns the exit code (0 all solved, 1 some failed).

    ``scenario`` is a scenario file or ``builtin:NAME``; ``suite`` is ``"builtin"``;
    ``plan_path`` a `sbomp.plan/1` seed (single scenario only).
    """
    out = stream or sys.stdout
    if refine < 1:
        raise ValueError(f"--refine: must be >= 1, got {refine}")
    scenarios = _scenarios(scenario, suite)
    plan = None
    if plan_path is not None:
        if len(scenarios) != 1:
            raise ValueError("--plan: only with a single SCENARIO")
        plan = load_plan(plan_path)
    folder = Path(out_dir)
    code = 0
    for sc in scenarios:
        ref = compute_reference(
            sc,
            plan,
            refine=refine,
            enumerate_combinations=enumerate_combinations,
            options=options,
        )
        path = folder / f"{sc.name}.reference.json"
        write_json_atomic(path, ref.to_dict())
        print(f"{summary_line(ref)}  -> {path}", file=out)
        if not ref.ok and ref.solver_status != NO_SEED:
            code = 1
    return code

"""``sbomp reference SCENARIO|--suite builtin [--plan PLAN] --out DIR [--refine K] [--enumerate]``.

Writes ``DIR/<scenario name>.reference.json`` for every scenario (atomically), seeded by the
optimal h_DP plan unless ``--plan`` is given, and prints one summary line per scenario.
A failed solve is a result: its file carries ``status`` (``infeasible`` or ``budget``),
IPOPT's ``solver_status`` and the scenario's name, and the exit code is 1. Bad input raises
:class:`ValueError` (the front end prints it and exits with 2).

The scenarios are the tasks of a sweep (:mod:`sbomp.sweep`, ``--engine local|dask``): each
reference file carries its task's ``key`` and a rerun keeps the files of the same key
(resumable); ``DIR/reference-manifest.json`` lists the scenarios, failures and the run. A
scenario whose task raises is reported with its error and the others go on (exit 1).

Exit codes: 0 every reference solved (a scenario without a seed plan, such as the suite's
``no_collision_free_plan``, is reported as ``infeasible``/``no_seed_plan`` and is not a
failure), 1 some solve failed (files written all the same).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from ocp_reference.ocp import OCPOptions
from ocp_reference.reference import NO_SEED, Reference, compute_reference
from sbomp.scenario import Scenario, load_scenario, write_json_atomic

SUITES = ("builtin",)
MANIFEST = "reference-manifest.json"
MANIFEST_SCHEMA = "sbomp.reference-sweep/1"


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


def reference_task(task: dict[str, Any]) -> dict[str, Any]:
    """One scenario's reference (a sweep task, run on any engine): computed from the task's
    scenario and seed plan, written atomically to ``task["path"]`` with the task's ``key``;
    returns the file's summary (and the summary line)."""
    from sbomp.plan import plan_from_dict
    from sbomp.scenario import scenario_from_dict

    sc = scenario_from_dict(task["scenario"])
    plan = plan_from_dict(task["plan"]) if task["plan"] is not None else None
    ref = compute_reference(
        sc,
        plan,
        refine=task["refine"],
        enumerate_combinations=task["enumerate"],
        options=task["options"],
    )
    write_json_atomic(task["path"], {**ref.to_dict(), "key": task["key"]})
    return {
        "scenario": sc.name,
        "file": Path(task["path"]).name,
        "key": task["key"],
        "status": ref.status,
        "solver_status": ref.solver_status,
        "failed": bool(not ref.ok and ref.solver_status != NO_SEED),
        "line": summary_line(ref),
    }


def _finished(path: Path, key: str) -> dict[str, Any] | None:
    """The summary of a reference file written by a task of the same key (else None)."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or d.get("key") != key:
        return None
    failed = d.get("status") != "optimal" and d.get("solver_status") != NO_SEED
    return {
        "scenario": d.get("scenario"),
        "file": path.name,
        "key": key,
        "status": d.get("status"),
        "solver_status": d.get("solver_status"),
        "failed": bool(failed),
        "line": f"{d.get('scenario')}: {d.get('status')} (finished before, reused)",
    }


@dataclass(frozen=True)
class ReferenceConfig:
    """What ``sbomp reference`` computes: the scenarios (``scenario``, a scenario file or
    ``builtin:NAME``, or ``suite``, ``"builtin"``: exactly one of them), the seed
    (``plan_path``, a `sbomp.plan/1` file, single scenario only; None: the optimal h_DP plan)
    and the references' settings (``refine`` >= 1 control intervals per planner step,
    ``enumerate_combinations``, the OCP ``options``), as :func:`compute_reference` takes
    them. Checked by :func:`run_reference` (ValueError naming the option)."""

    scenario: str | None = None
    suite: str | None = None
    plan_path: str | None = None
    refine: int = 1
    enumerate_combinations: bool = False
    options: OCPOptions | None = None


def run_reference(
    config: ReferenceConfig,
    out_dir: str = "out/reference",
    *,
    stream: TextIO | None = None,
    engine: Any = None,
    progress: TextIO | None = None,
    fresh: bool = False,
) -> int:
    """Compute and write the references of ``config``; returns the exit code (0 all solved,
    1 some failed).

    One task per scenario on ``engine`` (a :class:`sbomp.sweep.EngineConfig`; default: this
    process). A reference file written by a task of the same key (hash of the scenario, the
    seed plan and the options) is kept, not recomputed, unless ``fresh``;
    ``DIR/reference-manifest.json`` records the scenarios, their keys and statuses, the
    failures and the runs (engine, versions, cost).
    """
    from sbomp.plan import load_plan
    from sbomp.scenario import scenario_to_dict
    from sbomp.sweep import EngineConfig, Sweep, Task, versions

    out = stream or sys.stdout
    c = config
    if c.refine < 1:
        raise ValueError(f"--refine: must be >= 1, got {c.refine}")
    scenarios = _scenarios(c.scenario, c.suite)
    plan = None
    if c.plan_path is not None:
        if len(scenarios) != 1:
            raise ValueError("--plan: only with a single SCENARIO")
        plan = load_plan(c.plan_path)
    names = [sc.name for sc in scenarios]
    if len(set(names)) != len(names):
        raise ValueError("reference: scenario names must be unique (one file per name)")
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    engine = engine or EngineConfig("local", workers=1)
    plan_d = plan.to_dict() if plan is not None else None
    done: dict[str, dict[str, Any]] = {}
    tasks = []
    for sc in scenarios:
        sd = scenario_to_dict(sc)
        key = _key(sd, plan_d, c.refine, c.enumerate_combinations, c.options)
        path = folder / f"{sc.name}.reference.json"
        old = None if fresh else _finished(path, key)
        if old is not None:
            done[sc.name] = old
            continue
        task = {
            "scenario": sd,
            "plan": plan_d,
            "refine": c.refine,
            "enumerate": c.enumerate_combinations,
            "options": c.options,
            "path": str(path),
            "key": key,
        }
        tasks.append(Task(sc.name, task))
    failures: list[dict[str, Any]] = []
    with Sweep(
        engine,
        total=len(scenarios),
        reused=len(done),
        label="references",
        progress=progress,
        pending=len(tasks),
    ) as sweep:
        if tasks:
            sweep.check_shared(folder)
        for o in sweep.run(reference_task, tasks):
            if o.ok:
                done[o.key] = o.value
                print(f"{o.value['line']}  -> {folder / o.value['file']}", file=out)
            else:
                failures.append({"scenario": o.key, "kind": o.kind, "error": o.error})
                print(f"{o.key}: FAILED ({o.kind}): {o.error}", file=out)
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "versions": versions(),
        "scenarios": [done[n] for n in names if n in done],
        "failures": failures,
        "run": {"versions": versions(), **sweep.report.to_dict()},
    }
    write_json_atomic(folder / MANIFEST, manifest)
    print(sweep.report.line(), file=out)
    failed = failures or any(d["failed"] for d in done.values())
    return 1 if failed else 0


def _key(
    scenario: dict[str, Any],
    plan: dict[str, Any] | None,
    refine: int,
    enumerate_combinations: bool,
    options: OCPOptions | None,
) -> str:
    """The hash a reference file carries: what its result depends on."""
    import hashlib
    from dataclasses import asdict

    blob = json.dumps(
        {
            "scenario": scenario,
            "plan": plan,
            "refine": refine,
            "enumerate": enumerate_combinations,
            "options": asdict(options or OCPOptions()),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]

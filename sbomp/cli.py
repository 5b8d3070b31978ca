"""Command-line front end: ``sbomp plan | scenarios | check | reference | import-commonroad |
import-commonroad-solution | dataset | train | audit | simulate``.

The top layer: each subcommand imports its package lazily. Bad input (files, fields, options)
prints ``error: ...`` naming the field and exits with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sbomp.cli_checks import (
    ANCHOR_CHOICES,
    EXIT_INTERRUPTED,
    HEURISTIC_CHOICES,
    float_at_least,
    int_at_least,
    is_interrupt,
    output_file,
    silence_broken_stdout,
)
from sbomp.cli_checks import UsageError as UsageError
from sbomp.scenario import ScenarioError

EXIT_OK = 0
EXIT_VIOLATION = 1
EXIT_USAGE = 2


# ----------------------------------------------------------------------------- plan


def cmd_plan(args: argparse.Namespace) -> int:
    from sbomp.api import open_scenario
    from sbomp.plan import save_plan
    from sbomp.planner import PlanningInstance, SearchOptions

    if Path(args.scenario).is_dir():
        from sbomp.batch import plan_folder

        return plan_folder(args)
    for option in ("json", "plot"):
        if getattr(args, option):
            output_file(getattr(args, option), f"--{option}")
    sc = open_scenario(args.scenario)
    try:
        inst = PlanningInstance(sc)
    except ScenarioError as e:
        raise ScenarioError(f"{args.scenario}: {e}") from None
    options = SearchOptions(
        reopen=not args.no_reopen,
        max_expansions=args.max_expansions,
        max_seconds=args.max_seconds,
    )
    plan = inst.plan(
        args.heuristic,
        epsilon=args.epsilon,
        anchor=args.anchor,
        options=options,
        checkpoint=args.checkpoint,
        learned=_learned_config(args),
    )
    if plan.reason is not None and args.explain_seconds > 0:
        from dataclasses import replace

        from sbomp.diagnosis import explain

        plan = replace(plan, reason=explain(sc, plan.reason, budget_s=args.explain_seconds))
    # the build times of the plan's stats, as its JSON records them
    build_ms = 1e3 * (plan.stats["lattice_seconds"] + plan.stats["table_seconds"])
    search_ms = 1e3 * plan.stats["seconds"]
    # files first, then the report: a closed stdout (``| head -1``) cannot lose them
    if args.json:
        save_plan(plan, args.json)
    if args.plot:
        from sbomp.plotting import plot_plan

        plot_plan(sc, plan, args.plot)
    print(_plan_line(sc.name, plan))
    print(
        f"  expanded {plan.stats['expanded']}  generated {plan.stats['generated']}  "
        f"steps {max(len(plan.states) - 1, 0)}  tables {build_ms:.1f} ms  search {search_ms:.1f} ms"
    )
    if plan.stats["table_estimate_seconds"] > 0:
        print(
            f"  tables estimated at {plan.stats['table_estimate_seconds']:.1f} s, over the "
            f"--max-seconds {args.max_seconds:g} s budget: nothing built"
        )
    if args.json:
        print(f"  plan written to {args.json}")
    if args.plot:
        print(f"  plot written to {args.plot}")
    return EXIT_OK if plan.status in ("optimal", "bounded") else EXIT_VIOLATION


def _learned_config(args: argparse.Namespace) -> Any:
    """``plan``'s options of the learned search as its one validated config (ml only)."""
    if args.heuristic != "ml":
        return None
    from sbomp.learning.search_config import preset

    return preset(
        args.anchor,
        args.epsilon,
        args.checkpoint,
        certify_start=not args.no_certificate,
        incumbent=not args.no_incumbent,
        rollout={"default": None, "on": True, "off": False}[args.rollout],
        probe_every=args.probe,
    )


def _plan_line(name: str, plan: Any) -> str:
    """The plan's one-line verdict; an infeasible plan shows its reason, not inf bounds."""
    if not plan.states:
        reason = getattr(plan, "reason", None)
        why = ""
        if isinstance(reason, dict) and reason.get("message"):
            why = f"\n  reason: {reason.get('code', '?')}: {reason['message']}"
        elif plan.status == "infeasible":
            why = "  (no plan exists from the start)"
        elif plan.status == "budget":
            why = "  (budget spent before a plan was found)"
        lb = f"  lower bound {plan.lower_bound / 1e3:.3f} kJ" if plan.lower_bound < 1e300 else ""
        return f"{name}: {plan.status}{lb}  heuristic {plan.heuristic}{why}"
    return (
        f"{name}: {plan.status}  cost {plan.cost / 1e3:.3f} kJ  lower bound "
        f"{plan.lower_bound / 1e3:.3f} kJ  (ratio <= {plan.suboptimality_bound:.4f})  "
        f"heuristic {plan.heuristic}"
    )


# ------------------------------------------------------------------------- scenarios


def cmd_scenarios(args: argparse.Namespace) -> int:
    from sbomp.suite import builtin_dict, builtin_names

    if args.action == "list":
        for name in builtin_names():
            print(f"{name:24s} {builtin_dict(name).get('description', '')}")
        return EXIT_OK
    if not args.name:
        raise UsageError(f"scenarios {args.action}: a scenario NAME is required")
    try:
        d = builtin_dict(args.name)
    except KeyError as e:
        raise UsageError(str(e.args[0])) from None
    if args.action == "show":
        print(json.dumps(d, indent=1))
        return EXIT_OK
    from sbomp.scenario import write_json_atomic

    out = args.out or f"{args.name}.json"
    output_file(out, "--out")
    write_json_atomic(out, d)
    print(f"wrote {out}")
    return EXIT_OK


# ----------------------------------------------------------------------------- check


def cmd_check(args: argparse.Namespace) -> int:
    from verification.checker import main as checker_main

    if args.report:  # the audit of this one plan: C*, J_OCP, report.html (issue 30)
        from verification.audit_cli import cmd_check_report

        return int(cmd_check_report(args))

    argv = [args.scenario, args.plan]
    if args.json:
        output_file(args.json, "--json")
    if args.continuous:
        argv.append("--continuous")
    if args.json:
        argv += ["--json", args.json]
    return int(checker_main(argv))


# ------------------------------------------------------------------------- reference


def cmd_reference(args: argparse.Namespace) -> int:
    from ocp_reference.cli import ReferenceConfig, run_reference
    from sbomp.sweep import engine_from_args

    config = ReferenceConfig(
        scenario=args.scenario,
        suite=args.suite,
        plan_path=args.plan,
        refine=args.refine,
        enumerate_combinations=args.enumerate,
    )
    return int(
        run_reference(
            config,
            out_dir=args.out,
            engine=engine_from_args(args, workers=args.jobs),
            progress=None if args.quiet else sys.stderr,
            fresh=args.fresh,
        )
    )


# ------------------------------------------------------------------ import-commonroad


def cmd_import_commonroad(args: argparse.Namespace) -> int:
    from sbomp.commonroad import cli_import

    overrides = {
        k: getattr(args, k)
        for k in ("dt", "da", "time_headway", "gap_min")
        if getattr(args, k) is not None
    }
    return int(
        cli_import(
            args.file,
            args.out,
            horizon_s=args.horizon_s,
            horizon_t=args.horizon_t,
            planning_overrides=overrides or None,
            planning_problem_id=args.planning_problem,
        )
    )


def add_import_options(p: argparse.ArgumentParser) -> None:
    """The importer's planning settings (defaults: SBOMP's; CONVENTIONS 30)."""
    from sbomp.commonroad import HORIZON_S_CAP
    from sbomp.scenario import Planning

    d = Planning()
    p.add_argument("--dt", type=float, default=None, help=f"time step [s] (default {d.dt:g})")
    p.add_argument(
        "--da", type=float, default=None, help=f"acceleration step [m/s^2] (default {d.da:g})"
    )
    p.add_argument(
        "--time-headway",
        type=float,
        default=None,
        help=f"headway term of the safe gap [s] (default {d.time_headway:g})",
    )
    p.add_argument(
        "--gap-min", type=float, default=None, help=f"standstill gap [m] (default {d.gap_min:g})"
    )
    p.add_argument(
        "--horizon-s",
        type=float,
        default=None,
        help=f"distance horizon [m] (default: to the corridor's end, at most {HORIZON_S_CAP:g})",
    )
    p.add_argument(
        "--horizon-t",
        type=float,
        default=None,
        help="time horizon [s] (default: the latest goal time, else the recording's end, minus t0)",
    )
    p.add_argument("--planning-problem", type=int, default=None, help="default: the lowest id")


def cmd_import_commonroad_solution(args: argparse.Namespace) -> int:
    from sbomp.commonroad_solution import cli_import_solution

    return int(cli_import_solution(args.file, args.solution, args.out))


# --------------------------------------------------------------------------- parsing


def build_parser() -> argparse.ArgumentParser:
    """The ``sbomp`` parser: one function per subcommand, in the order of ``sbomp --help``."""
    p = argparse.ArgumentParser(
        prog="sbomp",
        description="Search-based optimal motion planning with proven plans: plan, check, "
        "reference, import-commonroad, dataset, train, audit, simulate. Bad input prints "
        "'error: <field>: <rule>' and exits 2; an interrupt exits 130.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for add in (
        _add_plan_parser,
        _add_scenarios_parser,
        _add_check_parser,
        _add_reference_parser,
        _add_import_parsers,
        *_extra_registrations(),
    ):
        add(sub)
    _add_memory_limit(sub)
    return p


def _add_plan_parser(sub: Any) -> None:
    pp = sub.add_parser(
        "plan", help="plan a scenario (JSON, builtin:NAME, CommonRoad XML) or a folder of them"
    )
    pp.add_argument(
        "scenario", help="scenario JSON file, builtin:NAME, CommonRoad XML, or a folder of them"
    )
    pp.add_argument(
        "--heuristic",
        default="st",
        choices=list(HEURISTIC_CHOICES),
        help="the search's heuristic (default: st, h_ST)",
    )
    pp.add_argument(
        "--epsilon",
        type=float_at_least(1.0),
        default=1.1,
        help="suboptimality bound of weighted/clamped-oracle/ml, finite >= 1 (default: 1.1)",
    )
    pp.add_argument(
        "--anchor",
        default="st",
        choices=list(ANCHOR_CHOICES),
        help="admissible anchor h_A of the bounded heuristics' band (default: st)",
    )
    pp.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: shipped)")
    pp.add_argument(
        "--json",
        default=None,
        help="write the plan (sbomp.plan/1) here; for a folder: the output folder (resumable)",
    )
    pp.add_argument("--plot", default=None, help="write an s-t / v-t plot (PNG) here")
    pp.add_argument("--no-reopen", action="store_true", help="never reopen closed nodes")
    pp.add_argument(
        "--no-certificate",
        action="store_true",
        help="ml: search with the model at once (no start certificate, CONVENTIONS 19)",
    )
    pp.add_argument(
        "--no-incumbent",
        action="store_true",
        help="ml: search until a terminal node is popped (no incumbent rule, CONVENTIONS 20)",
    )
    pp.add_argument(
        "--rollout",
        choices=("default", "on", "off"),
        default="default",
        help="ml: the learned rollout before the search (CONVENTIONS 23; default: the "
        "anchor's choice: on)",
    )
    pp.add_argument(
        "--probe",
        type=int,
        default=None,
        metavar="M",
        help="ml: every M-th cleanup expansion probes its node's anchor walks for a cheaper "
        "incumbent (CONVENTIONS 26; default: the anchor's choice, 64 for dp, 0 = none for st)",
    )
    pp.add_argument(
        "--max-expansions",
        type=int_at_least(1),
        default=5_000_000,
        help="search budget in node expansions, >= 1 (default: 5000000)",
    )
    pp.add_argument(
        "--max-seconds",
        type=float_at_least(0.0),
        default=60.0,
        help="time budget [s] of the tables and the search together, finite >= 0 (default: 60)",
    )
    pp.add_argument(
        "--explain-seconds",
        type=float_at_least(0.0),
        default=20.0,
        metavar="S",
        help="infeasible: seconds for re-planning relaxed problems to find the single relaxation "
        "that makes it feasible, finite >= 0 (default: 20; 0: only the reason)",
    )
    pp.set_defaults(func=cmd_plan)


def _add_scenarios_parser(sub: Any) -> None:
    ps = sub.add_parser("scenarios", help="the built-in scenario suite")
    ps.add_argument("action", choices=["list", "show", "export"], help="what to do")
    ps.add_argument("name", nargs="?", help="show/export: the built-in scenario's name")
    ps.add_argument("--out", default=None, help="export: the JSON file (default: NAME.json)")
    ps.set_defaults(func=cmd_scenarios)


def _add_check_parser(sub: Any) -> None:
    pc = sub.add_parser("check", help="re-check a plan independently (exit 0 valid, 1 not)")
    pc.add_argument("scenario", help="scenario JSON (sbomp.scenario/1)")
    pc.add_argument("plan", help="plan JSON (sbomp.plan/1) or trajectory JSON (sbomp.trajectory/1)")
    pc.add_argument(
        "--continuous",
        action="store_true",
        help="judge an off-lattice plan (OCP reference): free accelerations, no lattice rule "
        "(default: lattice mode)",
    )
    pc.add_argument("--json", default=None, help="write the report as JSON here (default: none)")
    pc.add_argument(
        "--report",
        default=None,
        metavar="OUT",
        help="audit this plan or trajectory into OUT (report.html, audit.json, summary.md): "
        "the check, its exact energy, C*, J_OCP and the ratios; exit 1 on a violation",
    )
    pc.add_argument("--no-ocp", action="store_true", help="with --report: no OCP reference")
    pc.add_argument("--quiet", action="store_true", help="with --report: no progress line")
    pc.set_defaults(func=cmd_check)


def _add_reference_parser(sub: Any) -> None:
    pr = sub.add_parser("reference", help="CasADi continuous OCP references")
    pr.add_argument("scenario", nargs="?", help="scenario JSON or builtin:NAME (or --suite)")
    pr.add_argument(
        "--suite", default=None, help="'builtin': every built-in scenario (default: none)"
    )
    pr.add_argument(
        "--plan",
        default=None,
        help="seed plan JSON (sbomp.plan/1) for a single SCENARIO (default: the optimal h_DP plan)",
    )
    pr.add_argument("--out", required=True, help="output folder")
    pr.add_argument(
        "--refine",
        type=int_at_least(1),
        default=1,
        help="OCP control intervals per planner step dt, >= 1 (default: 1)",
    )
    pr.add_argument(
        "--enumerate",
        action="store_true",
        help="also solve up to 8 other light windows and vehicle orders (and step counts) and "
        "keep the cheapest converged reference (default: off, the seed plan's structure only)",
    )
    pr.add_argument(
        "--jobs",
        type=int_at_least(1),
        default=1,
        help="--suite: local processes, or the workers of a local Dask cluster, >= 1 (default: 1)",
    )
    pr.add_argument("--fresh", action="store_true", help="recompute every reference (no resume)")
    pr.add_argument("--quiet", action="store_true", help="no progress line")
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(pr)
    pr.set_defaults(func=cmd_reference)


def _add_import_parsers(sub: Any) -> None:
    pi = sub.add_parser("import-commonroad", help="convert a CommonRoad XML to a scenario")
    pi.add_argument("file", help="CommonRoad XML scenario")
    pi.add_argument("--out", required=True, help="the scenario JSON to write")
    add_import_options(pi)
    pi.set_defaults(func=cmd_import_commonroad)

    pis = sub.add_parser(
        "import-commonroad-solution",
        help="a CommonRoad trajectory solution as a sbomp.trajectory/1 on the imported corridor",
    )
    pis.add_argument("file", help="the CommonRoad scenario XML")
    pis.add_argument("solution", help="a CommonRoad solution XML of it")
    pis.add_argument("--out", required=True, help="writes OUT.scenario.json, OUT.trajectory.json")
    pis.set_defaults(func=cmd_import_commonroad_solution)


#: the commands that plan (and so take ``--memory-limit``, issue 32)
PLANNING_COMMANDS = ("plan", "check", "reference", "dataset", "train", "audit", "simulate")


def _add_memory_limit(sub: Any) -> None:
    """``--memory-limit`` on every command that plans (those registered here)."""
    from sbomp.memory_limit import add_memory_limit_option

    for name in PLANNING_COMMANDS:
        if name in sub.choices:
            add_memory_limit_option(sub.choices[name])


def _extra_registrations() -> list[Callable[[Any], None]]:
    """Subcommands of the higher layers (datasets, learning, audit, simulation)."""
    regs: list[Callable[[Any], None]] = []
    modules = ("sbomp.learning.cli", "verification.audit_cli", "sbomp.simulate_cli")
    for module in (*modules, "sbomp.commonroad_export"):
        try:
            mod = __import__(module, fromlist=["register"])
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue
            raise
        regs.append(mod.register)
    return regs


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sbomp`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # usage errors (exit 2, argparse's "error: argument ...") and --help
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    code = EXIT_OK
    try:
        from sbomp.memory_limit import apply_memory_limit

        apply_memory_limit(args)
        code = int(args.func(args))
        sys.stdout.flush()  # here, where a closed pipe is handled, not at interpreter exit
        return code
    except (ScenarioError, UsageError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader of stdout went away (``| head -1``): the files were written before the
        # report, so the run's own exit code stands (EXIT_OK if the pipe broke mid-run)
        silence_broken_stdout()
        return code
    except OSError as e:
        where = e.filename if e.filename is not None else "file"
        print(f"error: {where}: {e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except (RecursionError, ArithmeticError) as e:
        # validation should make these unreachable (CONVENTIONS 27); never a traceback
        print(f"error: input: numeric failure ({type(e).__name__}: {e})", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except SystemError as e:
        if not is_interrupt(e):
            raise
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "build_parser", "Path"]

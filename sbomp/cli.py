"""Command-line front end: ``sbomp plan | scenarios | check | reference | import-commonroad |
dataset | train | audit | simulate``.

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

EXIT_OK = 0
EXIT_VIOLATION = 1
EXIT_USAGE = 2


class UsageError(Exception):
    """A user-input problem reported with exit code 2."""


def _load_any_scenario(path: str) -> Any:
    """A scenario from a JSON file, a built-in name (``builtin:NAME``) or a CommonRoad XML."""
    from sbomp.scenario import load_scenario

    if path.startswith("builtin:"):
        from sbomp.suite import builtin_scenario

        try:
            return builtin_scenario(path.split(":", 1)[1])
        except KeyError as e:
            raise UsageError(str(e.args[0])) from None
    if path.lower().endswith(".xml"):
        from sbomp.commonroad import import_commonroad

        scenario, _report = import_commonroad(path)
        return scenario
    return load_scenario(path)


# ----------------------------------------------------------------------------- plan


def cmd_plan(args: argparse.Namespace) -> int:
    from sbomp.plan import save_plan
    from sbomp.planner import PlanningInstance, SearchOptions

    sc = _load_any_scenario(args.scenario)
    inst = PlanningInstance(sc)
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
        certify_start=not args.no_certificate,
        incumbent=not args.no_incumbent,
        rollout={"default": None, "on": True, "off": False}[args.rollout],
        prelude=args.prelude,
        probe_every=args.probe,
    )
    build_ms = 1e3 * sum(inst.build_seconds.values())
    search_ms = 1e3 * plan.stats["seconds"]
    cost = f"{plan.cost / 1e3:.3f} kJ" if plan.states else "-"
    ratio = plan.suboptimality_bound
    print(
        f"{sc.name}: {plan.status}  cost {cost}  lower bound "
        f"{plan.lower_bound / 1e3:.3f} kJ  (ratio <= {ratio:.4f})  heuristic {plan.heuristic}"
    )
    print(
        f"  expanded {plan.stats['expanded']}  generated {plan.stats['generated']}  "
        f"steps {max(len(plan.states) - 1, 0)}  tables {build_ms:.1f} ms  search {search_ms:.1f} ms"
    )
    if args.json:
        save_plan(plan, args.json)
        print(f"  plan written to {args.json}")
    if args.plot:
        from sbomp.plotting import plot_plan

        plot_plan(sc, plan, args.plot)
        print(f"  plot written to {args.plot}")
    return EXIT_OK if plan.status in ("optimal", "bounded") else EXIT_VIOLATION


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
    write_json_atomic(out, d)
    print(f"wrote {out}")
    return EXIT_OK


# ----------------------------------------------------------------------------- check


def cmd_check(args: argparse.Namespace) -> int:
    from verification.checker import main as checker_main

    argv = [args.scenario, args.plan]
    if args.continuous:
        argv.append("--continuous")
    if args.json:
        argv += ["--json", args.json]
    return int(checker_main(argv))


# ------------------------------------------------------------------------- reference


def cmd_reference(args: argparse.Namespace) -> int:
    from ocp_reference.cli import run_reference
    from sbomp.sweep import engine_from_args

    return int(
        run_reference(
            scenario=args.scenario,
            suite=args.suite,
            plan_path=args.plan,
            out_dir=args.out,
            refine=args.refine,
            enumerate_combinations=args.enumerate,
            engine=engine_from_args(args, workers=args.jobs),
            progress=None if args.quiet else sys.stderr,
            fresh=args.fresh,
        )
    )


# ------------------------------------------------------------------ import-commonroad


def cmd_import_commonroad(args: argparse.Namespace) -> int:
    from sbomp.commonroad import cli_import

    return int(cli_import(args.file, args.out))


# --------------------------------------------------------------------------- parsing


def build_parser() -> argparse.ArgumentParser:
    from sbomp.planner import ANCHORS

    p = argparse.ArgumentParser(prog="sbomp", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    pp = sub.add_parser("plan", help="plan one scenario (JSON, builtin:NAME or CommonRoad XML)")
    pp.add_argument("scenario")
    pp.add_argument(
        "--heuristic",
        default="st",
        choices=["zero", "dp", "mb", "st", "oracle", "weighted", "clamped-oracle", "ml"],
    )
    pp.add_argument("--epsilon", type=float, default=1.1, help="bound for weighted/ml (>= 1)")
    pp.add_argument("--anchor", default="st", choices=list(ANCHORS))
    pp.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: shipped)")
    pp.add_argument("--json", default=None, help="write the plan (sbomp.plan/1) here")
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
        "--prelude",
        type=int,
        default=None,
        metavar="N",
        help="ml: expansion budget of the model-free search before the learned one "
        "(CONVENTIONS 24; default: the anchor's choice, 128 for st, 0 = none for dp)",
    )
    pp.add_argument(
        "--probe",
        type=int,
        default=None,
        metavar="M",
        help="ml: every M-th cleanup expansion probes its node's anchor walks for a cheaper "
        "incumbent (CONVENTIONS 26; default: the anchor's choice, 64 for dp, 0 = none for st)",
    )
    pp.add_argument("--max-expansions", type=int, default=5_000_000)
    pp.add_argument("--max-seconds", type=float, default=60.0)
    pp.set_defaults(func=cmd_plan)

    ps = sub.add_parser("scenarios", help="the built-in scenario suite")
    ps.add_argument("action", choices=["list", "show", "export"])
    ps.add_argument("name", nargs="?")
    ps.add_argument("--out", default=None)
    ps.set_defaults(func=cmd_scenarios)

    pc = sub.add_parser("check", help="re-check a plan independently (exit 0 valid, 1 not)")
    pc.add_argument("scenario")
    pc.add_argument("plan")
    pc.add_argument("--continuous", action="store_true")
    pc.add_argument("--json", default=None)
    pc.set_defaults(func=cmd_check)

    pr = sub.add_parser("reference", help="CasADi continuous OCP references")
    pr.add_argument("scenario", nargs="?")
    pr.add_argument("--suite", default=None, help="builtin")
    pr.add_argument("--plan", default=None)
    pr.add_argument("--out", required=True)
    pr.add_argument("--refine", type=int, default=1)
    pr.add_argument("--enumerate", action="store_true")
    pr.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="local processes, or the workers of a local Dask cluster",
    )
    pr.add_argument("--fresh", action="store_true", help="recompute every reference (no resume)")
    pr.add_argument("--quiet", action="store_true", help="no progress line")
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(pr)
    pr.set_defaults(func=cmd_reference)

    pi = sub.add_parser("import-commonroad", help="convert a CommonRoad XML to a scenario")
    pi.add_argument("file")
    pi.add_argument("--out", required=True)
    pi.set_defaults(func=cmd_import_commonroad)

    for register in _extra_registrations():
        register(sub)
    return p


def _extra_registrations() -> list[Callable[[Any], None]]:
    """Subcommands of the higher layers (datasets, learning, audit, simulation)."""
    regs: list[Callable[[Any], None]] = []
    for module in ("sbomp.learning.cli", "verification.audit_cli", "sbomp.simulate_cli"):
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
    from sbomp.scenario import ScenarioError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ScenarioError, UsageError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "build_parser", "Path"]

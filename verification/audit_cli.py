"""``sbomp audit``: the evidence (registered by :mod:`sbomp.cli`; heavy imports stay inside).

Exit codes: 0 no violation, 1 violations found (a CI gate), 2 bad input, 130 interrupted
(finished scenarios are kept; a rerun resumes).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

HEURISTIC_CHOICES = ("zero", "dp", "mb", "st", "oracle", "weighted", "clamped-oracle", "ml")


def register(subparsers: Any) -> None:
    """Add the ``audit`` subcommand to ``sbomp``'s subparsers."""
    p = subparsers.add_parser(
        "audit",
        help="audit a scenario suite: plans, checks, optima, bounds, OCP; HTML/JSON/MD report",
        description=(
            "For every scenario x heuristic x epsilon: the plan, the independent check, the "
            "optimum C*, the certified bound, the heuristic's guarantee against h_*, the OCP "
            "reference (--with-ocp), expansions and times. Writes OUT/report.html, "
            "OUT/audit.json (schema sbomp.audit/1) and OUT/summary.md; exits 1 when any "
            "violation is found. Resumable: finished scenarios in OUT/rows/ are reused."
        ),
    )
    p.add_argument(
        "--suite",
        default="builtin",
        help="builtin (default), random:N:SEED, a folder of scenario JSON files, or one file",
    )
    p.add_argument(
        "--heuristics",
        nargs="+",
        choices=HEURISTIC_CHOICES,
        default=["dp", "mb", "st", "ml"],
        metavar="H",
        help="heuristics (default: dp mb st ml); bounded ones (weighted, clamped-oracle, ml) "
        f"run per anchor and epsilon; choices: {' '.join(HEURISTIC_CHOICES)}",
    )
    p.add_argument(
        "--epsilons",
        nargs="+",
        type=float,
        default=[1.1, 1.5],
        metavar="EPS",
        help="epsilons of the bounded heuristics (default: 1.1 1.5)",
    )
    p.add_argument(
        "--anchors",
        nargs="+",
        choices=["dp", "st"],
        default=["dp", "st"],
        help="anchors h_A of the bounded heuristics' bands (default: dp st)",
    )
    p.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: the shipped one)")
    p.add_argument(
        "--with-ocp", action="store_true", help="also compute the CasADi OCP reference per plan"
    )
    p.add_argument("--ocp-refine", type=int, default=1, help="OCP control intervals per step")
    p.add_argument(
        "--jobs",
        type=int,
        default=0,
        help="parallel processes, or the workers of a local Dask cluster "
        "(default: min(cores, scenarios))",
    )
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(p)
    p.add_argument("--fresh", action="store_true", help="recompute every scenario (no resume)")
    p.add_argument("--no-reopen", action="store_true", help="A* without reopening closed nodes")
    p.add_argument("--max-expansions", type=int, default=20_000_000)
    p.add_argument("--max-seconds", type=float, default=60.0, help="search budget per row [s]")
    p.add_argument("--no-plots", action="store_true", help="skip the per-scenario s-t diagrams")
    p.add_argument(
        "--ml-check",
        choices=["searched", "dense", "none"],
        default="searched",
        help="where h_ML's band [h_A, eps h_A] and eps-admissibility are checked: on the states "
        "the search evaluated (default), on every reachable state (dense: evaluates the model "
        "everywhere, slower), or not (cost/C* <= eps is always checked)",
    )
    p.add_argument(
        "--plant-violation",
        action="store_true",
        help="self-test of the gate: add a heuristic outside its band (weighted A* with weight "
        "eps + 0.5 claiming eps); the audit must then fail and list it first",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_audit)


def cmd_audit(args: argparse.Namespace) -> int:
    """Run the audit; print the summary's location and the verdict."""
    from verification.audit import AuditConfig, run_audit

    if args.checkpoint is not None and not os.path.exists(args.checkpoint):
        print(f"error: --checkpoint: {args.checkpoint}: no such file", file=sys.stderr)
        return 2
    if args.with_ocp:
        try:
            import ocp_reference.reference  # noqa: F401
        except ImportError as e:
            print(f"error: --with-ocp: ocp_reference is unavailable ({e})", file=sys.stderr)
            return 2
    config = AuditConfig(
        suite=args.suite,
        heuristics=tuple(args.heuristics),
        epsilons=tuple(args.epsilons),
        anchors=tuple(args.anchors),
        checkpoint=args.checkpoint,
        with_ocp=args.with_ocp,
        ocp_refine=args.ocp_refine,
        jobs=args.jobs,
        fresh=args.fresh,
        reopen=not args.no_reopen,
        max_expansions=args.max_expansions,
        max_seconds=args.max_seconds,
        plant_violation=args.plant_violation,
        plots=not args.no_plots,
        ml_check=args.ml_check,
    )
    from sbomp.sweep import engine_from_args

    engine = engine_from_args(args, workers=args.jobs)
    argv = sys.argv[1:] if sys.argv and sys.argv[0].endswith("sbomp") else None
    try:
        audit = run_audit(
            config,
            args.out,
            argv=argv,
            progress=None if args.quiet else sys.stderr,
            engine=engine,
        )
    except KeyboardInterrupt:
        print("interrupted: finished scenarios are kept; rerun to resume", file=sys.stderr)
        return 130
    s = audit["summary"]
    verdict = "PASS" if s["ok"] else "FAIL"
    print(
        f"audit {verdict}: {s['scenarios']} scenarios, {s['rows']} rows, "
        f"{s['violations']} violations, {s['seconds']:.1f} s"
    )
    from sbomp.sweep import SweepReport

    print(SweepReport.from_dict(s["sweep"]).line())
    for v in audit["violations"][:5]:
        print(f"  [{v['kind']}] {v['scenario']} {v['label']} eps={v['epsilon']:g}: {v['message']}")
    if len(audit["violations"]) > 5:
        print(f"  ... {len(audit['violations']) - 5} more")
    for n in audit["notes"]:
        print(f"  note: {n}")
    print(f"report: {args.out}/report.html")
    print(f"summary: {args.out}/summary.md   data: {args.out}/audit.json")
    return 0 if s["ok"] else 1

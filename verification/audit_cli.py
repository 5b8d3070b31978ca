"""``sbomp audit``: the evidence (registered by :mod:`sbomp.cli`; heavy imports stay inside).

Exit codes: 0 no violation, 1 violations found (a CI gate), 2 bad input, 130 interrupted
(finished scenarios are kept; a rerun resumes).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from sbomp.cli_checks import ANCHOR_CHOICES, HEURISTIC_CHOICES, float_at_least, int_at_least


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
        help="builtin (default), random:N:SEED (N random scenarios, each redrawn until it has "
        "a plan), random:N:SEED:any (every draw: about a quarter have no plan, most of them "
        "unsafe at the start), a folder of scenario JSON files, or one file",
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
        type=float_at_least(1.0),
        default=[1.1, 1.5],
        metavar="EPS",
        help="epsilons of the bounded heuristics (default: 1.1 1.5)",
    )
    p.add_argument(
        "--anchors",
        nargs="+",
        choices=list(ANCHOR_CHOICES),
        default=["dp", "st"],
        help="anchors h_A of the bounded heuristics' bands (default: dp st)",
    )
    p.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: the shipped one)")
    p.add_argument(
        "--with-ocp", action="store_true", help="also compute the CasADi OCP reference per plan"
    )
    p.add_argument(
        "--ocp-refine",
        type=int_at_least(1),
        default=1,
        help="OCP control intervals per planner step, >= 1 (default: 1)",
    )
    p.add_argument(
        "--jobs",
        type=int_at_least(0),
        default=0,
        help="parallel processes, or the workers of a local Dask cluster, >= 0 "
        "(default: 0 = min(cores, scenarios))",
    )
    from sbomp.sweep import add_engine_arguments

    add_engine_arguments(p)
    p.add_argument("--fresh", action="store_true", help="recompute every scenario (no resume)")
    p.add_argument("--no-reopen", action="store_true", help="A* without reopening closed nodes")
    p.add_argument(
        "--max-expansions",
        type=int_at_least(1),
        default=20_000_000,
        help="search budget per row in node expansions (default: 20000000)",
    )
    p.add_argument(
        "--max-seconds",
        type=float_at_least(0.0),
        default=60.0,
        help="time budget per row [s], tables included, finite >= 0 (default: 60)",
    )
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
    p.add_argument(
        "--plans",
        default=None,
        metavar="DIR",
        help="audit plans produced elsewhere instead of planning: pairs NAME.scenario.json + "
        "NAME.plan.json (sbomp.plan/1) or NAME.trajectory.json (sbomp.trajectory/1) in DIR; "
        "per plan the check, its exact energy, C*, J_OCP (unless --no-ocp) and the ratios",
    )
    p.add_argument("--no-ocp", action="store_true", help="with --plans: no OCP references")
    p.add_argument("--out", required=True, help="output folder (created; reruns resume in it)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_audit)


def cmd_audit(args: argparse.Namespace) -> int:
    """Run the audit; print the summary's location and the verdict."""
    from sbomp.cli_checks import output_folder
    from verification.audit import AuditConfig, run_audit

    output_folder(args.out, "--out")
    if args.plans is not None:
        return _external(args, args.plans, None)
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


def cmd_check_report(args: argparse.Namespace) -> int:
    """``sbomp check SCENARIO PLAN --report OUT``: the external audit of one plan."""
    return _external(args, None, (args.scenario, args.plan), out=args.report)


def _external(
    args: argparse.Namespace,
    folder: str | None,
    pair: tuple[str, str] | None,
    out: str | None = None,
) -> int:
    """Audit external plans (verification.external); print the verdict and the ratios."""
    from verification.external import ExternalOptions, audit_folder, audit_pair

    options = ExternalOptions(
        with_ocp=not args.no_ocp,
        ocp_refine=getattr(args, "ocp_refine", 1),
        jobs=getattr(args, "jobs", 0),
        fresh=getattr(args, "fresh", False),
        plots=not getattr(args, "no_plots", False),
    )
    out = out or args.out
    argv = sys.argv[1:] if sys.argv and sys.argv[0].endswith("sbomp") else None
    stream = None if getattr(args, "quiet", False) else sys.stderr
    try:
        if folder is not None:
            audit = audit_folder(folder, out, options, argv=argv, progress=stream)
        else:
            assert pair is not None
            audit = audit_pair(pair[0], pair[1], out, options, argv=argv, progress=stream)
    except KeyboardInterrupt:
        print("interrupted: finished plans are kept; rerun to resume", file=sys.stderr)
        return 130
    s = audit["summary"]
    print(f"audit {'PASS' if s['ok'] else 'FAIL'}: {s['rows']} plans, {s['violations']} violations")
    for r in audit["rows"]:
        ocp = r["ocp"] or {}
        ratio = "–" if r["ratio"] is None else f"{r['ratio']:.4f}"
        ocp_ratio = "–" if ocp.get("ratio") is None else f"{ocp['ratio']:.4f}"
        cost = "–" if r["cost"] is None else f"{r['cost'] / 1e3:.3f} kJ"
        verdict = "INVALID" if r["violations"] else "valid"
        print(
            f"  {r['scenario']} ({r['label']}): {verdict}, cost {cost}, cost/C* {ratio}, "
            f"cost/J_OCP {ocp_ratio}"
        )
        for v in r["violations"]:
            print(f"    [{v['kind']}] {v['message']}")
    print(f"report: {out}/report.html")
    print(f"summary: {out}/summary.md   data: {out}/audit.json")
    return 0 if s["ok"] else 1

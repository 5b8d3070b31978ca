"""``sbomp simulate``: the receding-horizon closed loop (registered by :mod:`sbomp.cli`).

SCENARIO is a scenario file, ``builtin:NAME``, a CommonRoad XML, or ``builtin`` (the whole
built-in suite). Per scenario, OUT/NAME/ receives ``simulation.json`` (per-cycle log and
result), ``executed_plan.json`` (the closed-loop trajectory, sbomp.plan/1, checkable against
``truth.json``; ``executed_trajectory.json``, sbomp.trajectory/1, when the period is not a
whole number of steps), ``hindsight_plan.json``, ``closed_loop.png`` (s-t diagrams with the
hindsight optimum overlaid), ``cycles.png`` and ``closed_loop.gif``. Exit codes: 0 safe, 1 a
violation (checker failure or negative safety margin) or, for one scenario, no plan from the
start (as ``sbomp plan``), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sbomp.cli_checks import (
    ANCHOR_CHOICES,
    HEURISTIC_CHOICES,
    float_at_least,
    int_at_least,
    open_scenarios,
    output_folder,
)


def register(subparsers: Any) -> None:
    """Add the ``simulate`` subcommand to ``sbomp``'s subparsers."""
    p = subparsers.add_parser(
        "simulate",
        help="receding-horizon closed loop; energy against the hindsight optimum",
        description=(
            "Plan, execute the first --replan-every seconds, move the other vehicles along "
            "their true motion, rebuild the situation, replan; until the original goal "
            "station or --duration. Lane changes are executed to completion before a replan. "
            "Per-cycle planning time (p50, p95, max) is reported. "
            "--prediction-noise SIGMA: the planner sees constant-velocity predictions from "
            "noisy current states (station sd SIGMA*1 s, speed sd SIGMA m/s) while the truth "
            "follows the scenario."
        ),
    )
    p.add_argument(
        "scenario", help="scenario file, builtin:NAME, CommonRoad XML, builtin, or a folder"
    )
    p.add_argument(
        "--replan-every",
        type=float_at_least(0.0, open_lo=True),
        default=1.0,
        help=(
            "time between replans [s], any period > 0 (e.g. 0.1 for 10 Hz; below dt the loop "
            "replans from the exact, off-lattice state) (default: 1)"
        ),
    )
    p.add_argument(
        "--duration",
        type=float_at_least(0.0, open_lo=True),
        default=60.0,
        help="simulated time at most [s] (default: 60)",
    )
    p.add_argument(
        "--heuristic",
        default="st",
        choices=list(HEURISTIC_CHOICES),
        help="the planner's heuristic (default: st)",
    )
    p.add_argument(
        "--epsilon",
        type=float_at_least(1.0),
        default=1.1,
        help="bound for weighted/clamped-oracle/ml, finite >= 1 (default: 1.1)",
    )
    p.add_argument(
        "--anchor",
        default="st",
        choices=list(ANCHOR_CHOICES),
        help="anchor of the band (default: st)",
    )
    p.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: shipped)")
    p.add_argument(
        "--st-window",
        type=_window,
        default="auto",
        metavar="SECONDS|auto|off",
        help=(
            "h_ST over the first SECONDS of each plan only, V_free after (--heuristic st; "
            "plans stay optimal; past 5000 expansions a cycle replans with the full h_ST); "
            "auto: half the time horizon when --replan-every is below the planning step, "
            "else off (the full h_ST) (default: auto)"
        ),
    )
    p.add_argument(
        "--prediction-noise",
        type=float_at_least(0.0),
        default=0.0,
        metavar="SIGMA",
        help="noise of the planner's predictions [m/s] (default 0: exact predictions)",
    )
    p.add_argument(
        "--seed", type=int_at_least(0), default=0, help="seed of the prediction noise (default: 0)"
    )
    p.add_argument(
        "--max-seconds",
        type=float_at_least(0.0),
        default=30.0,
        help="time budget per cycle [s], tables included (default: 30)",
    )
    p.add_argument("--out", default="out/simulate", help="output folder (default out/simulate)")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF (default: written)")
    p.add_argument(
        "--no-plots", action="store_true", help="skip the PNGs and the GIF (default: written)"
    )
    p.add_argument("--quiet", action="store_true", help="no per-cycle log (default: logged)")
    p.set_defaults(func=cmd_simulate)


def _window(text: str) -> float | str | None:
    """``--st-window``: ``auto``, ``off`` or a number of seconds > 0."""
    if text in ("auto", "off"):
        return None if text == "off" else text
    return float_at_least(0.0, open_lo=True)(text)


def cmd_simulate(args: argparse.Namespace) -> int:
    """Simulate one scenario or the built-in suite; print the log and the comparison."""
    from sbomp.plan import save_plan
    from sbomp.scenario import save_scenario, write_json_atomic
    from sbomp.simulate import (
        SimulationOptions,
        animate_closed_loop,
        cycle_ms_line,
        executed_trajectory,
        plot_closed_loop,
        plot_cycles,
        simulate,
        summary_line,
    )
    from verification.checker import check_plan, check_timed_plan

    opt = SimulationOptions(
        replan_every=args.replan_every,
        duration=args.duration,
        heuristic=args.heuristic,
        epsilon=args.epsilon,
        anchor=args.anchor,
        checkpoint=args.checkpoint,
        prediction_noise=args.prediction_noise,
        seed=args.seed,
        max_seconds=args.max_seconds,
        st_window=args.st_window,
    )
    try:
        opt.validate()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.heuristic == "ml":
        try:
            import sbomp.learning.heuristic  # noqa: F401
        except ImportError as e:
            print(f"error: --heuristic ml: sbomp.learning is unavailable ({e})", file=sys.stderr)
            return 2
    output_folder(args.out, "--out")
    scenarios = open_scenarios(args.scenario)
    single = len(scenarios) == 1
    results = []
    for sc in scenarios:

        def log(c: Any) -> None:
            cost = f"{c.plan_cost / 1e3:8.2f} kJ" if c.plan_cost is not None else "    –      "
            print(
                f"  cycle {c.index:3d} t={c.t:6.1f} s  s={c.s:7.1f} m  v={c.v:5.2f} m/s  "
                f"lane {c.lane}  {c.status:10s} plan {cost}  exp {c.expanded:7d}  "
                f"{1e3 * c.plan_seconds:7.1f} ms{' strict' if c.strict else ''}  "
                f"executed {c.duration:g} s {c.executed_energy / 1e3:6.2f} kJ"
                + (f"  fallback: {c.fallback}" if c.fallback else "")
            )

        if single and not args.quiet:
            print(f"{sc.name}: receding horizon, replan every {opt.replan_every:g} s")
        try:
            r = simulate(
                sc,
                opt,
                on_cycle=log if single and not args.quiet else None,
                check=check_plan,
                check_timed=check_timed_plan,
            )
        except ValueError as e:  # a period the scenario's lattice cannot replan at
            if not str(e).startswith("--replan-every"):
                raise
            print(f"error: {sc.name}: {e}", file=sys.stderr)
            return 2
        results.append(r)
        out = Path(args.out) / sc.name
        write_json_atomic(out / "simulation.json", r.to_dict())
        save_scenario(r.truth, out / "truth.json")
        if r.executed.states and r.timed:  # off the lattice: a continuous trajectory
            write_json_atomic(out / "executed_trajectory.json", executed_trajectory(r))
        elif r.executed.states:
            save_plan(r.executed, out / "executed_plan.json")
        if r.hindsight is not None:
            save_plan(r.hindsight, out / "hindsight_plan.json")
        if not args.no_plots and r.executed.states:
            plot_closed_loop(r, out / "closed_loop.png")
            plot_cycles(r, out / "cycles.png")
            if not args.no_animation and not animate_closed_loop(r, out / "closed_loop.gif"):
                print("  note: Pillow is not installed: no animation", file=sys.stderr)
        print(summary_line(r))
        print(f"  {cycle_ms_line(r)}")
        for v in r.violations[:5]:
            print(f"  violation [{v['kind']}]: {v['message']}")
        for n in r.notes:
            print(f"  note: {n}")
    if not single:
        _write_suite_summary(results, Path(args.out) / "summary.md")
        print(f"summary: {Path(args.out) / 'summary.md'}")
    print(f"output: {args.out}/")
    if any(r.violations for r in results):
        return 1
    # as `sbomp plan`: one scenario without a plan from the start is exit 1 (nothing was
    # driven); a suite reports such scenarios in its summary
    return 1 if single and results[0].status == "infeasible" else 0


def _write_suite_summary(results: list[Any], path: Path) -> None:
    """A markdown table of closed-loop energy against the hindsight optimum."""
    lines = [
        "| scenario | status | cycles | closed loop kJ | hindsight kJ | ratio | travel s | "
        "distance m | min gap m | min margin m | violations |",
        "|" + "---|" * 11,
    ]

    def f(x: Any, fmt: str) -> str:
        return "–" if x is None else format(x, fmt)

    for r in results:
        hc = r.hindsight_cost
        lines.append(
            f"| {r.scenario} | {r.status} | {len(r.cycles)} | "
            f"{f(r.energy / 1e3 if r.executed.actions else None, '.2f')} | "
            f"{f(hc / 1e3 if hc is not None else None, '.2f')} | {f(r.ratio, '.4f')} | "
            f"{r.travel_time:.0f} | {r.distance:.1f} | {f(r.min_gap, '.2f')} | "
            f"{f(r.min_margin, '.2f')} | {len(r.violations)} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")

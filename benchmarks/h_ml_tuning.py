"""h_ML against weighted A* on a *validation* seed range, for tuning checkpoints.

The scenarios of ``benchmarks/heuristics.py`` (seeds from 900 000 000) are the held-out test
set; choices about training (loss, quantile, data size, model size) are made on another range
(default: seeds from 700 000 000; the dataset uses seed 1 and its own derived seeds), so that
the benchmark stays an honest test. Per epsilon: total expansions and wall time of weighted A*
and of h_ML (one or more checkpoints side by side; wall time excludes the anchor tables, which
both share, and includes h_ML's situation tables). The scenarios are chosen as the benchmark
chooses its own (traffic and a finite C*); the realized cost is checked by the benchmark.

    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor dp --checkpoint a.json --checkpoint b.json
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --repeat 3   # steadier wall times
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --no-incumbent-too  # rule's effect
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor dp --toggle-rollout  # rollout's effect
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor dp --cleanup 0 --cleanup 0.5
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor dp --probe 0 --probe 64

Besides the totals it prints, per epsilon, the share of the expansions spent in the three
largest scenarios and on how many scenarios h_ML expands fewer / more nodes than weighted A*:
a few scenarios carry most of the totals, so a change that moves the totals may have changed
only them.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.heuristics import EPSILONS, hold_warm_memos, prepare  # noqa: E402
from sbomp.learning.heuristic import (  # noqa: E402
    load_checkpoint,
    plan_with_learned_heuristic,
    warm_up,
)
from sbomp.learning.search_config import presets_for  # noqa: E402
from sbomp.planner import PlanningInstance  # noqa: E402
from sbomp.suite import builtin_scenarios, random_scenario  # noqa: E402

VALIDATION_SEED_BASE = 700_000_000


def validation_scenarios(n: int, seed_base: int) -> list[Any]:
    """The first n seeds from seed_base whose scenario has traffic and a plan (finite C*)."""
    out: list[Any] = []
    seed = seed_base
    while len(out) < n:
        sc = random_scenario(seed, small=False)
        seed += 1
        if sc.others and math.isfinite(PlanningInstance(sc).oracle()[1]):
            out.append(sc)
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--anchor", choices=("dp", "st"), default="st")
    p.add_argument("--scenarios", type=int, default=200)
    p.add_argument("--seed-base", type=int, default=VALIDATION_SEED_BASE)
    p.add_argument("--checkpoint", action="append", default=None, help="repeatable")
    p.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="runs per plan; the least wall time counts (timings on a shared machine vary by "
        "up to a fifth between whole runs)",
    )
    p.add_argument(
        "--no-incumbent-too",
        action="store_true",
        help="add rows of h_ML without the incumbent rule (CONVENTIONS 20)",
    )
    p.add_argument(
        "--toggle-rollout",
        action="store_true",
        help="add rows of h_ML with the learned rollout (sbomp.learning.rollout) toggled: off "
        "(-roll) where the anchor's preset runs it, on (+roll) where it does not",
    )
    p.add_argument(
        "--cleanup",
        type=float,
        action="append",
        default=None,
        help="share of cleanup expansions in the incumbent rule's search, in [0, 1] "
        "(repeatable: rows side by side; default the anchor's preset; 0 none)",
    )
    p.add_argument(
        "--probe",
        type=int,
        action="append",
        default=None,
        help="m of the walk probes, every m-th cleanup expansion, >= 0 (repeatable: rows side "
        "by side; default the anchor's preset; 0 none)",
    )
    p.add_argument(
        "--oracle",
        action="store_true",
        help="also run the anchor alone and the clamped oracle, and print each h_ML row's "
        "share of the oracle's reduction in expansions (the benchmark's >= 70 %% target)",
    )
    return p


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = _parser()
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat: must be >= 1, got {args.repeat}")
    if any(not 0.0 <= c <= 1.0 for c in args.cleanup or []):
        p.error("--cleanup: must lie in [0, 1]")
    if any(m < 0 for m in args.probe or []):
        p.error("--probe: must be >= 0")
    return args


class Run(NamedTuple):
    """One h_ML row: its name, checkpoint and the options of plan_with_learned_heuristic
    (None: the anchor's preset)."""

    name: str
    checkpoint: str | None
    incumbent: bool
    cleanup: float | None
    rollout: bool | None
    probe: int | None


def _runs(args: argparse.Namespace, ckpts: list[str | None]) -> list[Run]:
    """Every h_ML row: each checkpoint with every combination of the repeatable options, then
    the --toggle-rollout and --no-incumbent-too copies; a name given twice gets ``#2``..."""
    short = [Path(c).name if c else "shipped" for c in ckpts]
    if len(set(short)) < len(short):  # the same file name twice: say which is which
        short = [f"{q + 1}:{s}" for q, s in enumerate(short)]
    cls: list[float | None] = list(args.cleanup or [None])
    probes: list[int | None] = list(args.probe or [None])
    runs = [
        Run(
            f"h_ML {s}"
            + (f" cl {cl:g}" if cl is not None else "")
            + (f" probe {pb}" if pb is not None else ""),
            ck,
            True,
            cl,
            None,
            pb,
        )
        for s, ck in zip(short, ckpts, strict=True)
        for cl in cls
        for pb in probes
    ]
    if args.toggle_rollout:
        on = not presets_for(None)[args.anchor].rollout
        tag = "+roll" if on else "-roll"
        runs += [r._replace(name=f"{r.name} {tag}", rollout=on) for r in runs]
    if args.no_incumbent_too:
        runs += [r._replace(name=f"{r.name} -inc", incumbent=False) for r in runs]
    seen: dict[str, int] = {}
    for q, r in enumerate(runs):  # (a row asked for twice is run twice, under its own name)
        seen[r.name] = seen.get(r.name, 0) + 1
        if seen[r.name] > 1:
            runs[q] = r._replace(name=f"{r.name} #{seen[r.name]}")
    return runs


@dataclass
class Totals:
    """Per (row name, epsilon): expansions and wall time [s] of every scenario; per row the
    largest cost / (eps C*); with --oracle the clamped oracle's expansions per epsilon and the
    anchor's alone."""

    names: list[str]
    exp: dict[tuple[str, float], list[int]]
    wall: dict[tuple[str, float], list[float]]
    worst: dict[str, float]
    oracle_exp: dict[float, int]
    anchor_exp: int = 0

    @classmethod
    def empty(cls, names: list[str]) -> Totals:
        return cls(
            names,
            {(n, e): [] for n in names for e in EPSILONS},
            {(n, e): [] for n in names for e in EPSILONS},
            {n: 0.0 for n in names},
            {e: 0 for e in EPSILONS},
        )


def _measure(args: argparse.Namespace, runs: list[Run], scen: list[Any], rep: Any) -> Totals:
    """Weighted A* and every h_ML row on every scenario and epsilon (progress on stderr)."""
    tot = Totals.empty(["weighted"] + [r.name for r in runs])
    n_rep = args.repeat
    t0 = time.perf_counter()
    for q, sc in enumerate(scen):
        inst = PlanningInstance(sc)
        prepare(inst, rep)
        if args.oracle:
            tot.anchor_exp += int(inst.plan(args.anchor).stats["expanded"])
        anchor_s = inst.heuristic_build_seconds("weighted", args.anchor)
        for e in EPSILONS:
            best = math.inf
            for _ in range(n_rep):
                t = time.perf_counter()
                w = inst.plan("weighted", epsilon=e, anchor=args.anchor)
                best = min(best, time.perf_counter() - t)
            tot.exp[("weighted", e)].append(int(w.stats["expanded"]))
            tot.wall[("weighted", e)].append(best)
            c_star = inst.oracle()[1]
            tot.worst["weighted"] = max(tot.worst["weighted"], w.cost / c_star / e)
            if args.oracle:
                o = inst.plan("clamped-oracle", epsilon=e, anchor=args.anchor)
                tot.oracle_exp[e] += int(o.stats["expanded"])
            for r in runs:
                best = math.inf
                for _ in range(n_rep):
                    m = plan_with_learned_heuristic(
                        inst,
                        checkpoint=r.checkpoint,
                        epsilon=e,
                        anchor=args.anchor,
                        incumbent=r.incumbent,
                        cleanup=r.cleanup,
                        rollout=r.rollout,
                        probe_every=r.probe,
                    )
                    secs = m.stats["wall_seconds"] + m.stats["table_seconds"] - anchor_s
                    best = min(best, secs)
                tot.exp[(r.name, e)].append(int(m.stats["expanded"]))
                tot.wall[(r.name, e)].append(best)
                tot.worst[r.name] = max(tot.worst[r.name], m.cost / c_star / e)
        sys.stderr.write(f"\r{q + 1}/{len(scen)} scenarios  {time.perf_counter() - t0:6.1f}s")
    sys.stderr.write("\n")
    return tot


def _print_totals(args: argparse.Namespace, n_scen: int, tot: Totals) -> None:
    """Per row and epsilon: total expansions and wall time; the largest cost / (eps C*); with
    --oracle each row's share of the oracle's reduction."""
    names, exp = tot.names, tot.exp
    print(
        f"anchor {args.anchor}, {n_scen} scenarios from seed {args.seed_base}"
        + (f", wall time the least of {args.repeat} runs per plan" if args.repeat > 1 else "")
    )
    print(f"{'':24s}" + "".join(f"{f'eps {e:g}':>22s}" for e in EPSILONS))
    for n in names:
        cells = "".join(f"{sum(exp[(n, e)]):>12d} {sum(tot.wall[(n, e)]):8.3f}s" for e in EPSILONS)
        print(f"{n:24s}{cells}")
    print(
        "largest cost / (eps C*), all epsilons: "
        + ", ".join(f"{n} {tot.worst[n]:.4f}" for n in names)
    )
    if args.oracle:
        print(
            f"\nh_{args.anchor.upper()} alone {tot.anchor_exp} expansions; clamped oracle "
            + " / ".join(str(tot.oracle_exp[e]) for e in EPSILONS)
            + "; share of the oracle's reduction (>= 70 % wanted; nan: the oracle has none)"
        )
        for n in names[1:]:
            cells = ""
            for e in EPSILONS:
                gain = tot.anchor_exp - tot.oracle_exp[e]
                share = (tot.anchor_exp - sum(exp[(n, e)])) / gain if gain > 0 else math.nan
                cells += f"{share:>22.1%}"
            print(f"{n:24s}{cells}")


def _print_concentration(tot: Totals) -> None:
    """Totals over a few hundred scenarios are dominated by a handful of them: say how much,
    and on how many scenarios each row beats weighted A*."""
    print("\nshare of the expansions in the 3 largest scenarios; scenarios with fewer / more")
    print("expansions than weighted A*")
    for n in tot.names:
        cells = ""
        for e in EPSILONS:
            x = np.asarray(tot.exp[(n, e)])
            share = np.sort(x)[-3:].sum() / max(x.sum(), 1)
            if n == "weighted":
                cells += f"{share:>21.0%} "
                continue
            w_x = np.asarray(tot.exp[("weighted", e)])
            cells += f"{share:>9.0%} {int((x < w_x).sum()):>5d}/{int((x > w_x).sum()):<5d} "
        print(f"{n:24s}{cells}")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    ckpts: list[str | None] = list(args.checkpoint or [None])
    warnings.simplefilter("ignore")
    hold_warm_memos()
    rep = load_checkpoint(ckpts[0]).representation
    warm = PlanningInstance(builtin_scenarios()[4])
    prepare(warm, rep)
    for ck in ckpts:
        warm_up(warm, ck, (args.anchor,))
    runs = _runs(args, ckpts)
    scen = validation_scenarios(args.scenarios, args.seed_base)
    tot = _measure(args, runs, scen, rep)
    _print_totals(args, len(scen), tot)
    _print_concentration(tot)
    return 0


if __name__ == "__main__":
    sys.exit(main())

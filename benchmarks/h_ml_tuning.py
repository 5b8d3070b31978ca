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
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --inflation 0 --inflation 0.5
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor dp --cleanup 0 --cleanup 0.5
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --inherit 0 --inherit 1 --oracle
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --prelude 0 --prelude 32
    .venv/bin/python benchmarks/h_ml_tuning.py --anchor st --stall 0:0 --stall 16:1.15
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
from pathlib import Path
from typing import Any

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


def _stall(text: str) -> tuple[int, float]:
    """``--stall N:R``: (N >= 0 expansions, ratio R >= 1; N = 0: none)."""
    try:
        n_text, r_text = text.split(":")
        n, r = int(n_text), float(r_text)
        if n < 0 or (n > 0 and not r >= 1.0):
            raise ValueError(text)
        return n, r
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected N:R, N >= 0, R >= 1, got {text!r}") from e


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


def main(argv: list[str] | None = None) -> int:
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
        "--inflation",
        type=float,
        action="append",
        default=None,
        help="lambda of the model's inflation (repeatable: rows side by side; default the "
        "anchor's preset)",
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
        "--inherit",
        type=float,
        action="append",
        default=None,
        help="beta in [0, 1] of the deferred nodes' key inheritance (repeatable: rows side "
        "by side; default the anchor's preset inherit_from; 0 none)",
    )
    p.add_argument(
        "--prelude",
        type=int,
        action="append",
        default=None,
        help="expansion budget of the model-free prelude, >= 0 (repeatable: rows side by "
        "side; default the anchor's preset; 0 none)",
    )
    p.add_argument(
        "--stall",
        type=_stall,
        action="append",
        default=None,
        help="the prelude's early hand-over N:R, after N expansions with an incumbent above "
        "R eps LB (repeatable: rows side by side; default the preset prelude_stall; 0:0 none)",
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
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat: must be >= 1, got {args.repeat}")
    if any(not 0.0 <= c <= 1.0 for c in args.cleanup or []):
        p.error("--cleanup: must lie in [0, 1]")
    if any(not 0.0 <= b <= 1.0 for b in args.inherit or []):
        p.error("--inherit: must lie in [0, 1]")
    if any(k < 0 for k in args.prelude or []):
        p.error("--prelude: must be >= 0")
    if any(m < 0 for m in args.probe or []):
        p.error("--probe: must be >= 0")
    ckpts: list[str | None] = list(args.checkpoint or [None])
    warnings.simplefilter("ignore")
    hold_warm_memos()
    rep = load_checkpoint(ckpts[0]).representation
    warm = PlanningInstance(builtin_scenarios()[4])
    prepare(warm, rep)
    for ck in ckpts:
        warm_up(warm, ck, (args.anchor,))
    short = [Path(c).name if c else "shipped" for c in ckpts]
    if len(set(short)) < len(short):  # the same file name twice: say which is which
        short = [f"{q + 1}:{s}" for q, s in enumerate(short)]
    lams: list[float | None] = list(args.inflation or [None])
    cls: list[float | None] = list(args.cleanup or [None])
    ihs: list[float | None] = list(args.inherit or [None])
    pres: list[int | None] = list(args.prelude or [None])
    stalls: list[tuple[int, float] | None] = list(args.stall or [None])
    probes: list[int | None] = list(args.probe or [None])
    runs = [
        (
            f"h_ML {s}"
            + (f" lam {lam:g}" if lam is not None else "")
            + (f" cl {cl:g}" if cl is not None else "")
            + (f" in {ih:g}" if ih is not None else "")
            + (f" pre {pr}" if pr is not None else "")
            + (f" stall {st[0]}:{st[1]:g}" if st is not None else "")
            + (f" probe {pb}" if pb is not None else ""),
            ck,
            True,
            lam,
            cl,
            ih,
            None,
            pr,
            st,
            pb,
        )
        for s, ck in zip(short, ckpts, strict=True)
        for lam in lams
        for cl in cls
        for ih in ihs
        for pr in pres
        for st in stalls
        for pb in probes
    ]
    if args.toggle_rollout:
        on = not presets_for(None)[args.anchor].rollout
        tag = "+roll" if on else "-roll"
        runs += [
            (f"{n} {tag}", ck, inc, lam, cl, ih, on, pr, st, pb)
            for n, ck, inc, lam, cl, ih, _, pr, st, pb in runs
        ]
    if args.no_incumbent_too:
        runs += [
            (f"{n} -inc", ck, False, lam, cl, ih, ro, pr, st, pb)
            for n, ck, _, lam, cl, ih, ro, pr, st, pb in runs
        ]
    seen: dict[str, int] = {}
    for q, r in enumerate(runs):  # (a row asked for twice is run twice, under its own name)
        seen[r[0]] = seen.get(r[0], 0) + 1
        if seen[r[0]] > 1:
            runs[q] = (f"{r[0]} #{seen[r[0]]}",) + r[1:]
    names = ["weighted"] + [r[0] for r in runs]
    worst = {n: 0.0 for n in names}  # the largest cost / C*
    n_rep = args.repeat
    # per (method, eps): expansions and wall time [s] of every scenario
    exp: dict[tuple[str, float], list[int]] = {(n, e): [] for n in names for e in EPSILONS}
    wall: dict[tuple[str, float], list[float]] = {(n, e): [] for n in names for e in EPSILONS}
    oracle_exp = {e: 0 for e in EPSILONS}  # (with --oracle) the clamped oracle's expansions
    anchor_exp = 0  # and the anchor's alone
    scen = validation_scenarios(args.scenarios, args.seed_base)
    t0 = time.perf_counter()
    for q, sc in enumerate(scen):
        inst = PlanningInstance(sc)
        prepare(inst, rep)
        if args.oracle:
            anchor_exp += int(inst.plan(args.anchor).stats["expanded"])
        anchor_s = inst.heuristic_build_seconds("weighted", args.anchor)
        for e in EPSILONS:
            best = math.inf
            for _ in range(n_rep):
                t = time.perf_counter()
                w = inst.plan("weighted", epsilon=e, anchor=args.anchor)
                best = min(best, time.perf_counter() - t)
            exp[("weighted", e)].append(int(w.stats["expanded"]))
            wall[("weighted", e)].append(best)
            c_star = inst.oracle()[1]
            worst["weighted"] = max(worst["weighted"], w.cost / c_star / e)
            if args.oracle:
                o = inst.plan("clamped-oracle", epsilon=e, anchor=args.anchor)
                oracle_exp[e] += int(o.stats["expanded"])
            for name, ck, inc, lam, cl, ih, ro, pr, st, pb in runs:
                best = math.inf
                for _ in range(n_rep):
                    m = plan_with_learned_heuristic(
                        inst,
                        checkpoint=ck,
                        epsilon=e,
                        anchor=args.anchor,
                        incumbent=inc,
                        inflation=lam,
                        cleanup=cl,
                        inherit=ih,
                        rollout=ro,
                        prelude=pr,
                        stall=st,
                        probe_every=pb,
                    )
                    secs = m.stats["wall_seconds"] + m.stats["table_seconds"] - anchor_s
                    best = min(best, secs)
                exp[(name, e)].append(int(m.stats["expanded"]))
                wall[(name, e)].append(best)
                worst[name] = max(worst[name], m.cost / c_star / e)
        sys.stderr.write(f"\r{q + 1}/{len(scen)} scenarios  {time.perf_counter() - t0:6.1f}s")
    sys.stderr.write("\n")
    print(
        f"anchor {args.anchor}, {len(scen)} scenarios from seed {args.seed_base}"
        + (f", wall time the least of {n_rep} runs per plan" if n_rep > 1 else "")
    )
    print(f"{'':24s}" + "".join(f"{f'eps {e:g}':>22s}" for e in EPSILONS))
    for n in names:
        cells = "".join(f"{sum(exp[(n, e)]):>12d} {sum(wall[(n, e)]):8.3f}s" for e in EPSILONS)
        print(f"{n:24s}{cells}")
    print(
        "largest cost / (eps C*), all epsilons: " + ", ".join(f"{n} {worst[n]:.4f}" for n in names)
    )
    if args.oracle:
        print(
            f"\nh_{args.anchor.upper()} alone {anchor_exp} expansions; clamped oracle "
            + " / ".join(str(oracle_exp[e]) for e in EPSILONS)
            + "; share of the oracle's reduction (>= 70 % wanted; nan: the oracle has none)"
        )
        for n in names[1:]:
            cells = ""
            for e in EPSILONS:
                gain = anchor_exp - oracle_exp[e]
                share = (anchor_exp - sum(exp[(n, e)])) / gain if gain > 0 else math.nan
                cells += f"{share:>22.1%}"
            print(f"{n:24s}{cells}")
    # totals over a few hundred scenarios are dominated by a handful of them: say how much,
    # and on how many scenarios each checkpoint beats weighted A*
    print("\nshare of the expansions in the 3 largest scenarios; scenarios with fewer / more")
    print("expansions than weighted A*")
    for n in names:
        cells = ""
        for e in EPSILONS:
            x = np.asarray(exp[(n, e)])
            share = np.sort(x)[-3:].sum() / max(x.sum(), 1)
            if n == "weighted":
                cells += f"{share:>21.0%} "
                continue
            w_x = np.asarray(exp[("weighted", e)])
            cells += f"{share:>9.0%} {int((x < w_x).sum()):>5d}/{int((x > w_x).sum()):<5d} "
        print(f"{n:24s}{cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

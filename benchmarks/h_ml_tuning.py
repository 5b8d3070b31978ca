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
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.heuristics import EPSILONS, prepare  # noqa: E402
from sbomp.learning.heuristic import load_checkpoint, plan_with_learned_heuristic  # noqa: E402
from sbomp.planner import PlanningInstance  # noqa: E402
from sbomp.suite import builtin_scenarios, random_scenario  # noqa: E402

VALIDATION_SEED_BASE = 700_000_000


def validation_scenarios(n: int, seed_base: int) -> list[Any]:
    """The first n seeds from seed_base whose scenario has traffic and a plan (finite C*)."""
    out = []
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
    args = p.parse_args(argv)
    ckpts = args.checkpoint or [None]
    warnings.simplefilter("ignore")
    rep = load_checkpoint(ckpts[0]).representation
    warm = PlanningInstance(builtin_scenarios()[4])
    prepare(warm, rep)
    for ck in ckpts:
        plan_with_learned_heuristic(warm, checkpoint=ck, epsilon=1.1, anchor=args.anchor)
    names = ["weighted"] + [f"h_ML {Path(c).name if c else 'shipped'}" for c in ckpts]
    tot = {(n, e): [0, 0.0] for n in names for e in EPSILONS}
    scen = validation_scenarios(args.scenarios, args.seed_base)
    t0 = time.perf_counter()
    for q, sc in enumerate(scen):
        inst = PlanningInstance(sc)
        prepare(inst, rep)
        anchor_s = inst.heuristic_build_seconds("weighted", args.anchor)
        for e in EPSILONS:
            t = time.perf_counter()
            w = inst.plan("weighted", epsilon=e, anchor=args.anchor)
            tw = time.perf_counter() - t
            tot[("weighted", e)][0] += w.stats["expanded"]
            tot[("weighted", e)][1] += tw
            for name, ck in zip(names[1:], ckpts, strict=True):
                m = plan_with_learned_heuristic(inst, checkpoint=ck, epsilon=e, anchor=args.anchor)
                tot[(name, e)][0] += m.stats["expanded"]
                tot[(name, e)][1] += m.stats["wall_seconds"] + m.stats["table_seconds"] - anchor_s
        sys.stderr.write(f"\r{q + 1}/{len(scen)} scenarios  {time.perf_counter() - t0:6.1f}s")
    sys.stderr.write("\n")
    print(f"anchor {args.anchor}, {len(scen)} scenarios from seed {args.seed_base}")
    print(f"{'':24s}" + "".join(f"{f'eps {e:g}':>22s}" for e in EPSILONS))
    for n in names:
        cells = "".join(f"{tot[(n, e)][0]:>12d} {tot[(n, e)][1]:8.3f}s" for e in EPSILONS)
        print(f"{n:24s}{cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Heuristics side by side: h_DP, h_MB, h_ST, weighted A*, h_ML and the clamped oracle.

One run over held-out random scenarios with traffic (default lattice; seeds never used for
training: ``900_000_000 + n``) and over the built-in suite. For each heuristic: total and
median expansions, wall time split into table build (the tables that heuristic needs: h_DP,
h_MB, h_ST, h_*, h_ML's situation grid, the clamped tables), inference (h_ML's model) and
search, and the realized cost / C*. Then the issue's targets per anchor and epsilon:
h_ML needs fewer expansions and less total wall time than weighted A* at the same epsilon,
reaches >= 70 % of the clamped oracle's reduction in total expansions relative to its anchor,
and never costs more than epsilon C*.

Order of the runs (``--order``): most plans take 0.1-1 ms, so what ran just before a plan
weighs on its wall time (code and data caches). ``method-major`` (default) prepares a chunk
of ``--chunk`` instances (every table built, as charged), then runs each method over the
whole chunk before the next method, as a planner that uses one heuristic does: its code stays
warm, every instance's data is cold. ``interleaved`` runs all methods on one instance before
the next (chunk of 1), in the order listed: every plan then runs after another method's, and
that predecessor is always the same one. That is a bias: weighted A* always follows the clamped
oracle of the previous epsilon, which runs the same kernel specialisation and the same Python
path (``plan``, ``search``, ``plan_of_result``), so its code is warm, while h_ML follows weighted
A* and reloads its own. ``shuffled`` runs all methods per instance too, in an order drawn afresh
for each instance (seeded: ``--order-seed``), so that no method has a fixed predecessor; but 19
of the 27 methods run the array-table A* kernel and its Python path, so a plan of that family
follows one of its own family with odds 18 in 26, and an h_ML plan (8 of the 27) another h_ML
plan with odds 7 in 26. ``flushed`` is the fair
cold order: all methods per instance in the listed order, and before every plan the caches are
flushed (``--flush-mib`` MiB read and written, twice this machine's 32 MiB last-level cache), so
that every plan starts with none of its code or data cached, as a planner in a vehicle does when
the rest of the stack ran between two planning cycles.

    .venv/bin/python benchmarks/heuristics.py                  # 200 random + built-in suite
    .venv/bin/python benchmarks/heuristics.py --scenarios 20   # quick look
    .venv/bin/python benchmarks/heuristics.py --order interleaved
    .venv/bin/python benchmarks/heuristics.py --order shuffled
    .venv/bin/python benchmarks/heuristics.py --order flushed
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sbomp.learning.features import MEMO_POOL  # noqa: E402
from sbomp.learning.heuristic import (  # noqa: E402
    build_situation_tables,
    load_checkpoint,
    plan_with_learned_heuristic,
    situation_key,
    situation_of,
    warm_up,
)
from sbomp.learning.representation import RepresentationConfig  # noqa: E402
from sbomp.planner import PlanningInstance  # noqa: E402
from sbomp.suite import builtin_scenarios, random_scenario  # noqa: E402

SEED_BASE = 900_000_000
EPSILONS = (1.05, 1.1, 1.25, 1.5)
ANCHOR_TABLES = {"dp": ("dp",), "st": ("dp", "st")}


def methods(epsilons: tuple[float, ...]) -> list[tuple[str, str, str, float]]:
    """(label, kind, anchor, epsilon) of every heuristic compared."""
    out = [("h_DP", "dp", "dp", 1.0), ("h_MB", "mb", "dp", 1.0), ("h_ST", "st", "st", 1.0)]
    for anchor in ("dp", "st"):
        for eps in epsilons:
            a = anchor.upper()
            out.append((f"w{eps:g}*h_{a}", "weighted", anchor, eps))
            out.append((f"h_ML[{a}] {eps:g}", "ml", anchor, eps))
            out.append((f"oracle[{a}] {eps:g}", "clamped-oracle", anchor, eps))
    return out


def run_one(
    inst: PlanningInstance, kind: str, anchor: str, eps: float, ckpt: str | None, c_star: float
) -> dict[str, float]:
    """One plan. Every table it needs was built before (``prepare``) and its build time is
    charged in ``build``; ``search`` is the rest of the call's wall time (kernel and Python
    bookkeeping alike), less h_ML's model evaluations, which are ``inference``."""
    with gc_paused():
        return _run_one(inst, kind, anchor, eps, ckpt, c_star)


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for one timed plan, as ``timeit`` times: a full
    collection, which an allocation may set off, takes 56-61 ms in this process after the
    warm-up and a prepared chunk (116 019 objects tracked, most of them numba's) and would be
    charged to whichever plan set it off. :func:`bench` collects between chunks instead."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _run_one(
    inst: PlanningInstance,
    kind: str,
    anchor: str,
    eps: float,
    ckpt: str | None,
    c_star: float,
) -> dict[str, float]:
    b = inst.build_seconds
    if kind == "ml":
        plan = plan_with_learned_heuristic(inst, checkpoint=ckpt, epsilon=eps, anchor=anchor)
        build = plan.stats["table_seconds"]
        infer = plan.stats["inference_seconds"]
        search = max(plan.stats["wall_seconds"] - infer, 0.0)
    else:
        t = time.perf_counter()
        plan = inst.plan(kind, epsilon=eps, anchor=anchor)
        search = time.perf_counter() - t
        infer = 0.0
        names = {
            "dp": ("dp",),
            "mb": ("dp", "mb"),
            "st": ("dp", "st"),
            "weighted": ANCHOR_TABLES[anchor],
            "clamped-oracle": ANCHOR_TABLES[anchor] + ("oracle",),
        }[kind]
        build = sum(b[n] for n in names)
        if kind == "clamped-oracle":  # clamping happens inside plan(), outside the kernel
            clamp = max(search - plan.stats["seconds"], 0.0)
            build += clamp
            search -= clamp
    ratio = plan.cost / c_star if math.isfinite(c_star) and c_star > 0 else math.nan
    if math.isinf(c_star):
        ratio = 1.0 if plan.status == "infeasible" else math.inf
    return {
        "expanded": float(plan.stats["expanded"]),
        "build": build,
        "inference": infer,
        "search": search,
        "total": build + infer + search,
        "ratio": ratio,
        "certified": float(plan.stats.get("certified_start", 0)),
        "incumbent": float(plan.stats.get("incumbent", 0)),
        "rollout": float(plan.stats.get("rollout", 0)),
    }


class CacheFlush:
    """Evicts the CPU caches (code and data alike: the last-level cache is unified) by reading
    and writing ``mib`` MiB, outside any timed region (the ``flushed`` order)."""

    def __init__(self, mib: int) -> None:
        self.buffer = np.zeros(mib << 17)  # float64: 128 Ki per MiB

    def __call__(self) -> None:
        np.add(self.buffer, 1.0, out=self.buffer)  # (a read-modify-write of every line)


def held_out(n: int) -> list[Any]:
    """The first n seeds from SEED_BASE whose scenario has traffic and a plan."""
    out: list[Any] = []
    seed = SEED_BASE
    while len(out) < n:
        sc = random_scenario(seed, small=False)
        seed += 1
        if not sc.others:
            continue
        inst = PlanningInstance(sc)
        if not math.isfinite(inst.oracle()[1]):
            continue
        out.append(sc)
    return out


def prepare(inst: PlanningInstance, rep: RepresentationConfig) -> None:
    """Build every table of the instance once (each plan is charged the ones it uses) and map
    every page of the reusable memory the plans use (the instance's state index, allocated
    here, which every search reads, and the three memos an h_ML plan takes from
    ``MEMO_POOL``). Without the mapping, the first search of each kind on an instance pays page
    faults for the pages it touches first, a few microseconds each (up to 2 ms for an h_ML
    plan on a built-in scenario, 470 faults; weighted A* on the index likewise), charged to
    whichever method happens to run first: plans are timed warm."""
    inst.free_cost_to_go()
    inst.model_based()
    inst.spatiotemporal()
    situation_of(inst, rep)
    inst.warm_state_index()
    MEMO_POOL.reserve(inst.shape, 3)


#: what MEMO_POOL may hold during a benchmark [bytes]: the memos of every shape a chunk needs
BENCH_POOL_BYTES = 4 << 30


def hold_warm_memos() -> None:
    """Let MEMO_POOL hold the memos of a whole chunk of instances (:data:`BENCH_POOL_BYTES`
    instead of the planner's 256 MiB). Instances of a few sizes take turns here, where a
    planner replanning one scene meets one size: with the planner's bound a plan that needs a
    memo of a size just evicted maps a fresh one, and handing it back evicts another, whose
    unmapping (10 ms for a written 85 MB memo) falls inside that plan's time."""
    MEMO_POOL.max_bytes = max(MEMO_POOL.max_bytes, BENCH_POOL_BYTES)


def warm_situation_seconds(inst: PlanningInstance, rep: RepresentationConfig) -> float:
    """Seconds to build the situation tables again, with the caches warm (not kept)."""
    t = time.perf_counter()
    build_situation_tables(inst, rep)
    return time.perf_counter() - t


@dataclass(frozen=True)
class RunOrder:
    """The order of the runs (module docstring): ``order`` (method-major, interleaved,
    shuffled, flushed), ``chunk`` instances per chunk (method-major), ``seed`` of the
    shuffled order, ``flush_mib`` MiB the flushed order reads and writes before every plan."""

    order: str = "method-major"
    chunk: int = 10
    seed: int = 0
    flush_mib: int = 64

    def note(self) -> str:
        """What the order line says of the options that apply to ``order``."""
        return {
            "method-major": f", chunks of {self.chunk} instances",
            "shuffled": f", drawn per instance (seed {self.seed})",
            "flushed": f", {self.flush_mib} MiB read and written before every plan",
        }.get(self.order, "")


def bench(
    scenarios: list[Any],
    ms: list[tuple[str, str, str, float]],
    ckpt: str | None,
    rep: RepresentationConfig,
    label: str,
    order: RunOrder = RunOrder(),  # noqa: B008 - frozen
) -> tuple[dict[str, dict[str, list[float]]], dict[str, list[float]]]:
    """Per method, per scenario numbers (in the scenarios' order); and the situation tables'
    build time as charged (``cold``: built in ``prepare`` right after the h_ST tables) and
    rebuilt warm. ``order``: the order of the runs (:class:`RunOrder`)."""
    res: dict[str, dict[str, list[float]]] = {m[0]: {} for m in ms}
    sit: dict[str, list[float]] = {"cold": [], "warm": []}
    step = max(order.chunk, 1) if order.order == "method-major" else 1
    rng = np.random.default_rng(order.seed)
    flush = CacheFlush(order.flush_mib) if order.order == "flushed" else None
    t0 = time.perf_counter()
    for start in range(0, len(scenarios), step):
        insts = []
        for sc in scenarios[start : start + step]:
            inst = PlanningInstance(sc)
            prepare(inst, rep)
            sit["cold"].append(inst.build_seconds[situation_key(rep)])
            sit["warm"].append(warm_situation_seconds(inst, rep))
            insts.append((inst, inst.oracle()[1]))
        gc.collect()  # (the plans run with the collector paused: gc_paused)
        run_order = [ms[q] for q in rng.permutation(len(ms))] if order.order == "shuffled" else ms
        for m_label, kind, anchor, eps in run_order:
            for inst, c_star in insts:
                if flush is not None:
                    flush()
                r = run_one(inst, kind, anchor, eps, ckpt, c_star)
                for k, v in r.items():
                    res[m_label].setdefault(k, []).append(v)
        el = time.perf_counter() - t0
        done = start + len(insts)
        sys.stderr.write(f"\r{label}: {done}/{len(scenarios)} scenarios  {el:6.1f}s")
        sys.stderr.flush()
        del insts
    sys.stderr.write("\n")
    return res, sit


def situation_line(sit: dict[str, list[float]]) -> str:
    """Say what h_ML is charged for its situation tables, and what they cost warm."""
    return (
        f"h_ML's situation tables: {np.mean(sit['cold']) * 1e3:.3f} ms per instance as charged "
        "(built right after the h_ST tables; in the build s\n"
        "of every h_ML plan the start certificate does not settle), "
        f"{np.mean(sit['warm']) * 1e3:.3f} ms rebuilt warm; every search above is timed warm."
    )


def certificate_line(res: dict[str, dict[str, list[float]]], epsilons: tuple[float, ...]) -> str:
    """Per anchor and epsilon, how many h_ML plans the start certificate settled (no field, no
    search; CONVENTIONS 19 and, where U <= eps LB, 20), how many searches ended with the
    incumbent rule (CONVENTIONS 20) and how many plans are the learned rollout's (settled at
    the start or proven by the search; CONVENTIONS 23)."""
    parts = []
    for a in ("ST", "DP"):
        cert = [int(sum(res[f"h_ML[{a}] {e:g}"]["certified"])) for e in epsilons]
        inc = [int(sum(res[f"h_ML[{a}] {e:g}"]["incumbent"])) for e in epsilons]
        roll = [int(sum(res[f"h_ML[{a}] {e:g}"]["rollout"])) for e in epsilons]
        n = len(res[f"h_ML[{a}] {epsilons[0]:g}"]["certified"])
        parts.append(
            f"{a}: start certificate {'/'.join(map(str, cert))}, incumbent rule "
            f"{'/'.join(map(str, inc))}, rollout "
            f"{'/'.join(map(str, roll))} of {n}"
        )
    eps = "/".join(f"{e:g}" for e in epsilons)
    return f"h_ML plans settled (eps {eps}): " + "; ".join(parts)


def difference_table(res: dict[str, dict[str, list[float]]], epsilons: tuple[float, ...]) -> str:
    """Where h_ML's total wall time differs from weighted A*'s (same anchor and epsilon): the
    sum over instances of h_ML's total minus weighted A*'s [ms], split by how the h_ML plan
    ended (the start certificate, or a search: the learned search or the rollout), with the
    number of instances of each kind."""
    lines = [
        "h_ML minus weighted A*, total wall time [ms] (instances), by how the h_ML plan ended:",
        f"{'anchor':6s} {'eps':>5s} {'certificate':>17s} {'search':>17s}",
    ]
    for a in ("dp", "st"):
        for e in epsilons:
            ml, w = res[f"h_ML[{a.upper()}] {e:g}"], res[f"w{e:g}*h_{a.upper()}"]
            diff = (np.asarray(ml["total"]) - np.asarray(w["total"])) * 1e3
            cert = np.asarray(ml["certified"]) == 1
            cells = [f"{diff[g].sum():+10.2f} ({int(g.sum()):3d})" for g in (cert, ~cert)]
            lines.append(f"{a:6s} {e:5g} {cells[0]:>17s} {cells[1]:>17s}")
    return "\n".join(lines)


def table(res: dict[str, dict[str, list[float]]], title: str) -> str:
    lines = [
        title,
        f"{'heuristic':18s} {'expanded':>10s} {'median':>7s} {'build s':>8s} "
        f"{'infer s':>8s} {'search s':>8s} {'total s':>8s} {'cost/C* mean':>12s} "
        f"{'max':>7s}",
    ]
    for name, r in res.items():
        e = np.array(r["expanded"])
        ratio = np.array(r["ratio"])
        ok = np.isfinite(ratio)
        lines.append(
            f"{name:18s} {int(e.sum()):10d} {np.median(e):7.0f} {sum(r['build']):8.3f} "
            f"{sum(r['inference']):8.3f} {sum(r['search']):8.3f} {sum(r['total']):8.3f} "
            f"{ratio[ok].mean() if ok.any() else math.nan:12.5f} "
            f"{ratio[ok].max() if ok.any() else math.nan:7.4f}"
        )
    return "\n".join(lines)


def targets(res: dict[str, dict[str, list[float]]], epsilons: tuple[float, ...]) -> str:
    lines = [
        "targets (h_ML vs weighted A* and the clamped oracle, same anchor and epsilon):",
        f"{'anchor':6s} {'eps':>5s} {'exp<w':>6s} {'wall<w':>7s} {'of oracle gain':>15s} "
        f"{'>=70%':>6s} {'cost<=eps':>9s}",
    ]
    for anchor in ("dp", "st"):
        a = anchor.upper()
        base = sum(res[f"h_{a}"]["expanded"])
        for eps in epsilons:
            ml = res[f"h_ML[{a}] {eps:g}"]
            w = res[f"w{eps:g}*h_{a}"]
            co = res[f"oracle[{a}] {eps:g}"]
            gain_oracle = base - sum(co["expanded"])
            gain_ml = base - sum(ml["expanded"])
            frac = gain_ml / gain_oracle if gain_oracle > 0 else math.nan
            ratio = np.array(ml["ratio"])
            worst = np.nanmax(ratio) if np.isfinite(ratio).any() else 1.0
            lines.append(
                f"{anchor:6s} {eps:5g} {str(sum(ml['expanded']) < sum(w['expanded'])):>6s} "
                f"{str(sum(ml['total']) < sum(w['total'])):>7s} "
                f"{frac * 100:14.1f}% {str(frac >= 0.7) if gain_oracle > 0 else 'n/a':>6s} "
                f"{str(worst <= eps * (1 + 1e-9)):>9s}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=200, help="held-out random scenarios")
    p.add_argument("--checkpoint", default=None, help="h_ML checkpoint (default: shipped)")
    p.add_argument("--epsilons", default=",".join(f"{e:g}" for e in EPSILONS))
    p.add_argument("--no-builtin", action="store_true")
    p.add_argument("--json", default=None, help="write all per-scenario numbers here")
    p.add_argument(
        "--order",
        choices=("method-major", "interleaved", "shuffled", "flushed"),
        default="method-major",
        help="run each method over a chunk of instances (default), or all methods per "
        "instance: in the listed order, in one drawn per instance, or with the caches "
        "flushed before every plan",
    )
    p.add_argument("--order-seed", type=int, default=0, help="seed of the shuffled order")
    p.add_argument("--flush-mib", type=int, default=64, help="MiB the flushed order touches")
    p.add_argument("--chunk", type=int, default=10, help="instances per chunk (method-major)")
    args = p.parse_args(argv)
    if args.chunk < 1:
        p.error("--chunk: must be >= 1")
    if args.flush_mib < 1:
        p.error("--flush-mib: must be >= 1")
    epsilons = tuple(float(x) for x in args.epsilons.split(","))
    hold_warm_memos()
    ck = load_checkpoint(args.checkpoint)
    ms = methods(epsilons)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    # compile / load every kernel before timing
    warm = PlanningInstance(builtin_scenarios()[4])
    prepare(warm, ck.representation)
    warm.oracle()
    for _m, kind, anchor, eps in ms:
        run_one(warm, kind, anchor, eps, args.checkpoint, warm.oracle()[1])
    warm_up(warm, args.checkpoint)  # h_ML's search path too (the certificate settles `warm`)
    print(f"checkpoint {ck.path} (representation {ck.representation.hash()})")
    order = RunOrder(args.order, args.chunk, args.order_seed, args.flush_mib)
    print(f"order of the runs: {order.order}{order.note()}")
    scen = held_out(args.scenarios)
    groups = {
        f"held-out random scenarios with traffic (n={len(scen)}, seeds from {SEED_BASE})": scen
    }
    if not args.no_builtin:
        groups[f"built-in suite (n={len(builtin_scenarios())})"] = builtin_scenarios()
    out: dict[str, Any] = {}
    for title, scs in groups.items():
        res, sit = bench(scs, ms, args.checkpoint, ck.representation, title.split(" (")[0], order)
        out[title] = {**res, "situation tables": sit}
        print()
        print(table(res, title))
        print(situation_line(sit))
        print(certificate_line(res, epsilons))
        print(difference_table(res, epsilons))
        print()
        print(targets(res, epsilons))
    print(f"\nbenchmark wall time {time.perf_counter() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, allow_nan=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())

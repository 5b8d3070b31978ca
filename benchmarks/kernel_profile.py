"""Where a search's time goes, per compiled function: run plans under Linux ``perf``.

numba's machine code has no symbols that ``perf`` can read; this script compiles the kernels
afresh (a private, empty ``NUMBA_CACHE_DIR``: code loaded from numba's cache keeps no list of
its functions), runs the plans, and writes ``/tmp/perf-<pid>.map`` with the start of every
compiled function (each runs to the next one's start). ``perf report`` then names them.

    perf record -F 2000 -o /tmp/perf.data \\
        .venv/bin/python benchmarks/kernel_profile.py --seed 700000088 --heuristic ml-dp \\
        --epsilon 1.05 --repeat 30
    perf report -i /tmp/perf.data --no-children --sort dso,sym | grep JIT

(The first minute or so is compiling; ``--repeat`` makes the plans dominate the samples.)
This is how the reference-count overhead of README, Development was found: 32 % of weighted
A*'s samples were in ``NRT_incref`` / ``NRT_decref``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

if "NUMBA_CACHE_DIR" not in os.environ:  # before numba is imported
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="sbomp-profile-")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def write_perf_map() -> int:
    """Write ``/tmp/perf-<pid>.map`` for every function compiled so far by the sbomp kernels'
    dispatchers (and what they link in); returns the number of functions."""
    from numba.core.registry import CPUDispatcher

    starts: dict[int, str] = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("sbomp"):
            continue
        for obj in list(vars(mod).values()):
            if not isinstance(obj, CPUDispatcher):
                continue
            for cres in obj.overloads.values():
                lib = cres.library
                module = getattr(lib, "_final_module", None)
                names = (
                    [f.name for f in module.functions if not f.is_declaration]
                    if module is not None
                    else [cres.fndesc.llvm_func_name]
                )
                for fn in names:
                    try:
                        addr = lib.get_pointer_to_function(fn)
                    except Exception:  # noqa: BLE001 - a symbol the engine did not keep
                        continue
                    if addr:
                        starts[addr] = fn
    addrs = sorted(starts)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        for q, a in enumerate(addrs):
            size = min(addrs[q + 1] - a, 1 << 20) if q + 1 < len(addrs) else 4096
            fh.write(f"{a:x} {size:x} {starts[a][:200]}\n")
    return len(addrs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=700_000_088, help="random_scenario seed")
    p.add_argument(
        "--heuristic",
        default="ml-dp",
        help="ml-dp, ml-st, or a planner heuristic (weighted-dp, weighted-st, dp, st, mb)",
    )
    p.add_argument("--epsilon", type=float, default=1.05)
    p.add_argument("--repeat", type=int, default=30)
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    from sbomp.learning.heuristic import plan_with_learned_heuristic
    from sbomp.planner import PlanningInstance
    from sbomp.suite import random_scenario

    inst = PlanningInstance(random_scenario(args.seed, small=False))
    best = float("inf")
    for _ in range(max(args.repeat, 1)):
        t = time.perf_counter()
        if args.heuristic.startswith("ml-"):
            plan = plan_with_learned_heuristic(
                inst, epsilon=args.epsilon, anchor=args.heuristic[3:]
            )
        elif args.heuristic.startswith("weighted-"):
            plan = inst.plan("weighted", epsilon=args.epsilon, anchor=args.heuristic[9:])
        else:
            plan = inst.plan(args.heuristic)
        best = min(best, time.perf_counter() - t)
    n = write_perf_map()
    print(
        f"{args.heuristic} eps {args.epsilon}: {plan.stats['expanded']} expansions, best of "
        f"{args.repeat} {best * 1e3:.1f} ms; perf map with {n} functions"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Sweep benchmark: one dataset and one audit on every engine (``python benchmarks/sweep.py``).

Runs, in one process and one run, an exact-mode dataset of ``--scenarios`` (default 200, shards
of ``--per-shard`` scenarios, one task per shard) and an audit of ``--audit-scenarios``
(default 100, ``random:N:SEED``, one task per scenario) with ``--engine local`` and
``--engine dask`` (a local Dask cluster of single-threaded worker processes, started inside the
timed call) at 1 and 2 CPUs, then with ``--engine dask --address`` at 2 CPUs (engine ``dask@``:
a cluster started before the timed call, as a running cluster is used; its workers are fresh,
so they still import the package and load numba's cache inside the timed call), and prints one
table:

* wall [s]: the whole sweep, engine start-up and the workers' first import included;
* CPU-s: the tasks' CPU time on the workers (``SweepReport.cpu_seconds``: the process's CPU
  time of a local pool's worker, the task thread's on a Dask worker; sbomp.sweep.task_cpu_clock);
* overhead/task [ms]: (wall x CPUs - CPU-s) / tasks, the worker-slot time not spent computing
  (start-up, scheduling, transfers, idle tails; on a shared machine also the CPU other
  processes took);
* vs local: wall / the local pool's wall at the same CPUs (target at 2 CPUs: <= 1.15);
* identical: the outputs equal the first run's: every shard's content (arrays and attributes,
  ``dataset.shard_content``; the file bytes may differ, CONVENTIONS 41) or with timings
  dropped (audit row files).

The local engine at 1 CPU runs the tasks in the (warm) driver process; every other run starts
worker processes, which load numba's cache and import the planner first (a few seconds each:
part of their overhead, as it is for a user).

Then a projection of a 1 M-scenario dataset on a 64-CPU cluster from the scenarios per second per
CPU measured here with Dask at 2 CPUs (linear scaling: the tasks are independent and each
returns a few hundred bytes to the driver; the scheduler's ~1 ms per task is far below a
shard's seconds).

Use ``--scenarios 40 --audit-scenarios 20`` for a quick run; timings on a machine shared with
other work are noisy (the table says how many CPUs the machine has and its load average).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sbomp.learning.dataset import DatasetConfig, generate
from sbomp.sweep import EngineConfig
from verification.audit import AuditConfig, run_audit

RUNS = (("local", 1), ("dask", 1), ("local", 2), ("dask", 2), ("dask@", 2))


class _Engine:
    """The engine of one benchmark run: ``dask@`` starts a local cluster of ``cpus``
    single-threaded worker processes before the timed call and hands its address to the sweep
    (stopped after the run); the others are started by the sweep itself."""

    def __init__(self, engine: str, cpus: int) -> None:
        self.cluster: Any = None
        if engine != "dask@":
            self.cfg = EngineConfig(engine, workers=cpus)
            return
        import logging

        from distributed import LocalCluster

        self.cluster = LocalCluster(
            n_workers=cpus,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
        self.cfg = EngineConfig("dask", address=self.cluster.scheduler_address, workers=cpus)

    def __enter__(self) -> EngineConfig:
        return self.cfg

    def __exit__(self, *exc: object) -> None:
        if self.cluster is not None:
            self.cluster.close()


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if "seconds" not in k}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _dataset_bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("shard-*.h5"))}


def _digests(out: Path) -> dict[str, str]:
    from sbomp.learning.dataset import shard_content

    return {p.name: shard_content(p) for p in sorted(out.glob("shard-*.h5"))}


def _shard_differences(
    first: dict[str, bytes], content: dict[str, bytes], out: Path, root: Path
) -> list[str]:
    """The shards whose bytes differ from the first run's, each with 'content equal' or
    'content differs' (the decoded arrays and attributes)."""
    import numpy as np

    from sbomp.learning.dataset import read_shard

    ref = root / "dataset-local-1"
    notes = []
    for name in sorted(set(first) | set(content)):
        if first.get(name) == content.get(name):
            continue
        if name not in first or name not in content:
            notes.append(f"{name}: missing")
            continue
        a, b = read_shard(ref / name), read_shard(out / name)
        same = all(
            np.array_equal(a["nodes"][k], b["nodes"][k], equal_nan=True) for k in a["nodes"]
        ) and [s["attrs"] for s in a["scenarios"]] == [s["attrs"] for s in b["scenarios"]]
        notes.append(f"{name}: content {'equal' if same else 'differs'}")
    return notes


def _audit_rows(out: Path) -> dict[str, Any]:
    rows = {}
    for p in sorted((out / "rows").glob("*.json")):
        text = p.read_text().replace(str(out), "OUT")
        rows[p.name] = _strip(json.loads(text))
    return rows


def _row(kind: str, engine: str, cpus: int, wall: float, rep: dict[str, Any]) -> dict[str, Any]:
    tasks = max(int(rep["tasks"]), 1)
    return {
        "sweep": kind,
        "engine": engine,
        "cpus": cpus,
        "tasks": int(rep["tasks"]),
        "wall": wall,
        "cpu": float(rep["cpu_seconds"]),
        "overhead_ms": 1e3 * (wall * cpus - float(rep["cpu_seconds"])) / tasks,
        "retries": int(rep["retries"]),
        "failures": len(rep["failures"]),
    }


def bench_dataset(args: argparse.Namespace, root: Path) -> list[dict[str, Any]]:
    cfg = DatasetConfig(
        scenarios=args.scenarios, seed=args.seed, mode="exact", per_shard=args.per_shard
    )
    rows, first = [], None
    for engine, cpus in RUNS:
        out = root / f"dataset-{engine.strip('@')}{'-at' * ('@' in engine)}-{cpus}"
        with _Engine(engine, cpus) as eng:
            t = time.perf_counter()
            m = generate(cfg, out, engine=eng, progress=False)
            wall = time.perf_counter() - t
        row = _row("dataset", engine, cpus, wall, m["runs"][-1])
        content = _dataset_bytes(out)
        first = first or content
        # identical = equal content (every array and attribute: dataset.shard_content); the
        # HDF5 file bytes may differ (uninitialised library memory; CONVENTIONS 41)
        row["identical"] = _digests(out) == _digests(root / "dataset-local-1")
        if content != first:  # say which shards' bytes differ, and whether their content does
            row["differs"] = _shard_differences(first, content, out, root)
        rows.append(row)
        print(f"  dataset {engine} x{cpus}: {wall:.1f} s", file=sys.stderr)
    return rows


def bench_audit(args: argparse.Namespace, root: Path) -> list[dict[str, Any]]:
    cfg = AuditConfig(
        suite=f"random:{args.audit_scenarios}:{args.seed}",
        heuristics=tuple(args.heuristics),
        plots=False,
        max_seconds=60.0,
    )
    import dataclasses

    # the driver's kernels (the local engine at 1 CPU runs in the driver)
    warm = dataclasses.replace(cfg, suite=f"random:3:{args.seed + 1}", jobs=1)
    run_audit(warm, root / "audit-warm", progress=None)
    rows, first = [], None
    for engine, cpus in RUNS:
        out = root / f"audit-{engine.strip('@')}{'-at' * ('@' in engine)}-{cpus}"
        with _Engine(engine, cpus) as eng:
            t = time.perf_counter()
            audit = run_audit(cfg, out, progress=None, engine=eng)
            wall = time.perf_counter() - t
        row = _row("audit", engine, cpus, wall, audit["summary"]["sweep"])
        content = _audit_rows(out)
        first = first or content
        row["identical"] = content == first
        rows.append(row)
        print(f"  audit {engine} x{cpus}: {wall:.1f} s", file=sys.stderr)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    local = {(r["sweep"], r["cpus"]): r["wall"] for r in rows if r["engine"] == "local"}
    head = (
        f"{'sweep':8} {'engine':6} {'CPUs':>4} {'tasks':>5} {'wall s':>8} {'CPU-s':>8} "
        f"{'ovh/task ms':>11} {'vs local':>8} {'retries':>7} {'fail':>4} {'identical':>9}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = r["wall"] / local[(r["sweep"], r["cpus"])]
        lines.append(
            f"{r['sweep']:8} {r['engine']:6} {r['cpus']:>4} {r['tasks']:>5} {r['wall']:>8.1f} "
            f"{r['cpu']:>8.1f} {r['overhead_ms']:>11.0f} {ratio:>8.3f} {r['retries']:>7} "
            f"{r['failures']:>4} {str(r['identical']):>9}"
        )
    return "\n".join(lines)


def projection(rows: list[dict[str, Any]], scenarios: int, per_shard: int) -> list[str]:
    """One line per Dask run of the dataset at 2 CPUs (the cluster started by the sweep, and
    the running one): the 1 M-scenario dataset on 64 CPUs at the scenarios/s per CPU measured."""
    lines = []
    for r in rows:
        if r["sweep"] != "dataset" or not r["engine"].startswith("dask") or r["cpus"] != 2:
            continue
        per_cpu = scenarios / (r["wall"] * r["cpus"])
        cpu_only = scenarios / r["cpu"] if r["cpu"] > 0 else float("nan")
        hours = 1e6 / (per_cpu * 64) / 3600
        how = "running cluster, --address" if r["engine"] == "dask@" else "cluster started"
        lines.append(
            f"projection ({how}): {per_cpu:.3f} scenarios/s per CPU measured (Dask, 2 CPUs, "
            f"wall; {cpu_only:.3f} from the tasks' CPU-s alone) -> 1 000 000 scenarios "
            f"({1_000_000 // per_shard} tasks of {per_shard}) on 64 CPUs: {hours:.1f} h "
            f"({1e6 / (cpu_only * 64) / 3600:.1f} h at the CPU-s rate)"
        )
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=200, help="dataset scenarios")
    p.add_argument("--per-shard", type=int, default=4, help="dataset scenarios per task")
    p.add_argument("--audit-scenarios", type=int, default=100)
    p.add_argument("--heuristics", nargs="+", default=["dp", "mb", "st", "ml"])
    p.add_argument("--seed", type=int, default=31)
    p.add_argument("--keep", default=None, help="keep the outputs in this folder")
    p.add_argument(
        "--sweeps",
        nargs="+",
        choices=("dataset", "audit"),
        default=["dataset", "audit"],
        help="which sweeps to time (default both)",
    )
    args = p.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="sbomp-sweep-bench-"))
    if root.exists() and args.keep:
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    # JIT warm-up in the driver (the workers load numba's cache on their first task): both
    # lattices of the dataset, and (bench_audit) a small audit with the benchmark's rows
    warm = DatasetConfig(scenarios=4, seed=99, per_shard=4, small_fraction=0.5)
    generate(warm, root / "warm", progress=False)
    rows: list[dict[str, Any]] = []
    try:
        if "dataset" in args.sweeps:
            rows += bench_dataset(args, root)
        if "audit" in args.sweeps and args.audit_scenarios > 0:
            rows += bench_audit(args, root)
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    load = os.getloadavg()
    print(f"$ python benchmarks/sweep.py {' '.join(sys.argv[1:])}".rstrip())
    print(
        f"sweep benchmark: dataset {args.scenarios} exact-mode scenarios in shards of "
        f"{args.per_shard}; audit random:{args.audit_scenarios}:{args.seed} "
        f"({' '.join(args.heuristics)}); machine: {os.cpu_count()} CPUs, load average "
        f"{load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f} before the run, "
        f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f} after"
    )
    print(table(rows))
    for r in rows:
        for note in r.get("differs", []):
            print(f"  {r['sweep']} {r['engine']} x{r['cpus']}: {note}")
    for line in projection(rows, args.scenarios, args.per_shard):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())

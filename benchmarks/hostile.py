"""Every hostile-input class of issue 28: exit code, wall seconds and peak RSS of one run.

    python benchmarks/hostile.py                       # this tree
    python benchmarks/hostile.py --before /work/main   # also an older tree, side by side

Each case runs ``python -m sbomp.cli ...`` in a subprocess (cwd: a temporary folder) under an
address-space limit (``--memory-gib``, default 6) and a timeout (``--timeout``, default 30 s),
so that an old tree's unbounded allocation or endless validation is measured, not suffered.
Peak RSS is the child's ``ru_maxrss`` from ``os.wait4``. An older tree runs with
``NUMBA_CACHE_DIR`` in the temporary folder's parent (it writes nothing into that tree).
Prints a markdown table.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parents[1]
HOSTILE = HERE / "tests" / "fixtures" / "hostile"
sys.path.insert(0, str(HOSTILE))
from make_fixtures import BASE  # noqa: E402


@dataclass
class Result:
    code: str
    seconds: float
    rss_mib: float
    note: str


def _limit(gib: float) -> Callable[[], None]:
    def apply() -> None:
        n = int(gib * 1024**3)
        resource.setrlimit(resource.RLIMIT_AS, (n, n))

    return apply


def run(
    tree: Path,
    argv: list[str],
    cwd: Path,
    timeout: float,
    gib: float,
    *,
    interrupt_after: float | None = None,
    close_stdout: bool = False,
) -> Result:
    """One ``sbomp`` run of ``tree``: exit code (or ``timeout``), seconds, peak RSS, the last
    line of stderr (or of stdout)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    if tree.resolve() != HERE:
        env["NUMBA_CACHE_DIR"] = str(cwd.parent / f"numba-{tree.name}")
    out_f, err_f = cwd / ".stdout", cwd / ".stderr"
    t = time.perf_counter()
    with open(out_f, "wb") as fo, open(err_f, "wb") as fe:
        p = subprocess.Popen(
            [sys.executable, "-m", "sbomp.cli", *argv],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE if close_stdout else fo,
            stderr=fe,
            preexec_fn=_limit(gib),
        )
    if close_stdout and p.stdout is not None:
        p.stdout.close()  # the reader went away before the first line
    if interrupt_after is not None:
        time.sleep(interrupt_after)
        p.send_signal(signal.SIGINT)
    code = "timeout"
    while True:
        pid, status, usage = os.wait4(p.pid, os.WNOHANG)
        if pid:
            code = str(os.waitstatus_to_exitcode(status))
            break
        if time.perf_counter() - t > timeout:
            p.kill()
            _pid, status, usage = os.wait4(p.pid, 0)
            break
        time.sleep(0.02)
    p.returncode = 0  # reaped by wait4
    out_b, err_b = out_f.read_bytes(), err_f.read_bytes()
    seconds = time.perf_counter() - t
    err = err_b.decode(errors="replace").strip().splitlines()
    out = out_b.decode(errors="replace").strip().splitlines()
    note = ""
    if any("Traceback" in x for x in err):
        note = "Traceback: " + (err[-1] if err else "")
    elif err:
        note = err[-1]
    elif out:
        note = out[0]
    return Result(code, seconds, usage.ru_maxrss / 1024.0, note[:110])


def _write(folder: Path, name: str, obj: Any) -> str:
    path = folder / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(path)


def _generated_inputs(work: Path) -> dict[str, str]:
    """The inputs written for the run under ``work`` (name -> path): many vehicles, broken
    checkpoints, malformed claims, a file and a folder to misuse as outputs."""
    many = copy.deepcopy(BASE)
    many["others"] = [
        {"id": f"v{i}", "lane": i % 2, "s": -20.0 - 6.0 * (i // 2), "v": 5.0} for i in range(8000)
    ]
    v8000 = _write(work, "v8000.json", many)
    many["others"] = [
        {"id": f"v{i}", "lane": i % 2, "s": -20.0 - 6.0 * (i // 2), "v": 5.0}
        for i in range(200_000)
    ]
    v200k = _write(work, "v200k.json", many)
    from sbomp.learning.heuristic import DEFAULT_CHECKPOINT

    ck = json.loads(Path(DEFAULT_CHECKPOINT).read_text())
    bad = copy.deepcopy(ck)
    bad["weights"]["st"]["W2"] = [row[:-4] for row in bad["weights"]["st"]["W2"]]
    ck_shape = _write(work, "ck_shape.json", bad)
    bad = copy.deepcopy(ck)
    bad["weights"]["st"]["W1"][0][0] = float("nan")
    ck_nan = _write(work, "ck_nan.json", json.dumps(bad))
    fr = HERE / "tests" / "fixtures" / "checker"
    plan = json.loads((fr / "free_road.plan.json").read_text())
    inf_full = _write(work, "inf_full.plan.json", dict(plan, status="infeasible"))
    empty = dict(plan, status="budget", cost=0.0, lower_bound=0.0, states=[], actions=[])
    empty_p = _write(work, "empty.plan.json", empty)
    scn = str(fr / "free_road.scenario.json")
    (work / "a_file").write_text("x")
    (work / "a_dir").mkdir(exist_ok=True)
    return {
        "v8000": v8000,
        "v200k": v200k,
        "ck_shape": ck_shape,
        "ck_nan": ck_nan,
        "inf_full": inf_full,
        "empty_p": empty_p,
        "scn": scn,
    }


def cases(work: Path) -> list[tuple[int, str, dict[str, Any]]]:
    """(class, input, run arguments) of every case."""
    fx = {p.name: str(p) for p in HOSTILE.glob("*.json")}
    g = _generated_inputs(work)
    v8000, v200k, ck_shape, ck_nan = g["v8000"], g["v200k"], g["ck_shape"], g["ck_nan"]
    inf_full, empty_p, scn = g["inf_full"], g["empty_p"], g["scn"]
    p = ["plan"]
    return [
        (1, "substeps 5e7 (700-byte file)", {"argv": [*p, fx["substeps_5e7.json"]]}),
        (
            1,
            "substeps 2e4, --max-seconds 5",
            {"argv": [*p, fx["substeps_2e4.json"], "--max-seconds", "5"]},
        ),
        (1, "8 000 vehicles", {"argv": [*p, v8000]}),
        (1, "200 000 vehicles", {"argv": [*p, v200k]}),
        (
            1,
            "tables over --max-seconds 1",
            {"argv": [*p, fx["slow_search.json"], "--max-seconds", "1"]},
        ),
        (2, "nesting depth 20 000", {"argv": [*p, fx["deep_nesting.json"]]}),
        (2, "dt 1e-200", {"argv": [*p, fx["dt_1e-200.json"]]}),
        (2, "da 1e-200", {"argv": [*p, fx["da_1e-200.json"]]}),
        (2, "horizon_s 1e308", {"argv": [*p, fx["horizon_s_1e308.json"]]}),
        (2, "400-digit integer", {"argv": [*p, fx["int_400_digits.json"]]}),
        (2, "5 000-digit integer", {"argv": [*p, fx["int_5000_digits.json"]]}),
        (2, "NaN literal", {"argv": [*p, fx["nan_ego_v.json"]]}),
        (2, "lane_change_steps 50, 8 lanes", {"argv": [*p, fx["lattice_lane_change_steps.json"]]}),
        (2, "--json naming a folder", {"argv": [*p, "builtin:free_road", "--json", "a_dir"]}),
        (
            2,
            "audit --out naming a file",
            {"argv": ["audit", "--suite", fx["edge_ranges_ok.json"], "--out", "a_file"]},
        ),
        (3, "duplicate key", {"argv": [*p, fx["duplicate_key.json"]]}),
        (3, "ego.s 1e17", {"argv": [*p, fx["ego_s_1e17.json"]]}),
        (3, "ego.t 1e15, cyclic light", {"argv": [*p, fx["ego_t_1e15_cyclic.json"]]}),
        (3, "vehicle mass 1e308", {"argv": [*p, fx["mass_1e308.json"]]}),
        (3, "other vehicle at 1e300 m/s", {"argv": [*p, fx["other_1e300_mps.json"]]}),
        (3, "horizon_s 1e-10", {"argv": [*p, fx["horizon_s_1e-10.json"]]}),
        (3, "horizon_t 1e-10", {"argv": [*p, fx["horizon_t_1e-10.json"]]}),
        (3, "81 accelerations (a 64-bit word)", {"argv": [*p, fx["accelerations_81.json"]]}),
        (
            4,
            "checkpoint W2 of the wrong shape",
            {"argv": [*p, "builtin:free_road", "--heuristic", "ml", "--checkpoint", ck_shape]},
        ),
        (
            4,
            "checkpoint with a NaN weight",
            {"argv": [*p, "builtin:free_road", "--heuristic", "ml", "--checkpoint", ck_nan]},
        ),
        (5, "check: infeasible claim, full trajectory", {"argv": ["check", scn, inf_full]}),
        (5, "check: empty budget plan, cost 0", {"argv": ["check", scn, empty_p]}),
        (
            6,
            "SIGINT during the search",
            {
                "argv": [*p, fx["slow_search.json"], "--heuristic", "zero", "--max-seconds", "120"],
                "interrupt_after": 10.0,
            },
        ),
        (
            6,
            "stdout closed (| head -0), --json",
            {"argv": [*p, "builtin:receding_vehicle", "--json", "pipe.json"], "close_stdout": True},
        ),
        (7, "--max-seconds -1", {"argv": [*p, "builtin:free_road", "--max-seconds", "-1"]}),
        (7, "--max-seconds nan", {"argv": [*p, "builtin:free_road", "--max-seconds", "nan"]}),
        (
            7,
            "--epsilon inf",
            {"argv": [*p, "builtin:free_road", "--heuristic", "weighted", "--epsilon", "inf"]},
        ),
        (
            7,
            "--json NONEXISTENT/x/y.json",
            {"argv": [*p, "builtin:free_road", "--json", "nonexistent/x/y.json"]},
        ),
        (
            7,
            "simulate --replan-every 0.3",
            {
                "argv": [
                    "simulate",
                    "builtin:free_road",
                    "--replan-every",
                    "0.3",
                    "--duration",
                    "3",
                    "--no-plots",
                    "--quiet",
                    "--out",
                    "sim",
                ]
            },
        ),
        (
            7,
            "simulate, infeasible start",
            {"argv": ["simulate", "builtin:no_collision_free_plan", "--no-plots", "--out", "sim"]},
        ),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None, help="an older tree to compare with")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per run (default 30)")
    ap.add_argument("--memory-gib", type=float, default=6.0, help="RLIMIT_AS (default 6 GiB)")
    args = ap.parse_args()
    trees = ([args.before] if args.before else []) + [HERE]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "work"
        work.mkdir()
        rows = cases(work)
        for tree in trees:  # numba's caches first: no case pays for a compilation
            for warm in (
                ["plan", "builtin:free_road"],
                ["plan", "builtin:free_road", "--heuristic", "ml"],
            ):
                run(tree, warm, work, 900.0, args.memory_gib)
        head = "| class | input | " + " | ".join(
            f"{'before' if t != HERE else 'after'}: exit, s, MiB" for t in trees
        )
        print(head + " | after: message |")
        print("|---|---|" + "---|" * len(trees) + "---|")
        for cls, label, kw in rows:
            cells, note = [], ""
            for tree in trees:
                r = run(
                    tree,
                    kw["argv"],
                    work,
                    args.timeout,
                    args.memory_gib,
                    interrupt_after=kw.get("interrupt_after"),
                    close_stdout=kw.get("close_stdout", False),
                )
                cell = f"{r.code}, {r.seconds:.1f}, {r.rss_mib:.0f}"
                note = r.note
                if (work / "pipe.json").exists():
                    cell += " (P written)"
                    (work / "pipe.json").unlink()
                if (work / "nonexistent").exists():
                    cell += " (NONEXISTENT/x created)"
                    shutil.rmtree(work / "nonexistent")
                cells.append(cell)
            print(f"| {cls} | {label} | " + " | ".join(cells) + f" | {note.replace('|', '/')} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()

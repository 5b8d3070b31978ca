"""Mutation check of the verification suite: plant known defects in the planner, one at a time,
and require the test suite to catch every one (issue 4 item 5).

For each mutant of :data:`MUTANTS`, the working tree is copied to a temporary folder (without
``.venv``, ``.git`` and caches), the mutant's exact text replacement is applied to one planner
file of the copy (a replacement that does not match exactly ``count`` times is reported
``not applied``, a failure of the check), and pytest runs the selected tests against the copy:
``PYTHONPATH`` points at the copy (checked: ``sbomp`` must be imported from it), and
``NUMBA_CACHE_DIR`` at a fresh folder, so that no kernel compiled from the original sources is
reused (numba's on-disk cache does not track changes in the functions a kernel inlines).
pytest stops at the first failure (``-x``); the mutant is *caught* when a test fails, and the
first failing test is reported. The hypothesis profile is ``ci`` (derandomized), so a run is
reproducible.

Command line::

    python -m verification.mutation [--jobs 2] [--only NAME ...] [--json OUT] [--no-baseline]
                                    [-- PYTEST-SELECTION ...]

prints a table (mutant, description, caught by, seconds) and exits 0 when every mutant was
caught (and the unmutated baseline passed), 1 otherwise.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: the tests run against each mutant, cheapest strong catchers first
DEFAULT_SELECTION = (
    "tests/test_regressions.py",
    "tests/test_properties.py",
    "tests/test_planner_exact.py",
)
#: what is not copied into a mutant's tree
IGNORE = (
    ".venv",
    ".git",
    "__pycache__",
    ".hypothesis",
    ".pytest_cache",
    ".mypy_cache",
    ".ruff_cache",
    "out",
    "*.egg-info",
)
#: wall-time limit of one mutant's test run [s]
TIMEOUT = 1800


@dataclass(frozen=True)
class Mutant:
    """A planted defect: replace ``old`` by ``new`` in ``path`` (``count`` occurrences)."""

    name: str
    description: str
    path: str
    old: str
    new: str
    count: int = 1


MUTANTS: tuple[Mutant, ...] = (
    Mutant(
        "dp-inflated-3pct",
        "h_DP table inflated by 3 % (the heuristic only, not the terminal cost)",
        "sbomp/planner.py",
        "return np.broadcast_to(self.free_cost_to_go()[None, None, None, : L.j_goal], shape)",
        "return np.broadcast_to(1.03 * self.free_cost_to_go()[None, None, None, : L.j_goal],"
        " shape)",
    ),
    Mutant(
        "substep-skipped",
        "safety not checked at the last substep instant of a step (q = Q)",
        "sbomp/kernels.py",
        "for q in range(1, q_n + 1):",
        "for q in range(1, q_n):",
    ),
    Mutant(
        "regen-efficiency-swapped",
        "regenerated energy counted with the drive efficiency instead of the regen one",
        "sbomp/model.py",
        "return w_drive / eta_drive + eta_regen * (w_total - w_drive)",
        "return w_drive / eta_drive + eta_drive * (w_total - w_drive)",
    ),
    Mutant(
        "light-phase-off-by-one-step",
        "traffic-light phase evaluated one step (dt) late",
        "sbomp/kernels.py",
        "tc = t + crossing_time(s, v, a, sl)",
        "tc = t + L.dt + crossing_time(s, v, a, sl)",
    ),
    Mutant(
        "lane-change-progress-unchecked",
        "a lane change completes on its second step whatever lane_change_steps says",
        "sbomp/kernels.py",
        "if p + 1 == L.lc_steps:",
        "if p + 1 >= 1:",
    ),
    Mutant(
        "first-step-relaxed",
        "first step may exceed the acceleration bounds by half a quantum da",
        "sbomp/lattice.py",
        "ok = (a_first >= veh.a_min - EPS) & (a_first <= veh.a_max + EPS)",
        "ok = (a_first >= veh.a_min - 0.5 * p.da) & (a_first <= veh.a_max + 0.5 * p.da)",
    ),
    Mutant(
        "reopening-dropped",
        "closed nodes are never reopened (the reopen option is ignored)",
        "sbomp/astar.py",
        "if not reopen:",
        "if True:",
    ),
    Mutant(
        "dp-boundary-off-by-one",
        "V_free backward DP starts one station before the goal (last cell left at 0)",
        "sbomp/heuristics.py",
        "for j in range(L.j_goal - 1, -1, -1):",
        "for j in range(L.j_goal - 2, -1, -1):",
    ),
    Mutant(
        "target-lane-limit-ignored",
        "speed limit checked in the source lane only during a lane change",
        "sbomp/kernels.py",
        "if not speed_ok(L, mask1, j1, k1):",
        "if not speed_ok(L, np.int64(1) << nlane, j1, k1):",
    ),
    Mutant(
        "time-headway-ignored",
        "safety gap to a vehicle ahead without the time headway term",
        "sbomp/kernels.py",
        "if (so - L.obs_len[o]) - se >= L.gap_min + L.headway * ve:",
        "if (so - L.obs_len[o]) - se >= L.gap_min:",
    ),
    Mutant(
        "terminal-cost-dropped",
        "terminal cost V_free at the time horizon taken as 0",
        "sbomp/kernels.py",
        "return vfree[j1, k1]",
        "return 0.0",
    ),
    Mutant(
        "lane-change-cost-dropped",
        "A* does not add the lane-change cost to the step that starts a change",
        "sbomp/astar.py",
        "g1 = g[node] + step_cost + (L.lc_cost if sd != 0 else 0.0)",
        "g1 = g[node] + step_cost",
    ),
    Mutant(
        "ban-zone-boundary",
        "ban zone tested on the step's start station only (a change may end inside a zone)",
        "sbomp/kernels.py",
        "s < L.ban_hi[z] and s1 > L.ban_lo[z]",
        "s < L.ban_hi[z] and s > L.ban_lo[z]",
    ),
    Mutant(
        "closed-intervals-ignored",
        "traffic lights' closed intervals ignored (cycles still apply)",
        "sbomp/kernels.py",
        "for r in range(L.light_ptr[n], L.light_ptr[n + 1]):",
        "for r in range(L.light_ptr[n], L.light_ptr[n]):",
    ),
    Mutant(
        "sampled-vehicle-one-lane",
        "a sampled vehicle changing lanes occupies only its source lane between samples",
        "sbomp/prediction.py",
        "mask = (np.int64(1) << lane_a) | (np.int64(1) << lane_b)",
        "mask = np.int64(1) << lane_a",
    ),
    Mutant(
        "st-end-state-lane-0",
        "h_ST relaxation requires the step's end state to be feasible in lane 0",
        "sbomp/heuristics.py",
        "for lane in range(L.n_lanes):\n        if k1 <= L.kcap[lane, j1]",
        "for lane in range(1):\n        if k1 <= L.kcap[lane, j1]",
    ),
    Mutant(
        "mb-drive-losses-overcounted",
        "h_MB charges the whole rolling work again instead of the drive losses on it",
        "sbomp/heuristics.py",
        "extra = (1.0 / vehicle.drive_efficiency - 1.0) * np.maximum(",
        "extra = (1.0 / vehicle.drive_efficiency) * np.maximum(",
    ),
    Mutant(
        "budget-pop-dropped",
        "the node popped when the expansion budget runs out is dropped from OPEN (lower bound)",
        "sbomp/astar.py",
        "size = _heap_push(hf, hg, hn, size, f0, g0, node)",
        "size = size",
    ),
    Mutant(
        "incons-dropped",
        "certified lower bound ignores nodes closed before their g improved (INCONS)",
        "sbomp/astar.py",
        "if incons[n0]:",
        "if False:",
    ),
)


@dataclass(frozen=True)
class Outcome:
    """One mutant's result: ``status`` caught | survived | not applied | error."""

    name: str
    description: str
    status: str
    caught_by: str
    seconds: float
    detail: str = ""


def copy_tree(dest: Path, repo: Path = REPO) -> Path:
    """Copy the working tree (sources, tests, data; no venv, VCS or caches) to ``dest``."""
    shutil.copytree(repo, dest, ignore=shutil.ignore_patterns(*IGNORE), symlinks=True)
    return dest


def apply(mutant: Mutant, tree: Path) -> str | None:
    """Apply a mutant to a copied tree; the reason when it does not apply, else None."""
    path = tree / mutant.path
    if not path.exists():
        return f"{mutant.path}: no such file"
    text = path.read_text()
    found = text.count(mutant.old)
    if found != mutant.count:
        return f"{mutant.path}: {found} occurrences of the original text, expected {mutant.count}"
    path.write_text(text.replace(mutant.old, mutant.new))
    return None


def _env(tree: Path, cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["HYPOTHESIS_PROFILE"] = "ci"
    env["SBOMP_RECORD_REGRESSIONS"] = "0"
    env.pop("CI", None)
    return env


def _imported_from(tree: Path, env: dict[str, str]) -> str:
    """Where ``sbomp`` and ``verification`` are imported from under ``env`` (must be ``tree``)."""
    code = "import sbomp, verification; print(sbomp.__file__); print(verification.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True
    )
    return out.stdout.strip()


_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)", re.MULTILINE)


def run_tests(
    tree: Path, cache: Path, selection: Sequence[str], timeout: float = TIMEOUT
) -> tuple[int, str, str]:
    """pytest -x on the copy: (exit code, first failing test or '', output tail)."""
    env = _env(tree, cache)
    where = _imported_from(tree, env).splitlines()
    if len(where) != 2 or not all(w.startswith(str(tree)) for w in where):
        return 3, "", f"the copy's packages are not the ones imported: {where}"
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-rfE"]
    try:
        out = subprocess.run(
            [*cmd, *selection], cwd=tree, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return 4, "", f"timed out after {timeout:.0f} s"
    text = out.stdout + out.stderr
    m = _FAILED.search(text)
    return out.returncode, (m.group(2) if m else ""), text[-3000:]


def run_mutant(
    mutant: Mutant | None, work: Path, selection: Sequence[str], repo: Path = REPO
) -> Outcome:
    """Copy, mutate (``None``: the baseline), test; the outcome."""
    t = time.perf_counter()
    name = mutant.name if mutant else "baseline"
    desc = mutant.description if mutant else "the unmutated tree (every test must pass)"
    folder = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=work))
    try:
        tree = copy_tree(folder / "tree", repo)
        if mutant is not None:
            why = apply(mutant, tree)
            if why is not None:
                return Outcome(name, desc, "not applied", "", time.perf_counter() - t, why)
        code, first, tail = run_tests(tree, folder / "numba-cache", selection)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    secs = time.perf_counter() - t
    if mutant is None:
        status = "passed" if code == 0 else "failed"
        return Outcome(name, desc, status, first, secs, "" if code == 0 else tail)
    if code == 1 and first:
        return Outcome(name, desc, "caught", first, secs)
    if code == 0:
        return Outcome(name, desc, "survived", "", secs)
    return Outcome(name, desc, "error", first, secs, tail)


def table(outcomes: Sequence[Outcome]) -> str:
    """A Markdown table of the outcomes."""
    rows = ["| mutant | description | result | caught by | s |", "|---|---|---|---|---:|"]
    for o in outcomes:
        by = o.caught_by.replace("|", "\\|")
        rows.append(f"| {o.name} | {o.description} | {o.status} | {by} | {o.seconds:.0f} |")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m verification.mutation", description=__doc__)
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested in parallel (default 2)")
    ap.add_argument("--only", nargs="*", default=None, help="mutant names to run")
    ap.add_argument("--json", type=Path, default=None, help="write the outcomes as JSON")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated run")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("selection", nargs="*", default=list(DEFAULT_SELECTION))
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:32s} {m.path:22s} {m.description}")
        return 0
    mutants = [m for m in MUTANTS if args.only is None or m.name in args.only]
    unknown = set(args.only or ()) - {m.name for m in MUTANTS}
    if unknown:
        print(f"error: unknown mutants: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sbomp-mutation-") as tmp:
        work = Path(tmp)
        jobs: list[Mutant | None] = [None] if not args.no_baseline else []
        jobs += mutants
        outcomes: list[Outcome] = []
        with cf.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = {pool.submit(run_mutant, m, work, args.selection): m for m in jobs}
            for fut in cf.as_completed(futures):
                o = fut.result()
                outcomes.append(o)
                print(f"{o.name}: {o.status} {o.caught_by} ({o.seconds:.0f} s)", flush=True)
    order: dict[str, int] = {m.name: i for i, m in enumerate(MUTANTS)}
    outcomes.sort(key=lambda o: order.get(o.name, -1))
    print()
    print(f"selection: {' '.join(args.selection)} (HYPOTHESIS_PROFILE=ci, pytest -x)")
    print(table(outcomes))
    base = [o for o in outcomes if o.name == "baseline"]
    caught = sum(o.status == "caught" for o in outcomes)
    print(
        f"\n{caught}/{len(mutants)} mutants caught in {time.perf_counter() - t0:.0f} s"
        + (f"; baseline {base[0].status}" if base else "")
    )
    for o in outcomes:
        if o.status not in ("caught", "passed"):
            print(f"\n--- {o.name}: {o.status}\n{o.detail}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([asdict(o) for o in outcomes], indent=1) + "\n")
    ok = caught == len(mutants) and all(o.status == "passed" for o in base)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

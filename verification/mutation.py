"""Mutation check of the verification suite: plant known defects, one at a time, and require
the test suite to catch every one (issue 4 item 5, widened by issue 30 item 4).

For each mutant of :data:`MUTANTS` (the planner's search, and :data:`OUTSIDE_THE_SEARCH`: the
checker, the audit, the OCP reference, scenario validation, the heuristic check and more of
the planner), the working tree is copied to a temporary folder (without ``.venv``, ``.git``
and caches), the mutant's exact text replacement is applied to one file of the copy (a
replacement that does not match exactly ``count`` times is reported ``not applied``, a
failure of the check), and pytest runs the mutant's test files (:attr:`Mutant.tests`, its
catchers first; default :data:`DEFAULT_SELECTION`; or the files given on the command line)
against the copy: ``PYTHONPATH`` points at the copy (checked: ``sbomp`` must be imported from
it), and ``NUMBA_CACHE_DIR`` at a fresh folder, so that no kernel compiled from the original
sources is reused (numba's on-disk cache does not track changes in the functions a kernel
inlines). pytest stops at the first failure (``-x``); the mutant is *caught* when a test
fails, and the first failing test is reported. The hypothesis profile is ``ci``
(derandomized), so a run is reproducible. The baseline runs every file any selected mutant
runs, unmutated: each must pass.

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
    """A planted defect: replace ``old`` by ``new`` in ``path`` (``count`` occurrences);
    ``tests``: the test files it runs against (its catchers first; default the planner's)."""

    name: str
    description: str
    path: str
    old: str
    new: str
    count: int = 1
    #: the test files run against it, its catchers first (empty: :data:`DEFAULT_SELECTION`)
    tests: tuple[str, ...] = ()


#: test files of the mutants outside the planner's search (issue 30), their catchers first
KILLED = "tests/test_mutants_killed.py"
CHECKER_TESTS = (KILLED, "tests/test_checker.py")
AUDIT_TESTS = (KILLED, "tests/test_audit.py")
OCP_TESTS = ("tests/test_ocp_reference.py", KILLED)
SCENARIO_TESTS = (KILLED, "tests/test_scenario.py")
PLANNER_TESTS = (KILLED, *DEFAULT_SELECTION)
HEURISTIC_CHECK_TESTS = ("tests/test_check_heuristic.py",)

#: every package that makes a claim is itself checked: the checker, the audit, the OCP
#: reference, scenario validation, the heuristic check, and the planner's parts that the
#: search-side mutants above left out
OUTSIDE_THE_SEARCH: tuple[Mutant, ...] = (
    Mutant(
        "checker-cost-tolerance-1000x",
        "checker's lattice-mode cost tolerance loosened 1000x (1e-9 -> 1e-6 relative)",
        "verification/checker.py",
        "    cost_rel: float = 1e-9\n",
        "    cost_rel: float = 1e-6\n",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-continuous-cost-tolerance-100x",
        "checker's continuous-mode cost tolerance loosened 100x (1e-6 -> 1e-4 relative)",
        "verification/checker.py",
        "    cost_rel_continuous: float = 1e-6\n",
        "    cost_rel_continuous: float = 1e-4\n",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-position-tolerance-100x",
        "checker's position tolerance loosened 100x (1e-6 -> 1e-4 m)",
        "verification/checker.py",
        "    position: float = 1e-6\n",
        "    position: float = 1e-4\n",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-behind-other-length",
        "checker's 'behind' rule subtracts the other vehicle's length, not the ego's",
        "verification/checker.py",
        "gap_b = s_all - veh.length - s_o",
        "gap_b = s_all - o.length - s_o",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-ahead-ego-length",
        "checker's 'ahead' rule subtracts the ego's length, not the other vehicle's",
        "verification/checker.py",
        "gap_a = s_o - o.length - s_all",
        "gap_a = s_o - veh.length - s_all",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-yellow-crossable",
        "checker lets a light be crossed in its yellow phase",
        "verification/checker.py",
        "if not phase < light.green:",
        "if not phase < light.green + light.yellow:",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "checker-lower-bound-unchecked",
        "checker accepts a lower bound above the plan's cost",
        "verification/checker.py",
        "elif lb > cost + rel * max(1.0, abs(cost)):",
        "elif lb > cost + 1e9:",
        tests=CHECKER_TESTS,
    ),
    Mutant(
        "audit-gate-planted-weight",
        "audit compares a row's cost / C* with its planted weight, not its claimed epsilon",
        "verification/audit.py",
        "    eps = spec.epsilon\n    c_star = ctx.c_star\n",
        "    eps = spec.weight or spec.epsilon\n    c_star = ctx.c_star\n",
        tests=AUDIT_TESTS,
    ),
    Mutant(
        "audit-certificate-gate-1000x",
        "audit's lower bound <= C* gate loosened 1000x (1e-9 -> 1e-6 relative)",
        "verification/audit.py",
        "lb > c_star * (1 + REL_TOL) + ABS_TOL",
        "lb > c_star * (1 + 1e-6) + ABS_TOL",
        tests=AUDIT_TESTS,
    ),
    Mutant(
        "audit-band-gate-1000x",
        "audit's band gate loosened 1000x (1e-9 -> 1e-6 relative)",
        "verification/audit.py",
        'if g["band"] is not None and g["band"] > REL_TOL:',
        'if g["band"] is not None and g["band"] > 1e-6:',
        tests=AUDIT_TESTS,
    ),
    Mutant(
        "audit-admissibility-unscaled",
        "audit checks a bounded row for h <= h_* instead of h <= eps h_*",
        "verification/audit.py",
        "scaled = table if not spec.bounded else table / spec.epsilon",
        "scaled = table",
        tests=AUDIT_TESTS,
    ),
    Mutant(
        "ocp-regen-efficiency-swapped",
        "OCP reference's drive/regen split uses the drive efficiency for regeneration",
        "ocp_reference/ocp.py",
        "split = 1.0 / p.drive_efficiency - p.regen_efficiency",
        "split = 1.0 / p.drive_efficiency - p.drive_efficiency",
        tests=OCP_TESTS,
    ),
    Mutant(
        "ocp-headway-dropped",
        "OCP reference's gap to a vehicle ahead without the time headway",
        "ocp_reference/ocp.py",
        "ahead = rear_other - s_e - (pl.gap_min + pl.time_headway * v_e)",
        "ahead = rear_other - s_e - pl.gap_min",
        tests=OCP_TESTS,
    ),
    Mutant(
        "ocp-aux-power-dropped",
        "OCP reference's objective without the auxiliary power",
        "ocp_reference/ocp.py",
        "self.cost = battery + p.aux_power * n * h",
        "self.cost = battery + 0.0 * n * h",
        tests=OCP_TESTS,
    ),
    Mutant(
        "ocp-terminal-bound-losses-doubled",
        "OCP reference's closed-form terminal bound counts the drive losses twice",
        "ocp_reference/ocp.py",
        "    c_d = 1.0 / p.drive_efficiency - 1.0\n",
        "    c_d = 2.0 * (1.0 / p.drive_efficiency - 1.0)\n",
        count=2,
        tests=OCP_TESTS,
    ),
    Mutant(
        "scenario-yellow-overruns-cycle",
        "scenario validation accepts a yellow phase running past the cycle",
        "sbomp/scenario.py",
        "_require(0 <= yellow <= cycle - green,",
        "_require(0 <= yellow <= cycle,",
        tests=SCENARIO_TESTS,
    ),
    Mutant(
        "scenario-overlap-half-metre",
        "scenario validation accepts vehicles overlapping at t0 by up to half a metre",
        "sbomp/scenario.py",
        "min(front, boxes[b][3]) - lo_b > 1e-9",
        "min(front, boxes[b][3]) - lo_b > 0.5",
        tests=SCENARIO_TESTS,
    ),
    Mutant(
        "scenario-sample-times-equal",
        "scenario validation accepts two samples of a trajectory at the same time",
        "sbomp/scenario.py",
        "_require(ts.t > samples[-1].t,",
        "_require(ts.t >= samples[-1].t,",
        tests=SCENARIO_TESTS,
    ),
    Mutant(
        "scenario-ego-above-v-max",
        "scenario validation accepts an ego faster than its v_max",
        "sbomp/scenario.py",
        "_require(ego.v <= vehicle.v_max + 1e-9,",
        "_require(ego.v <= 2 * vehicle.v_max + 1e-9,",
        tests=SCENARIO_TESTS,
    ),
    Mutant(
        "mb-speeds-from-station-step",
        "h_MB's speeds computed from the station step instead of the speed step",
        "sbomp/heuristics.py",
        "v = (L.dv * np.arange(L.n_k))[None, :]",
        "v = (L.ds * np.arange(L.n_k))[None, :]",
        tests=PLANNER_TESTS,
    ),
    Mutant(
        "lattice-yellow-crossable",
        "the planner's lights may be crossed in their yellow phase",
        "sbomp/lattice.py",
        '"light_green": np.array([tl.green for tl in lights], dtype=f64)',
        '"light_green": np.array([tl.green + tl.yellow for tl in lights], dtype=f64)',
        tests=PLANNER_TESTS,
    ),
    Mutant(
        "cost-reported-as-lower-bound",
        "a plan reports its certified lower bound as its cost",
        "sbomp/planner.py",
        "return Plan(status, cost, lower, name, eps,",
        "return Plan(status, lower, lower, name, eps,",
        tests=PLANNER_TESTS,
    ),
    Mutant(
        "ml-band-upper-clamp-dropped",
        "h_ML's estimate not clamped to eps h_A from above",
        "sbomp/learning/heuristic.py",
        "return min(max(h, h_a), V.eps * h_a), True",
        "return max(h, h_a), True",
        tests=PLANNER_TESTS,
    ),
    Mutant(
        "heuristic-check-admissibility-1000x",
        "check_heuristic's admissibility tolerance loosened 1000x (1e-9 -> 1e-6 relative)",
        "verification/heuristic_check.py",
        "    ok = viol <= REL_TOL\n    d = _values(inst, table, where)\n    what",
        "    ok = viol <= 1e-6\n    d = _values(inst, table, where)\n    what",
        tests=HEURISTIC_CHECK_TESTS,
    ),
    Mutant(
        "heuristic-check-band-lower-side",
        "check_heuristic's band test forgets the lower side h >= h_A",
        "verification/audit.py",
        "excess = np.maximum(h0 - epsilon * a0, a0 - h0)",
        "excess = h0 - epsilon * a0",
        tests=HEURISTIC_CHECK_TESTS,
    ),
    Mutant(
        "heuristic-check-search-unbounded",
        "check_heuristic's search properties do not compare the cost with eps C* (the rule "
        "of verification.properties.bound_problems, shared with the property suite)",
        "verification/properties.py",
        "    within = math.isinf(c_star) or r <=",
        "    within = True or r <=",
        tests=HEURISTIC_CHECK_TESTS,
    ),
    Mutant(
        "heuristic-check-consistency-unscaled",
        "check_heuristic's consistency test ignores epsilon (h(n) <= c + h(n'))",
        "verification/heuristic_check.py",
        "inst.lattice, vfree, np.ascontiguousarray(table / epsilon), h_star",
        "inst.lattice, vfree, np.ascontiguousarray(table), h_star",
        tests=HEURISTIC_CHECK_TESTS,
    ),
)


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
        "sbomp/expansion.py",
        "if not settings.reopen:",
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
        "sbomp/expansion.py",
        "g1 = N.g[node] + S.cost[q] + (L.lc_cost if sd != 0 else 0.0)",
        "g1 = N.g[node] + S.cost[q]",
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
        2,  # the cone h_ST (planned with) and the box h_ST (its reference) share the check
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
        "sbomp/expansion.py",
        "ints[SIZE] = heap_push(O.f, O.g, O.node, ints[SIZE], f0, g0, node)",
        "ints[SIZE] = ints[SIZE]",
    ),
    Mutant(
        "incons-dropped",
        "certified lower bound ignores nodes closed before their g improved (INCONS)",
        "sbomp/astar.py",
        "if N.incons[n0]:",
        "if False:",
    ),
    *OUTSIDE_THE_SEARCH,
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


def selection_of(
    mutant: Mutant | None, given: Sequence[str], mutants: Sequence[Mutant] = MUTANTS
) -> list[str]:
    """The test files run against ``mutant``: ``given`` when not empty, else its own tests
    (or :data:`DEFAULT_SELECTION`); for the baseline (None) every file any of ``mutants``
    runs, so that each selection is known to pass unmutated."""
    if given:
        return list(given)
    if mutant is not None:
        return list(mutant.tests or DEFAULT_SELECTION)
    files = [f for m in mutants for f in (m.tests or DEFAULT_SELECTION)]
    return list(dict.fromkeys(files))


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
    ap.add_argument(
        "selection",
        nargs="*",
        default=[],
        help="test files run against every mutant (default: each mutant's own tests)",
    )
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:40s} {m.path:32s} {m.description}")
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
            futures = {
                pool.submit(run_mutant, m, work, selection_of(m, args.selection, mutants)): m
                for m in jobs
            }
            for fut in cf.as_completed(futures):
                o = fut.result()
                outcomes.append(o)
                print(f"{o.name}: {o.status} {o.caught_by} ({o.seconds:.0f} s)", flush=True)
    order: dict[str, int] = {m.name: i for i, m in enumerate(MUTANTS)}
    outcomes.sort(key=lambda o: order.get(o.name, -1))
    print()
    shown = " ".join(args.selection) or "each mutant's own tests (--list; baseline: all of them)"
    print(f"selection: {shown} (HYPOTHESIS_PROFILE=ci, pytest -x)")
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

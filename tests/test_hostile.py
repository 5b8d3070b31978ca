"""Hostile input, resource limits, signals and pipes (issue 28, CONVENTIONS 27).

One test (or more) per class of the issue, on the fixtures of tests/fixtures/hostile/
(written by make_fixtures.py there), and a hypothesis fuzz test that mutates valid scenario
JSON and requires every ``sbomp plan`` run to exit 2 with ``error:`` and no traceback, or to
give a plan that the independent checker accepts.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from sbomp import limits
from sbomp.cli import build_parser, main
from sbomp.scenario import ScenarioError, load_scenario, scenario_from_dict, scenario_to_dict
from verification import checker_limits
from verification.checker import CheckerInputError, check_files, check_plan, parse_scenario

REPO = Path(__file__).resolve().parents[1]
HOSTILE = Path(__file__).resolve().parent / "fixtures" / "hostile"
sys.path.insert(0, str(HOSTILE))
from make_fixtures import BASE, EXPECT  # noqa: E402

PY = sys.executable


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """``sbomp ARGV`` in this process: (exit code, stdout, stderr); an exception escapes."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's own usage errors
            code = int(e.code or 0)
    return code, out.getvalue(), err.getvalue()


def env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO))


def _limit_memory() -> None:  # preexec_fn of the fuzz test's subprocesses
    resource.setrlimit(resource.RLIMIT_AS, (8 * 1024**3, 8 * 1024**3))


# ------------------------------------------------------------------ the fixtures, per class


@pytest.mark.parametrize("name", sorted(n for n, (_c, e) in EXPECT.items() if e is not None))
def test_hostile_fixture_is_refused_naming_the_field(name: str) -> None:
    t = time.perf_counter()
    code, _out, err = run_main(["plan", str(HOSTILE / name), "--max-seconds", "5"])
    assert code == 2, err
    assert err.startswith("error: ") and "Traceback" not in err
    assert EXPECT[name][1] in err, err
    assert time.perf_counter() - t < 10.0


def test_edge_of_every_range_plans_and_checks(tmp_path: Path) -> None:
    plan = tmp_path / "edge.plan.json"
    code, out, err = run_main(["plan", str(HOSTILE / "edge_ranges_ok.json"), "--json", str(plan)])
    assert code == 0, err
    report = check_files(HOSTILE / "edge_ranges_ok.json", plan)
    assert report.verdict == "VALID", report.violations


def test_planner_and_checker_ranges_are_the_same_table() -> None:
    ours = {k: (r.lo, r.hi, r.lo_open, r.hi_open) for k, r in limits.RANGES.items()}  # sbomp.limits
    assert ours == checker_limits.RANGES
    assert limits.MAX_SAMPLED_SPEED == checker_limits.MAX_SAMPLED_SPEED


@pytest.mark.parametrize(
    "name",
    sorted(
        n
        for n, (c, e) in EXPECT.items()
        if c == 3 and e is not None and "accelerations" not in n and "duplicate" not in n
    ),
)
def test_checker_refuses_what_the_planner_refuses(name: str) -> None:
    with pytest.raises(CheckerInputError):
        parse_scenario(json.loads((HOSTILE / name).read_text()))


def test_time_shift_at_the_range_edge_keeps_the_optimum(tmp_path: Path) -> None:
    """Class 3: far from the origin (|s|, |t| near 1e6) the lattice stays exact: shifting a
    scenario with a cyclic light in time and space gives the same optimum."""
    d = copy.deepcopy(BASE)
    d["planning"]["dt"] = 0.5
    shifted = copy.deepcopy(d)
    S, T = 987_654.25, -999_990.0
    shifted["ego"].update(s=d["ego"]["s"] + S, t=T)
    shifted["others"][0]["s"] += S
    shifted["traffic_lights"][0].update(s=d["traffic_lights"][0]["s"] + S, offset=-T % 20.0)
    plans = []
    for n, obj in enumerate((d, shifted)):
        f = tmp_path / f"s{n}.json"
        f.write_text(json.dumps(obj))
        code, _o, err = run_main(["plan", str(f), "--json", str(tmp_path / f"p{n}.json")])
        assert code == 0, err
        plans.append(json.loads((tmp_path / f"p{n}.json").read_text()))
        assert check_files(f, tmp_path / f"p{n}.json").verdict == "VALID"
    assert plans[0]["actions"] == plans[1]["actions"]
    assert plans[1]["cost"] == pytest.approx(plans[0]["cost"], rel=1e-9)


@pytest.mark.parametrize("n", [8000, 200_000])
def test_huge_vehicle_counts_are_refused_fast(tmp_path: Path, n: int) -> None:
    d = copy.deepcopy(BASE)
    d["others"] = [{"id": f"v{i}", "lane": i % 2, "s": -20.0 - 6.0 * i, "v": 5.0} for i in range(n)]
    f = tmp_path / "many.json"
    f.write_text(json.dumps(d))
    t = time.perf_counter()
    code, _o, err = run_main(["plan", str(f)])
    assert code == 2 and "others: must have at most 1000 entries" in err
    assert time.perf_counter() - t < 5.0


def test_start_overlap_check_is_near_linear_and_names_the_pair() -> None:
    d = copy.deepcopy(BASE)
    d["others"] = [
        {"id": f"v{i}", "lane": i % 2, "s": -20.0 - 6.0 * (i // 2), "v": 5.0} for i in range(1000)
    ]
    t = time.perf_counter()
    scenario_from_dict(d)
    assert time.perf_counter() - t < 1.0  # the pairwise check took seconds for 8 000
    d["others"][700]["s"] = d["others"][702]["s"] + 1.0  # same lane (700 and 702 are even)
    with pytest.raises(ScenarioError, match=r"others\[702\]: overlaps others\[700\]"):
        scenario_from_dict(d)


def test_time_budget_covers_the_tables() -> None:
    """Class 1: tables estimated beyond --max-seconds are not built: a budget plan at once."""
    t = time.perf_counter()
    code, out, err = run_main(["plan", str(HOSTILE / "slow_search.json"), "--max-seconds", "1"])
    assert code == 1 and "budget" in out and "over the --max-seconds 1 s budget" in out, err
    assert time.perf_counter() - t < 10.0


def test_memory_refusal_names_the_dominant_field(tmp_path: Path) -> None:
    """A dense state index over 8 lanes x 99 lane-change codes would not fit: refused naming
    the field. Since issue 32 the planner takes the hash index there instead and plans."""
    from sbomp.lattice import check_size

    sc = load_scenario(HOSTILE / "lattice_lane_change_steps.json")
    with pytest.raises(ScenarioError) as e:
        check_size(sc, oracle=False, index_kind="dense")
    err = str(e.value)
    assert "planning.lane_change_steps: lattice too large" in err
    assert "mostly the dense state index" in err
    assert "99 lane-change codes" in err and "use fewer lane_change_steps" in err
    plan = tmp_path / "p.json"
    name = HOSTILE / "lattice_lane_change_steps.json"
    code, _o, err = run_main(["plan", str(name), "--json", str(plan), "--max-seconds", "5"])
    assert code in (0, 1) and "Traceback" not in err, err  # a plan, or the budget's claim
    assert check_files(name, plan).ok


# ------------------------------------------------------------------------ class 4: checkpoints


def _checkpoint(tmp_path: Path, change: Any) -> Path:
    from sbomp.learning.heuristic import DEFAULT_CHECKPOINT

    d = json.loads(Path(DEFAULT_CHECKPOINT).read_text())
    change(d["weights"]["st"])
    f = tmp_path / "ck.json"
    f.write_text(json.dumps(d))
    return f


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda w: w.update(W2=[row[:-1] for row in w["W2"]]), "weights.st.W2' has shape"),
        (lambda w: w.update(b2=w["b2"][:-1]), "weights.st.b2' has shape"),
        (lambda w: w.update(W3=w["W3"] + [w["W3"][0]]), "weights.st.W3' has shape"),
        (lambda w: w["b1"].__setitem__(0, float("nan")), "weights.st.b1"),
        (lambda w: w.update(W1=[[1.0, 2.0], [3.0]]), "weights.st.W1' is not a rectangular"),
        (lambda w: w.update(b3=["a", "b"]), "weights.st.b3' must hold numbers"),
        (lambda w: w.pop("W2"), "weights.st' must hold"),
    ],
)
def test_bad_checkpoint_arrays_are_refused(tmp_path: Path, change: Any, needle: str) -> None:
    from sbomp.learning.heuristic import CheckpointError, load_checkpoint

    f = _checkpoint(tmp_path, change)
    with pytest.raises(CheckpointError, match="checkpoint") as e:
        load_checkpoint(f)
    assert needle in str(e.value)
    code, _o, err = run_main(
        ["plan", "builtin:free_road", "--heuristic", "ml", "--checkpoint", str(f)]
    )
    assert code == 2 and err.startswith("error: checkpoint"), err


# --------------------------------------------------------------- class 5: the checker's verdict


def _free_road() -> tuple[dict[str, Any], dict[str, Any]]:
    fx = REPO / "tests" / "fixtures" / "checker"
    sc = json.loads((fx / "free_road.scenario.json").read_text())
    return sc, json.loads((fx / "free_road.plan.json").read_text())


def test_claims_are_judged() -> None:
    sc, plan = _free_road()
    assert check_plan(sc, plan).verdict == "VALID"
    bad = dict(plan, status="infeasible", cost=None, lower_bound=None)
    rep = check_plan(sc, bad)
    assert rep.verdict == "INVALID" and "claim" in rep.kinds()
    empty = dict(plan, status="infeasible", cost=None, lower_bound=None, states=[], actions=[])
    assert check_plan(sc, empty).verdict == "NO PLAN"
    reason = {"code": "unsafe_start", "message": "the start is unsafe", "details": {"t": 0.0}}
    assert check_plan(sc, dict(empty, reason=reason)).verdict == "NO PLAN"
    assert check_plan(sc, dict(empty, reason={"code": 3})).verdict == "INVALID"
    assert check_plan(sc, dict(empty, cost=0.0)).verdict == "INVALID"  # "cost 0 kJ"
    assert check_plan(sc, dict(empty, status="budget", cost=None, lower_bound=1.0)).ok
    assert check_plan(sc, dict(plan, reason=reason)).verdict == "INVALID"
    assert "claim" in check_plan(sc, dict(plan, lower_bound=plan["cost"] * 0.9)).kinds()
    bounded = dict(plan, status="bounded", epsilon=1.05, lower_bound=plan["cost"] / 1.1)
    assert check_plan(sc, bounded).verdict == "VALID"  # the bound may be weaker than eps
    assert "claim" in check_plan(sc, dict(bounded, epsilon=0.5)).kinds()


def test_checker_cli_says_no_plan_for_an_empty_claim(tmp_path: Path) -> None:
    sc, plan = _free_road()
    (tmp_path / "s.json").write_text(json.dumps(sc))
    empty = dict(plan, status="infeasible", cost=None, lower_bound=None, states=[], actions=[])
    empty["reason"] = {"code": "unsafe_start", "message": "the start is unsafe", "details": {}}
    (tmp_path / "p.json").write_text(json.dumps(empty))
    code, out, _e = run_main(["check", str(tmp_path / "s.json"), str(tmp_path / "p.json")])
    assert code == 1 and out.startswith("NO PLAN") and "the start is unsafe" in out
    assert "VALID" not in out.replace("NO PLAN", "")


def test_duplicate_keys_in_a_plan_are_refused(tmp_path: Path) -> None:
    sc, plan = _free_road()
    (tmp_path / "s.json").write_text(json.dumps(sc))
    text = json.dumps(plan).replace('"status": "optimal"', '"status": "optimal", "status": "x"')
    (tmp_path / "p.json").write_text(text)
    code, _o, err = run_main(["check", str(tmp_path / "s.json"), str(tmp_path / "p.json")])
    assert code == 2 and "status: duplicate key" in err


# ---------------------------------------------------------- class 6: signals, pipes, processes


def test_sigint_during_a_search_exits_130_cleanly() -> None:
    cmd = [PY, "-m", "sbomp.cli", "plan", str(HOSTILE / "slow_search.json")]
    p = subprocess.Popen(
        [*cmd, "--heuristic", "zero", "--max-seconds", "300"],
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(8.0)  # start-up, tables (about 3 s), then the search (minutes)
    assert p.poll() is None
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, (out, err)
    assert "interrupted" in err and "Traceback" not in err and "SystemError" not in err


_TABLE_RUN = """
import sys
from sbomp.cli import main
from sbomp.planner import PlanningInstance
from sbomp.scenario import load_scenario
from sbomp.suite import builtin_scenario
PlanningInstance(builtin_scenario("free_road")).spatiotemporal()  # kernels compiled or loaded
print("ready", flush=True)
sys.exit(main(["plan", sys.argv[1], "--heuristic", "st", "--max-seconds", "3000"]))
"""


def test_sigint_inside_a_table_kernel_exits_130_within_seconds() -> None:
    """h_ST of slow_table takes 15-40 s (substeps 16); the lattice and h_DP before it under a
    second. Ctrl-C 3 s after start-up (the kernels compiled on a small scenario first), inside
    the h_ST kernel, ends the run at once (CONVENTIONS 66), not when the kernel returns."""
    p = subprocess.Popen(
        [PY, "-c", _TABLE_RUN, str(HOSTILE / "slow_table.json")],
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "ready"
    time.sleep(3.0)
    assert p.poll() is None
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    elapsed = time.monotonic() - t0
    assert p.returncode == 130, (out, err)
    assert "interrupted" in err and "Traceback" not in err and "SystemError" not in err
    assert elapsed < 5.0, f"exit {elapsed:.1f} s after SIGINT"


def test_run_interruptibly_returns_and_raises_like_the_call() -> None:
    from sbomp.interrupt import run_interruptibly

    assert run_interruptibly(lambda: 41 + 1) == 42
    with pytest.raises(ZeroDivisionError):
        run_interruptibly(lambda: 1 / 0)
    # nested calls (a table that needs another table) run in the worker directly
    assert run_interruptibly(lambda: run_interruptibly(lambda: "inner")) == "inner"


def test_closed_stdout_loses_no_file(tmp_path: Path) -> None:
    plan = tmp_path / "p.json"
    p = subprocess.Popen(
        [PY, "-m", "sbomp.cli", "plan", "builtin:receding_vehicle", "--json", str(plan)],
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # the reader went away before the first line (``| head -0``)
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert p.returncode == 0, err
    assert "Traceback" not in err and "Exception ignored" not in err and "BrokenPipe" not in err
    assert json.loads(plan.read_text())["status"] == "optimal"


def _children(pid: int) -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.add(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_audit_workers_die_with_their_parent(tmp_path: Path) -> None:
    suite = tmp_path / "suite"
    suite.mkdir()
    slow = json.loads((HOSTILE / "slow_search.json").read_text())
    for n in range(2):
        (suite / f"s{n}.json").write_text(json.dumps(dict(slow, name=f"slow_{n}")))
    p = subprocess.Popen(
        [PY, "-m", "sbomp.cli", "audit", "--suite", str(suite), "--jobs", "2", "--quiet"]
        + ["--heuristics", "zero", "--no-plots", "--out", str(tmp_path / "out")],
        env=env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 60
    workers: set[int] = set()
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = {c for c in _children(p.pid) if "spawn_main" in _cmdline(c)}
    assert len(workers) >= 2, "the audit started no workers"
    time.sleep(3.0)  # the workers are at work (their initializer ran)
    p.send_signal(signal.SIGKILL)
    p.wait()
    t = time.time()
    while time.time() - t < 5.0 and any(_alive(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if _alive(w)]
    for w in left:  # never leave them behind, even when the test fails
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent by 5 s"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_interrupted_dataset_workers_leave_no_tracebacks(tmp_path: Path) -> None:
    p = subprocess.Popen(
        [PY, "-m", "sbomp.cli", "dataset", "generate", "--scenarios", "400", "--workers", "2"]
        + ["--per-shard", "1", "--quiet", "--out", str(tmp_path / "data")],
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline and len(_children(p.pid)) < 2:
        time.sleep(0.5)
    time.sleep(4.0)  # the workers are labelling scenarios
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C: the whole process group
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, (out, err)
    assert "interrupted" in err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


# ------------------------------------------------------------------- class 7: options, output


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--max-seconds", "-1"], "--max-seconds: must be >= 0"),
        (["--max-seconds", "nan"], "--max-seconds: must be finite"),
        (["--max-seconds", "inf"], "--max-seconds: must be finite"),
        (["--max-expansions", "-5"], "--max-expansions: must be an integer >= 1"),
        (["--epsilon", "inf"], "--epsilon: must be finite"),
        (["--epsilon", "0.5"], "--epsilon: must be >= 1"),
        (["--probe", "x"], "--probe: invalid int value"),
    ],
)
def test_bad_plan_options_are_refused(argv: list[str], needle: str) -> None:
    code, _o, err = run_main(["plan", "builtin:free_road", *argv])
    assert code == 2 and needle in err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["audit", "--jobs", "-1", "--out", "x"], "--jobs: must be an integer >= 0"),
        (["audit", "--max-seconds", "nan", "--out", "x"], "--max-seconds: must be finite"),
        (["audit", "--epsilons", "inf", "--out", "x"], "--epsilons: must be finite"),
        (["dataset", "generate", "--workers", "0"], "--workers: must be an integer >= 1"),
        (["simulate", "builtin:free_road", "--max-seconds", "-3"], "must be >= 0"),
    ],
)
def test_bad_options_of_other_commands_are_refused(argv: list[str], needle: str) -> None:
    code, _o, err = run_main(argv)
    assert code == 2 and needle in err


def test_output_paths_are_checked_before_any_work(tmp_path: Path) -> None:
    missing = tmp_path / "nonexistent" / "x" / "y.json"
    code, _o, err = run_main(["plan", "builtin:free_road", "--json", str(missing)])
    assert code == 2 and "--json: folder" in err and "does not exist" in err
    assert not (tmp_path / "nonexistent").exists()
    code, _o, err = run_main(["plan", "builtin:free_road", "--json", str(tmp_path)])
    assert code == 2 and "is a directory" in err
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    code, _o, err = run_main(["audit", "--suite", "builtin", "--out", str(a_file)])
    assert code == 2 and "--out" in err and "is a file" in err


def test_outputs_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        code, _o, _e = run_main(["plan", "builtin:free_road", "--json", str(tmp_path / "p.json")])
    finally:
        os.umask(old)
    assert code == 0
    assert (tmp_path / "p.json").stat().st_mode & 0o777 == 0o644


def test_replan_every_must_fit_the_check_grid(tmp_path: Path) -> None:
    # any period > 0 replans (issue 32 item 3), but one that no refinement r <= 25 of the
    # check interval dt/substeps divides cannot check the scenario's safety instants
    argv = ["simulate", "builtin:free_road", "--out", str(tmp_path), "--no-plots", "--quiet"]
    code, _o, err = run_main([*argv, "--replan-every", "0.123"])
    assert code == 2 and "--replan-every: 0.123 s is not a multiple of dt / (substeps r)" in err


def test_simulate_exits_1_on_an_infeasible_start(tmp_path: Path) -> None:
    code, out, err = run_main(
        ["simulate", "builtin:no_collision_free_plan", "--out", str(tmp_path), "--no-plots"]
    )
    assert code == 1, (out, err)


def test_infeasible_plan_prints_no_infinite_bounds() -> None:
    code, out, _e = run_main(["plan", "builtin:no_collision_free_plan"])
    assert code == 1 and "infeasible" in out and "inf kJ" not in out


def test_resumed_audit_in_a_copied_folder_names_its_own_files(tmp_path: Path) -> None:
    sc = tmp_path / "one.json"
    sc.write_text(json.dumps(BASE))
    first, copy_ = tmp_path / "first", tmp_path / "copy"
    argv = ["audit", "--suite", str(sc), "--heuristics", "st", "--no-plots", "--quiet"]
    code, _o, err = run_main([*argv, "--out", str(first)])
    assert code == 0, err
    shutil.copytree(first, copy_)
    shutil.rmtree(first)
    code, _o, err = run_main([*argv, "--out", str(copy_)])
    assert code == 0, err
    text = (copy_ / "audit.json").read_text()
    assert str(first) + "/" not in text
    audit = json.loads(text)
    assert audit["rows"][0]["plan_file"].startswith(str(copy_))


def test_audit_rows_store_paths_relative_so_a_moved_folder_resumes(tmp_path: Path) -> None:
    sc = tmp_path / "one.json"
    sc.write_text(json.dumps(BASE))
    first, moved = tmp_path / "first", tmp_path / "elsewhere" / "moved"
    argv = ["audit", "--suite", str(sc), "--heuristics", "st", "--no-plots", "--quiet"]
    code, _o, err = run_main([*argv, "--out", str(first)])
    assert code == 0, err
    rows = list((first / "rows").glob("*.json"))
    assert rows and all(str(first) not in p.read_text() for p in rows)
    stored, sid = json.loads(rows[0].read_text()), rows[0].stem
    assert stored["scenario"]["file"] == f"./scenarios/{sid}.json"
    assert f" ./scenarios/{sid}.json " in stored["rows"][0]["reproduce"][0]
    before = json.loads((first / "audit.json").read_text())
    texts = [p.read_text() for p in sorted(rows)]
    moved.parent.mkdir()
    shutil.move(first, moved)
    code, _o, err = run_main([*argv, "--out", str(moved)])
    assert code == 0, err
    assert [p.read_text() for p in sorted((moved / "rows").glob("*.json"))] == texts
    audit = json.loads((moved / "audit.json").read_text())
    assert audit["summary"]["reused_scenarios"] == 1
    assert str(first) + "/" not in json.dumps(audit["rows"])
    assert audit["rows"][0]["plan_file"] == str(moved / "plans" / sid / "st.json")
    assert Path(audit["scenarios"][0]["file"]).is_file()
    same = json.dumps(before["rows"]).replace(str(first) + "/", str(moved) + "/")
    assert json.dumps(audit["rows"]) == same


@given(
    st.lists(
        st.sampled_from(["./", "././", "scenarios/", "plans/x", "repro-a", "a b", ".", "x/", "/"]),
        max_size=8,
    ).map("".join),
    st.sampled_from([".", "/tmp/audit", "rel/out", "/tmp/a b"]),
)
@settings(deadline=None)
def test_stored_row_paths_round_trip(text: str, base: str) -> None:
    from verification.audit_paths import from_stored, to_stored

    out = Path(base)
    obj = {"file": str(out / "scenarios" / "a.json"), "cmds": [text, f"sbomp plan {out}/{text}"]}
    stored = to_stored(obj, out)
    if " " not in base:
        assert from_stored(stored, out) == obj
        moved = Path("/elsewhere/m")
        assert from_stored(stored, moved)["file"] == str(moved / "scenarios" / "a.json")


# ------------------------------------------------------------------------------ class 8: help


def test_every_option_has_help_with_its_default() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = []
    for name, p in sub.choices.items():  # type: ignore[union-attr]
        for a in p._actions:
            if a.dest == "help":
                continue
            text = a.help or ""
            if not text:
                missing.append(f"{name} {a.option_strings or a.dest}: no help")
            elif a.option_strings and a.default not in (None, False) and "default" not in text:
                missing.append(f"{name} {a.option_strings}: no default in {text!r}")
    assert not missing, "\n".join(missing)
    assert "audit" in (parser.description or "") and (parser.description or "").endswith(".")


# -------------------------------------------------------------- class 9: the random generator


def test_old_random_draws_are_unchanged() -> None:
    from sbomp.suite import random_scenario

    h = hashlib.sha256()
    for seed in range(40):
        for small in (True, False):
            d = scenario_to_dict(random_scenario(seed, small=small))
            h.update(json.dumps(d, sort_keys=True).encode())
    # the digest of these draws before issue 28 (datasets and benchmarks are built on them)
    assert h.hexdigest() == "92c4011e638b32d26aa3912c93f1c2ab75e70ad55c33937fbd23bb25aecee89f"


def test_random_suite_is_feasible_and_any_keeps_the_old_draws() -> None:
    from sbomp.planner import PlanningInstance
    from verification.audit import load_suite

    feasible = load_suite("random:30:5")
    assert all(PlanningInstance(scenario_from_dict(e.scenario)).plan("st").states for e in feasible)
    old = load_suite("random:30:5:any")
    plans = [PlanningInstance(scenario_from_dict(e.scenario)).plan("st") for e in old]
    assert sum(not p.states for p in plans) == 9  # the count: these draws are kept
    with pytest.raises(ValueError, match="random:N:SEED:any"):
        load_suite("random:3:7:all")


# ------------------------------------------------------------------------------- the fuzz test

_HOSTILE_VALUES = [
    None,
    True,
    "x",
    [],
    {},
    -1,
    0,
    -0.0,
    1e-300,
    1e-10,
    1e300,
    1e17,
    2**63,
    10**400,
    float("nan"),
    float("inf"),
    -float("inf"),
]

CLASSES = ("value", "scale", "missing", "unknown", "duplicate", "nesting", "count", "literal")


def _leaves(obj: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _leaves(v, (*path, k))] + (
            [path] if path else []
        )
    if isinstance(obj, list):
        return [p for i, v in enumerate(obj) for p in _leaves(v, (*path, i))] + [path]
    return [path]


def _set(obj: Any, path: tuple[Any, ...], value: Any) -> None:
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


def _get(obj: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        obj = obj[k]
    return obj


def _base_scenarios() -> list[dict[str, Any]]:
    from sbomp.suite import builtin_dict

    out = [copy.deepcopy(BASE)]
    for name in ("receding_vehicle", "lane_change_ban", "green_wave"):
        d = builtin_dict(name)
        d.setdefault("planning", {}).update(horizon_s=80.0, horizon_t=10.0)
        out.append(d)
    return out


_BASES = _base_scenarios()


@st.composite
def hostile_scenario_text(draw: st.DrawFn) -> tuple[str, str]:
    """(class, JSON text) of a mutated valid scenario."""
    d = copy.deepcopy(draw(st.sampled_from(_BASES)))
    kind = draw(st.sampled_from(CLASSES))
    paths = _leaves(d)
    path = draw(st.sampled_from(paths))
    marker = "\u0001HOSTILE\u0001"
    raw: str | None = None
    if kind == "value":
        value = draw(
            st.one_of(
                st.sampled_from(_HOSTILE_VALUES),
                st.floats(allow_nan=True, allow_infinity=True),
                st.integers(-(10**20), 10**20),
            )
        )
        if isinstance(value, int) and abs(value) > 10**300:
            raw = str(value)
            value = marker
        _set(d, path, value)
    elif kind == "scale":
        numeric = [
            p
            for p in paths
            if isinstance(_get(d, p), int | float) and not isinstance(_get(d, p), bool)
        ]
        path = draw(st.sampled_from(numeric))
        factor = float(f"1e{draw(st.integers(-320, 320))}")  # inf / 0 beyond float64
        _set(d, path, (float(_get(d, path)) or 1.0) * factor)
    elif kind == "missing":
        parent = _get(d, path[:-1])
        if isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent.pop(path[-1])
    elif kind == "unknown":
        target = _get(d, path[:-1]) if isinstance(_get(d, path[:-1]), dict) else d
        target[draw(st.sampled_from(["colour", "dt", "", "x" * 300]))] = 1
    elif kind == "duplicate":
        key = path[-1]
        if isinstance(key, str):
            dup = draw(st.sampled_from(_HOSTILE_VALUES[:13]))
            raw = f"{json.dumps(dup)}, {json.dumps(key)}: {json.dumps(_get(d, path))}"
            _set(d, path, marker)
    elif kind == "nesting":
        depth = draw(st.sampled_from([2, 50, 5000, 100_000]))
        raw = "[" * depth + json.dumps(_get(d, path)) + "]" * depth
        _set(d, path, marker)
    elif kind == "count":
        n = draw(st.sampled_from([2, 50, 999, 1001, 3000]))
        extra = [{"id": f"x{i}", "lane": 0, "s": -30.0 - 6.0 * i, "v": 1.0} for i in range(n)]
        d["others"] = list(d.get("others", [])) + extra
    else:  # literal: NaN / Infinity / 1e400 as JSON text
        raw = draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e999", "1E-400"]))
        _set(d, path, marker)
    text = json.dumps(d, allow_nan=True)
    if raw is not None:
        text = text.replace(json.dumps(marker), raw, 1)
    return kind, text


def _judge(scenario: Path, plan: Path, code: int, err: str) -> None:
    event(f"exit {code}")
    assert "Traceback" not in err and "out of memory" not in err, err
    if code == 2:
        assert err.startswith("error: "), err
        return
    assert code in (0, 1), (code, err)
    report = check_files(scenario, plan)  # the checker must judge what the planner accepted
    assert report.ok, report.violations
    if code == 0:
        assert report.verdict == "VALID"


FUZZ_ARGS = ["--max-seconds", "3", "--max-expansions", "200000"]


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=hostile_scenario_text())
def test_fuzz_plan_in_process(tmp_path: Path, case: tuple[str, str]) -> None:
    """Every mutated scenario: exit 2 with ``error:`` and no traceback, or a checked plan."""
    _kind, text = case
    f, plan = tmp_path / "fuzz.json", tmp_path / "fuzz.plan.json"
    f.write_text(text)
    plan.unlink(missing_ok=True)
    code, _o, err = run_main(["plan", str(f), "--json", str(plan), *FUZZ_ARGS])
    _judge(f, plan, code, err)


@settings(
    max_examples=max(len(CLASSES), settings.default.max_examples // 12),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(case=hostile_scenario_text())
def test_fuzz_plan_subprocess_with_memory_limit(tmp_path: Path, case: tuple[str, str]) -> None:
    """The same in a subprocess under an 8 GiB address-space limit and a 60 s timeout."""
    _kind, text = case
    f, plan = tmp_path / "fuzz.json", tmp_path / "fuzz.plan.json"
    f.write_text(text)
    plan.unlink(missing_ok=True)
    r = subprocess.run(
        [PY, "-m", "sbomp.cli", "plan", str(f), "--json", str(plan), *FUZZ_ARGS],
        env=env(),
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_limit_memory,
    )
    _judge(f, plan, r.returncode, r.stderr)


def test_fuzz_covers_every_class() -> None:
    """Each mutation class is reachable (the strategies above draw them all)."""
    seen: set[str] = set()

    @settings(max_examples=200, derandomize=True, database=None)
    @given(case=hostile_scenario_text())
    def collect(case: tuple[str, str]) -> None:
        seen.add(case[0])

    collect()
    assert seen == set(CLASSES)


def test_load_scenario_names_nan_and_duplicates(tmp_path: Path) -> None:
    f = tmp_path / "x.json"
    f.write_text(json.dumps(BASE).replace('"v": 8.0', '"v": NaN'))
    with pytest.raises(ScenarioError, match=r"others\[0\]\.v: must be finite, got nan"):
        load_scenario(f)
    f.write_text(json.dumps(BASE).replace('"lanes": 2', '"lanes": 2, "lanes": 1'))
    with pytest.raises(ScenarioError, match=r"road\.lanes: duplicate key"):
        load_scenario(f)

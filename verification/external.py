"""Audit of plans produced elsewhere: ``sbomp audit --plans DIR`` and ``sbomp check --report``.

A folder holds pairs ``NAME.scenario.json`` (`sbomp.scenario/1`) + ``NAME.plan.json``
(`sbomp.plan/1`) or ``NAME.trajectory.json`` (`sbomp.trajectory/1`, docs/trajectory-schema.json;
both may be given: two rows), and CommonRoad pairs ``NAME.xml`` + ``NAME.solution.xml`` (a
trajectory solution, converted onto the imported corridor by :mod:`sbomp.commonroad_solution`
into ``OUT/converted/``). For every plan the audit reports

* the independent check: a `sbomp.plan/1` in lattice mode (in the continuous mode when it
  carries ``control_dt``, as the OCP references do), a trajectory in the timed continuous
  mode (:func:`verification.checker.check_timed_plan`): valid, or its violations;
* its energy recomputed exactly by the single-source model (:mod:`sbomp.model`): the
  dissipated energy of every constant-acceleration step, the lane-change costs, and the
  terminal cost V_free of its last state (the checker's); the checker's own integration is
  compared with it;
* C*, the lattice optimum of the oracle, and ``cost / C*``;
* J_OCP, the continuous CasADi reference for the same discrete choices (lane sequence and
  lane-change steps, the sides of every vehicle, the light windows, the step count):
  :func:`ocp_reference.reference.compute_reference` seeded with the plan itself (a lattice
  plan) or with the trajectory resampled on the planner's grid (:func:`seed_plan`), and
  ``cost / J_OCP`` (docs/CONVENTIONS.md 35);
* for a `sbomp.plan/1`, its own claims: ``cost / C*`` within its ``epsilon`` (statuses
  optimal and bounded), ``lower_bound <= C*``.

The result is an ``audit.json`` of schema ``sbomp.audit/1`` (rows of heuristic ``external``
with an ``external`` object), ``summary.md`` and ``report.html`` as :mod:`verification.audit`
writes them; a violation (an invalid plan, a broken claim, an error) makes the exit code 1.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import os
import re
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from verification.audit import (
    ABS_TOL,
    AUDIT_SCHEMA,
    REL_TOL,
    AuditConfig,
    _assemble,
    _blank_row_fields,
    _hash,
    _load_existing,
    _num,
    _safe_id,
    code_fingerprint,
    scenario_info,
    write_audit_files,
)
from verification.audit_paths import to_stored
from verification.audit_report import summary_markdown

SCENARIO_SUFFIX = ".scenario.json"
PLAN_SUFFIXES = {".plan.json": "plan", ".trajectory.json": "trajectory"}
#: a CommonRoad scenario NAME.xml and a solution of it NAME.solution.xml (converted)
SOLUTION_SUFFIX = ".solution.xml"
#: relative agreement required between the model's and the checker's energy
ENERGY_AGREEMENT = 1e-9


@dataclass(frozen=True)
class ExternalOptions:
    """Options of an external-plan audit: OCP references (``with_ocp``, ``ocp_refine``
    control intervals per planner step), processes, resume, plots."""

    with_ocp: bool = True
    ocp_refine: int = 1
    jobs: int = 0
    fresh: bool = False
    plots: bool = True


@dataclass(frozen=True)
class ExternalEntry:
    """One plan of the folder: its id, the scenario file and the plan file and kind."""

    sid: str
    scenario_file: str
    plan_file: str
    kind: str  # plan | trajectory | commonroad (a solution XML, converted first)


def find_pairs(folder: str | Path) -> list[ExternalEntry]:
    """The pairs of ``folder`` in name order; ValueError naming ``--plans`` for a folder
    without pairs, a plan without its scenario, or a scenario without a plan."""
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"--plans: {folder} is not a folder")
    scenarios = {p.name[: -len(SCENARIO_SUFFIX)]: p for p in d.glob("*" + SCENARIO_SUFFIX)}
    out: list[ExternalEntry] = []
    used: set[str] = set()
    for suffix, kind in PLAN_SUFFIXES.items():
        for p in sorted(d.glob("*" + suffix)):
            name = p.name[: -len(suffix)]
            if name not in scenarios:
                raise ValueError(f"--plans: {p} has no scenario {name}{SCENARIO_SUFFIX}")
            used.add(name)
            sid = _safe_id(name) + ("" if kind == "plan" else ".trajectory")
            out.append(ExternalEntry(sid, str(scenarios[name]), str(p), kind))
    for p in sorted(d.glob("*" + SOLUTION_SUFFIX)):
        name = p.name[: -len(SOLUTION_SUFFIX)]
        xml = d / f"{name}.xml"
        if not xml.is_file():
            raise ValueError(f"--plans: {p} has no CommonRoad scenario {name}.xml")
        out.append(ExternalEntry(_safe_id(name) + ".commonroad", str(xml), str(p), "commonroad"))
    alone = sorted(set(scenarios) - used)
    if alone:
        raise ValueError(
            f"--plans: {scenarios[alone[0]]} has no {alone[0]}.plan.json or "
            f"{alone[0]}.trajectory.json"
        )
    if not out:
        raise ValueError(f"--plans: no NAME{SCENARIO_SUFFIX} + NAME.plan.json pairs in {folder}")
    return sorted(out, key=lambda e: e.sid)


# ============================================================================ energy, seed


def exact_energy(sc: Any, timed: dict[str, Any]) -> tuple[float, float]:
    """(running energy [J] by :func:`sbomp.model.dissipated_energy_np`, lane-change costs [J])
    of states/actions with per-step lengths."""
    import numpy as np

    from sbomp.model import dissipated_energy_np

    t = np.array([x["t"] for x in timed["states"]], dtype=np.float64)
    v = np.array([x["v"] for x in timed["states"]], dtype=np.float64)
    a = np.array([x["a"] for x in timed["actions"]], dtype=np.float64)
    lc = sum(1 for x in timed["actions"] if x["lane_change"])
    h: Any = np.diff(t)  # one length per step (the model is vectorised over dt too)
    running = float(np.sum(dissipated_energy_np(v[:-1], a, h, sc.vehicle)))
    return running, lc * sc.planning.lane_change_cost


def _velocity_at(timed: dict[str, Any], times: Any) -> Any:
    """Speeds [m/s] of the piecewise-constant-acceleration motion at ``times`` (held at the
    last speed after its end)."""
    import numpy as np

    t = np.array([x["t"] for x in timed["states"]])
    v = np.array([x["v"] for x in timed["states"]])
    return np.interp(times, t, v)  # v is piecewise linear in t


def _position_at(timed: dict[str, Any], times: Any) -> Any:
    """Stations [m] of the piecewise-constant-acceleration motion at ``times`` (at constant
    speed after its end)."""
    import numpy as np

    t = np.array([x["t"] for x in timed["states"]])
    s = np.array([x["s"] for x in timed["states"]])
    v = np.array([x["v"] for x in timed["states"]])
    a = np.array([x["a"] for x in timed["actions"]] + [0.0])
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 1)
    tau = np.asarray(times) - t[i]
    return s[i] + v[i] * tau + 0.5 * a[i] * tau * tau


def seed_plan(sc: Any, timed: dict[str, Any], terminal_cost: float, match: str = "speed") -> Any:
    """The trajectory on the planner's grid, as the OCP's seed (its discrete choices).

    States at ``t0 + i dt``; each step's acceleration (clipped to the vehicle's bounds) makes
    the seed's speed (``match="speed"``) or its station (``"position"``: the instants it
    crosses stop lines stay close to the trajectory's) at the next grid instant the
    trajectory's; positions are integrated exactly from the start; a lane change starts at
    the grid step nearest its start instant; the step count is that of the trajectory's
    duration, extended (at constant speed) or cut where the goal is reached. Its cost is its
    own running cost plus ``terminal_cost`` (the trajectory's).
    """
    import numpy as np

    from ocp_reference.reference import exact_running_cost
    from ocp_reference.trajectory import Trajectory, simulate
    from sbomp.plan import Plan

    pl, veh = sc.planning, sc.vehicle
    states, actions = timed["states"], timed["actions"]
    t0, t_end = float(states[0]["t"]), float(states[-1]["t"])
    n = max(1, math.ceil((t_end - t0) / pl.dt - 1e-9))
    s_goal = sc.ego.s + pl.horizon_s
    reached = states[-1]["s"] >= s_goal - 1e-9
    times = t0 + pl.dt * np.arange(n + 1)
    if match == "position":
        sg = _position_at(timed, times)
        acc: list[float] = []
        s_i, v_i = float(sc.ego.s), float(sc.ego.v)
        for i in range(n):
            x = 2.0 * (float(sg[i + 1]) - s_i - v_i * pl.dt) / pl.dt**2
            x = min(max(x, veh.a_min, -v_i / pl.dt), veh.a_max)
            acc.append(x)
            s_i, v_i = s_i + v_i * pl.dt + 0.5 * x * pl.dt**2, v_i + x * pl.dt
        a = np.array(acc)
    else:
        vg = _velocity_at(timed, times)
        a = np.clip(np.diff(vg) / pl.dt, veh.a_min, veh.a_max)
    s, v = simulate(sc.ego.s, sc.ego.v, a, pl.dt)
    while reached and s[-1] < s_goal - 1e-9 and a.size < 10 * (n + 1):  # short of the goal
        a = np.append(a, 0.0 if v[-1] > 0.5 else min(veh.a_max, 1.0))
        s, v = simulate(sc.ego.s, sc.ego.v, a, pl.dt)
    hit = np.flatnonzero(s >= s_goal - 1e-9)
    if hit.size and hit[0] >= 1:
        a = a[: hit[0]]
        s, v = s[: hit[0] + 1], v[: hit[0] + 1]
    m = a.size
    lane = np.full(m + 1, int(states[0]["lane"]), dtype=np.int64)
    to_lane = lane.copy()
    lc = np.zeros(m, dtype=np.int64)
    starts = [
        (round((float(states[i]["t"]) - t0) / pl.dt), int(x["lane_change"]))
        for i, x in enumerate(actions)
        if x["lane_change"]
    ]
    busy_until, k_lc = -1, pl.lane_change_steps
    for j, d in starts:
        if j >= m or j <= busy_until:
            continue
        lc[j] = d
        src = int(lane[j])
        for i in range(j + 1, m + 1):
            if i < j + k_lc:
                lane[i], to_lane[i] = src, src + d
            else:
                lane[i] = to_lane[i] = src + d
        busy_until = j + k_lc - 1
    traj = Trajectory(t0, pl.dt, s, v, a, lane, to_lane, lc)
    st, ac = traj.states_actions()
    running = exact_running_cost(traj, sc)
    terminal = 0.0 if s[-1] >= s_goal - 1e-9 else terminal_cost
    return Plan("bounded", running + terminal, 0.0, "external-seed", 1.0, st, ac, {})


# ============================================================================ one plan


def _read(path: str) -> Any:
    from sbomp.scenario import read_json

    return read_json(path)


def _timed_of_plan(pd: dict[str, Any]) -> dict[str, Any]:
    """A `sbomp.plan/1`'s states and actions (already per step)."""
    return {"states": pd.get("states", []), "actions": pd.get("actions", [])}


def _sbomp_plan(timed: dict[str, Any], cost: float, label: str) -> Any:
    from sbomp.plan import Plan, PlanAction, PlanState

    st = tuple(
        PlanState(float(x["t"]), float(x["s"]), float(x["v"]), int(x["lane"]), int(x["to_lane"]))
        for x in timed["states"]
    )
    ac = tuple(PlanAction(float(x["a"]), int(x["lane_change"])) for x in timed["actions"])
    return Plan("bounded", cost, 0.0, label, 1.0, st, ac, {})


def _check(entry: ExternalEntry, scenario: dict[str, Any], obj: Any) -> tuple[Any, Any, str]:
    """(checker report, timed states/actions, mode)."""
    from verification.checker import check_plan
    from verification.trajectory import check_trajectory, timed_plan

    if entry.kind == "trajectory":
        return check_trajectory(scenario, obj), timed_plan(obj, scenario), "timed"
    continuous = isinstance(obj, dict) and "control_dt" in obj
    rep = check_plan(scenario, obj, continuous=continuous)
    timed = _timed_of_plan(obj) if isinstance(obj, dict) else {"states": [], "actions": []}
    return rep, timed, "continuous" if continuous else "lattice"


def _ocp(
    sc: Any,
    scenario: dict[str, Any],
    seeds: list[tuple[str, Any]],
    cost: float,
    out_file: Path,
    refine: int,
    inst: Any,
) -> tuple[dict[str, Any], Any]:
    """The OCP reference of the first seed that gives one (IPOPT converged): its row entry
    (with ``ratio`` = cost / J_OCP and the seed's name) and its overlay plan (None unless
    IPOPT converged)."""
    from ocp_reference.reference import compute_reference
    from sbomp.plan import plan_from_dict
    from sbomp.scenario import write_json_atomic
    from verification.checker import check_plan

    t = time.perf_counter()
    name, ref = "", None
    for candidate, seed in seeds:
        name, ref = candidate, compute_reference(sc, seed, refine=refine, instance=inst)
        if ref.ok:
            break
    assert ref is not None, "no seed"
    d = ref.to_dict()
    write_json_atomic(out_file, d)
    ok = bool(ref.ok and d.get("states"))
    j = _num(ref.reference_cost)
    row = {
        "status": str(ref.status),
        "checker_ok": bool(check_plan(scenario, d, continuous=True).ok) if ok else None,
        "reference_cost": j,
        "gap": (cost - j) / cost if j is not None and cost else None,
        "ratio": cost / j if j else None,
        "tolerance": _num(ref.tolerance),
        "seconds": time.perf_counter() - t,
        "message": str(ref.message),
        "file": str(out_file),
        "seed": name,
    }
    return row, plan_from_dict(d) if ok else None


def _claims(pd: dict[str, Any], row: dict[str, Any], c_star: float | None) -> list[dict[str, str]]:
    """The broken claims of an external `sbomp.plan/1`: its epsilon and its lower bound."""
    out: list[dict[str, str]] = []
    eps = row["epsilon"]
    if pd.get("status") in ("optimal", "bounded") and row["ratio"] is not None:
        if row["ratio"] > eps * (1 + REL_TOL) + REL_TOL:
            out.append(
                {
                    "kind": "suboptimality",
                    "message": f"cost/C* = {row['ratio']:.6f} > its claimed epsilon {eps:g}",
                }
            )
    lb = row["lower_bound"]
    if c_star is not None and lb is not None and lb > c_star * (1 + REL_TOL) + ABS_TOL:
        out.append(
            {
                "kind": "certificate",
                "message": f"its lower bound {lb / 1e3:.6f} kJ > C* = {c_star / 1e3:.6f} kJ",
            }
        )
    return out


def audit_external(task: dict[str, Any]) -> dict[str, Any]:
    """Audit one external plan (in a worker process) and write ``OUT/rows/<sid>.json``."""
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import save_scenario, scenario_from_dict, write_json_atomic

    entry = ExternalEntry(**task["entry"])
    opt = ExternalOptions(**task["options"])
    out = Path(task["out"])
    t_all = time.perf_counter()
    scenario = task["scenario"]
    sc = scenario_from_dict(scenario)
    sfile = out / "scenarios" / f"{entry.sid}.json"
    save_scenario(sc, sfile)
    info = scenario_info(
        entry.sid, entry.scenario_file, str(sfile), task["key"], sc, warm_up_seconds=0.0
    )
    notes: list[str] = info["notes"]
    obj = task["plan"]
    label = _label(entry, obj)
    claimed_eps = _num(obj.get("epsilon")) if isinstance(obj, dict) else None
    row: dict[str, Any] = {
        "id": f"{entry.sid}/external",
        "scenario": entry.sid,
        "heuristic": "external",
        "label": label,
        "anchor": None,
        "epsilon": max(1.0, claimed_eps or 1.0) if entry.kind == "plan" else 1.0,
        "weight": None,
        **_blank_row_fields(None, str(sfile)),
        "reproduce": [
            f"sbomp check {entry.scenario_file} {entry.plan_file}",
            f"sbomp check {entry.scenario_file} {entry.plan_file} --report {out}/repro-{entry.sid}",
        ],
        "note": "",
        "violations": [],
        "external": None,
    }
    plan_for_plot = overlay = None
    try:
        inst = PlanningInstance(sc)
        info["lattice_seconds"] = float(inst.build_seconds.get("lattice", 0.0))
        info["start_safe"] = bool(inst.start_is_safe())
        t = time.perf_counter()
        try:
            _h, c = inst.oracle()
            info["c_star"] = _num(c)
            info["oracle_status"] = "optimal" if info["c_star"] is not None else "infeasible"
        except Exception as e:  # too large for the dense oracle, typically
            notes.append(f"oracle unavailable: {e}")
            info["oracle_status"] = "unavailable"
        info["oracle_seconds"] = time.perf_counter() - t
        c_star = info["c_star"]
        row["c_star"] = c_star
        rep, timed, mode = _check(entry, scenario, obj)
        row["checker"] = {
            "ok": bool(rep.ok),
            "recomputed_cost": _num(rep.recomputed_cost),
            "violations": [v.to_dict() for v in rep.violations],
        }
        ext = _external_fields(entry, obj, sc, rep, timed, mode)
        row["external"] = ext
        row["status"] = str(obj.get("status", "bounded")) if entry.kind == "plan" else "external"
        if row["status"] not in ("optimal", "bounded", "infeasible", "budget"):
            row["status"] = "external"
        cost = ext["cost"]
        row["cost"] = cost
        row["plan_file"] = entry.plan_file
        n_steps = len(timed["actions"])
        row["path_length"] = n_steps if timed["states"] else None
        if entry.kind == "plan":
            _plan_claims(row, obj, n_steps)
        if cost is not None and c_star is not None:
            row["ratio"] = cost / c_star if c_star > 0 else (1.0 if cost == 0 else None)
        lb = row["lower_bound"]
        if cost is not None and lb is not None and lb > 0:
            row["certified_ratio"] = cost / lb
        if lb is not None and c_star is not None:
            row["lower_bound_ok"] = bool(lb <= c_star * (1 + REL_TOL) + ABS_TOL)
        row["guarantee"]["note"] = "an external plan: no heuristic to check"
        if cost is not None and timed["states"]:
            plan_for_plot = _sbomp_plan(_uniform(timed), cost, label)
        if opt.with_ocp and cost is not None and len(timed["states"]) > 1:
            ref_file = out / "plans" / f"{entry.sid}.ocp.json"
            try:
                seeds = _seed(entry, obj, sc, timed, mode, ext)
                row["ocp"], overlay = _ocp(
                    sc, scenario, seeds, cost, ref_file, opt.ocp_refine, inst
                )
            except ImportError as e:
                row["ocp"] = {"status": "unavailable", "message": f"ocp_reference: {e}"}
            except Exception as e:  # the reference's failure is not the plan's (CONVENTIONS 34)
                msg = f"OCP reference failed: {type(e).__name__}: {e}"
                row["ocp"] = {"status": "error", "message": msg}
                notes.append(f"{label}: {msg}")
        row["violations"] = _violations(entry, obj, row, mode)
    except Exception as e:  # a crash is a finding, not the end of the audit
        row["status"] = "error"
        row["note"] = f"{type(e).__name__}: {e}"
        row["violations"] = [{"kind": "error", "message": row["note"]}]
        row["traceback"] = traceback.format_exc(limit=6)
    row["wall_seconds"] = time.perf_counter() - t_all
    if opt.plots:
        _plot(sc, plan_for_plot, overlay, out / "plots" / f"{entry.sid}.png", info, label)
    info["seconds"] = time.perf_counter() - t_all
    result = {"schema": AUDIT_SCHEMA, "key": task["key"], "scenario": info, "rows": [row]}
    write_json_atomic(out / "rows" / f"{entry.sid}.json", to_stored(result, out))
    return result


def _plan_claims(row: dict[str, Any], obj: dict[str, Any], n_steps: int) -> None:
    """A `sbomp.plan/1`'s own numbers into its row: lower bound, search statistics."""
    row["lower_bound"] = _num(obj.get("lower_bound"))
    stats = obj.get("stats") or {}
    for key in ("expanded", "generated", "reopened"):
        x = stats.get(key)
        if isinstance(x, int | float) and not isinstance(x, bool) and x >= 0:
            row[key] = int(x)
    if row["expanded"] is not None and n_steps:
        row["expansions_per_step"] = row["expanded"] / n_steps
    if isinstance(stats.get("seconds"), int | float):
        row["search_seconds"] = float(stats["seconds"])


def _label(entry: ExternalEntry, obj: Any) -> str:
    if not isinstance(obj, dict):
        return "external"
    name = obj.get("planner") if entry.kind == "trajectory" else obj.get("heuristic")
    return str(name) if isinstance(name, str) and name else "external"


def _uniform(timed: dict[str, Any]) -> dict[str, Any]:
    return {"states": timed["states"], "actions": timed["actions"]}


def _external_fields(
    entry: ExternalEntry, obj: Any, sc: Any, rep: Any, timed: dict[str, Any], mode: str
) -> dict[str, Any]:
    """The row's ``external`` object: the plan's kind, mode, claims and exact energy."""
    claimed = (
        _num(obj.get("cost")) if isinstance(obj, dict) and obj.get("cost") is not None else None
    )
    ext: dict[str, Any] = {
        "kind": entry.kind,
        "mode": mode,
        "file": entry.plan_file,
        "scenario_source": entry.scenario_file,
        "planner": _label(entry, obj),
        "claimed_cost": claimed,
        "running_energy": None,
        "lane_change_cost": None,
        "terminal_cost": _num(rep.terminal_cost),
        "cost": None,
        "checker_cost": _num(rep.recomputed_cost),
        "states": len(timed["states"]),
        "duration": None,
        "converted_from": (obj.get("metadata") or {}).get("converted_from")
        if isinstance(obj, dict) and isinstance(obj.get("metadata"), dict)
        else None,
    }
    if len(timed["states"]) < 2 or ext["terminal_cost"] is None:
        return ext
    try:
        running, lcc = exact_energy(sc, timed)
    except (KeyError, TypeError, ValueError):
        return ext
    ext["running_energy"] = running
    ext["lane_change_cost"] = lcc
    ext["cost"] = running + lcc + ext["terminal_cost"]
    ext["duration"] = float(timed["states"][-1]["t"]) - float(timed["states"][0]["t"])
    return ext


def _seed(
    entry: ExternalEntry, obj: Any, sc: Any, timed: dict[str, Any], mode: str, ext: dict[str, Any]
) -> list[tuple[str, Any]]:
    """The OCP's seeds, in the order tried: a lattice plan itself; anything else resampled on
    the grid, matching its speeds, else its stations (CONVENTIONS 34)."""
    from sbomp.plan import plan_from_dict

    if mode == "lattice":
        return [("plan", plan_from_dict(dict(obj, cost=ext["cost"])))]
    terminal = float(ext["terminal_cost"] or 0.0)
    return [
        (match, seed_plan(sc, _uniform(timed), terminal, match)) for match in ("speed", "position")
    ]


def _violations(
    entry: ExternalEntry, obj: Any, row: dict[str, Any], mode: str
) -> list[dict[str, str]]:
    out: list[dict[str, str]] = []
    chk = row["checker"]
    if chk is not None and not chk["ok"]:
        first = "; ".join(f"[{v['kind']}] {v['message']}" for v in chk["violations"][:3])
        more = len(chk["violations"]) - 3
        out.append({"kind": "checker", "message": first + (f" (+{more} more)" if more > 0 else "")})
    ext = row["external"] or {}
    if ext.get("cost") is not None and ext.get("checker_cost") is not None:
        a, b = ext["cost"], ext["checker_cost"]
        if abs(a - b) > ENERGY_AGREEMENT * max(1.0, abs(b)):
            out.append(
                {
                    "kind": "error",
                    "message": f"the model's energy {a!r} J and the checker's {b!r} J disagree",
                }
            )
    if entry.kind == "plan" and isinstance(obj, dict):
        out += _claims(obj, row, row["c_star"])
    ocp = row["ocp"]
    cost = row["cost"]
    if mode == "lattice" and ocp and ocp.get("reference_cost") is not None and cost is not None:
        tol = ocp.get("tolerance") or (REL_TOL * abs(cost))
        if chk is not None and chk["ok"] and ocp["reference_cost"] > cost + tol:
            out.append(
                {
                    "kind": "ocp_above_plan",
                    "message": f"OCP reference {ocp['reference_cost'] / 1e3:.6f} kJ > plan "
                    f"{cost / 1e3:.6f} kJ (tolerance {tol:.3g} J)",
                }
            )
    return out


def _plot(sc: Any, plan: Any, overlay: Any, path: Path, info: dict[str, Any], label: str) -> None:
    from sbomp.plotting import plot_plan

    try:
        plot_plan(sc, plan, path, overlay=overlay)
        info["plot"] = str(path)
        info["plot_plan"] = label if plan is not None else None
    except Exception as e:
        info["notes"].append(f"plot failed: {type(e).__name__}: {e}")


# ============================================================================ the run


def _progress(done: int, total: int, t0: float, last: str, stream: Any) -> None:
    if stream is None:
        return
    stream.write(f"audit --plans {done}/{total}  {time.perf_counter() - t0:6.1f} s  {last}\n")
    stream.flush()


def run_external_audit(
    entries: Sequence[ExternalEntry],
    out: str | Path,
    options: ExternalOptions = ExternalOptions(),  # noqa: B008 - frozen
    *,
    source: str = "",
    argv: Sequence[str] | None = None,
    progress: Any = sys.stderr,
) -> dict[str, Any]:
    """Audit ``entries``; write ``audit.json``, ``summary.md``, ``report.html`` under ``out``
    and return the audit object (``summary.ok`` False when any violation was found).
    Input files that cannot be read raise :class:`sbomp.scenario.ScenarioError` (or
    :class:`verification.checker.CheckerInputError`) naming the file and the field."""
    from sbomp.scenario import ScenarioError, scenario_from_dict
    from verification.checker import CheckerInputError
    from verification.trajectory import timed_plan

    if options.ocp_refine < 1:
        raise ValueError(f"--ocp-refine: must be >= 1, got {options.ocp_refine}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks, results, reused = [], {}, 0
    opt_d = asdict(options)
    converted = []
    for e in entries:
        if e.kind == "commonroad":
            e = _convert_solution(e, out)
        converted.append(e)
    entries = converted
    for e in entries:
        scenario, plan = _read(e.scenario_file), _read(e.plan_file)
        try:
            scenario_from_dict(scenario)
        except ScenarioError as err:
            raise ScenarioError(f"{e.scenario_file}: {err}") from None
        if e.kind == "trajectory":
            try:
                timed_plan(plan, scenario)
            except CheckerInputError as err:
                raise ScenarioError(f"{e.plan_file}: {err}") from None
        elif not isinstance(plan, dict) or plan.get("schema") != "sbomp.plan/1":
            got = plan.get("schema") if isinstance(plan, dict) else type(plan).__name__
            raise ScenarioError(f"{e.plan_file}: schema: expected 'sbomp.plan/1', got {got!r}")
        key = _hash(
            {
                "scenario": scenario,
                "plan": plan,
                "kind": e.kind,
                "code": code_fingerprint(),
                "with_ocp": options.with_ocp,
                "ocp_refine": options.ocp_refine,
                "plots": options.plots,
            }
        )
        existing = None if options.fresh else _load_existing(out / "rows" / f"{e.sid}.json", key)
        if existing is not None:
            results[e.sid] = existing
            reused += 1
            continue
        tasks.append(
            {
                "entry": asdict(e),
                "options": opt_d,
                "scenario": scenario,
                "plan": plan,
                "out": str(out),
                "key": key,
            }
        )
    jobs = options.jobs or min(os.cpu_count() or 1, max(len(tasks), 1))
    done = reused
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            res = audit_external(task)
            results[res["scenario"]["id"]] = res
            done += 1
            _progress(done, len(entries), t0, res["scenario"]["id"], progress)
    else:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            for res in pool.map(audit_external, tasks):
                results[res["scenario"]["id"]] = res
                done += 1
                _progress(done, len(entries), t0, res["scenario"]["id"], progress)
    ordered = [results[e.sid] for e in entries]
    config = AuditConfig(
        suite=f"plans:{source}",
        heuristics=(),
        epsilons=(),
        anchors=(),
        with_ocp=options.with_ocp,
        ocp_refine=options.ocp_refine,
        plots=options.plots,
    )
    audit = _assemble(config, out, ordered, argv, time.perf_counter() - t0, reused, jobs)
    audit["config"]["plans"] = source
    write_audit_files(audit, out, external_summary)
    return audit


def external_summary(audit: dict[str, Any]) -> str:
    """``summary.md`` of an external audit: the audit's, with a table of the plans (verdict,
    cost, C*, J_OCP, the ratios) after its violations."""
    text = summary_markdown(audit)
    src = audit["config"].get("plans", "")
    text = re.sub(r"\nHeuristics [^\n]*\n", f"\nExternal plans from `{src}`.\n", text, count=1)
    lines = ["## External plans", ""]
    lines.append(
        "| plan | planner | kind | verdict | cost kJ | claimed kJ | C* kJ | cost/C* | "
        "J_OCP kJ | cost/J_OCP |"
    )
    lines.append("|" + "---|" * 10)

    def f(x: float | None, scale: float = 1.0, fmt: str = ".3f") -> str:
        return "–" if x is None else format(x / scale, fmt)

    for r in audit["rows"]:
        x = r.get("external") or {}
        ocp = r["ocp"] or {}
        verdict = ", ".join(dict.fromkeys(v["kind"] for v in r["violations"])) or "valid"
        lines.append(
            f"| `{r['scenario']}` | {r['label']} | {x.get('kind', '–')} | {verdict} | "
            f"{f(r['cost'], 1e3)} | {f(x.get('claimed_cost'), 1e3)} | {f(r['c_star'], 1e3)} | "
            f"{f(r['ratio'], fmt='.4f')} | {f(ocp.get('reference_cost'), 1e3)} | "
            f"{f(ocp.get('ratio'), fmt='.4f')} |"
        )
    table = "\n".join(lines) + "\n\n"
    at = text.find("## Heuristics")
    return text[:at] + table + text[at:] if at >= 0 else text + "\n" + table


def _convert_solution(e: ExternalEntry, out: Path) -> ExternalEntry:
    """A CommonRoad pair converted (:mod:`sbomp.commonroad_solution`) into
    ``OUT/converted/NAME.scenario.json`` + ``NAME.trajectory.json``, audited as those."""
    from sbomp.commonroad_solution import import_solution
    from sbomp.scenario import save_scenario, write_json_atomic

    sc, traj, _info = import_solution(e.scenario_file, e.plan_file)
    name = e.sid[: -len(".commonroad")]
    base = out / "converted" / name
    save_scenario(sc, f"{base}.scenario.json")
    write_json_atomic(f"{base}.trajectory.json", traj)
    return ExternalEntry(e.sid, f"{base}.scenario.json", f"{base}.trajectory.json", "trajectory")


def audit_folder(
    folder: str | Path,
    out: str | Path,
    options: ExternalOptions = ExternalOptions(),  # noqa: B008 - frozen
    **kw: Any,
) -> dict[str, Any]:
    """``sbomp audit --plans FOLDER``: :func:`run_external_audit` over its pairs."""
    return run_external_audit(find_pairs(folder), out, options, source=str(folder), **kw)


def audit_pair(
    scenario_file: str | Path,
    plan_file: str | Path,
    out: str | Path,
    options: ExternalOptions = ExternalOptions(),  # noqa: B008 - frozen
    **kw: Any,
) -> dict[str, Any]:
    """``sbomp check SCENARIO PLAN --report OUT``: the audit of one plan or trajectory (its
    kind read from the file's ``schema``)."""
    from verification.trajectory import TRAJECTORY_SCHEMA

    obj = _read(str(plan_file))
    kind = (
        "trajectory" if isinstance(obj, dict) and obj.get("schema") == TRAJECTORY_SCHEMA else "plan"
    )
    name = Path(plan_file).name
    for suffix in (*PLAN_SUFFIXES, ".json"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    sid = _safe_id(name) + ("" if kind == "plan" else ".trajectory")
    entry = ExternalEntry(sid, str(scenario_file), str(plan_file), kind)
    return run_external_audit([entry], out, options, source=str(plan_file), **kw)


__all__ = [
    "ExternalEntry",
    "ExternalOptions",
    "audit_folder",
    "audit_pair",
    "exact_energy",
    "find_pairs",
    "run_external_audit",
    "seed_plan",
]

"""The audit: every scenario x heuristic x epsilon planned, re-checked, compared with C*.

For each scenario of a suite (the built-in one, seeded random scenarios, or a folder of scenario
files) and each heuristic row (admissible heuristics once; bounded ones per anchor and epsilon),
the audit records

* the plan (status, cost, the planner's certified lower bound, expansions, path length, times),
* the independent check of the plan (:func:`verification.checker.check_plan`),
* the optimum C* of the oracle (backward induction, :meth:`PlanningInstance.oracle`) and the
  realized suboptimality ``cost / C*``,
* the heuristic's own guarantee, checked on every reachable state against h_*: admissibility
  (``h <= h_*``) for admissible heuristics; for bounded ones the band ``h_A <= h <= eps h_A``
  and epsilon-admissibility ``h <= eps h_*``,
* optionally (``with_ocp``) the continuous CasADi reference of the plan (:mod:`ocp_reference`),
  which must not cost more than the plan.

A *violation* is any broken guarantee: ``cost / C* > eps``, a certified lower bound above C*, a
heuristic outside its guarantee, a checker failure, an OCP reference above its plan, a search
that did not finish or disagrees with the oracle on feasibility, or an error. Violations are
listed first everywhere (``audit.json``, ``summary.md``, ``report.html``), each with the
commands and the scenario file that reproduce it, and make the audit exit with code 1.

Scenarios run as the tasks of a sweep (:mod:`sbomp.sweep`: local processes or a Dask
cluster, ``--engine``); each scenario's result is written atomically to
``OUT/rows/<scenario>.json`` under a key (hash of the scenario and of the options), and a rerun
with the same key reuses it (resumable). ``audit.json`` follows ``docs/audit-schema.json``
(schema ``sbomp.audit/1``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from verification.audit_paths import from_stored, to_stored

AUDIT_SCHEMA = "sbomp.audit/1"
#: the JSON Schema of audit.json (in the source tree)
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "docs" / "audit-schema.json"

ADMISSIBLE_HEURISTICS = ("zero", "dp", "mb", "st", "oracle")
BOUNDED_HEURISTICS = ("weighted", "clamped-oracle", "ml")
HEURISTIC_CHOICES = ADMISSIBLE_HEURISTICS + BOUNDED_HEURISTICS
DEFAULT_HEURISTICS = ("dp", "mb", "st", "ml")
DEFAULT_EPSILONS = (1.1, 1.5)
DEFAULT_ANCHORS = ("dp", "st")
#: weight above the claimed epsilon of the deliberately bad heuristic of ``plant_violation``
PLANT_EXCESS = 0.5

#: violation kinds, in the order they are listed (most serious first)
VIOLATION_KINDS = (
    "checker",
    "suboptimality",
    "certificate",
    "admissibility",
    "band",
    "ocp_above_plan",
    "status",
    "error",
)
#: relative tolerance of cost / C* <= eps, lower_bound <= C* and the heuristic guarantees
REL_TOL = 1e-9
#: absolute tolerance [J] of the cost comparisons
ABS_TOL = 1e-6


# ============================================================================ configuration


@dataclass(frozen=True)
class RowSpec:
    """One heuristic row of the audit.

    ``heuristic`` is a planner heuristic, ``ml`` (the learned one) or ``planted`` (the
    deliberately bad heuristic of :attr:`AuditConfig.plant_violation`: weighted A* with weight
    ``weight`` while ``epsilon`` is claimed). ``anchor`` is None for admissible heuristics.
    """

    heuristic: str
    anchor: str | None = None
    epsilon: float = 1.0
    weight: float | None = None

    @property
    def bounded(self) -> bool:
        return self.anchor is not None

    @property
    def label(self) -> str:
        """Short display name: ``st``, ``ml[dp]``, ``planted[st]``."""
        return f"{self.heuristic}[{self.anchor}]" if self.bounded else self.heuristic

    @property
    def row_id(self) -> str:
        """File-name-safe identifier, unique within a scenario."""
        if not self.bounded:
            return self.heuristic
        return f"{self.heuristic}-{self.anchor}-eps{self.epsilon:g}"

    @property
    def group(self) -> str:
        """Label with epsilon (the series of the plots and the summary table)."""
        return self.label if not self.bounded else f"{self.label} {self.epsilon:g}"


@dataclass(frozen=True)
class AuditConfig:
    """Options of one audit run (see ``sbomp audit --help``)."""

    suite: str = "builtin"
    heuristics: tuple[str, ...] = DEFAULT_HEURISTICS
    epsilons: tuple[float, ...] = DEFAULT_EPSILONS
    anchors: tuple[str, ...] = DEFAULT_ANCHORS
    checkpoint: str | None = None
    with_ocp: bool = False
    ocp_refine: int = 1
    jobs: int = 0  # 0: min(cpu count, scenarios)
    fresh: bool = False
    reopen: bool = True
    max_expansions: int = 20_000_000
    max_seconds: float = 60.0
    plant_violation: bool = False
    plots: bool = True
    ml_check: str = "searched"  # h_ML's band on: searched | dense (every reachable) | none

    def specs(self) -> list[RowSpec]:
        """The heuristic rows, in report order."""
        out: list[RowSpec] = []
        for h in self.heuristics:
            if h in ADMISSIBLE_HEURISTICS:
                out.append(RowSpec(h))
            else:
                for a in self.anchors:
                    for e in self.epsilons:
                        out.append(RowSpec(h, a, float(e)))
        if self.plant_violation:
            eps = float(self.epsilons[0]) if self.epsilons else 1.1
            anchor = "st" if "st" in self.anchors or not self.anchors else self.anchors[0]
            out.append(RowSpec("planted", anchor, eps, eps + PLANT_EXCESS))
        return out

    def validate(self) -> None:
        """Raise ValueError naming the option for bad values."""
        for h in self.heuristics:
            if h not in HEURISTIC_CHOICES:
                raise ValueError(
                    f"--heuristics: unknown {h!r} (one of {', '.join(HEURISTIC_CHOICES)})"
                )
        for e in self.epsilons:
            if not (math.isfinite(e) and e >= 1.0):
                raise ValueError(f"--epsilons: must be >= 1, got {e}")
        for a in self.anchors:
            if a not in ("dp", "st"):
                raise ValueError(f"--anchors: unknown {a!r} (one of dp, st)")
        needs_band = any(h in BOUNDED_HEURISTICS for h in self.heuristics) or self.plant_violation
        if needs_band and (not self.epsilons or not self.anchors):
            raise ValueError("--epsilons/--anchors: bounded heuristics need at least one of each")
        if self.ml_check not in ("searched", "dense", "none"):
            raise ValueError(f"--ml-check: unknown {self.ml_check!r} (searched, dense, none)")
        if self.ocp_refine < 1:
            raise ValueError(f"--ocp-refine: must be >= 1, got {self.ocp_refine}")
        if self.max_seconds <= 0 or self.max_expansions <= 0:
            raise ValueError("--max-seconds/--max-expansions: must be > 0")

    def key_fields(self) -> dict[str, Any]:
        """The options a scenario's result depends on (part of its resume key)."""
        ckpt: Any = self.checkpoint
        if ckpt and os.path.exists(ckpt):
            st = os.stat(ckpt)
            ckpt = [os.path.abspath(ckpt), st.st_size, st.st_mtime_ns]
        return {
            "schema": AUDIT_SCHEMA,
            "code": code_fingerprint(),
            "rows": [asdict(s) for s in self.specs()],
            "checkpoint": ckpt,
            "with_ocp": self.with_ocp,
            "ocp_refine": self.ocp_refine,
            "reopen": self.reopen,
            "max_expansions": self.max_expansions,
            "max_seconds": self.max_seconds,
            "plots": self.plots,
            "ml_check": self.ml_check,
        }


def code_fingerprint() -> str:
    """Hash of the source of the packages a result depends on (sbomp, ocp_reference,
    verification): a result computed by other code is never reused."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in ("sbomp", "ocp_reference", "verification"):
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


# ============================================================================ suites


@dataclass(frozen=True)
class SuiteEntry:
    """A scenario of the suite: its identifier (file-name safe, unique) and its JSON object."""

    sid: str
    scenario: dict[str, Any]
    source: str


def _safe_id(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "scenario"


def load_suite(spec: str) -> list[SuiteEntry]:
    """Scenarios of ``builtin``, ``random:N:SEED``, a folder of ``*.json`` or one file.

    Raises ValueError (naming ``--suite``) or :class:`sbomp.scenario.ScenarioError`.
    """
    from sbomp.scenario import load_scenario, scenario_to_dict

    entries: list[tuple[str, dict[str, Any], str]] = []
    if spec == "builtin":
        from sbomp.suite import builtin_dict, builtin_names

        for name in builtin_names():
            entries.append((name, builtin_dict(name), f"builtin:{name}"))
    elif spec.startswith("commonroad:"):
        from verification.commonroad_suite import suite_entries

        entries += suite_entries(spec)
    elif spec.startswith("random:"):
        # random:N:SEED: plausibly feasible draws; random:N:SEED:any: every draw (CONVENTIONS 27)
        parts = spec.split(":")
        try:
            n, seed = int(parts[1]), int(parts[2])
            if len(parts) not in (3, 4) or n < 1 or (len(parts) == 4 and parts[3] != "any"):
                raise ValueError
        except (ValueError, IndexError):
            raise ValueError(
                f"--suite: expected random:N:SEED or random:N:SEED:any with N >= 1, got {spec!r}"
            ) from None
        from sbomp.suite import random_scenarios

        for sc in random_scenarios(n, seed, feasible=len(parts) == 3):
            entries.append((sc.name, scenario_to_dict(sc), spec))
    else:
        path = Path(spec)
        if path.is_dir():
            files = sorted(path.glob("*.json"))
            if not files:
                raise ValueError(f"--suite: no *.json scenario files in {spec}")
        elif path.is_file():
            files = [path]
        else:
            raise ValueError(f"--suite: {spec!r} is not builtin, random:N:SEED, a folder or a file")
        for f in files:
            sc = load_scenario(f)
            entries.append((sc.name, scenario_to_dict(sc), str(f)))
    out: list[SuiteEntry] = []
    seen: set[str] = set()
    for name, d, src in entries:
        sid = _safe_id(name)
        base, n = sid, 1
        while sid in seen:
            n += 1
            sid = f"{base}-{n}"
        seen.add(sid)
        out.append(SuiteEntry(sid, d, src))
    return out


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


# ============================================================================ helpers


def _num(x: Any) -> float | None:
    """A JSON number: finite float, else None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _rel_excess(value: float, bound: float) -> float:
    """(value - bound) / max(|bound|, 1): > 0 when ``value`` exceeds ``bound``."""
    return (value - bound) / max(abs(bound), 1.0)


def band_violation(h: Any, anchor: Any, epsilon: float, reach: Any) -> tuple[float, list[int]]:
    """Largest relative distance of ``h`` outside ``[anchor, epsilon * anchor]``.

    Over the reachable states (``reach``, from :func:`sbomp.graph.reachable_states`) where the
    anchor is finite; relative to ``max(anchor, 1)``. Returns (violation, index); <= 0 when the
    heuristic stays in its band.
    """
    import numpy as np

    shape = reach.shape
    hb = np.broadcast_to(h, shape)[1:]
    ab = np.broadcast_to(anchor, shape)[1:]
    ok = reach[1:] & np.isfinite(ab)
    if not ok.any():
        return -math.inf, []
    a0 = np.where(ok, ab, 0.0)
    with np.errstate(invalid="ignore"):
        h0 = np.where(ok, hb, 0.0)
        h0 = np.where(np.isnan(h0), np.inf, h0)
        excess = np.maximum(h0 - epsilon * a0, a0 - h0) / np.maximum(np.abs(a0), 1.0)
    excess = np.where(ok, excess, -np.inf)
    idx = np.unravel_index(int(np.argmax(excess)), excess.shape)
    return float(excess[idx]), [int(idx[0]) + 1, *(int(x) for x in idx[1:])]


def _command_line(argv: Sequence[str]) -> str:
    import shlex

    return " ".join(shlex.quote(a) for a in argv)


# ============================================================================ one scenario


@dataclass
class _Context:
    """What the rows of one scenario share."""

    scenario: dict[str, Any]
    sid: str
    out: Path
    config: AuditConfig
    inst: Any
    h_star: Any = None
    c_star: float | None = None
    #: C* is known (from the dense oracle, or from the cone oracle alone when the dense
    #: table does not fit the memory limit: issue 32 item 5)
    oracle_known: bool = False
    reach: Any = None
    notes: list[str] = field(default_factory=list)

    @property
    def scenario_file(self) -> str:
        return str(self.out / "scenarios" / f"{self.sid}.json")


def _reproduce(ctx: _Context, spec: RowSpec, plan_file: str) -> list[str]:
    """Commands that reproduce a row: plan it, check it, audit the scenario alone."""
    sf = ctx.scenario_file
    cfg = ctx.config
    if spec.heuristic == "planted":
        plan = (
            f"sbomp plan {sf} --heuristic weighted --epsilon {spec.weight:g} "
            f"--anchor {spec.anchor} --json {plan_file}"
            f"  # claimed epsilon {spec.epsilon:g}"
        )
    else:
        plan = f"sbomp plan {sf} --heuristic {spec.heuristic}"
        if spec.bounded:
            plan += f" --epsilon {spec.epsilon:g} --anchor {spec.anchor}"
        if spec.heuristic == "ml" and cfg.checkpoint:
            plan += f" --checkpoint {cfg.checkpoint}"
        if not cfg.reopen:
            plan += " --no-reopen"
        plan += f" --json {plan_file}"
    audit = f"sbomp audit --suite {sf} --out {ctx.out / f'repro-{ctx.sid}'}"
    if spec.heuristic == "planted":
        audit += f" --heuristics st --epsilons {spec.epsilon:g} --anchors {spec.anchor}"
        audit += " --plant-violation"
    else:
        audit += f" --heuristics {spec.heuristic}"
        if spec.bounded:
            audit += f" --epsilons {spec.epsilon:g} --anchors {spec.anchor}"
        if spec.heuristic == "ml" and cfg.checkpoint:
            audit += f" --checkpoint {cfg.checkpoint}"
    if cfg.with_ocp:
        audit += " --with-ocp"
    return [plan, f"sbomp check {sf} {plan_file}", audit]


def _learned_module() -> tuple[Any, str | None]:
    """(sbomp.learning.heuristic, None) or (None, why it is unavailable)."""
    try:
        import sbomp.learning.heuristic as mod
    except ModuleNotFoundError as e:
        if e.name in ("sbomp.learning", "sbomp.learning.heuristic"):
            return None, "h_ML unavailable: sbomp.learning is not installed"
        return None, f"h_ML unavailable: sbomp.learning could not be imported ({e})"
    except ImportError as e:
        return None, f"h_ML unavailable: sbomp.learning could not be imported ({e})"
    if not hasattr(mod, "plan_with_learned_heuristic"):
        return None, "sbomp.learning.heuristic has no plan_with_learned_heuristic"
    return mod, None


def _plan_row(ctx: _Context, spec: RowSpec) -> tuple[Any, Any, float, str | None]:
    """(plan, the ordering table the search used or None, table build seconds, unavailable)."""
    from sbomp.planner import SearchOptions, clamp_to_band

    cfg = ctx.config
    inst = ctx.inst
    options = SearchOptions(cfg.reopen, cfg.max_expansions, cfg.max_seconds)
    if spec.heuristic == "ml":
        return _plan_learned(ctx, spec, options)
    if spec.heuristic == "planted":
        assert spec.weight is not None and spec.anchor is not None
        plan = inst.plan("weighted", epsilon=spec.weight, anchor=spec.anchor, options=options)
        table = spec.weight * inst.table(spec.anchor)
        return plan, table, inst.heuristic_build_seconds("weighted", spec.anchor), None
    anchor = spec.anchor or "st"
    plan = inst.plan(spec.heuristic, epsilon=spec.epsilon, anchor=anchor, options=options)
    build = inst.heuristic_build_seconds(spec.heuristic, anchor)
    if spec.heuristic == "weighted":
        table = spec.epsilon * inst.table(anchor)
    elif spec.heuristic == "clamped-oracle":
        table = clamp_to_band(inst.table("oracle"), inst.table(anchor), spec.epsilon)
    else:
        table = inst.table(spec.heuristic)
    return plan, table, build, None


def _missing_checkpoint(e: Exception) -> bool:
    """True for the learned module's error of a checkpoint file that does not exist."""
    if isinstance(e, FileNotFoundError):
        return True
    return type(e).__name__ == "CheckpointError" and "no such file" in str(e)


def _plan_learned(ctx: _Context, spec: RowSpec, options: Any) -> tuple[Any, Any, float, str | None]:
    """The ml row: the plan as users run it (the lazy field), and the heuristic values to check.

    ``ml_check = "searched"``: the values of the states the search evaluated (the memo of the
    field, captured from ``make_field``; unevaluated states are 0 and masked out), which are all
    the values that influenced this plan. ``"dense"``: the field on every reachable state,
    from a second run with ``dense=True`` (which plans through ``inst.plan("table")`` with the
    field as ``order_table``: captured here, *not* clamped again). ``"none"``: not checked.
    """
    import inspect

    cfg = ctx.config
    inst = ctx.inst
    mod, why = _learned_module()
    if mod is None:
        return None, None, 0.0, why
    fn = mod.plan_with_learned_heuristic
    assert spec.anchor is not None
    kw = {"checkpoint": cfg.checkpoint, "epsilon": spec.epsilon, "anchor": spec.anchor}
    inst.table(spec.anchor)  # the anchor first, so that its build time is not counted twice
    handles: list[Any] = []
    make_field = getattr(mod, "make_field", None)
    if cfg.ml_check == "searched" and make_field is not None:

        def spy_make_field(*args: Any, **kwargs: Any) -> Any:
            handles.append(make_field(*args, **kwargs))
            return handles[-1]

        setattr(mod, "make_field", spy_make_field)  # noqa: B010 - restored below
    t = time.perf_counter()
    try:
        plan = fn(inst, options=options, **kw)
    except Exception as e:
        if _missing_checkpoint(e):
            return None, None, 0.0, f"h_ML unavailable: {e}"
        raise
    finally:
        if make_field is not None:
            setattr(mod, "make_field", make_field)  # noqa: B010
    wall = time.perf_counter() - t
    if "table_seconds" in plan.stats:  # the anchor's and the situation's tables
        build = float(plan.stats["table_seconds"])
    else:
        build = max(wall - float(plan.stats.get("seconds", 0.0)), 0.0)
        build += inst.heuristic_build_seconds("weighted", spec.anchor)
    if plan.stats.get("fallback") or "fallback" in plan.heuristic:
        ctx.notes.append(f"{spec.group}: outside the model's support, the anchor's A* was run")
        return plan, inst.table(spec.anchor), build, None
    if plan.stats.get("evaluations", 1) == 0 or plan.heuristic.endswith("(anchor)"):
        return plan, inst.table(spec.anchor), build, None  # solved by the anchor alone
    if cfg.ml_check == "searched":
        memo = getattr(handles[-1], "memo", None) if handles else None
        if memo is None:
            return plan, None, build, None
        if not memo.any():
            # the search read no h_ML value (the learned rollout's plan settled the start, or
            # every expansion was a cleanup behind its incumbent, CONVENTIONS 23): the plan's
            # bound rests on the anchor alone
            return plan, inst.table(spec.anchor), build, None
        memo = memo.copy()  # the field's memo is recycled once the field is gone
        return plan, _Masked(memo, memo != 0.0), build, None
    sig = inspect.signature(fn).parameters
    takes_dense = "dense" in sig or any(p.kind is p.VAR_KEYWORD for p in sig.values())
    if cfg.ml_check != "dense" or not takes_dense:
        return plan, None, build, None
    captured: dict[str, Any] = {}
    original = inst.plan

    def spy(*args: Any, **kwargs: Any) -> Any:
        if kwargs.get("order_table") is not None:
            captured["order_table"] = kwargs["order_table"]
        return original(*args, **kwargs)

    setattr(inst, "plan", spy)  # noqa: B010 - shadow the method on this instance only
    try:
        dense = fn(inst, options=options, dense=True, **kw)
    finally:
        delattr(inst, "plan")
    if dense.states and plan.states and abs(dense.cost - plan.cost) > REL_TOL * abs(plan.cost):
        ctx.notes.append(
            f"{spec.group}: the dense field's plan costs {dense.cost:.6f} J, the lazy one "
            f"{plan.cost:.6f} J"
        )
    return plan, captured.get("order_table"), build, None


@dataclass(frozen=True)
class _Masked:
    """Heuristic values known only where ``mask`` is True (the states a search evaluated)."""

    values: Any
    mask: Any


def _unchecked_guarantee() -> dict[str, Any]:
    """A row's ``guarantee`` object before (or without) the check: nothing checked."""
    return {
        "checked": False,
        "admissibility": None,
        "admissibility_at": None,
        "band": None,
        "band_at": None,
        "states": None,
        "note": "",
    }


def _guarantee(ctx: _Context, spec: RowSpec, table: Any) -> dict[str, Any]:
    """The heuristic's guarantee checked over the reachable states (see the module doc), or
    over the states a search evaluated when ``table`` is :class:`_Masked`."""
    from sbomp.graph import admissibility_violation

    out = _unchecked_guarantee()
    if table is None:
        out["note"] = "the heuristic's values on the states were not evaluated (not checked)"
        return out
    if ctx.reach is None:
        out["note"] = "reachable states unavailable (not checked)"
        return out
    where = ctx.reach
    if isinstance(table, _Masked):
        where = table.mask & ctx.reach
        table = table.values
        out["note"] = "on the states the search evaluated"
    else:
        out["note"] = "on every reachable state"
    out["states"] = int(where[1:].sum())
    if spec.bounded:
        assert spec.anchor is not None
        viol, at = band_violation(table, ctx.inst.table(spec.anchor), spec.epsilon, where)
        out["band"], out["band_at"] = _num(viol), at or None
        out["checked"] = True
    if ctx.h_star is not None:
        scaled = table if not spec.bounded else table / spec.epsilon
        viol, at2 = admissibility_violation(scaled, ctx.h_star, where)
        out["admissibility"], out["admissibility_at"] = _num(viol), list(at2) or None
        del scaled
        out["checked"] = True
    elif not spec.bounded:
        out["note"] = "no oracle (not checked)"
    return out


def _ocp_row(
    ctx: _Context, plan: Any, cache: dict[str, Any]
) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """The continuous reference of a plan (cached by the plan's states): its row entry, its
    overlay plan (None unless IPOPT converged) and the reference file's object."""
    key = _hash([[x.t, x.s, x.v, x.lane, x.to_lane] for x in plan.states])
    if key in cache:
        cached: tuple[dict[str, Any], Any, dict[str, Any]] = cache[key]
        return cached
    from ocp_reference.reference import compute_reference
    from sbomp.plan import plan_from_dict

    t = time.perf_counter()
    sc = ctx.inst.scenario
    ref = compute_reference(sc, plan, refine=ctx.config.ocp_refine, instance=ctx.inst)
    d = ref.to_dict()
    overlay = plan_from_dict(d) if ref.ok and d.get("states") else None
    checker_ok = None
    if ref.ok and d.get("states"):
        from verification.checker import check_plan

        checker_ok = bool(check_plan(ctx.scenario, d, continuous=True).ok)
    row = {
        "status": str(ref.status),
        "checker_ok": checker_ok,
        "reference_cost": _num(ref.reference_cost),
        "gap": _num(ref.gap),
        "tolerance": _num(ref.tolerance),
        "seconds": time.perf_counter() - t,
        "message": str(getattr(ref, "message", "")),
    }
    cache[key] = (row, overlay, d)
    return row, overlay, d


def _row_violations(ctx: _Context, spec: RowSpec, row: dict[str, Any]) -> list[dict[str, str]]:
    """The broken guarantees of one row."""
    out: list[dict[str, str]] = []

    def add(kind: str, message: str) -> None:
        out.append({"kind": kind, "message": message})

    eps = spec.epsilon
    c_star = ctx.c_star
    cost = row["cost"]
    status = row["status"]
    if status == "unavailable":
        return out
    if status == "budget":
        add("status", f"search ran out of its budget after {row['expanded']} expansions")
    elif c_star is not None and cost is None and status == "infeasible":
        add("status", f"no plan found but the oracle has C* = {c_star / 1e3:.3f} kJ")
    elif ctx.oracle_known and c_star is None and cost is not None:
        add("status", f"plan found ({cost / 1e3:.3f} kJ) where the oracle has no solution")
    if row["ratio"] is not None and row["ratio"] > eps * (1 + REL_TOL) + REL_TOL:
        add("suboptimality", f"cost/C* = {row['ratio']:.6f} > epsilon = {eps:g}")
    lb = row["lower_bound"]
    if c_star is not None and lb is not None and lb > c_star * (1 + REL_TOL) + ABS_TOL:
        add(
            "certificate",
            f"certified lower bound {lb / 1e3:.6f} kJ > C* = {c_star / 1e3:.6f} kJ",
        )
    g = row["guarantee"]
    if g["admissibility"] is not None and g["admissibility"] > REL_TOL:
        what = "h > h_*" if not spec.bounded else f"h > {eps:g} h_*"
        add(
            "admissibility",
            f"{what} by {g['admissibility']:.3g} (relative) at [i, lane, c, j, k] = "
            f"{g['admissibility_at']}",
        )
    if g["band"] is not None and g["band"] > REL_TOL:
        add(
            "band",
            f"h outside [h_{spec.anchor}, {eps:g} h_{spec.anchor}] by {g['band']:.3g} "
            f"(relative) at [i, lane, c, j, k] = {g['band_at']}",
        )
    chk = row["checker"]
    if chk is not None and not chk["ok"]:
        first = "; ".join(f"[{v['kind']}] {v['message']}" for v in chk["violations"][:3])
        more = len(chk["violations"]) - 3
        add("checker", first + (f" (+{more} more)" if more > 0 else ""))
    ocp = row["ocp"]
    if ocp is not None and ocp.get("reference_cost") is not None and cost is not None:
        tol = ocp.get("tolerance") or (REL_TOL * abs(cost))
        if ocp["reference_cost"] > cost + tol:
            add(
                "ocp_above_plan",
                f"OCP reference {ocp['reference_cost'] / 1e3:.6f} kJ > plan "
                f"{cost / 1e3:.6f} kJ (tolerance {tol:.3g} J)",
            )
    return out


def _blank_row_fields(c_star: float | None, scenario_file: str | None) -> dict[str, Any]:
    """The result fields of a row before (or without) its plan: status ``error``, all null."""
    return {
        "status": "error",
        "cost": None,
        "c_star": c_star,
        "ratio": None,
        "lower_bound": None,
        "lower_bound_ok": None,
        "certified_ratio": None,
        "expanded": None,
        "generated": None,
        "reopened": None,
        "path_length": None,
        "expansions_per_step": None,
        "build_seconds": None,
        "search_seconds": None,
        "wall_seconds": None,
        "checker": None,
        "guarantee": _unchecked_guarantee(),
        "ocp": None,
        "plan_file": None,
        "scenario_file": scenario_file,
    }


def _audit_row(
    ctx: _Context, spec: RowSpec, ocp_cache: dict[str, Any]
) -> tuple[dict[str, Any], Any, Any]:
    """One row (a JSON object), its plan and its OCP overlay plan."""
    from sbomp.plan import save_plan
    from verification.checker import check_plan

    plan_file = str(ctx.out / "plans" / ctx.sid / f"{spec.row_id}.json")
    row: dict[str, Any] = {
        "id": f"{ctx.sid}/{spec.row_id}",
        "scenario": ctx.sid,
        "heuristic": spec.heuristic,
        "label": spec.label,
        "anchor": spec.anchor,
        "epsilon": spec.epsilon,
        "weight": spec.weight,
        **_blank_row_fields(ctx.c_star, ctx.scenario_file),
        "reproduce": _reproduce(ctx, spec, plan_file),
        "note": "",
        "violations": [],
    }
    t0 = time.perf_counter()
    plan = overlay = None
    try:
        plan, table, build, unavailable = _plan_row(ctx, spec)
        if unavailable is not None:
            row.update(status="unavailable", note=unavailable)
            row["guarantee"]["note"] = "unavailable"
            return row, None, None
        assert plan is not None
        save_plan(plan, plan_file)
        pd = plan.to_dict()
        steps = len(plan.actions)
        cost = _num(plan.cost) if plan.states else None
        lb = _num(plan.lower_bound)
        row.update(
            status=plan.status,
            cost=cost,
            lower_bound=lb,
            expanded=int(plan.stats.get("expanded", 0)),
            generated=int(plan.stats.get("generated", 0)),
            reopened=int(plan.stats.get("reopened", 0)),
            path_length=steps if plan.states else None,
            build_seconds=float(build),
            search_seconds=float(plan.stats.get("seconds", 0.0)),
            plan_file=plan_file,
        )
        if plan.reason is not None:
            row["reason"] = plan.reason
        if steps > 0:
            row["expansions_per_step"] = row["expanded"] / steps
        if cost is not None and ctx.c_star is not None:
            row["ratio"] = cost / ctx.c_star if ctx.c_star > 0 else (1.0 if cost == 0 else None)
        if cost is not None and lb is not None and lb > 0:
            row["certified_ratio"] = cost / lb
        if lb is not None and ctx.c_star is not None:
            row["lower_bound_ok"] = bool(lb <= ctx.c_star * (1 + REL_TOL) + ABS_TOL)
        rep = check_plan(ctx.scenario, pd)
        row["checker"] = {
            "ok": bool(rep.ok),
            "recomputed_cost": _num(rep.recomputed_cost),
            "violations": [v.to_dict() for v in rep.violations],
        }
        row["guarantee"] = _guarantee(ctx, spec, table)
        del table
        if ctx.config.with_ocp and plan.states and len(plan.states) > 1:
            try:
                ocp_row, overlay, ref_dict = _ocp_row(ctx, plan, ocp_cache)
                from sbomp.scenario import write_json_atomic

                ref_file = str(ctx.out / "plans" / ctx.sid / f"{spec.row_id}.ocp.json")
                write_json_atomic(ref_file, ref_dict)
                row["ocp"] = dict(ocp_row, file=ref_file)
            except ImportError as e:
                row["ocp"] = {"status": "unavailable", "message": f"ocp_reference: {e}"}
    except Exception as e:  # a crash is a finding, not the end of the audit
        row["status"] = "error"
        row["note"] = f"{type(e).__name__}: {e}"
        row["violations"] = [
            {"kind": "error", "message": f"{type(e).__name__}: {e}"},
        ]
        row["traceback"] = traceback.format_exc(limit=6)
        row["wall_seconds"] = time.perf_counter() - t0
        return row, plan, None
    row["wall_seconds"] = time.perf_counter() - t0
    row["violations"] = _row_violations(ctx, spec, row)
    return row, plan, overlay


_WARM = False


def warm_up(config: AuditConfig) -> float:
    """Compile (or load from numba's cache) the kernels every row uses, once per process, on a
    tiny scenario, so that the recorded times are those of planning, not of compiling.
    Returns the seconds spent (0 after the first call)."""
    global _WARM
    if _WARM:
        return 0.0
    _WARM = True
    t = time.perf_counter()
    from sbomp.graph import admissibility_violation, reachable_states
    from sbomp.planner import PlanningInstance, SearchOptions
    from sbomp.suite import builtin_scenario

    sc = builtin_scenario("overtake_2_lanes").with_planning(horizon_s=30.0, horizon_t=4.0)
    inst = PlanningInstance(sc)
    opts = SearchOptions(max_seconds=10.0)
    h_star, _ = inst.oracle()
    reach = reachable_states(inst.lattice)
    for h in config.heuristics:
        if h in ADMISSIBLE_HEURISTICS:
            inst.plan(h, options=opts)
            admissibility_violation(inst.table(h), h_star, reach)
        elif h != "ml":
            for a in config.anchors:
                inst.plan(h, epsilon=1.5, anchor=a, options=opts)
    if config.plant_violation:
        inst.plan("weighted", epsilon=1.5, options=opts)
    if "ml" in config.heuristics:
        mod, _why = _learned_module()
        if mod is not None:
            import inspect

            fn = mod.plan_with_learned_heuristic
            sig = inspect.signature(fn).parameters
            params = set(sig)
            if any(p.kind is p.VAR_KEYWORD for p in sig.values()):  # (the config's fields)
                params |= {"dense", "certify_start"}
            dense = [False]
            if config.ml_check == "dense" and "dense" in params:
                dense.append(True)
            # the start certificate would solve the tiny scenario without the model
            extra = {"certify_start": False} if "certify_start" in params else {}
            try:
                for a in config.anchors:
                    for d in dense:
                        kw = {"dense": True} if d else dict(extra)
                        fn(
                            inst,
                            checkpoint=config.checkpoint,
                            epsilon=1.5,
                            anchor=a,
                            options=opts,
                            **kw,
                        )
            except Exception:  # the rows report what is wrong with h_ML
                pass
    return time.perf_counter() - t


def scenario_info(
    sid: str, source: str, file: str, key: str, sc: Any = None, **known: Any
) -> dict[str, Any]:
    """The audit's scenario object (docs/audit-schema.json), every field in its order: what
    the Scenario ``sc`` says of itself (None: name ``sid``, no lanes, vehicles or lights), the
    measured fields null (``oracle_status`` "not computed", no notes) until ``known`` sets
    them. A name in ``known`` that the object does not have is a KeyError."""
    info: dict[str, Any] = {
        "id": sid,
        "name": sid if sc is None else sc.name,
        "description": "" if sc is None else sc.description,
        "source": source,
        "file": file,
        "key": key,
        "lanes": 0 if sc is None else sc.road.lanes,
        "others": 0 if sc is None else len(sc.others),
        "lights": 0 if sc is None else len(sc.traffic_lights),
        "c_star": None,
        "oracle_status": "not computed",
        "oracle_seconds": None,
        "lattice_seconds": None,
        "reachable_states": None,
        "start_safe": None,
        "plot": None,
        "plot_plan": None,
        "notes": [],
        "seconds": None,
        "warm_up_seconds": None,
    }
    unknown = sorted(set(known) - set(info))
    if unknown:
        raise KeyError(f"scenario_info: no field {unknown[0]!r}")
    info.update(known)
    return info


def audit_scenario(task: dict[str, Any]) -> dict[str, Any]:
    """Audit one scenario (run in a worker process) and write ``OUT/rows/<sid>.json``.

    ``task``: ``sid``, ``scenario`` (JSON object), ``source``, ``out``, ``config``
    (:class:`AuditConfig` fields) and ``key``. Returns the written result object.
    """
    import numpy as np

    from sbomp.graph import reachable_states
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import ScenarioError, save_scenario, scenario_from_dict, write_json_atomic

    cfg_d = dict(task["config"])
    for k in ("heuristics", "epsilons", "anchors"):
        cfg_d[k] = tuple(cfg_d[k])
    cfg = AuditConfig(**cfg_d)
    out = Path(task["out"])
    sid = task["sid"]
    warm = warm_up(cfg)
    t_all = time.perf_counter()
    sc = scenario_from_dict(task["scenario"])
    save_scenario(sc, out / "scenarios" / f"{sid}.json")
    inst = PlanningInstance(sc)
    ctx = _Context(task["scenario"], sid, out, cfg, inst)
    info = scenario_info(
        sid,
        task["source"],
        ctx.scenario_file,
        task["key"],
        sc,
        lattice_seconds=float(inst.build_seconds.get("lattice", 0.0)),
        start_safe=bool(inst.start_is_safe()),
        notes=ctx.notes,
        warm_up_seconds=warm,
    )
    try:
        t = time.perf_counter()
        try:
            ctx.h_star, c = inst.oracle()
        except ScenarioError as e:  # the dense h_* does not fit: C* from the cone alone
            c = inst.c_star()
            ctx.notes.append(f"C* from the oracle over the reachable cone; {e}")
        ctx.oracle_known = True
        info["oracle_seconds"] = time.perf_counter() - t
        ctx.c_star = _num(c)
        info["c_star"] = ctx.c_star
        info["oracle_status"] = "optimal" if ctx.c_star is not None else "infeasible"
    except Exception as e:  # too large for the dense oracle, typically
        ctx.notes.append(f"oracle unavailable: {e}")
        info["oracle_status"] = "unavailable"
    try:
        ctx.reach = reachable_states(inst.lattice)
        info["reachable_states"] = int(np.count_nonzero(ctx.reach))
    except Exception as e:
        ctx.notes.append(f"reachable states unavailable: {e}")
    rows: list[dict[str, Any]] = []
    best: tuple[Any, Any, int] | None = None
    ocp_cache: dict[str, Any] = {}
    preference = ["st", "dp", "mb", "oracle", "zero"]
    for spec in cfg.specs():
        row, plan, overlay = _audit_row(ctx, spec, ocp_cache)
        rows.append(row)
        if plan is not None and plan.states and spec.heuristic != "planted":
            rank = preference.index(spec.heuristic) if spec.heuristic in preference else 99
            if best is None or rank < best[2]:
                best = (plan, overlay, rank)
    if cfg.plots:
        from sbomp.plotting import plot_plan

        path = out / "plots" / f"{sid}.png"
        try:
            plan = best[0] if best else None
            overlay = best[1] if best else None
            plot_plan(sc, plan, path, overlay=overlay)
            info["plot"] = str(path)
            info["plot_plan"] = plan.heuristic if plan is not None else None
        except Exception as e:
            ctx.notes.append(f"plot failed: {type(e).__name__}: {e}")
    info["seconds"] = time.perf_counter() - t_all
    result = {"schema": AUDIT_SCHEMA, "key": task["key"], "scenario": info, "rows": rows}
    write_json_atomic(out / "rows" / f"{sid}.json", to_stored(result, out))
    return result


# ============================================================================ the run


def _load_existing(path: Path, key: str) -> dict[str, Any] | None:
    try:
        with open(path) as f:
            obj = json.load(f)
    except (OSError, json.JSONDecodeError):
        return None
    if isinstance(obj, dict) and obj.get("key") == key and obj.get("schema") == AUDIT_SCHEMA:
        return from_stored(obj, path.parent.parent)  # paths relative to the folder
    return None


def run_audit(
    config: AuditConfig,
    out: str | Path,
    *,
    argv: Sequence[str] | None = None,
    progress: Any = sys.stderr,
    engine: Any = None,
) -> dict[str, Any]:
    """Run the audit, write ``audit.json``, ``summary.md`` and ``report.html`` under ``out``
    and return the audit object (``summary.ok`` is False when any violation was found).

    One task per scenario on ``engine`` (a :class:`sbomp.sweep.EngineConfig`; default:
    ``config.jobs`` local processes)."""

    config.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    starting = _start_early(config, out, engine)  # while the suite loads
    try:
        suite = load_suite(config.suite)
    except BaseException:
        if starting is not None:
            starting.close()
        raise
    opts_key = config.key_fields()
    tasks: list[dict[str, Any]] = []
    results: dict[str, dict[str, Any]] = {}
    reused = 0
    for e in suite:
        key = _hash({"scenario": e.scenario, "options": opts_key})
        existing = None if config.fresh else _load_existing(out / "rows" / f"{e.sid}.json", key)
        if existing is not None:
            results[e.sid] = existing
            reused += 1
            continue
        tasks.append(
            {
                "sid": e.sid,
                "scenario": e.scenario,
                "source": e.source,
                "out": str(out),
                "config": asdict(config),
                "key": key,
            }
        )
    total = len(suite)
    jobs = config.jobs or min(os.cpu_count() or 1, max(len(tasks), 1))
    # longest first (lanes, then vehicles): balances the workers
    tasks.sort(
        key=lambda t: (
            -t["scenario"]["road"].get("lanes", 1),
            -len(t["scenario"].get("others", [])),
        )
    )
    from sbomp.sweep import EngineConfig, Sweep, Task

    engine = engine or EngineConfig("local", workers=jobs)
    by_sid = {t["sid"]: t for t in tasks}
    with Sweep(
        engine,
        total=total,
        reused=reused,
        label="scenarios",
        progress=progress,
        describe=lambda o: _last(o.value),
        pending=len(tasks),
        starting=starting,
    ) as sweep:
        if tasks:
            sweep.check_shared(out)
        for o in sweep.run(audit_scenario, [Task(t["sid"], t) for t in tasks]):
            # a failed task (its input raised, or its workers died) is a finding, not the end
            results[o.key] = o.value if o.ok else _crashed(by_sid[o.key], o.error or o.kind)
        sweep.release()  # the workers stop while the reports are written
        jobs = sweep.report.workers or jobs
        ordered = [results[e.sid] for e in suite]
        audit = _assemble(config, out, ordered, argv, time.perf_counter() - t0, reused, jobs)
        audit["config"]["engine"] = engine.engine
        audit["summary"]["sweep"] = sweep.report.to_dict()
        if config.suite.startswith("commonroad:"):
            from verification.commonroad_suite import suite_report

            audit["commonroad"] = suite_report(config.suite, ordered, out)
        write_audit_files(audit, out, _suite_summary)
    return audit


def _start_early(config: AuditConfig, out: Path, engine: Any) -> Any:
    """The engine started in the background while the suite loads (sbomp.sweep.EngineStart),
    for a fresh audit (no rows in ``out`` yet) on a Dask cluster or on a local pool of an
    explicit size of at least 2; None otherwise (a pool sized by the suite, or a resumed
    audit that may have nothing left to run)."""
    from sbomp.sweep import EngineStart

    if engine is None or not (config.fresh or not any((out / "rows").glob("*.json"))):
        return None
    if engine.engine == "local" and engine.workers < 2:
        return None
    return EngineStart(engine, warm=(__name__,))


def _suite_summary(audit: dict[str, Any]) -> str:
    """``summary.md`` of a suite's audit: the audit's summary, then the CommonRoad suite's
    report where the suite is ``commonroad:DIR``."""
    from verification.audit_report import summary_markdown

    text = summary_markdown(audit)
    if "commonroad" in audit:
        from verification.commonroad_suite import report_markdown

        text += report_markdown(audit["commonroad"])
    return text


def write_audit_files(
    audit: dict[str, Any], out: Path, summary: Callable[[dict[str, Any]], str]
) -> None:
    """Write an audit's files under ``out``, each atomically: ``audit.json`` (checked against
    docs/audit-schema.json first; a failure, never expected, becomes a note), ``report.html``
    and ``summary.md`` (the text ``summary(audit)``)."""
    from sbomp.scenario import write_json_atomic
    from verification.audit_report import validate_audit
    from verification.report_html import write_report

    problems = validate_audit(audit)
    if problems:  # never expected: the writer and the schema are tested together
        audit["notes"].append("audit.json does not validate: " + "; ".join(problems[:5]))
    write_json_atomic(out / "audit.json", audit)
    write_report(audit, out / "report.html")
    _write_text_atomic(out / "summary.md", summary(audit))


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _last(res: dict[str, Any]) -> str:
    n = sum(len(r["violations"]) for r in res["rows"])
    return f"{res['scenario']['id']}" + (f" ({n} violations)" if n else "")


def _crashed(task: dict[str, Any], error: str) -> dict[str, Any]:
    """The result of a scenario whose task failed (``error``: what it raised, or why its
    worker died)."""
    msg = f"worker failed: {error}"
    sid = task["sid"]
    info = scenario_info(
        sid,
        task["source"],
        str(Path(task["out"]) / "scenarios" / f"{sid}.json"),
        task["key"],
        name=task["scenario"].get("name", sid),
        oracle_status="unavailable",
        notes=[msg],
    )
    row = {
        "id": f"{sid}/*",
        "scenario": sid,
        "heuristic": "*",
        "label": "*",
        "anchor": None,
        "epsilon": 1.0,
        "weight": None,
        **_blank_row_fields(None, info["file"]),
        "reproduce": [
            f"sbomp audit --suite {info['file']} --out {Path(task['out']) / f'repro-{sid}'}"
        ],
        "note": msg,
        "violations": [{"kind": "error", "message": msg}],
    }
    return {"schema": AUDIT_SCHEMA, "key": task["key"], "scenario": info, "rows": [row]}


def _violation_sort_key(v: dict[str, Any]) -> tuple[int, int, int]:
    return (VIOLATION_KINDS.index(v["kind"]), v["_scenario_index"], v["_row_index"])


def _assemble(
    config: AuditConfig,
    out: Path,
    results: list[dict[str, Any]],
    argv: Sequence[str] | None,
    seconds: float,
    reused: int,
    jobs: int,
) -> dict[str, Any]:
    """The audit object of ``audit.json``: violations first, then scenarios and rows."""
    import platform

    violations: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    unavailable: dict[str, int] = {}
    for si, res in enumerate(results):
        for ri, row in enumerate(res["rows"]):
            rows.append(row)
            if row["status"] == "unavailable":
                unavailable[row["note"]] = unavailable.get(row["note"], 0) + 1
            for v in row["violations"]:
                violations.append(
                    {
                        "kind": v["kind"],
                        "message": v["message"],
                        "row": row["id"],
                        "scenario": row["scenario"],
                        "heuristic": row["heuristic"],
                        "label": row["label"],
                        "anchor": row["anchor"],
                        "epsilon": row["epsilon"],
                        "scenario_file": row["scenario_file"],
                        "plan_file": row["plan_file"],
                        "reproduce": list(row["reproduce"]),
                        "_scenario_index": si,
                        "_row_index": ri,
                    }
                )
        for n in res["scenario"]["notes"]:
            notes.append(f"{res['scenario']['id']}: {n}")
    violations.sort(key=_violation_sort_key)
    for v in violations:
        del v["_scenario_index"], v["_row_index"]
    for why, n in unavailable.items():
        notes.insert(0, f"{n} rows unavailable (not counted as violations): {why}")
    if config.plant_violation:
        notes.insert(0, "a deliberately bad heuristic was planted (--plant-violation)")
    violating = {v["row"] for v in violations}
    kinds: dict[str, int] = {}
    for v in violations:
        kinds[v["kind"]] = kinds.get(v["kind"], 0) + 1
    try:
        from importlib.metadata import version

        sbomp_version = version("sbomp")
    except Exception:
        sbomp_version = "unknown"
    cmd = _command_line(["sbomp", *argv]) if argv is not None else None
    return {
        "schema": AUDIT_SCHEMA,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": cmd,
        "sbomp_version": sbomp_version,
        "python": platform.python_version(),
        "config": {
            "suite": config.suite,
            "heuristics": list(config.heuristics),
            "epsilons": list(config.epsilons),
            "anchors": list(config.anchors),
            "checkpoint": config.checkpoint,
            "with_ocp": config.with_ocp,
            "ocp_refine": config.ocp_refine,
            "jobs": jobs,
            "reopen": config.reopen,
            "max_expansions": config.max_expansions,
            "max_seconds": config.max_seconds,
            "plant_violation": config.plant_violation,
            "ml_check": config.ml_check,
        },
        "summary": {
            "ok": not violations,
            "scenarios": len(results),
            "rows": len(rows),
            "rows_unavailable": sum(unavailable.values()),
            "rows_with_violations": len(violating),
            "violations": len(violations),
            "violations_by_kind": kinds,
            "seconds": seconds,
            "reused_scenarios": reused,
            "warm_up_seconds": max(
                [r["scenario"].get("warm_up_seconds") or 0.0 for r in results] + [0.0]
            ),
            "out": str(out),
        },
        "violations": violations,
        "scenarios": [r["scenario"] for r in results],
        "rows": sorted(rows, key=lambda r: r["id"] not in violating),
        "notes": notes,
    }


__all__ = [
    "AUDIT_SCHEMA",
    "AuditConfig",
    "RowSpec",
    "audit_scenario",
    "band_violation",
    "load_suite",
    "run_audit",
]

"""h_ML in the search: the learned heuristic clamped to [h_A, eps * h_A].

The value of a state is computed on demand, inside the planner's numba A* kernel, the first
time the search asks for it, and memoised: the kernel reads ``h_order[i, lane, c, j, k]`` of
:class:`LazyField` (a numba StructRef) through :func:`sbomp.astar.lookup`, which gives a
:class:`FieldView` of its parts with an ``operator.getitem`` overload, and that answers with

    h = h_A                                        where a walk certifies h_* = h_A,
    h = clamp(min(w (h_A + e_scale * max(z, 0)), U_min), h_A, eps * h_A)   otherwise,
    h = eps * h_A                                  where the dead-end logit fires (U_min = inf),

(w = 1 + lambda (eps - 1), the inflation of :data:`INFLATION`: 1 for h_DP, 1 + (eps - 1) / 2
for h_ST)
from the node's features (:func:`sbomp.learning.features.node_features`: the situation grid
seen from the node's virtual obstacle, and the anchor's own-lane walks with their upper
bounds U) and the exported MLP weights, evaluated in numba. It is a value field over the whole
state space that costs only what the search touches: a dense field over all reachable states
costs far more than a whole A* run on the default lattice (``dense=True`` computes it, for
comparison). Because every value lies in the band, A* with reopening returns a plan of cost
<= eps * C* (DESIGN.md). The walks are plans too: the search returns one as soon as it is
proven within the bound (the incumbent rule, CONVENTIONS 20).

Checkpoints are read from their JSON twin (no torch import); a ``.pt`` without a twin is read
with torch. A checkpoint whose representation config, hash or feature version is not the one
asked for is refused (:class:`CheckpointError`, naming the field). A scenario outside what the
model supports (its planning settings far outside the training data's, or a grid too large)
falls back to the anchor with a warning.

numba: the kernel's cached specialisation for :class:`LazyField` embeds this module's and the
feature code's machine code; their source hash is part of the LazyField type, so an edit
recompiles it instead of running stale cached code.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import os
import time
import warnings
import weakref
from collections import namedtuple
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache, wraps
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref
from numba.extending import overload

from sbomp.astar import lookup, probe
from sbomp.kernels import NO_REFCOUNT
from sbomp.learning.certificate import start_certificate
from sbomp.learning.features import (
    MEMO_POOL,
    AnchorContext,
    Memo,
    anchor_context,
    anchor_value,
    certified,
    cheapest_walk,
    feature_names,
    log_write,
    node_features,
    state_ok,
    walk_bounds,
    walk_value,
)
from sbomp.learning.representation import (
    FEATURE_VERSION,
    N_CHANNELS,
    SCALAR_FIELDS,
    RepresentationConfig,
    Situation,
    SituationGrid,
    build_situation,
    config_difference,
    grid_shape,
    instance_scalars,
    situation_of_lattice,
)
from sbomp.learning.unmanaged import unmanaged
from sbomp.plan import Plan
from sbomp.scenario import ScenarioError, parse_json_text

CHECKPOINT_FORMAT = "sbomp.h_ml/1"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "h_ml.json"
#: the largest grid (cells) the planner builds before falling back to the anchor
MAX_GRID_CELLS = 20_000_000
#: how far (factor) outside the training data's range of a planning setting the model is used
SUPPORT_FACTOR = 2.0
#: per anchor, the default inflation lambda of the model's estimate (the field uses
#: min(w * estimate, U_min) with w = 1 + lambda (eps - 1), clamped to the band; CONVENTIONS 21).
#: Chosen on the validation seeds (benchmarks/h_ml_tuning.py --inflation): with h_ST, 0.5 cuts
#: the expansions at eps 1.5 to a third and is saturated beyond; with h_DP every lambda > 0
#: costs expansions (the band is far below h_*, and its top is weighted A*), and lambda < 0
#: (allowed down to -1: a deflation, still inside the band) helps at eps <= 1.1 only.
INFLATION = {"dp": 0.0, "st": 0.5}
#: per anchor, the share of cleanup expansions in the incumbent rule's search: once a walk is
#: known, that share of the expansions take the node of least g + h_A, which raises the lower
#: bound the rule needs (0: none; CONVENTIONS 20). Chosen on the validation seeds
#: (benchmarks/h_ml_tuning.py --cleanup): see CONVENTIONS 20 and 23 for the figures (h_DP
#: takes 1 behind the learned rollout's incumbent: every expansion then raises the bound).
CLEANUP = {"dp": 1.0, "st": 0.75}
#: per anchor, whether the learned rollout (:mod:`sbomp.learning.rollout`) runs before the
#: incumbent rule's search (CONVENTIONS 23): with h_DP the lower bound is loose and the search
#: long, and the rollout's plan (median 1.02 C*) is the incumbent that ends it; with h_ST the
#: searches are short, and it pays since the field's evaluations are inlined (its estimate
#: half as costly: fewer expansions and 3-10 % less wall time at every eps on two validation
#: sets). Chosen on the validation seeds (benchmarks/h_ml_tuning.py --toggle-rollout).
ROLLOUT = {"dp": True, "st": True}
#: per anchor, the eps from which the deferred nodes of the incumbent rule's search inherit
#: their parent's key ratio h_ML / h_A (beta = 1 of :func:`sbomp.astar.astar`'s ``inherit``;
#: below it beta = 0, every deferred entry g + h_A, A*'s exact order): a node that a cleanup
#: expansion takes first is then never evaluated. Chosen on the validation seeds
#: (benchmarks/h_ml_tuning.py --inherit --oracle; CONVENTIONS 22): with h_DP, beta = 1 at
#: eps <= 1.1 costs 10-14 % more expansions and the oracle-gain target at 1.1, at 1.25 it
#: keeps only 77 % of the oracle's reduction on validation (65 % on the benchmark's set), and
#: since the searches lost their reference-count overhead its wall-time win at 1.25 is gone
#: (weighted A* gained more); so h_DP takes beta = 1 at 1.5 only (measured there, not between).
INHERIT_FROM = {"dp": 1.5, "st": 1.0}
#: per anchor, the expansion budget of the prelude (CONVENTIONS 24; 0: none): where the start
#: certificate does not settle an instance, the incumbent rule's search first runs model-free,
#: ordered by g + h_A with every node's walks recorded as plans, for at most this many
#: expansions; only where that does not end the planning are the situation tables built and
#: the learned search run. Chosen on the validation seeds (benchmarks/h_ml_tuning.py
#: --prelude): see CONVENTIONS 24 for the figures.
PRELUDE = {"dp": 0, "st": 128}
#: the prelude's early hand-over (n, r) (CONVENTIONS 24; n = 0: none): after n expansions the
#: prelude hands over to the learned search as soon as its incumbent costs more than
#: r * eps * LB (LB = min over OPEN of g + h_A). On the validation seeds the ratio
#: incumbent / (eps LB) hardly moves in a prelude that does not end the planning, and where it
#: does the ratio is inf (no walk yet) or close to 1 before the end. Chosen there
#: (benchmarks/h_ml_tuning.py --stall): see CONVENTIONS 24.
PRELUDE_STALL = (32, 1.2)
#: per anchor, m of the incumbent rule's walk probes (CONVENTIONS 26; 0: none): every m-th
#: cleanup expansion records its node's anchor walks as a plan (:func:`sbomp.astar.astar`'s
#: ``probe_every``). With h_DP every expansion behind the rollout is a cleanup (CLEANUP 1), so
#: without probes the search finds no plan but at terminal nodes and ends only where LB
#: reaches the cheapest of them. Chosen on the validation seeds (benchmarks/h_ml_tuning.py
#: --probe): see CONVENTIONS 26.
PROBE = {"dp": 64, "st": 0}


def inherit_beta(anchor: str, epsilon: float) -> float:
    """beta of the search's key inheritance for an anchor and eps (:data:`INHERIT_FROM`)."""
    return 1.0 if epsilon >= INHERIT_FROM[anchor] else 0.0


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (the message names the field)."""


# ------------------------------------------------------------------------------ checkpoint


@dataclass(frozen=True)
class Checkpoint:
    """A loaded h_ML checkpoint: configs, exported weights per anchor, support, metrics."""

    path: str
    representation: RepresentationConfig
    dead_threshold: float
    weights: dict[str, tuple[np.ndarray, ...]]  # anchor -> (W1, b1, W2, b2, W3, b3)
    support: dict[str, list[float]]
    meta: dict[str, Any]


def _validate(meta: dict[str, Any], path: str, expect: RepresentationConfig | None) -> None:
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path}: format {meta.get('format')!r} is not {CHECKPOINT_FORMAT!r}"
        )
    rep_d = meta.get("representation")
    if not isinstance(rep_d, dict):
        raise CheckpointError(f"checkpoint {path}: field 'representation' missing")
    try:
        rep = RepresentationConfig.from_dict(rep_d)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: representation: {e}") from None
    if rep.hash() != meta.get("representation_hash"):
        raise CheckpointError(
            f"checkpoint {path}: field 'representation_hash' {meta.get('representation_hash')!r}"
            f" does not match its representation config (hash {rep.hash()!r})"
        )
    if rep.version != FEATURE_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: field 'representation.version' is {rep.version}, the planner's "
            f"features are version {FEATURE_VERSION}; retrain (see sbomp.learning)"
        )
    if meta.get("features") != feature_names(rep):
        raise CheckpointError(
            f"checkpoint {path}: field 'features' does not match the "
            "planner's feature list for this representation"
        )
    if expect is not None and expect.hash() != rep.hash():
        diff = config_difference(rep.to_dict(), expect.to_dict())
        detail = ", ".join(
            f"'{k}' is {rep_d.get(k)!r} in the checkpoint, {expect.to_dict().get(k)!r} requested"
            for k in diff
        )
        raise CheckpointError(
            f"checkpoint {path}: representation config mismatch (hash {rep.hash()} vs "
            f"{expect.hash()}): {detail}"
        )


def load_checkpoint(
    path: str | Path | None = None, *, expect: RepresentationConfig | None = None
) -> Checkpoint:
    """Load (and validate) a checkpoint; ``None`` = the shipped default.

    ``expect``: the representation the caller asks for; a checkpoint trained on another is
    refused with :class:`CheckpointError` naming the differing fields. A file is read and
    validated once (cached by path and modification time).
    """
    if path is None:  # (every h_ML plan asks: no Path objects on this path)
        ck = _load_cached(_DEFAULT_KEY, _mtime(_DEFAULT_KEY))
    else:
        p = Path(path)
        key = str(p.resolve()) if p.exists() else str(p)
        ck = _load_cached(key, _mtime(key))
    if expect is not None:
        _validate(ck.meta, ck.path, expect)
    return ck


_DEFAULT_KEY = str(DEFAULT_CHECKPOINT)


def _mtime(path: str) -> float:
    try:
        return os.stat(path).st_mtime
    except OSError:
        return -1.0


@lru_cache(maxsize=8)
def _load_cached(path: str, _mtime: float) -> Checkpoint:
    p = Path(path)
    twin = p.with_suffix(".json")
    if p.suffix == ".json" or twin.exists():
        src = p if p.suffix == ".json" else twin
        if not src.exists():
            raise CheckpointError(f"checkpoint {src}: no such file")
        try:
            meta = parse_json_text(src.read_bytes(), str(src))
        except ScenarioError as e:
            raise CheckpointError(f"checkpoint {e}") from None
        except (OSError, json.JSONDecodeError) as e:
            raise CheckpointError(f"checkpoint {src}: unreadable ({e})") from None
        if not isinstance(meta, dict):
            raise CheckpointError(f"checkpoint {src}: must be a JSON object")
        raw = meta.get("weights")
    elif p.exists():
        import torch

        from sbomp.learning.model import HMLNet, ModelConfig

        try:
            meta = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file is a checkpoint error
            raise CheckpointError(f"checkpoint {p}: unreadable ({e})") from None
        if not isinstance(meta, dict) or "state_dict" not in meta or "model" not in meta:
            raise CheckpointError(f"checkpoint {p}: field 'state_dict' missing")
        net = HMLNet(ModelConfig.from_dict(meta["model"]))
        net.load_state_dict(meta["state_dict"])
        raw = {a: {k: v.tolist() for k, v in w.items()} for a, w in net.export().items()}
        src = p
    else:
        raise CheckpointError(f"checkpoint {p}: no such file")
    _validate(meta, str(src), None)
    if not isinstance(raw, dict) or set(raw) != {"dp", "st"}:
        raise CheckpointError(f"checkpoint {src}: field 'weights' must hold anchors dp and st")
    n_f = len(meta["features"])
    weights = {a: _checked_weights(str(src), a, w, n_f) for a, w in raw.items()}
    model = meta.get("model", {})
    if not isinstance(model, dict):
        raise CheckpointError(f"checkpoint {src}: field 'model' must be an object")
    dead = model.get("dead_threshold", 2.0)
    if isinstance(dead, bool) or not isinstance(dead, int | float) or not math.isfinite(dead):
        raise CheckpointError(f"checkpoint {src}: field 'model.dead_threshold' must be finite")
    rep = RepresentationConfig.from_dict(meta["representation"])
    return Checkpoint(
        str(src),
        rep,
        float(model.get("dead_threshold", 2.0)),
        weights,
        dict(meta.get("support", {})),
        {k: v for k, v in meta.items() if k not in ("weights", "state_dict")},
    )


#: the largest hidden layer a checkpoint may declare (the shipped one has 32 and 16 units)
MAX_HIDDEN = 4096


def _checked_weights(src: str, anchor: str, w: Any, n_f: int) -> tuple[np.ndarray, ...]:
    """(W1, b1, W2, b2, W3, b3) of one anchor as contiguous float64 arrays, after checking
    every array's dtype (numbers), shape (W1 h1 x n_f, b1 h1, W2 h2 x h1, b2 h2, W3 2 x h2,
    b3 2: what :func:`mlp_forward` indexes without bounds checks) and finiteness; else a
    CheckpointError naming the field (CONVENTIONS 27)."""
    names = ("W1", "b1", "W2", "b2", "W3", "b3")
    if not isinstance(w, dict) or any(k not in w for k in names):
        raise CheckpointError(f"checkpoint {src}: field 'weights.{anchor}' must hold {names}")
    arrs = []
    for k in names:
        field_name = f"checkpoint {src}: field 'weights.{anchor}.{k}'"
        try:
            raw = np.asarray(w[k])
        except (ValueError, TypeError):
            raise CheckpointError(f"{field_name} is not a rectangular array") from None
        if raw.dtype.kind not in "iuf":
            raise CheckpointError(f"{field_name} must hold numbers (dtype {raw.dtype})")
        arr = np.ascontiguousarray(raw, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise CheckpointError(f"{field_name} holds NaN or infinite values")
        arrs.append(arr)
    W1, b1, W2, b2, W3, b3 = arrs
    h1 = W1.shape[0] if W1.ndim == 2 else -1
    h2 = W2.shape[0] if W2.ndim == 2 else -1
    expected = {
        "W1": (h1, n_f),
        "b1": (h1,),
        "W2": (h2, h1),
        "b2": (h2,),
        "W3": (2, h2),
        "b3": (2,),
    }
    for k, arr in zip(names, arrs, strict=True):
        if h1 < 1 or h2 < 1 or arr.shape != expected[k]:
            raise CheckpointError(
                f"checkpoint {src}: field 'weights.{anchor}.{k}' has shape {arr.shape}, "
                f"expected {expected[k]} ({n_f} features, hidden layers {h1} and {h2})"
            )
    if max(h1, h2) > MAX_HIDDEN:
        raise CheckpointError(
            f"checkpoint {src}: field 'weights.{anchor}' has a hidden layer of "
            f"{max(h1, h2)} units (at most {MAX_HIDDEN})"
        )
    return tuple(arrs)


#: per planning instance (weakly held): checkpoint path -> (checkpoint, support_problem)
_SUPPORT_OF: weakref.WeakKeyDictionary[Any, dict[str, tuple[Checkpoint, str | None]]] = (
    weakref.WeakKeyDictionary()
)


def support_problem(ck: Checkpoint, inst: Any) -> str | None:
    """Why an instance is outside what a checkpoint supports, or None (decided once per
    instance and checkpoint file: every h_ML plan asks)."""
    seen = _SUPPORT_OF.setdefault(inst, {})
    hit = seen.get(ck.path)
    if hit is None or hit[0] is not ck:  # (a rewritten file is another Checkpoint)
        hit = seen[ck.path] = (ck, _support_problem(ck, inst))
    return hit[1]  # type: ignore[no-any-return]


def _support_problem(ck: Checkpoint, inst: Any) -> str | None:
    sc = inst.scenario
    p = sc.planning
    have = {
        "dt": p.dt,
        "da": p.da,
        "lane_change_duration": p.lane_change_steps * p.dt,
        "horizon_t": p.horizon_t,
        "v_max": sc.vehicle.v_max,
    }
    for key, val in have.items():
        rng = ck.support.get(key)
        if rng is None:
            continue
        lo, hi = rng
        if not lo / SUPPORT_FACTOR - 1e-9 <= val <= hi * SUPPORT_FACTOR + 1e-9:
            return (
                f"planning setting {key} = {val:g} is outside the model's support "
                f"[{lo / SUPPORT_FACTOR:g}, {hi * SUPPORT_FACTOR:g}]"
            )
    from sbomp.model import min_energy_per_metre

    if not min_energy_per_metre(sc.vehicle) > 0.0:
        # the features are energies in units of this one (a vehicle without rolling loss and
        # without air drag or auxiliary power, which no training scenario has)
        return (
            "vehicle: the lowest dissipated energy per metre is 0 (no rolling loss, and no air "
            "drag or no auxiliary power): the model's energy unit"
        )
    cells = math.prod(grid_shape(inst.lattice, ck.representation))
    if cells > MAX_GRID_CELLS:
        return f"situation grid of {cells} cells exceeds {MAX_GRID_CELLS}"
    return None


# --------------------------------------------------------------------------- the lazy field


@structref.register
class LazyFieldType(types.StructRef):
    def preprocess_fields(self, fields: Any) -> Any:
        return tuple((n, types.unliteral(t)) for n, t in fields)


class LazyField(structref.StructRefProxy):
    """The clamped h_ML value field of one instance (read by the A* kernel; see module doc).

    Built by :func:`_new_field`; its arrays are *unmanaged* views (no reference count), so
    reading them in the kernel costs no atomic reference-count updates (which otherwise
    dominate: every field read of a named tuple of arrays updates one count per array). The
    :class:`FieldHandle` keeps the underlying arrays alive.
    """


structref.define_boxing(LazyFieldType, LazyField)

FIELD_NAMES = (
    "sit",
    "lat",
    "ctx",
    "W1",
    "b1",
    "W2",
    "b2",
    "W3",
    "b3",
    "memo",
    "memo_log",
    "memo_count",
    "plan_memo",
    "plan_log",
    "plan_count",
    "eps",
    "weight",
    "dead_threshold",
    "model",
    "buf",
    "h1",
    "h2",
    "counter",
    "log",
)


#: the parts of a LazyField as the kernels read them (:func:`sbomp.astar.lookup` gives it):
#: the struct's fields are read once per search, and the functions that take the view are
#: compiled without reference counting (``_nrt=False``: each read of an array held in a
#: struct or tuple would otherwise call the runtime, even for the unmanaged views)
FieldView = namedtuple("FieldView", FIELD_NAMES)  # type: ignore[misc]  # (names from FIELD_NAMES)


def _struct_of(*values):  # type: ignore[no-untyped-def]
    """A LazyField of ``values`` (FIELD_NAMES order); numba only (see :func:`_new_struct`)."""
    raise NotImplementedError


@overload(_struct_of)
def _struct_of_impl(*values):  # type: ignore[no-untyped-def]
    if len(values) == 1 and isinstance(values[0], types.BaseTuple):  # star-args tuple
        values = values[0].types
    ty = LazyFieldType([(n, types.unliteral(t)) for n, t in zip(FIELD_NAMES, values, strict=True)])
    src = ["def impl(*values):", "    st = structref.new(TYPE)"]
    src += [f"    st.{n} = unmanaged(values[{q}])" for q, n in enumerate(FIELD_NAMES)]
    src += ["    return st"]
    ns = {"structref": structref, "TYPE": ty, "unmanaged": unmanaged}
    exec("\n".join(src), ns)  # noqa: S102 - generated from FIELD_NAMES only
    return ns["impl"]


@numba.njit(cache=True)
def _new_struct(*values):  # type: ignore[no-untyped-def]
    """One compiled specialisation per field type, chosen by numba's dispatcher (which types
    the arguments in C: a few microseconds, where Python-level typing of the lattice and the
    situation tables costs more than a short search)."""
    return _struct_of(*values)


def _new_field(values: tuple[Any, ...]) -> LazyField:
    """A LazyField holding unmanaged views of ``values`` (in FIELD_NAMES order)."""
    field = _new_struct(*values)
    field._keep = values  # the unmanaged views point into these: they live as long as field
    return field  # type: ignore[no-any-return]


@numba.njit(fastmath=True, **NO_REFCOUNT)
def mlp_forward(W1, b1, W2, b2, W3, b3, x, h1, h2):  # type: ignore[no-untyped-def]
    """The exported MLP on one feature vector: (excess z, dead logit)."""
    for u in range(W1.shape[0]):
        acc = b1[u]
        for f in range(W1.shape[1]):
            acc += W1[u, f] * x[f]
        h1[u] = acc if acc > 0.0 else 0.0
    for u in range(W2.shape[0]):
        acc = b2[u]
        for f in range(W2.shape[1]):
            acc += W2[u, f] * h1[f]
        h2[u] = acc if acc > 0.0 else 0.0
    r = b3[0]
    z = b3[1]
    for f in range(W3.shape[1]):
        r += W3[0, f] * h2[f]
        z += W3[1, f] * h2[f]
    return r, z


@numba.njit(cache=True, inline="always")
def record_plan(V, i, lane, c, j, k, u):  # type: ignore[no-untyped-def]
    """Record U_min = u of a state evaluated (the incumbent rule reads it: CONVENTIONS 20)."""
    if V.plan_memo[i, lane, c, j, k] == 0.0:
        V.plan_memo[i, lane, c, j, k] = u + 1.0
        log_write(V.plan_memo, V.plan_log, V.plan_count, i, lane, c, j, k)


@numba.njit(cache=True, inline="always")
def record_walks(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """Record the anchor walks' U_min of a non-terminal state as its plan (no model: the
    prelude's evaluations and the search's walk probes)."""
    u_own, u_left, u_right = walk_bounds(V.lat, V.ctx, i, lane, c, j, k)
    record_plan(V, i, lane, c, j, k, min(u_own, min(u_left, u_right)))


# The field's value is one function body: the value, the model's estimate and the memo are
# inlined into the function the search calls (the getitem below), compiled without reference
# counting. Each call of a function that takes the view passes its ~550 words (every array's
# pointer, shape and strides) as arguments: three such calls per evaluation cost more than a
# model-free evaluation itself (1.13-1.18 us against 0.34-0.35 us inlined, lane_change_ban's
# states; README, Development).
@numba.njit(cache=True, inline="always")
def _estimate_of(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """(clamped value, model evaluated?) of one state; ``V`` the field's :class:`FieldView`."""
    S = V.sit
    L = V.lat
    A = V.ctx
    h_a = anchor_value(A, i, j, k)
    if not h_a < np.inf:
        return np.inf, False
    if not state_ok(L, i, lane, c, j, k):  # never entered: any value in the band will do
        return h_a, False
    if not V.model:  # the prelude (PRELUDE): the anchor's value, the walks' plans recorded
        record_walks(V, i, lane, c, j, k)
        return h_a, False
    # the own-lane walk certifying h_* = h_A ends it early (same value; the walk is memoised,
    # so node_features reads it back for free when it does not)
    if S.walks:
        u_own = walk_value(L, A, i, lane, c, j, k)
        if certified(h_a, u_own):
            record_plan(V, i, lane, c, j, k, u_own)
            return h_a, False
    h_a, _h_dp, u_min = node_features(S, L, A, i, lane, c, j, k, V.buf)
    if S.walks:
        record_plan(V, i, lane, c, j, k, u_min)
    if certified(h_a, u_min):
        return h_a, False
    z, logit = mlp_forward(V.W1, V.b1, V.W2, V.b2, V.W3, V.b3, V.buf, V.h1, V.h2)
    if logit > V.dead_threshold and not u_min < np.inf:
        h = V.eps * h_a
    else:
        h = min(V.weight * (h_a + A.e_scale * max(z, 0.0)), u_min)
    return min(max(h, h_a), V.eps * h_a), True


@numba.njit(**NO_REFCOUNT)
def _estimate(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """:func:`_estimate_of` as a function of its own (the re-timing calls it: one call per
    state, as the search's one call of :func:`_field_value_of` per state)."""
    return _estimate_of(V, i, lane, c, j, k)


@numba.njit(cache=True, inline="always")
def _field_value_of(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """The clamped value of one state, memoised (inf where the anchor is inf); ``V`` the
    field's :class:`FieldView`."""
    m = V.memo[i, lane, c, j, k]
    if m != 0.0:
        return m
    h, used_model = _estimate_of(V, i, lane, c, j, k)
    if h < np.inf:
        V.memo[i, lane, c, j, k] = h
        log_write(V.memo, V.memo_log, V.memo_count, i, lane, c, j, k)
    if used_model:
        n = V.counter[0]
        if n < V.log.shape[0]:
            V.log[n, 0] = i
            V.log[n, 1] = lane
            V.log[n, 2] = c
            V.log[n, 3] = j
            V.log[n, 4] = k
        V.counter[0] = n + 1
    return h


@numba.njit(**NO_REFCOUNT)
def field_value(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """:func:`_field_value_of` as a function of its own (for :func:`dense_field`, which
    counts references: inlined there, every read of the view's arrays would update one)."""
    return _field_value_of(V, i, lane, c, j, k)


def _view_of_impl(table):  # type: ignore[no-untyped-def]
    src = ["def impl(table):", "    return FieldView("]
    src += [f"        table.{n}," for n in FIELD_NAMES]
    src += ["    )"]
    ns = {"FieldView": FieldView}
    exec("\n".join(src), ns)  # noqa: S102 - generated from FIELD_NAMES only
    return ns["impl"]


@overload(lookup, inline="always")
def _lookup_field(table):  # type: ignore[no-untyped-def]
    if isinstance(table, LazyFieldType):
        return _view_of_impl(table)
    return None


# (not inlined: an inlined body would copy the view into a variable, which numba does with a
# reference-count update of every array in it; compiled without reference counting instead,
# as the helpers of :data:`sbomp.kernels.NO_REFCOUNT`, whose ``cache`` an overload does not take)
@overload(operator.getitem, jit_options={"_nrt": False})  # type: ignore[typeddict-unknown-key]
def _view_getitem(obj, idx):  # type: ignore[no-untyped-def]
    if isinstance(obj, types.BaseNamedTuple) and obj.instance_class is FieldView:

        def impl(obj, idx):  # type: ignore[no-untyped-def]
            return _field_value_of(obj, idx[0], idx[1], idx[2], idx[3], idx[4])

        return impl
    return None


@numba.njit(cache=True, inline="always")
def _probe_of(V, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    """Record the anchor walks' U_min of one state as a plan (no model, no value: the
    search's walk probe, :func:`sbomp.astar.probe`); ``V`` the field's :class:`FieldView`."""
    if V.plan_memo[i, lane, c, j, k] != 0.0:
        return  # evaluated or probed before
    if anchor_value(V.ctx, i, j, k) < np.inf and state_ok(V.lat, i, lane, c, j, k):
        record_walks(V, i, lane, c, j, k)


# (not inlined, as the getitem above)
@overload(probe, jit_options={"_nrt": False})  # type: ignore[typeddict-unknown-key]
def _view_probe(obj, i, lane, c, j, k):  # type: ignore[no-untyped-def]
    if isinstance(obj, types.BaseNamedTuple) and obj.instance_class is FieldView:

        def impl(obj, i, lane, c, j, k):  # type: ignore[no-untyped-def]
            _probe_of(obj, i, lane, c, j, k)

        return impl
    return None


@numba.njit(cache=True)
def _retime(F, log, n):  # type: ignore[no-untyped-def]
    """Evaluate the model on the first n logged states again (for the inference time)."""
    V = lookup(F)
    acc = 0.0
    for q in range(n):
        h, _ = _estimate(V, log[q, 0], log[q, 1], log[q, 2], log[q, 3], log[q, 4])
        acc += h
    return acc


@numba.njit(cache=True)
def dense_field(F, reach):  # type: ignore[no-untyped-def]
    """The field on every state where ``reach`` [i, lane, c, j, k] is True (else the anchor)."""
    n_i, n_l, n_c, n_j, n_k = reach.shape
    out = np.empty(reach.shape)
    V = lookup(F)
    A = V.ctx
    for i in range(n_i):
        for lane in range(n_l):
            for c in range(n_c):
                for j in range(n_j):
                    for k in range(n_k):
                        if reach[i, lane, c, j, k]:
                            out[i, lane, c, j, k] = field_value(V, i, lane, c, j, k)
                        else:
                            out[i, lane, c, j, k] = A.h_st[i, j, k] if A.use_st else A.vfree[j, k]
    return out


def build_situation_tables(inst: Any, rep: RepresentationConfig) -> Situation:
    """The situation grid and look-up tables of a planning instance, built now (uncached)."""
    from sbomp.model import min_energy_per_metre

    L = inst.lattice
    e_ref = min_energy_per_metre(inst.scenario.vehicle)
    return situation_of_lattice(L, instance_scalars(L, e_ref), rep)


def situation_of(inst: Any, rep: RepresentationConfig) -> Situation:
    """The situation look-up tables of a planning instance, built once per instance and
    representation (build time in ``inst.build_seconds[situation_key(rep)]``)."""
    return inst.cached(situation_key(rep), lambda: build_situation_tables(inst, rep))  # type: ignore[no-any-return]


def situation_key(rep: RepresentationConfig) -> str:
    """The name of a representation's situation tables in an instance's cache."""
    return f"situation-{rep.hash()}"


@dataclass
class AnchorWalks:
    """An anchor context with its pooled walk memo (the walks of one plan)."""

    ctx: AnchorContext
    memo: Memo


def anchor_walks(inst: Any, anchor: str) -> AnchorWalks:
    """A fresh anchor context for h_A = h_``anchor`` (tables built if needed), its walk memo
    taken from :data:`MEMO_POOL`."""
    from sbomp.model import min_energy_per_metre

    h_st = inst.spatiotemporal()[0] if anchor == "st" else None
    memo = MEMO_POOL.take(inst.shape)
    e_ref = min_energy_per_metre(inst.scenario.vehicle)
    return AnchorWalks(
        anchor_context(inst.lattice, inst.free_cost_to_go(), h_st, e_ref, memo), memo
    )


def make_field(
    inst: Any,
    ck: Checkpoint,
    anchor: str,
    epsilon: float,
    sit: Situation | None = None,
    log_size: int = 2048,
    walks: AnchorWalks | None = None,
    inflation: float = 0.0,
    model: bool = True,
    owns_walks: bool = True,
) -> FieldHandle:
    """The lazy clamped field of an instance (anchor tables are built if needed). ``walks``:
    the anchor context to use, with the walks already memoised in it (with ``owns_walks`` it
    then belongs to the field: its memo goes back to the pool with the field's); default a
    fresh one. ``inflation`` lambda: the model's estimate is multiplied by 1 + lambda (eps - 1)
    before the cap and the clamp (:data:`INFLATION`). ``model=False``: the prelude's field
    (:data:`PRELUDE`): every value is h_A, the walks' plans are recorded, the model and the
    situation are never read (``sit`` default :func:`no_situation`)."""
    walks = walks if walks is not None else anchor_walks(inst, anchor)
    field_memo = MEMO_POOL.take(inst.shape)
    plan_memo = MEMO_POOL.take(inst.shape)
    if sit is None:
        sit = situation_of(inst, ck.representation) if model else no_situation()
    W1, b1, W2, b2, W3, b3 = ck.weights[anchor]
    counter = np.zeros(1, dtype=np.int64)
    log = np.zeros((log_size, 5), dtype=np.int64)
    values = (
        sit,
        inst.lattice,
        walks.ctx,
        W1,
        b1,
        W2,
        b2,
        W3,
        b3,
        field_memo.array,
        field_memo.log,
        field_memo.count,
        plan_memo.array,
        plan_memo.log,
        plan_memo.count,
        float(epsilon),
        1.0 + float(inflation) * (float(epsilon) - 1.0),
        float(ck.dead_threshold),
        bool(model),
        np.zeros(W1.shape[1]),
        np.zeros(W1.shape[0]),
        np.zeros(W2.shape[0]),
        counter,
        log,
    )
    field = _new_field(values)
    # the memos go back to the pool (zeroed) once the field is gone
    owned = (walks.memo, field_memo, plan_memo) if owns_walks else (field_memo, plan_memo)
    weakref.finalize(field, _give_back, *owned)
    return FieldHandle(field, walks.ctx, counter, log, field_memo.array, plan_memo.array, values)


@lru_cache(maxsize=1)
def no_situation() -> Situation:
    """A situation of no cells, of the numba type of every built one (built by the same
    :func:`build_situation` from an empty grid, so the prelude's field shares the kernel's
    compiled specialisation); only the prelude's field holds it, and it never reads it."""
    empty = SituationGrid(np.zeros((N_CHANNELS, 0, 0, 0), np.uint8), 0.0, 0.0, 1.0, 1.0)
    return build_situation(empty, dict.fromkeys(SCALAR_FIELDS, 0.0), RepresentationConfig())


def _give_back(*memos: Memo) -> None:
    for m in memos:
        MEMO_POOL.give_back(m)


@dataclass
class FieldHandle:
    """A :class:`LazyField` with Python-side views of its counter, log and memo arrays.

    The memos (``memo``, ``plan_memo``, ``ctx.walk_memo``) come from :data:`MEMO_POOL` and are
    zeroed and recycled when the field is collected: copy what must outlive the handle."""

    field: LazyField
    ctx: AnchorContext
    counter: np.ndarray  # [1]: model evaluations
    log: np.ndarray  # [n, 5]: the first states evaluated
    memo: np.ndarray  # the memoised values (0: not evaluated)
    plan_memo: np.ndarray  # U_min + 1 of the states evaluated (0: none known)
    keep: tuple[Any, ...]  # what the field's unmanaged views point into

    @property
    def evaluations(self) -> int:
        return int(self.counter[0])


# ------------------------------------------------------------------------------- planning


def _full_stats(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn``'s plan with the full :class:`sbomp.plan.SearchStats` (every exit sets h_ML's
    ``table_seconds`` and ``wall_seconds``; :meth:`PlanningInstance.finish` adds the rest)."""

    @wraps(fn)
    def planned(inst: Any, *args: Any, **kwargs: Any) -> Any:
        return inst.finish(fn(inst, *args, **kwargs), "ml")

    return planned


@_full_stats
def plan_with_learned_heuristic(
    inst: Any,
    *,
    checkpoint: str | None = None,
    epsilon: float = 1.1,
    anchor: str = "st",
    options: Any = None,
    dense: bool = False,
    certify_start: bool = True,
    incumbent: bool = True,
    inflation: float | None = None,
    expect: RepresentationConfig | None = None,
    cleanup: float | None = None,
    inherit: float | None = None,
    rollout: bool | None = None,
    prelude: int | None = None,
    stall: tuple[int, float] | None = None,
    probe_every: int | None = None,
) -> Any:
    """Plan with h_ML clamped to [h_A, eps h_A]; returns a :class:`sbomp.plan.Plan`.

    ``checkpoint`` None = the shipped default. ``anchor`` dp (the paper) or st. The plan's
    heuristic is ``ml-<anchor>``; its stats add ``table_seconds`` (the anchor tables and the
    situation tables this plan uses, charged in full even when the instance had them cached,
    as :meth:`PlanningInstance.plan` charges its tables), ``inference_seconds`` (the part of
    the search spent evaluating the model, measured by re-timing the evaluated states),
    ``search_seconds`` (the rest), ``evaluations``, ``certified_start`` (1: the start
    certificate gave the plan) and ``wall_seconds`` (the whole call's wall time without table
    building and without the re-timing).

    ``certify_start=True`` (default) first tries the start certificate
    (:mod:`sbomp.learning.certificate`, CONVENTIONS 19): where the anchor's own walk from a
    best first step costs no more than the anchor's lower bound, that walk is the plan
    (optimal, status ``optimal``; its ``expanded`` are the walk's steps) and neither the model
    nor a search is needed; where no first step has a finite anchor value, the plan is
    ``infeasible`` at once (the plan the anchor's A* would report after expanding the start).
    Otherwise the learned search runs, reading back the walks the certificate memoised.

    ``incumbent=True`` (default; CONVENTIONS 20) adds the incumbent rule: the walks are real
    plans, and one proven within the bound ends the planning. At the start, a walk of cost
    U <= eps * LB is the plan (status ``bounded``, ``certified_start`` 1); in the search, the
    cheapest path + walk seen so far is returned as soon as it costs no more than the f at
    the top of OPEN or eps times the lower bound min over OPEN of g + h_A (``incumbent`` 1 in
    the stats when the plan ends with such a walk).
    ``inflation``: lambda of :func:`make_field` (None: the anchor's :data:`INFLATION`).
    ``cleanup``: with the incumbent rule, the share (in [0, 1]) of the expansions after the
    first walk is found that take the node of least g + h_A instead of the top of OPEN (None:
    the anchor's :data:`CLEANUP`; 0: none).
    ``inherit``: with the incumbent rule, beta in [0, 1] of the deferred nodes' key
    inheritance (:func:`sbomp.astar.astar`; None: :func:`inherit_beta`, 1 from the anchor's
    :data:`INHERIT_FROM` on, else 0; 0: every deferred entry is g + h_A).
    ``rollout`` (None: the anchor's :data:`ROLLOUT`; with the incumbent rule): before the
    search, the learned rollout (:mod:`sbomp.learning.rollout`) from the start; its plan of
    cost U settles the instance when U <= eps LB with the start certificate's LB (status
    ``bounded``, or ``optimal`` where U <= LB (1 + CERT_TOL)), else it is the search's first
    incumbent (CONVENTIONS 23). The stats add ``rollout`` (1: the plan is the rollout's)
    and ``rollout_seconds`` (counted in ``inference_seconds``; its model estimates in
    ``evaluations``).
    ``prelude`` (None: the anchor's :data:`PRELUDE`; with the incumbent rule): the expansion
    budget of the model-free search that runs before the situation tables and the learned
    search (CONVENTIONS 24); where it ends the planning, the stats' ``prelude`` is 1 (and
    ``evaluations`` 0), else its expansions are counted in the plan's and in
    ``prelude_expanded``. ``stall`` = (n, r) (None: :data:`PRELUDE_STALL`; n = 0: none): the
    prelude hands over early once it has expanded n nodes while its incumbent costs more than
    r eps LB.
    ``probe_every`` = m (None: the anchor's :data:`PROBE`; with the incumbent rule; 0: none):
    every m-th cleanup expansion of the search probes its node's anchor walks for a cheaper
    incumbent (CONVENTIONS 26).

    ``dense=True`` computes the field on every reachable state first and plans through
    ``inst.plan("table")`` (same result as ``certify_start=False, incumbent=False``, slower:
    for tests and the benchmark). Outside the model's support the anchor's own A* is run,
    with a warning, and the heuristic is labelled ``ml-<anchor>(fallback)``.
    """
    from sbomp.planner import ANCHORS, SearchOptions, checked_stall

    if anchor not in ANCHORS:
        raise ValueError(f"anchor: unknown {anchor!r} (one of {', '.join(ANCHORS)})")
    if not epsilon >= 1.0:
        raise ValueError(f"epsilon: must be >= 1, got {epsilon}")
    lam = INFLATION[anchor] if inflation is None else float(inflation)
    if not -1.0 <= lam <= 1.0:
        raise ValueError(f"inflation: must lie in [-1, 1], got {inflation}")
    share = CLEANUP[anchor] if cleanup is None else float(cleanup)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"cleanup: must lie in [0, 1], got {cleanup}")
    beta = inherit_beta(anchor, float(epsilon)) if inherit is None else float(inherit)
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"inherit: must lie in [0, 1], got {inherit}")
    n_pre = PRELUDE[anchor] if prelude is None else int(prelude)
    if n_pre < 0:
        raise ValueError(f"prelude: must be >= 0, got {prelude}")
    stall_rule = checked_stall(PRELUDE_STALL if stall is None else stall)
    m_probe = PROBE[anchor] if probe_every is None else int(probe_every)
    if m_probe < 0:
        raise ValueError(f"probe_every: must be >= 0, got {probe_every}")
    options = options or SearchOptions()
    label = f"ml-{anchor}"
    t0 = time.perf_counter()
    built_before = sum(inst.build_seconds.values())
    ck = load_checkpoint(checkpoint, expect=expect)
    why = support_problem(ck, inst)
    if why is not None:
        warnings.warn(f"h_ML: {why}; falling back to the anchor h_{anchor.upper()}", stacklevel=2)
        plan = inst.plan(anchor, options=options, label=f"{label}(fallback)")
        return _with_stats(
            plan,
            {
                "table_seconds": inst.heuristic_build_seconds("weighted", anchor),
                "inference_seconds": 0.0,
                "evaluations": 0,
                "search_seconds": plan.stats["seconds"],
                "fallback": 1,
                "wall_seconds": _wall(inst, t0, built_before),
            },
        )
    walks = anchor_walks(inst, anchor)
    lower_bound = 0.0  # the start certificate's LB [J] (0: none)
    if certify_start and not dense:
        t1 = time.perf_counter()
        eps_start = float(epsilon) if incumbent else 1.0  # (U <= eps LB is the incumbent rule)
        cert = start_certificate(inst.lattice, walks.ctx, eps_start)
        settled = None
        if _settles(cert, eps_start):
            settled = _certified_plan(inst, label, cert, float(epsilon))
            settled.stats["seconds"] = time.perf_counter() - t1
        elif not cert[1] < math.inf:
            # no first step with a finite anchor value (or an unsafe start): C* = inf, the plan
            # the anchor's A* would report after expanding the start (which generates nothing:
            # the certificate's first steps are that expansion's successors)
            settled = _infeasible_plan(inst, label)
            settled.stats["seconds"] = time.perf_counter() - t1
        if settled is not None:
            _give_back(walks.memo)
            settled.stats["incumbent"] = 0
            anchor_s = inst.heuristic_build_seconds("weighted", anchor)  # (built by now)
            return _model_free(settled, anchor_s, 1, 0, _wall(inst, t0, built_before))
        lower_bound = float(cert[1])
    h_bound = inst.table(anchor)
    pre: dict[str, float] | None = None  # the prelude's stats, where it did not end the plan
    if n_pre > 0 and incumbent and not dense and ck.representation.walks:
        got = _run_prelude(
            inst, ck, anchor, float(epsilon), walks, h_bound, options, n_pre, stall_rule
        )
        if isinstance(got, Plan):
            _give_back(walks.memo)
            anchor_s = inst.heuristic_build_seconds("weighted", anchor)
            return _model_free(got, anchor_s, 0, 1, _wall(inst, t0, built_before))
        pre, options = got
    sit = situation_of(inst, ck.representation)
    table_seconds = inst.heuristic_build_seconds("weighted", anchor)
    table_seconds += inst.build_seconds[situation_key(ck.representation)]
    t1 = time.perf_counter()
    field = make_field(inst, ck, anchor, epsilon, sit, walks=walks, inflation=lam)
    setup_seconds = time.perf_counter() - t1  # counted as inference
    if dense:
        from sbomp.graph import reachable_states

        t2 = time.perf_counter()
        table = dense_field(field.field, reachable_states(inst.lattice))
        inf_s = time.perf_counter() - t2 + setup_seconds
        plan = inst.plan(
            "table",
            order_table=table,
            epsilon=epsilon,
            anchor=anchor,
            options=options,
            label=f"{label}(dense)",
        )
        stats = {
            "table_seconds": table_seconds,
            "inference_seconds": inf_s,
            "search_seconds": plan.stats["seconds"],
            "evaluations": field.evaluations,
            "certified_start": 0,
            "wall_seconds": _wall(inst, t0, built_before),
        }
        return _with_stats(plan, stats)
    # h_ML is read when a node reaches the top of OPEN, not at generation (defer)
    plans = field.plan_memo if incumbent and sit.walks else None
    roll: tuple[Any, ...] | None = None
    roll_s = 0.0
    if plans is not None and (ROLLOUT[anchor] if rollout is None else rollout):
        from sbomp.learning.rollout import BUDGET_PER_STEP, learned_rollout, rollout_plan

        t2 = time.perf_counter()
        budget = BUDGET_PER_STEP * int(inst.lattice.i_horizon)
        roll = learned_rollout(field.field, inst.free_cost_to_go(), budget)
        roll_s = time.perf_counter() - t2
        if float(roll[0]) <= float(epsilon) * lower_bound:
            plan = rollout_plan(inst, roll, label, lower_bound, float(epsilon))
            plan.stats["seconds"] = roll_s
            _add_prelude(plan, pre)
            plan.stats.update(
                prelude=0,
                prelude_expanded=0 if pre is None else int(pre["expanded"]),
                table_seconds=table_seconds,
                inference_seconds=roll_s + setup_seconds,
                search_seconds=0.0,
                evaluations=field.evaluations + int(roll[6]),
                certified_start=0,
                incumbent=0,
                rollout=1,
                rollout_seconds=roll_s,
                wall_seconds=_wall(inst, t0, built_before),
            )
            return plan
    res, secs = inst.search(
        field.field,
        h_bound,
        1.0,
        options,
        defer=True,
        plan_memo=plans,
        epsilon=float(epsilon),
        cleanup=share,
        inherit=beta,
        initial_incumbent=math.inf if roll is None else float(roll[0]),
        probe_every=m_probe,
    )
    if pre is not None:
        secs += pre["seconds"]
    from_rollout = bool(res[9][4]) and int(res[1]) == 0  # the start holds the rollout's plan
    tail: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None
    if from_rollout and roll is not None:
        tail = (roll[2], roll[3], float(roll[0]), roll[4])
    elif res[9][4]:
        tail = _walk_tail(inst.lattice, walks.ctx, res)
    plan = inst.plan_of_result(res, label, float(epsilon), False, secs, tail)
    wall = _wall(inst, t0, built_before)
    _add_prelude(plan, pre)
    n_eval = field.evaluations
    n_log = min(n_eval, field.log.shape[0])
    if n_log:
        t3 = time.perf_counter()
        _retime(field.field, field.log, n_log)
        inf_s = (time.perf_counter() - t3) * n_eval / n_log
    else:
        inf_s = 0.0
    inf_s = min(inf_s, secs)
    stats = {
        "table_seconds": table_seconds,
        "inference_seconds": inf_s + setup_seconds + roll_s,
        "search_seconds": secs - inf_s,
        "evaluations": n_eval + (0 if roll is None else int(roll[6])),
        "certified_start": 0,
        "incumbent": int(res[9][4]),
        "rollout": int(from_rollout),
        "rollout_seconds": roll_s,
        "prelude": 0,
        "prelude_expanded": 0 if pre is None else int(pre["expanded"]),
        "wall_seconds": wall,
    }
    return _with_stats(plan, stats)


def _model_free(
    plan: Plan, table_seconds: float, certified_start: int, prelude: int, wall: float
) -> Plan:
    """A plan that neither the model nor the situation tables gave (the start certificate's,
    or the prelude's), with h_ML's stats (in place: the plan's own fresh dict)."""
    plan.stats.update(
        table_seconds=table_seconds,
        inference_seconds=0.0,
        search_seconds=plan.stats["seconds"],
        evaluations=0,
        certified_start=certified_start,
        rollout=0,
        rollout_seconds=0.0,
        prelude=prelude,
        wall_seconds=wall,
    )
    return plan


def _add_prelude(plan: Plan, pre: dict[str, float] | None) -> None:
    """Count a prelude's search (``pre``: its stats; None: none ran) in the plan's stats."""
    if pre is not None:
        for key in ("expanded", "generated", "reopened"):
            plan.stats[key] += pre[key]
        plan.stats["nodes"] = max(plan.stats.get("nodes", 0), pre["nodes"])


def _run_prelude(
    inst: Any,
    ck: Checkpoint,
    anchor: str,
    epsilon: float,
    walks: AnchorWalks,
    h_bound: np.ndarray,
    options: Any,
    budget: int,
    stall: tuple[int, float] = (0, 0.0),
) -> Plan | tuple[dict[str, float], Any]:
    """The prelude (CONVENTIONS 24): the incumbent rule's search ordered by g + h_A, the walks
    of every node it evaluates recorded as plans, for at most ``budget`` expansions (sharing
    the plan's walk memo ``walks``), or until ``stall`` = (n, r) stops it (after n expansions,
    an incumbent above r eps LB). Its plan where it ends the planning (proven within eps,
    infeasible, or stopped by the caller's own budget), else its stats and the caller's
    options less what it spent."""
    from sbomp.astar import STATUS_BUDGET

    capped = budget < options.max_expansions
    opts = dataclasses.replace(options, max_expansions=budget) if capped else options
    field = make_field(  # (no model evaluation to log)
        inst, ck, anchor, epsilon, walks=walks, log_size=1, model=False, owns_walks=False
    )
    res, secs = inst.search(
        field.field,
        h_bound,
        1.0,
        opts,
        defer=True,
        plan_memo=field.plan_memo,
        epsilon=epsilon,
        stall=stall,
    )
    stats = res[9]
    expanded = int(stats[0])
    # only its own budget or its stall rule stopped it: the learned search takes over
    hand_over = capped and res[0] == STATUS_BUDGET and (expanded >= budget or bool(stats[5]))
    if not hand_over or secs >= options.max_seconds:
        tail = _walk_tail(inst.lattice, walks.ctx, res) if stats[4] else None
        plan = inst.plan_of_result(res, f"ml-{anchor}", epsilon, False, secs, tail)
        plan.stats.update(incumbent=int(stats[4]), prelude_expanded=expanded)
        return plan
    left = dataclasses.replace(
        options,
        max_expansions=options.max_expansions - expanded,
        max_seconds=options.max_seconds - secs,
    )
    pre = {
        "expanded": expanded,
        "generated": int(stats[1]),
        "reopened": int(stats[2]),
        "nodes": int(stats[3]),
        "seconds": secs,
    }
    return pre, left


def _walk_tail(
    L: Any, ctx: AnchorContext, res: Any
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The walk (of cost U_min) that continues an incumbent's path to the horizon, from the
    state of the kernel's goal node: (states [n, 5], accelerations [m/s^2], cost [J], the lane
    change each step starts: only the first may)."""
    from sbomp.planner import decode_state

    goal, keys = res[1], res[2]
    i, lane, c, j, k = decode_state(L, int(keys[goal]))
    n_rows = L.i_horizon - i
    states = np.zeros((n_rows, 5), dtype=np.int64)
    acc = np.zeros(n_rows)
    cost = np.zeros(n_rows)
    n, total, first_lc = cheapest_walk(L, ctx, i, lane, c, j, k, states, acc, cost)
    if not total < math.inf:  # the kernel only takes walks of finite cost
        raise RuntimeError("incumbent: every walk from the goal state meets a dead end")
    lcs = np.zeros(n, dtype=np.int64)
    lcs[:1] = first_lc
    return states[:n], acc[:n], float(total), lcs


@dataclass(frozen=True)
class StartCertificate:
    """The start certificate of an instance (:func:`certified_start`): ``lower_bound`` LB and
    ``upper_bound`` U [J] (LB <= C* <= U), ``certified`` when U <= LB (1 + CERT_TOL) or
    U <= eps LB, and then the walk's ``plan`` (status ``optimal`` or ``bounded``)."""

    certified: bool
    lower_bound: float
    upper_bound: float
    plan: Plan | None


def certified_start(inst: Any, anchor: str = "st", epsilon: float = 1.0) -> StartCertificate:
    """Try the start certificate of an instance with the anchor h_``anchor`` (CONVENTIONS 19;
    with ``epsilon`` > 1 also the incumbent rule's U <= eps LB, CONVENTIONS 20); the plan's
    heuristic is ``ml-<anchor>``."""
    walks = anchor_walks(inst, anchor)
    try:
        cert = start_certificate(inst.lattice, walks.ctx, float(epsilon))
    finally:
        _give_back(walks.memo)
    ok = _settles(cert, epsilon)
    plan = _certified_plan(inst, f"ml-{anchor}", cert, epsilon) if ok else None
    return StartCertificate(ok, float(cert[1]), float(cert[2]), plan)


def _settles(cert: tuple[Any, ...], epsilon: float) -> bool:
    """Whether a start certificate's walk is the plan: certified optimal (U <= LB (1 +
    CERT_TOL)), or U <= eps LB (the incumbent rule, CONVENTIONS 20)."""
    return bool(cert[0]) or bool(math.inf > cert[2] <= epsilon * cert[1])


def _certified_plan(inst: Any, label: str, cert: tuple[Any, ...], epsilon: float = 1.0) -> Plan:
    """The plan of a start certificate (:func:`start_certificate`'s result): ``optimal`` when
    it certifies U <= LB (1 + CERT_TOL), else ``bounded`` (U <= eps LB); built as a rollout's
    plan (:func:`sbomp.learning.rollout.rollout_plan`: the same rule on the same LB), its
    ``expanded`` the walk's steps and only its first step a lane change."""
    from sbomp.learning.rollout import rollout_plan

    _ok, lower, cost, first, path, acc, _step_cost, _tail = cert
    n = int(acc.shape[0])
    lcs = np.zeros(n, dtype=np.int64)
    lcs[:1] = int(first[3])
    return rollout_plan(inst, (cost, n, path, acc, lcs, n, 0), label, float(lower), epsilon)


def _infeasible_plan(inst: Any, label: str) -> Plan:
    """The plan of an instance whose start certificate has no first step (LB = inf): status
    ``infeasible`` with the stats of the A* that expands the start (none when the start is
    unsafe: the kernel then expands nothing) and generates nothing."""
    expanded = 1 if inst.start_is_safe() else 0
    stats = {"expanded": expanded, "generated": 0, "reopened": 0, "nodes": 1, "seconds": 0.0}
    return Plan("infeasible", math.inf, math.inf, label, 1.0, (), (), stats)


def _wall(inst: Any, t0: float, built_before: float) -> float:
    """Seconds since t0 spent planning: tables built meanwhile are not counted (they are
    charged in ``table_seconds``)."""
    return time.perf_counter() - t0 - (sum(inst.build_seconds.values()) - built_before)


def _with_stats(plan: Any, extra: dict[str, float]) -> Any:
    """The plan with ``extra`` added to its stats (in place: every caller's plan is fresh,
    its stats dict its own)."""
    plan.stats.update(extra)
    return plan


def warm_up(
    inst: Any = None, checkpoint: str | None = None, anchors: tuple[str, ...] = ("dp", "st")
) -> None:
    """Compile (or load from the numba cache) the kernels h_ML uses: one plan per anchor with
    the start certificate and one without (it settles the default instance, overtake_2_lanes,
    so the search path would otherwise first load inside a timed plan), and the kernels that
    only some plans call from Python: the start's safety check of an infeasible start
    certificate (:func:`_infeasible_plan`) and, per anchor, the re-timing of the model's
    evaluations (:func:`_retime`, typed by the field). No-op when the default checkpoint is
    asked for and not there."""
    if checkpoint is None and not DEFAULT_CHECKPOINT.exists():
        return
    if inst is None:
        from sbomp.planner import PlanningInstance
        from sbomp.suite import builtin_scenario

        inst = PlanningInstance(builtin_scenario("overtake_2_lanes"))
    for anchor in anchors:
        for certify in (True, False):
            plan_with_learned_heuristic(
                inst, checkpoint=checkpoint, epsilon=1.1, anchor=anchor, certify_start=certify
            )
        field = make_field(inst, load_checkpoint(checkpoint), anchor, 1.1)
        _retime(field.field, field.log, 0)
    inst.start_is_safe()


__all__ = [
    "Checkpoint",
    "build_situation_tables",
    "certified_start",
    "StartCertificate",
    "CheckpointError",
    "DEFAULT_CHECKPOINT",
    "LazyField",
    "load_checkpoint",
    "make_field",
    "plan_with_learned_heuristic",
    "support_problem",
    "math",
]

"""h_ML in the search: the learned heuristic clamped to [h_A, eps * h_A].

The value of a state is computed on demand, inside the planner's numba A* kernel, the first
time the search asks for it, and memoised: the kernel reads ``h_order[i, lane, c, j, k]`` of
:class:`LazyField` (a numba StructRef) through :func:`sbomp.table_access.lookup`, which gives a
:class:`FieldView` of its parts with an ``operator.getitem`` overload, and that answers with

    h = h_A                                        where a walk certifies h_* = h_A,
    h = clamp(min(h_A + e_scale * max(z, 0), U_min), h_A, eps * h_A)   otherwise,
    h = eps * h_A                                  where the dead-end logit fires (U_min = inf),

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
from typing import Any, NamedTuple

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref
from numba.extending import overload

from sbomp.kernels import NO_REFCOUNT
from sbomp.learning.certificate import Certificate, start_certificate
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
    RepresentationConfig,
    Situation,
    config_difference,
    grid_shape,
    instance_scalars,
    situation_of_lattice,
)
from sbomp.learning.unmanaged import unmanaged
from sbomp.plan import Plan
from sbomp.scenario import ScenarioError, parse_json_text
from sbomp.table_access import lookup, probe

CHECKPOINT_FORMAT = "sbomp.h_ml/1"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "h_ml.json"
#: the largest grid (cells) the planner builds before falling back to the anchor
MAX_GRID_CELLS = 20_000_000
#: how far (factor) outside the training data's range of a planning setting the model is used
SUPPORT_FACTOR = 2.0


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
    "dead_threshold",
    "buf",
    "h1",
    "h2",
    "counter",
    "log",
)


#: the parts of a LazyField as the kernels read them (:func:`sbomp.table_access.lookup` gives it):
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


class MlpWeights(NamedTuple):
    """The exported MLP of one anchor (:func:`_weights`' shapes): W1 (h1, n_f), b1 (h1),
    W2 (h2, h1), b2 (h2), W3 (2, h2), b3 (2)."""

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    W3: np.ndarray
    b3: np.ndarray


@numba.njit(cache=True, inline="always")
def field_mlp(V):  # type: ignore[no-untyped-def]
    """The MLP weights of a field's :class:`FieldView` (views, no copy)."""
    return MlpWeights(V.W1, V.b1, V.W2, V.b2, V.W3, V.b3)


@numba.njit(fastmath=True, **NO_REFCOUNT)
def mlp_forward(mlp, x, h1, h2):  # type: ignore[no-untyped-def]
    """The exported MLP (:class:`MlpWeights`) on one feature vector ``x``, ``h1`` and ``h2``
    the hidden layers' buffers: (excess z, dead logit)."""
    W1, b1, W2, b2, W3, b3 = mlp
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
    """Record the anchor walks' U_min of a non-terminal state as its plan (the search's walk
    probes)."""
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
    # the own-lane walk certifying h_* = h_A ends it early (same value; the walk is memoised,
    # so node_features reads it back for free when it does not)
    if S.walks:
        u_own = walk_value(L, A, i, lane, c, j, k)
        if certified(h_a, u_own):
            record_plan(V, i, lane, c, j, k, u_own)
            return h_a, False
    h_a, _h_dp, u_min = node_features(S, L, A, (i, lane, c, j, k), V.buf)
    if S.walks:
        record_plan(V, i, lane, c, j, k, u_min)
    if certified(h_a, u_min):
        return h_a, False
    z, logit = mlp_forward(field_mlp(V), V.buf, V.h1, V.h2)
    if logit > V.dead_threshold and not u_min < np.inf:
        h = V.eps * h_a
    else:
        h = min(h_a + A.e_scale * max(z, 0.0), u_min)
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
    search's walk probe, :func:`sbomp.table_access.probe`); ``V`` the field's :class:`FieldView`."""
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


#: states whose evaluation a field logs (the re-timing of the inference, :func:`inference_seconds`)
FIELD_LOG_SIZE = 2048


def make_field(
    inst: Any,
    ck: Checkpoint,
    anchor: str,
    epsilon: float,
    sit: Situation | None = None,
    walks: AnchorWalks | None = None,
) -> FieldHandle:
    """The lazy clamped field of an instance (anchor tables are built if needed) with the
    situation ``sit`` (default: the instance's, :func:`situation_of`). ``walks``: the anchor
    context to use, with the walks already memoised in it; it then belongs to the field (its
    memo goes back to the pool with the field's); default a fresh one. The field logs the
    first :data:`FIELD_LOG_SIZE` states it evaluates (the re-timing of the inference)."""
    walks = walks if walks is not None else anchor_walks(inst, anchor)
    field_memo = MEMO_POOL.take(inst.shape)
    plan_memo = MEMO_POOL.take(inst.shape)
    if sit is None:
        sit = situation_of(inst, ck.representation)
    W1, b1, W2, b2, W3, b3 = ck.weights[anchor]
    counter = np.zeros(1, dtype=np.int64)
    log = np.zeros((FIELD_LOG_SIZE, 5), dtype=np.int64)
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
        float(ck.dead_threshold),
        np.zeros(W1.shape[1]),
        np.zeros(W1.shape[0]),
        np.zeros(W2.shape[0]),
        counter,
        log,
    )
    field = _new_field(values)
    # the memos go back to the pool (zeroed) once the field is gone
    weakref.finalize(field, _give_back, walks.memo, field_memo, plan_memo)
    return FieldHandle(field, walks.ctx, counter, log, field_memo.array, plan_memo.array, values)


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
    config: Any = None,
    *,
    options: Any = None,
    expect: RepresentationConfig | None = None,
    **settings: Any,
) -> Any:
    """Plan with h_ML clamped to [h_A, eps h_A]; returns a :class:`sbomp.plan.Plan`.

    ``config``: a :class:`sbomp.learning.search_config.LearnedSearchConfig`, or a mapping of
    its fields (None: the checkpoint's presets); ``settings``: ``anchor`` (dp, the paper, or
    st), ``epsilon``, ``checkpoint`` (None: the shipped one) and any other field of the config
    (:func:`sbomp.learning.search_config.preset`: ``incumbent``, ``cleanup``, ``rollout``,
    ``probe_every``...; None: the preset). ``options``: the search
    budgets; ``options.max_seconds`` is one deadline for the whole pipeline, tables included
    (issue 28). ``expect``: the representation the checkpoint must have been trained on.

    The plan runs the stages of :mod:`sbomp.learning.stages` (start certificate,
    situation tables, learned rollout, learned search) until one gives the plan; its
    heuristic is ``ml-<anchor>``. Its stats add ``table_seconds`` (the anchor tables and the
    situation tables this plan used, charged in full when cached), ``inference_seconds``
    (the model's evaluations, measured by re-timing the evaluated states, the field's set-up
    and the rollout), ``search_seconds`` (the rest of ``seconds``), ``evaluations``, the exit
    flags (``certified_start``, ``rollout``, ``incumbent``) and ``wall_seconds``
    (the whole call without table building and re-timing).

    ``dense=True`` computes the field on every reachable state first and plans through
    ``inst.plan("table")`` (same result as ``certify_start=False, incumbent=False``, slower:
    for tests and the benchmark). Outside the model's support the anchor's own A* is run,
    with a warning, and the heuristic is labelled ``ml-<anchor>(fallback)``.
    """
    from sbomp.learning import stages
    from sbomp.learning.search_config import resolve
    from sbomp.planner import SearchOptions

    cfg = resolve(config, **settings)
    options = options or SearchOptions()
    deadline = stages.Deadline(options.max_seconds)
    t0 = time.perf_counter()
    built_before = sum(inst.build_seconds.values())
    ck = load_checkpoint(cfg.checkpoint, expect=expect)
    why = support_problem(ck, inst)
    if why is not None:
        warnings.warn(
            f"h_ML: {why}; falling back to the anchor h_{cfg.anchor.upper()}", stacklevel=3
        )
        plan = inst.plan(cfg.anchor, options=options, label=f"{cfg.label}(fallback)")
        anchor_s = inst.heuristic_build_seconds("weighted", cfg.anchor)
        plan.stats.update(table_seconds=anchor_s, fallback=1)
        plan.stats["wall_seconds"] = stages.wall_since(inst, t0, built_before)
        return plan
    walks = anchor_walks(inst, cfg.anchor)
    run = stages.LearnedRun(inst, cfg, ck, options, deadline, walks, t0, built_before)
    try:
        if cfg.dense:
            return _plan_dense(run)
        return stages.run_stages(run, stages.STAGES)
    finally:
        if run.field is None:  # (else the field owns the walks' memo and gives it back)
            _give_back(walks.memo)


def _plan_dense(run: Any) -> Plan:
    """The dense mode of :func:`plan_with_learned_heuristic`: the field on every reachable
    state, then A* ordered by it as a table (``ml-<anchor>(dense)``)."""
    from sbomp.graph import reachable_states
    from sbomp.learning.stages import situation_stage

    situation_stage(run)
    t = time.perf_counter()
    table = dense_field(run.field.field, reachable_states(run.inst.lattice))
    run.setup_seconds += time.perf_counter() - t
    cfg = run.cfg
    plan = run.inst.plan(
        "table",
        order_table=table,
        epsilon=cfg.epsilon,
        anchor=cfg.anchor,
        options=run.search_options(),
        label=f"{cfg.label}(dense)",
    )
    return run.finish(plan, plan.stats["seconds"])  # type: ignore[no-any-return]


def inference_seconds(fld: FieldHandle) -> tuple[float, float]:
    """(seconds the field's model evaluations took, seconds this estimate took): the first
    logged states evaluated again, scaled to all evaluations."""
    n_eval = fld.evaluations
    n_log = min(n_eval, fld.log.shape[0])
    if not n_log:
        return 0.0, 0.0
    t = time.perf_counter()
    _retime(fld.field, fld.log, n_log)
    spent = time.perf_counter() - t
    return spent * n_eval / n_log, spent


def walk_tail(
    L: Any, ctx: AnchorContext, res: Any
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The walk (of cost U_min) that continues an incumbent's path to the horizon, from the
    state of a search result's goal node: (states [n, 5], accelerations [m/s^2], cost [J],
    the lane change each step starts: only the first may)."""
    from sbomp.planner import decode_state

    i, lane, c, j, k = decode_state(L, int(res.keys[res.goal]))
    states, acc, total, lcs = _cheapest_walk_from(L, ctx, (i, lane, c, j, k))
    if not total < math.inf:  # the kernel only takes walks of finite cost
        raise RuntimeError("incumbent: every walk from the goal state meets a dead end")
    return states, acc, total, lcs


def _cheapest_walk_from(
    L: Any, ctx: AnchorContext, state: tuple[int, int, int, int, int]
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The cheapest anchor walk from a non-terminal lattice ``state`` (i, lane, c, j, k):
    (states [n, 5], accelerations [m/s^2], cost [J], inf: none; the lane change each step
    starts)."""
    i, lane, c, j, k = (int(x) for x in state)
    n_rows = L.i_horizon - i
    states = np.zeros((n_rows, 5), dtype=np.int64)
    acc = np.zeros(n_rows)
    cost = np.zeros(n_rows)
    n, total, first_lc = cheapest_walk(L, ctx, (i, lane, c, j, k), states, acc, cost)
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
    ok = settles(cert, epsilon)
    plan = certified_plan(inst, f"ml-{anchor}", cert, epsilon) if ok else None
    return StartCertificate(ok, cert.lower, cert.upper, plan)


def settles(cert: Certificate, epsilon: float) -> bool:
    """Whether a start certificate's walk is the plan: certified optimal (U <= LB (1 +
    CERT_TOL)), or U <= eps LB (the incumbent rule, CONVENTIONS 20)."""
    return bool(cert.certified) or bool(math.inf > cert.upper <= epsilon * cert.lower)


def certified_plan(inst: Any, label: str, cert: Certificate, epsilon: float = 1.0) -> Plan:
    """The plan of a start certificate: ``optimal`` when it certifies U <= LB (1 + CERT_TOL),
    else ``bounded`` (U <= eps LB); built as a rollout's plan
    (:func:`sbomp.learning.rollout.rollout_plan`: the same rule on the same LB), its
    ``expanded`` the walk's steps and only its first step a lane change."""
    from sbomp.learning.rollout import RolloutResult, rollout_plan

    n = int(cert.acc.shape[0])
    lcs = np.zeros(n, dtype=np.int64)
    lcs[:1] = int(cert.first[3])
    walk = RolloutResult(cert.upper, n, cert.path, cert.acc, lcs, n, 0)
    return rollout_plan(inst, walk, label, float(cert.lower), epsilon)


def infeasible_plan(inst: Any, label: str) -> Plan:
    """The plan of an instance whose start certificate has no first step (LB = inf): status
    ``infeasible`` with the stats of the A* that expands the start (none when the start is
    unsafe: the kernel then expands nothing) and generates nothing."""
    expanded = 1 if inst.start_is_safe() else 0
    stats = {"expanded": expanded, "generated": 0, "reopened": 0, "nodes": 1, "seconds": 0.0}
    return Plan("infeasible", math.inf, math.inf, label, 1.0, (), (), stats)


def warm_up(
    inst: Any = None, checkpoint: str | None = None, anchors: tuple[str, ...] = ("dp", "st")
) -> None:
    """Compile (or load from the numba cache) the kernels h_ML uses: one plan per anchor with
    the start certificate and one without (it settles the default instance, overtake_2_lanes,
    so the search path would otherwise first load inside a timed plan), and the kernels that
    only some plans call from Python: the start's safety check of an infeasible start
    certificate (:func:`infeasible_plan`) and, per anchor, the re-timing of the model's
    evaluations (:func:`_retime`, typed by the field) and the walk that ends an incumbent's
    plan (:func:`walk_tail`, on a state of the first layer). No-op when the default checkpoint is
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
        _cheapest_walk_from(inst.lattice, field.ctx, (0, inst.lattice.lane0, 0, 0, 0))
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

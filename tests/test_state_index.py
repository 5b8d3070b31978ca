"""The sparse state index (sbomp.state_index) against a Python dict, and the search with the
hash index against the dense one (same optimal costs and plans)."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sbomp.lattice import lattice_states
from sbomp.planner import PlanningInstance
from sbomp.state_index import (
    DENSE_AFTER_SEARCHES,
    DENSE_INDEX_MAX_BYTES,
    HashIndex,
    choose_index_kind,
    clear_hash_index,
    hash_capacity_for,
    index_get,
    index_has_room,
    index_put,
    index_store,
    index_with_room,
    new_hash_index,
)
from sbomp.suite import builtin_scenarios, random_scenario


@numba.njit(cache=True)
def _run_ops(index, ops_key, ops_val, out):  # type: ignore[no-untyped-def]
    """Apply (put where val >= 0, else get) in numba; out[q] = the get's result."""
    for q in range(ops_key.shape[0]):
        if ops_val[q] >= 0:
            index = index_put(index, ops_key[q], ops_val[q])
        else:
            out[q] = index_get(index, ops_key[q])
    return index


_ops = st.lists(
    st.tuples(
        st.one_of(st.integers(0, 64), st.integers(0, 2**62)),  # collisions and wide keys
        st.one_of(st.just(-1), st.integers(0, 2**31 - 1)),
    ),
    max_size=600,
)


@given(ops=_ops, capacity=st.sampled_from([1, 2, 8, 4096]))
@settings(max_examples=60)
def test_hash_index_is_a_dict(ops: list[tuple[int, int]], capacity: int) -> None:
    """Random put/get sequences (growth from one slot up included), in Python and numba."""
    keys = np.array([k for k, _ in ops], dtype=np.int64)
    vals = np.array([v for _, v in ops], dtype=np.int64)
    out = np.full(len(ops), -7, dtype=np.int64)
    nb_index = _run_ops(new_hash_index(capacity), keys, vals, out)
    py_index: HashIndex = new_hash_index(capacity)
    ref: dict[int, int] = {}
    for q, (k, v) in enumerate(ops):
        if v >= 0:
            ref[k] = v
            py_index = index_put(py_index, k, v)
        else:
            assert out[q] == ref.get(k, -1)
            assert index_get(py_index, k) == ref.get(k, -1)
    for idx in (nb_index, py_index):
        assert int(idx.meta[0]) == len(ref)
        assert int(idx.meta[0]) <= 0.5 * idx.keys.shape[0]
        assert idx.keys.shape[0] == 1 << (64 - int(idx.meta[1]))
        for k, v in ref.items():
            assert index_get(idx, k) == v
        stored = idx.keys[idx.keys >= 0]
        assert sorted(stored.tolist()) == sorted(ref)
    clear_hash_index(nb_index)
    assert all(index_get(nb_index, k) == -1 for k in ref)


@given(ops=_ops)
@settings(max_examples=30)
def test_dense_index_same_interface(ops: list[tuple[int, int]]) -> None:
    """The dense int32 array answers the same calls the same way (keys in its range)."""
    keys = np.array([k % 97 for k, _ in ops], dtype=np.int64)
    vals = np.array(ops and [v for _, v in ops] or [], dtype=np.int64) % (2**30)
    vals[np.array([v for _, v in ops], dtype=np.int64) < 0] = -1
    out = np.full(len(ops), -7, dtype=np.int64)
    dense = np.zeros(97, dtype=np.int32)
    assert _run_ops(dense, keys, vals, out) is dense
    ref: dict[int, int] = {}
    for q in range(len(ops)):
        if vals[q] >= 0:
            ref[int(keys[q])] = int(vals[q])
        else:
            assert out[q] == ref.get(int(keys[q]), -1)
    for k in range(97):
        assert index_get(dense, k) == ref.get(k, -1)


def test_capacity_rule_and_choice() -> None:
    assert hash_capacity_for(0) == 4096 and hash_capacity_for(2049) == 8192
    assert choose_index_kind("auto", DENSE_INDEX_MAX_BYTES // 4) == "dense"
    assert choose_index_kind("auto", DENSE_INDEX_MAX_BYTES // 4 + 1) == "hash"
    assert choose_index_kind("hash", 10) == "hash"
    with pytest.raises(ValueError, match="state_index: must be one of"):
        choose_index_kind("sparse", 10)
    with pytest.raises(ValueError, match="capacity"):
        new_hash_index(0)


def _same_plans(sc, heuristics=("st",)) -> None:  # type: ignore[no-untyped-def]
    dense = PlanningInstance(sc, state_index="dense")
    sparse = PlanningInstance(sc, state_index="hash")
    assert sparse.steady_index_kind == "hash" and dense.steady_index_kind == "dense"
    for h in heuristics:
        for _ in range(2):  # the second search reuses (and must have cleared) each index
            a, b = dense.plan(h), sparse.plan(h)
            assert (a.status, a.cost, a.lower_bound) == (b.status, b.cost, b.lower_bound)
            assert a.states == b.states and a.actions == b.actions
            for key in ("expanded", "generated", "reopened", "nodes"):
                assert a.stats[key] == b.stats[key]


@pytest.mark.parametrize("sc", builtin_scenarios(), ids=lambda sc: sc.name)
def test_hash_index_plans_equal_dense_builtin(sc) -> None:  # type: ignore[no-untyped-def]
    _same_plans(sc, ("st", "dp", "zero"))
    if lattice_states(sc) * 4 <= DENSE_INDEX_MAX_BYTES:
        assert PlanningInstance(sc).steady_index_kind == "dense"


def test_auto_index_turns_dense_after_searches() -> None:
    """``auto``: the hash index for an instance's first searches, then the dense one (or at
    once after warm_state_index); the plans stay the same."""
    sc = builtin_scenarios()[6]
    inst = PlanningInstance(sc)
    first = inst.plan("st")
    kinds = []
    for _ in range(DENSE_AFTER_SEARCHES + 1):
        kinds.append(inst.index_kind)
        plan = inst.plan("st")
        assert (plan.cost, plan.states, plan.stats["expanded"]) == (
            first.cost,
            first.states,
            first.stats["expanded"],
        )
    assert kinds[: DENSE_AFTER_SEARCHES - 1] == ["hash"] * (DENSE_AFTER_SEARCHES - 1)
    assert kinds[-1] == "dense"
    warm = PlanningInstance(sc)
    assert warm.index_kind == "hash"
    warm.warm_state_index()
    assert warm.index_kind == "dense" and warm.plan("st").cost == first.cost


@pytest.mark.parametrize("chunk", range(4))
def test_hash_index_plans_equal_dense_random(chunk: int) -> None:
    """200 generated scenarios (50 per chunk): same costs, plans and search statistics."""
    for seed in range(chunk * 50, chunk * 50 + 50):
        _same_plans(random_scenario(seed), ("st", "dp"))


@numba.njit(cache=True)
def _store_with_room(index, ops_key, ops_val, room):  # type: ignore[no-untyped-def]
    """The search's use of the index: grow (index_with_room) only between batches of at most
    ``room`` stores, store without growing (index_store) inside a batch."""
    full = 0  # stores made without room (must stay 0)
    for q in range(ops_key.shape[0]):
        if q % room == 0:
            index = index_with_room(index, room)
        if not index_has_room(index, 1):
            full += 1
        index_store(index, ops_key[q], ops_val[q])
    return index, full


@given(ops=_ops, capacity=st.sampled_from([1, 2, 8, 4096]), room=st.sampled_from([1, 3, 33]))
@settings(max_examples=40)
def test_index_grows_only_between_batches(
    ops: list[tuple[int, int]], capacity: int, room: int
) -> None:
    """Stores within a batch never grow the table; after the batches it reads as a dict."""
    pairs = [(k, v) for k, v in ops if v >= 0]
    if not pairs:
        return
    keys = np.array([k for k, _ in pairs], dtype=np.int64)
    vals = np.array([v for _, v in pairs], dtype=np.int64)
    for index in (new_hash_index(capacity), np.zeros(2**16 + 1, dtype=np.int32)):
        if isinstance(index, np.ndarray):
            keep = keys <= 2**16
            k_arr, v_arr = keys[keep], vals[keep]
            if k_arr.size == 0:
                continue
        else:
            k_arr, v_arr = keys, vals
        out, full = _store_with_room(index, k_arr, v_arr, room)
        assert full == 0
        ref = dict(zip(k_arr.tolist(), v_arr.tolist(), strict=True))
        assert all(index_get(out, k) == v for k, v in ref.items())
        if not isinstance(out, np.ndarray):
            assert out.meta[0] == len(ref) and out.meta[0] <= 0.5 * out.keys.shape[0]

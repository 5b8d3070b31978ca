"""The search's state index: state key -> node id, dense or sparse, in numba.

Two implementations share one interface, :func:`index_get` and :func:`index_put`, specialised
at compile time on the index's type (numba ``@overload``, as :func:`sbomp.table_access.lookup`):

* the **dense** index: an int32 array with one cell per lattice state holding ``node id + 1``
  (0: not stored), allocated zeroed so that only the pages the search touches are mapped. Its
  size is the product of the lattice's dimensions (:func:`sbomp.astar.state_index_size`).
* the **hash** index (:class:`HashIndex`): an open-addressing hash table over the int64 state
  key, linear probing, Fibonacci hashing, grown by rehashing into twice the capacity when the
  load factor would exceed :data:`MAX_LOAD`. Its size grows with the states the search stores,
  not with the box.

Keys are state keys (>= 0); values are node ids (>= 0); a missing key reads -1. ``index_put``
returns the index to use from then on: the same dense array, or a grown hash table (the
arrays of the one passed in then hold a stale copy and must not be read again).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

#: an overload compiled without reference counts (as sbomp.kernels.NO_REFCOUNT)
OVERLOAD_NO_REFCOUNT: Any = {"_nrt": False}

#: the hash table grows before more than this share of its slots are full
MAX_LOAD = 0.5
#: the slot count of a new hash table unless told (a power of two)
DEFAULT_CAPACITY = 1 << 12
#: bytes per slot of the hash table (an int64 key and an int32 value)
HASH_SLOT_BYTES = 12
#: bytes per cell of the dense index (int32)
DENSE_CELL_BYTES = 4
_EMPTY = -1
_FIB = np.uint64(11400714819323198485)  # 2^64 / golden ratio (Knuth's multiplicative hash)


class HashIndex(NamedTuple):
    """An open-addressing hash table (numba-friendly plain arrays).

    ``keys[slot]`` the state key stored there (-1: empty), ``vals[slot]`` its node id,
    ``meta`` = [number of keys stored, 64 - log2(capacity)] (the hash's shift)."""

    keys: np.ndarray
    vals: np.ndarray
    meta: np.ndarray


def new_hash_index(capacity: int = DEFAULT_CAPACITY) -> HashIndex:
    """An empty hash table with at least ``capacity`` slots (rounded up to a power of two)."""
    if capacity < 1:
        raise ValueError(f"capacity: must be >= 1, got {capacity}")
    bits = max(1, int(capacity - 1).bit_length())
    return HashIndex(
        np.full(1 << bits, _EMPTY, dtype=np.int64),
        np.zeros(1 << bits, dtype=np.int32),
        np.array([0, 64 - bits], dtype=np.int64),
    )


def hash_capacity_for(n_keys: int) -> int:
    """The slot count a hash table reaches holding ``n_keys`` keys (its growth rule)."""
    cap = DEFAULT_CAPACITY
    while n_keys > MAX_LOAD * cap:
        cap *= 2
    return cap


def clear_hash_index(index: HashIndex) -> None:
    """Empty ``index`` in place (its capacity stays)."""
    index.keys[:] = _EMPTY
    index.meta[0] = 0


@numba.njit(cache=True, inline="always")
def _slot(key, shift):  # type: ignore[no-untyped-def]
    return np.int64((np.uint64(key) * _FIB) >> np.uint64(shift))


@numba.njit(cache=True, inline="always")
def hash_get(index, key):  # type: ignore[no-untyped-def]
    """The value stored under ``key`` in a :class:`HashIndex`, or -1."""
    keys = index.keys
    mask = keys.shape[0] - 1
    pos = _slot(key, index.meta[1])
    while True:
        stored = keys[pos]
        if stored == key:
            return np.int64(index.vals[pos])
        if stored == _EMPTY:
            return np.int64(-1)
        pos = (pos + 1) & mask


@numba.njit(cache=True, inline="always")
def _insert(keys, vals, shift, key, value):  # type: ignore[no-untyped-def]
    """Store key -> value (linear probing); True if the key was new."""
    mask = keys.shape[0] - 1
    pos = _slot(key, shift)
    while True:
        stored = keys[pos]
        if stored == key:
            vals[pos] = value
            return False
        if stored == _EMPTY:
            keys[pos] = key
            vals[pos] = value
            return True
        pos = (pos + 1) & mask


@numba.njit(cache=True)
def _grown(index):  # type: ignore[no-untyped-def]
    """A copy of ``index`` with twice the slots (every key rehashed)."""
    old_keys, old_vals = index.keys, index.vals
    cap = old_keys.shape[0] * 2
    keys = np.full(cap, _EMPTY, dtype=old_keys.dtype)
    vals = np.zeros(cap, dtype=old_vals.dtype)
    meta = index.meta.copy()
    meta[1] -= 1
    for pos in range(old_keys.shape[0]):
        if old_keys[pos] != _EMPTY:
            _insert(keys, vals, meta[1], old_keys[pos], old_vals[pos])
    return HashIndex(keys, vals, meta)


@numba.njit(cache=True)
def hash_put(index, key, value):  # type: ignore[no-untyped-def]
    """Store ``key`` -> ``value`` in a :class:`HashIndex`; returns the index (grown when the
    new key would take the load factor above :data:`MAX_LOAD`)."""
    if (index.meta[0] + 1) > MAX_LOAD * index.keys.shape[0]:
        if hash_get(index, key) < 0:
            index = _grown(index)
    if _insert(index.keys, index.vals, index.meta[1], key, value):
        index.meta[0] += 1
    return index


def _is_hash(index) -> bool:  # type: ignore[no-untyped-def]
    return (
        isinstance(index, types.BaseNamedTuple)
        and getattr(index, "instance_class", None) is HashIndex
    )


def index_get(index, key):  # type: ignore[no-untyped-def]
    """The node id stored under state key ``key`` (-1: none), for a dense int32 index or a
    :class:`HashIndex` (in Python too; in numba code specialised by type)."""
    if isinstance(index, np.ndarray):
        return int(index[key]) - 1
    return int(hash_get(index, key))


def index_put(index, key, value):  # type: ignore[no-untyped-def]
    """Store node id ``value`` under state key ``key``; returns the index to use from then on
    (a dense index: itself; a hash index: itself or its grown copy)."""
    if isinstance(index, np.ndarray):
        index[key] = value + 1
        return index
    return hash_put(index, key, value)


@overload(index_get, jit_options=OVERLOAD_NO_REFCOUNT)
def _index_get_nb(index, key):  # type: ignore[no-untyped-def]
    if isinstance(index, types.Array):
        return lambda index, key: np.int64(index[key]) - 1
    if _is_hash(index):
        return lambda index, key: hash_get(index, key)
    return None


@overload(index_put)
def _index_put_nb(index, key, value):  # type: ignore[no-untyped-def]
    if isinstance(index, types.Array):

        def dense(index, key, value):  # type: ignore[no-untyped-def]
            index[key] = value + 1
            return index

        return dense
    if _is_hash(index):
        return lambda index, key, value: hash_put(index, key, value)
    return None


def index_store(index, key, value):  # type: ignore[no-untyped-def]
    """Store node id ``value`` under state key ``key`` in an index that has room for it
    (:func:`index_has_room`; a hash index never grows here, so that the search loop, compiled
    without reference counts, allocates nothing). numba only."""


def index_has_room(index, n):  # type: ignore[no-untyped-def]
    """True when ``n`` more keys fit in the index without growing it (numba only)."""


@overload(index_store, jit_options=OVERLOAD_NO_REFCOUNT)
def _index_store_nb(index, key, value):  # type: ignore[no-untyped-def]
    if isinstance(index, types.Array):

        def dense(index, key, value):  # type: ignore[no-untyped-def]
            index[key] = value + 1

        return dense
    if _is_hash(index):

        def hashed(index, key, value):  # type: ignore[no-untyped-def]
            if _insert(index.keys, index.vals, index.meta[1], key, value):
                index.meta[0] += 1

        return hashed
    return None


@overload(index_has_room, jit_options=OVERLOAD_NO_REFCOUNT)
def _index_has_room_nb(index, n):  # type: ignore[no-untyped-def]
    if isinstance(index, types.Array):
        return lambda index, n: True
    if _is_hash(index):
        return lambda index, n: index.meta[0] + n <= MAX_LOAD * index.keys.shape[0]
    return None


@numba.njit(cache=True)
def index_with_room(index, n):  # type: ignore[no-untyped-def]
    """``index``, or a grown copy of a hash index, with room for ``n`` more keys."""
    while not index_has_room(index, n):
        index = _grown_index(index)
    return index


def _grown_index(index):  # type: ignore[no-untyped-def]
    """A hash index with twice the slots (numba only; a dense index never grows)."""


@overload(_grown_index)
def _grown_index_nb(index):  # type: ignore[no-untyped-def]
    if isinstance(index, types.Array):
        return lambda index: index
    if _is_hash(index):
        return lambda index: _grown(index)
    return None


def dense_index_bytes(n_states: int) -> int:
    """Bytes of the dense index over ``n_states`` lattice states."""
    return int(n_states) * DENSE_CELL_BYTES


#: ``auto`` may use the dense index while it takes at most this many bytes, else the hash
#: index. Measured (2-core machine; benchmarks/scale.py and a warm repeat of the built-in
#: suite): a fresh dense index costs 6-25 ms per instance on the default lattice (13-27 MiB of
#: zeroed pages, touched as 2 MiB transparent huge pages), where a search of 20-2000
#: expansions takes 0.3-3 ms; warm, the dense index's one load per lookup makes such a
#: search about 30 % faster than the hash probe. See docs/CONVENTIONS.md item 56.
DENSE_INDEX_MAX_BYTES = 64 * 1024**2

#: ``auto`` searches with the hash index until an instance has searched this many times (or
#: its index was warmed): a dense index repays its allocation only over many searches (the
#: 6-25 ms above against 0.3-1 ms saved per search)
DENSE_AFTER_SEARCHES = 10

INDEX_KINDS = ("auto", "dense", "hash")


def choose_index_kind(kind: str, n_states: int, memory_limit: int | None = None) -> str:
    """``dense`` or ``hash`` for a lattice of ``n_states`` states: ``kind`` itself, or for
    ``auto`` the dense index while it takes at most :data:`DENSE_INDEX_MAX_BYTES` and at most
    half of ``memory_limit`` [bytes] (None: no such condition)."""
    if kind not in INDEX_KINDS:
        raise ValueError(f"state_index: must be one of {', '.join(INDEX_KINDS)}, got {kind!r}")
    if kind != "auto":
        return kind
    cap = (
        DENSE_INDEX_MAX_BYTES
        if memory_limit is None
        else min(DENSE_INDEX_MAX_BYTES, memory_limit // 2)
    )
    return "dense" if dense_index_bytes(n_states) <= cap else "hash"


def index_bytes(kind: str, n_states: int) -> int:
    """Bytes the state index allocates before a search: the dense array, or the hash table's
    first capacity (it grows with the states the search stores, 24 bytes per state at most
    at the load factor: CONVENTIONS 57)."""
    if kind == "dense":
        return dense_index_bytes(n_states)
    return DEFAULT_CAPACITY * HASH_SLOT_BYTES

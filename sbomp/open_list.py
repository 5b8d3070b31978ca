"""The search's open list: array binary heaps of (f, g, node) entries, in numba.

OPEN is one heap ordered by f (ties: the larger g first, the deeper node); with the incumbent
rule a second heap holds every open node by g + h_bound, whose top is the certified lower bound
(CONVENTIONS 20). Entries are never updated in place: a node whose g improves is pushed again,
and stale entries (a closed node, or an older g) are dropped when they reach the top
(:func:`drop_stale_top`). Callers grow the arrays (:func:`grow_array`) before a push could
overflow them.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sbomp.kernels import NO_REFCOUNT


@numba.njit(cache=True)
def grow_array(a):  # type: ignore[no-untyped-def]
    b = np.empty(a.shape[0] * 2, dtype=a.dtype)
    b[: a.shape[0]] = a
    return b


@numba.njit(cache=True, inline="always")
def less(f1, g1, f2, g2):  # type: ignore[no-untyped-def]
    # smaller f first; among equal f, the deeper node (larger g) first
    return f1 < f2 or (f1 == f2 and g1 > g2)


@numba.njit(**NO_REFCOUNT)
def heap_push(hf, hg, hn, size, f, g, n):  # type: ignore[no-untyped-def]
    pos = size
    while pos > 0:
        parent = (pos - 1) >> 1
        if less(f, g, hf[parent], hg[parent]):
            hf[pos] = hf[parent]
            hg[pos] = hg[parent]
            hn[pos] = hn[parent]
            pos = parent
        else:
            break
    hf[pos] = f
    hg[pos] = g
    hn[pos] = n
    return size + 1


@numba.njit(cache=True, inline="always")
def drop_stale_top(hf, hg, hn, size, closed, g):  # type: ignore[no-untyped-def]
    """Pop stale entries (closed node, or an older g) off the heap's top; returns the size."""
    while size > 0:
        n = hn[0]
        if closed[n] or hg[0] != g[n]:
            _f, _g, _n, size = heap_pop(hf, hg, hn, size)
            continue
        break
    return size


@numba.njit(**NO_REFCOUNT)
def heap_pop(hf, hg, hn, size):  # type: ignore[no-untyped-def]
    f0, g0, n0 = hf[0], hg[0], hn[0]
    size -= 1
    if size > 0:
        f, g, n = hf[size], hg[size], hn[size]
        pos = 0
        while True:
            child = 2 * pos + 1
            if child >= size:
                break
            if child + 1 < size and less(hf[child + 1], hg[child + 1], hf[child], hg[child]):
                child += 1
            if less(hf[child], hg[child], f, g):
                hf[pos] = hf[child]
                hg[pos] = hg[child]
                hn[pos] = hn[child]
                pos = child
            else:
                break
        hf[pos] = f
        hg[pos] = g
        hn[pos] = n
    return f0, g0, n0, size


class OpenList(NamedTuple):
    """OPEN as arrays: the f-heap (``f``, ``g``, ``node`` per entry, ordered by the policy's
    key) and, with the incumbent rule, the LB-heap (``lb_f`` = g + h_bound, ``lb_g``,
    ``lb_node``; a one-entry dummy without the rule). The sizes live with the search's
    counters (:mod:`sbomp.node_store`)."""

    f: np.ndarray
    g: np.ndarray
    node: np.ndarray
    lb_f: np.ndarray
    lb_g: np.ndarray
    lb_node: np.ndarray


@numba.njit(cache=True)
def new_open_list(capacity, with_lb):  # type: ignore[no-untyped-def]
    """An empty :class:`OpenList` with room for ``capacity`` entries per heap (the LB-heap
    only ``with_lb``)."""
    lb_cap = capacity if with_lb else 1
    return OpenList(
        np.empty(capacity, dtype=np.float64),
        np.empty(capacity, dtype=np.float64),
        np.empty(capacity, dtype=np.int64),
        np.empty(lb_cap, dtype=np.float64),
        np.empty(lb_cap, dtype=np.float64),
        np.empty(lb_cap, dtype=np.int64),
    )


@numba.njit(cache=True)
def grown_open_list(O, size, lb_size, room, with_lb):  # type: ignore[no-untyped-def]
    """``O``, each heap doubled where ``room`` more entries would not fit after its size."""
    f, g, n = O.f, O.g, O.node
    if size + room > f.shape[0]:
        f, g, n = grow_array(f), grow_array(g), grow_array(n)
    lf, lg, ln = O.lb_f, O.lb_g, O.lb_node
    if with_lb and lb_size + room > lf.shape[0]:
        lf, lg, ln = grow_array(lf), grow_array(lg), grow_array(ln)
    return OpenList(f, g, n, lf, lg, ln)

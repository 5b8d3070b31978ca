"""Other vehicles' predicted motion (DESIGN.md "Other vehicles' predictions", CONVENTIONS 9).

Constant-acceleration predictions start at the scenario time t0 and stop at v = 0; sampled
trajectories are interpolated linearly and extrapolated with the nearest segment's speed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sbomp.scenario import OtherVehicle

#: an instant this close [s] to a trajectory sample counts as at that sample
SAMPLE_TOL = 1e-12


def position_at(o: OtherVehicle, t: float, t0: float) -> tuple[float, tuple[int, ...]]:
    """Front-bumper station [m] and occupied lanes of vehicle ``o`` at absolute time ``t`` [s]."""
    s, mask = positions(o, np.array([t], dtype=np.float64), t0)
    lanes = tuple(lane for lane in range(16) if int(mask[0]) >> lane & 1)
    return float(s[0]), lanes


def positions(o: OtherVehicle, times: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """Stations [m] and lane bitmasks of ``o`` at the absolute ``times`` [s] (vectorised)."""
    times = np.asarray(times, dtype=np.float64)
    if not o.sampled:
        tau = np.maximum(times - t0, 0.0)
        if o.a < 0.0:
            t_stop = o.v / -o.a
            tt = np.minimum(tau, t_stop)
        else:
            tt = tau
        s = o.s + o.v * tt + 0.5 * o.a * tt * tt
        mask = np.full(times.shape, 1 << o.lane, dtype=np.int64)
        return s, mask
    ts = np.array([x.t for x in o.trajectory])
    ss = np.array([x.s for x in o.trajectory])
    ls = np.array([x.lane for x in o.trajectory], dtype=np.int64)
    if len(ts) == 1:
        return np.full(times.shape, ss[0]), np.full(times.shape, 1 << int(ls[0]), dtype=np.int64)
    s = np.interp(times, ts, ss)
    v_first = (ss[1] - ss[0]) / (ts[1] - ts[0])
    v_last = (ss[-1] - ss[-2]) / (ts[-1] - ts[-2])
    before = times < ts[0]
    after = times > ts[-1]
    s = np.where(before, ss[0] + v_first * (times - ts[0]), s)
    s = np.where(after, ss[-1] + v_last * (times - ts[-1]), s)
    # lanes: at a sample time the sample's lane; strictly between samples of different lanes both
    idx = np.searchsorted(ts, times, side="right") - 1  # segment index: ts[idx] <= t < ts[idx+1]
    idx_c = np.clip(idx, 0, len(ts) - 2)
    lane_a = ls[idx_c]
    lane_b = ls[idx_c + 1]
    # an instant within SAMPLE_TOL of a sample is at that sample (CONVENTIONS 9)
    nearest = np.clip(np.searchsorted(ts, times), 0, len(ts) - 1)
    prev = np.clip(nearest - 1, 0, len(ts) - 1)
    nearest = np.where(np.abs(ts[prev] - times) < np.abs(ts[nearest] - times), prev, nearest)
    at_sample = np.abs(ts[nearest] - times) <= SAMPLE_TOL
    mask = (np.int64(1) << lane_a) | (np.int64(1) << lane_b)
    exact_lane = np.where(at_sample, ls[nearest], 0)
    mask = np.where(at_sample, np.int64(1) << exact_lane, mask)
    mask = np.where(before, np.int64(1) << ls[0], mask)
    mask = np.where(after, np.int64(1) << ls[-1], mask)
    return s, mask.astype(np.int64)

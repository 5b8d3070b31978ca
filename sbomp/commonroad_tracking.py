"""A drivable CommonRoad trajectory: the kinematic single-track vehicle tracking the plan's path.

The plan fixes the longitudinal motion (station and speed over time, exact); its lateral path is
the lane centreline (and, over a lane change, a linear blend of two centrelines). A centreline is
a polyline: followed exactly, its corners turn the heading in no time, and the blend's ends jump
the heading by atan(d'/v). No vehicle steers so, and the CommonRoad drivability checker refuses
such steps. :func:`track` therefore simulates the KS model of CommonRoad's vehicle models
(reference point: the rear axle; states x, y, steering angle, speed, yaw) from the recorded
initial state, with the plan's speed profile (acceleration (v[n+1] - v[n]) / dt per time step)
and a steering rate held constant over each time step, chosen by pure pursuit of the planned
centre position ``lookahead_s`` seconds ahead and limited to the vehicle's steering rate and
angle (CONVENTIONS 69). Every step is then a step of the KS model with admissible inputs (RK4
with 20 substeps per step). The exported centre is the rear axle moved by ``b`` along the heading,
as the checker reads KS states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: pure-pursuit preview [s] and its least distance [m]
LOOKAHEAD_S = 1.0
LOOKAHEAD_MIN_M = 4.0
#: share of the steering rate and angle limits the tracker may use
LIMIT_SHARE = 0.95
SUBSTEPS = 20


@dataclass(frozen=True)
class KsVehicle:
    """Axle distances from the centre [m] and the steering limits [rad, rad/s]."""

    a: float
    b: float
    delta_min: float
    delta_max: float
    rate_min: float
    rate_max: float


def _ks(x: np.ndarray, u: float, acc: float, wheelbase: float) -> np.ndarray:
    return np.array(
        [
            x[3] * math.cos(x[4]),
            x[3] * math.sin(x[4]),
            u,
            acc,
            x[3] / wheelbase * math.tan(x[2]),
        ]
    )


def _rk4(x: np.ndarray, u: float, acc: float, wheelbase: float, dt: float) -> np.ndarray:
    h = dt / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = _ks(x, u, acc, wheelbase)
        k2 = _ks(x + 0.5 * h * k1, u, acc, wheelbase)
        k3 = _ks(x + 0.5 * h * k2, u, acc, wheelbase)
        k4 = _ks(x + h * k3, u, acc, wheelbase)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _target(t: float, tt: np.ndarray, px: np.ndarray, py: np.ndarray) -> tuple[float, float]:
    """The planned centre at time ``t`` (beyond the end: straight on along the last step)."""
    if t <= tt[-1] or len(tt) < 2:
        return float(np.interp(t, tt, px)), float(np.interp(t, tt, py))
    span = max(tt[-1] - tt[-2], 1e-9)
    f = (t - tt[-1]) / span
    return float(px[-1] + f * (px[-1] - px[-2])), float(py[-1] + f * (py[-1] - py[-2]))


def track(
    tt: np.ndarray,
    v: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    start: tuple[float, float, float, float],
    veh: KsVehicle,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, orientation, steering angle) of the vehicle centre at the times ``tt`` [s] (evenly
    spaced) driving the speeds ``v`` [m/s] and tracking the planned centre positions ``px``,
    ``py`` [m]; ``start`` = (x, y, orientation, steering angle) of the centre at ``tt[0]``."""
    n = len(tt)
    wheelbase = veh.a + veh.b
    dt = float(tt[1] - tt[0]) if n > 1 else 1.0
    x0, y0, psi0, d0 = start
    state = np.array([x0 - veh.b * math.cos(psi0), y0 - veh.b * math.sin(psi0), d0, v[0], psi0])
    out = np.zeros((n, 4))
    d_lo, d_hi = LIMIT_SHARE * veh.delta_min, LIMIT_SHARE * veh.delta_max
    r_lo, r_hi = LIMIT_SHARE * veh.rate_min, LIMIT_SHARE * veh.rate_max
    for k in range(n):
        rx, ry, delta, _v, psi = state
        out[k] = (rx + veh.b * math.cos(psi), ry + veh.b * math.sin(psi), psi, delta)
        if k == n - 1:
            break
        speed = max(float(v[k]), 0.0)
        look = max(LOOKAHEAD_MIN_M, speed * LOOKAHEAD_S)
        tx, ty = _target(float(tt[k]) + look / max(speed, 1.0), tt, px, py)
        # pure pursuit from the rear axle to the target moved back to its rear axle
        dx, dy = tx - veh.b * math.cos(psi) - rx, ty - veh.b * math.sin(psi) - ry
        dist = max(math.hypot(dx, dy), 1e-6)
        alpha = math.atan2(dy, dx) - psi
        want = math.atan2(2.0 * wheelbase * math.sin(alpha), dist) if speed > 0.05 else delta
        want = min(max(want, d_lo), d_hi)
        u = min(max((want - delta) / dt, r_lo), r_hi)
        acc = (float(v[k + 1]) - float(v[k])) / dt
        state = _rk4(state, u, acc, wheelbase, dt)
        state[2] = min(max(state[2], d_lo), d_hi)
        state[3] = float(v[k + 1])  # the plan's speed, exact (RK4 of a constant acceleration)
    out[:, 2] = np.unwrap(out[:, 2])
    return out[:, 0], out[:, 1], out[:, 2], out[:, 3]


__all__ = ["KsVehicle", "track", "LOOKAHEAD_S", "LOOKAHEAD_MIN_M"]

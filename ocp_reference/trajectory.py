"""Continuous ego trajectories with piecewise-constant acceleration (the OCP's primal space).

A :class:`Trajectory` has ``n`` control intervals of length ``h`` [s] starting at ``t0`` [s]:
nodes ``s[i]`` [m], ``v[i]`` [m/s] (``i = 0..n``), accelerations ``a[i]`` [m/s^2] on
``[t_i, t_i + h]``, and the lane bookkeeping of the plan schema (``lane``/``to_lane`` per node,
``lane_change`` per interval, DESIGN.md "Lane change"). A planner step of ``dt`` is split into
``refine`` control intervals of ``h = dt / refine`` by :meth:`Trajectory.refined`; the lanes of
an intermediate node are those of the step's interior (both lanes while a change is under way),
so a lane change of ``N`` planner steps lasts ``N * refine`` control intervals.

Check instants (CONVENTIONS 8, with the control interval as the step): ``t_i + q h / Q``,
``q = 1..Q`` for every interval ``i``; ``q = Q`` occupies the lanes of node ``i + 1``, the
others the union of nodes ``i`` and ``i + 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sbomp.plan import Plan, PlanAction, PlanState

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Trajectory:
    """Ego motion with piecewise-constant acceleration on ``n`` intervals of ``h`` seconds."""

    t0: float
    h: float
    s: FloatArray  # (n+1,) front-bumper stations [m]
    v: FloatArray  # (n+1,) speeds [m/s]
    a: FloatArray  # (n,) accelerations [m/s^2]
    lane: IntArray  # (n+1,) source lane per node
    to_lane: IntArray  # (n+1,) target lane per node (== lane unless a change is under way)
    lane_change: IntArray  # (n,) -1/0/+1 on the interval that starts a change

    @property
    def n(self) -> int:
        """Number of control intervals."""
        return int(self.a.shape[0])

    @property
    def t(self) -> FloatArray:
        """Node times [s]."""
        return self.t0 + self.h * np.arange(self.n + 1, dtype=np.float64)

    @property
    def masks(self) -> IntArray:
        """Lane bitmask occupied by every node."""
        one = np.int64(1)
        return np.asarray((one << self.lane) | (one << self.to_lane), dtype=np.int64)

    def refined(self, k: int) -> Trajectory:
        """The same motion with every interval split into ``k`` equal intervals."""
        if k < 1:
            raise ValueError(f"refine: must be >= 1, got {k}")
        if k == 1:
            return self
        h = self.h / k
        n = self.n * k
        a = np.repeat(self.a, k)
        tau = h * np.arange(k, dtype=np.float64)
        s = np.empty(n + 1)
        v = np.empty(n + 1)
        s[:-1] = (
            self.s[:-1, None] + self.v[:-1, None] * tau + 0.5 * self.a[:, None] * tau**2
        ).ravel()
        v[:-1] = (self.v[:-1, None] + self.a[:, None] * tau).ravel()
        s[-1], v[-1] = self.s[-1], self.v[-1]
        s[::k], v[::k] = self.s, self.v  # keep the original nodes bit for bit
        # interior lanes of a planner step: both lanes of the step when a change is involved
        mid_to = np.where(self.to_lane[:-1] != self.lane[:-1], self.to_lane[:-1], self.to_lane[1:])
        lane = np.empty(n + 1, dtype=np.int64)
        to_lane = np.empty(n + 1, dtype=np.int64)
        lane[:-1] = np.repeat(self.lane[:-1], k)
        to_lane[:-1] = np.repeat(mid_to, k)
        lane[::k], to_lane[::k] = self.lane, self.to_lane
        lc = np.zeros(n, dtype=np.int64)
        lc[::k] = self.lane_change
        return Trajectory(self.t0, h, s, v, a, lane, to_lane, lc)

    def at(self, times: FloatArray) -> tuple[IntArray, FloatArray]:
        """Index of the interval containing each time and the offset tau [s] into it.

        A time on a node belongs to the interval that ends there (tau = h), except ``t0``.
        """
        rel = (np.asarray(times, dtype=np.float64) - self.t0) / self.h
        idx = np.clip(np.ceil(rel - 1e-9).astype(np.int64) - 1, 0, max(self.n - 1, 0))
        tau = np.asarray(times, dtype=np.float64) - (self.t0 + idx * self.h)
        return idx, tau

    def position(self, times: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Station [m] and speed [m/s] at arbitrary times inside the trajectory."""
        idx, tau = self.at(times)
        s = self.s[idx] + self.v[idx] * tau + 0.5 * self.a[idx] * tau * tau
        v = self.v[idx] + self.a[idx] * tau
        return s, v

    def check_instants(self, substeps: int) -> tuple[IntArray, FloatArray, FloatArray, IntArray]:
        """(interval index, tau [s], absolute time [s], ego lane mask) of every check instant
        after ``t0``, in time order: ``substeps`` per interval."""
        q = np.arange(1, substeps + 1)
        idx = np.repeat(np.arange(self.n, dtype=np.int64), substeps)
        qq = np.tile(q, self.n)
        tau = self.h * qq / substeps
        times = self.t0 + idx * self.h + tau
        m = self.masks
        mask = np.where(qq == substeps, m[idx + 1], m[idx] | m[idx + 1])
        return idx, tau, times, mask.astype(np.int64)

    def with_motion(self, s: FloatArray, v: FloatArray, a: FloatArray) -> Trajectory:
        """The same lanes with other nodes and accelerations."""
        return Trajectory(
            self.t0,
            self.h,
            np.asarray(s, dtype=np.float64),
            np.asarray(v, dtype=np.float64),
            np.asarray(a, dtype=np.float64),
            self.lane,
            self.to_lane,
            self.lane_change,
        )

    def states_actions(self) -> tuple[tuple[PlanState, ...], tuple[PlanAction, ...]]:
        """The trajectory in the plan schema (one action per control interval)."""
        t = self.t
        states = tuple(
            PlanState(
                float(t[i]),
                float(self.s[i]),
                float(self.v[i]),
                int(self.lane[i]),
                int(self.to_lane[i]),
            )
            for i in range(self.n + 1)
        )
        actions = tuple(
            PlanAction(float(self.a[i]), int(self.lane_change[i])) for i in range(self.n)
        )
        return states, actions


def trajectory_from_plan(plan: Plan) -> Trajectory:
    """The plan's states and actions as a trajectory (``h`` = the plan's step)."""
    if len(plan.states) < 2:
        raise ValueError(f"plan: needs at least one step (status {plan.status!r})")
    st = plan.states
    h = st[1].t - st[0].t
    return Trajectory(
        t0=float(st[0].t),
        h=float(h),
        s=np.array([x.s for x in st], dtype=np.float64),
        v=np.array([x.v for x in st], dtype=np.float64),
        a=np.array([x.a for x in plan.actions], dtype=np.float64),
        lane=np.array([x.lane for x in st], dtype=np.int64),
        to_lane=np.array([x.to_lane for x in st], dtype=np.int64),
        lane_change=np.array([x.lane_change for x in plan.actions], dtype=np.int64),
    )


def simulate(s0: float, v0: float, a: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """Nodes (s [m], v [m/s]) of piecewise-constant accelerations ``a`` from (s0, v0)."""
    a = np.asarray(a, dtype=np.float64)
    v = v0 + h * np.concatenate([[0.0], np.cumsum(a)])
    ds = v[:-1] * h + 0.5 * a * h * h
    s = s0 + np.concatenate([[0.0], np.cumsum(ds)])
    return s, v

"""The longitudinal optimal-control problem for a fixed :class:`~ocp_reference.structure.Structure`.

Notation: ``n`` control intervals of ``h = dt / refine`` [s], nodes ``i = 0..n``, ``M``
drive/regen sub-intervals per control interval (``quadrature``), ``h_s = h / M``.

States and controls::

    s_i [m], v_i [m/s] (nodes),   a_i [m/s^2] (piecewise constant),   r_ij >= 0 [kJ]

Dynamics (exact for piecewise-constant acceleration)::

    s_{i+1} = s_i + h v_i + h^2 a_i / 2,     v_{i+1} = v_i + h a_i,     (s_0, v_0) = start

Objective (dissipated energy [J], DESIGN.md "Longitudinal model")::

    J = sum_ij [ W_ij / eta_drive + (1/eta_drive - eta_regen) r_ij ]      (battery)
        + P_aux n h - m (v_n^2 - v_0^2) / 2 + lane-change costs + terminal

where ``W_ij = int P_w`` over sub-interval ``j`` of interval ``i`` is the *exact* wheel work
(the single-source model :func:`sbomp.model.battery_energy_casadi` with unit efficiencies, a
polynomial in ``v, a``) and the regen split ``r_ij >= max(0, -W_ij)`` (so that the drive part
is ``W_ij + r_ij >= 0``). At the optimum ``r_ij = max(0, -W_ij)`` and the battery term is
``max(W/eta_drive, eta_regen W)`` per sub-interval: it equals the exact battery energy when the
wheel power keeps its sign on the sub-interval and is *below* it otherwise (Jensen:
``int max(f, g) >= max(int f, int g)``). The relaxed objective is therefore a smooth lower
bound of the exact cost of every trajectory, with no quadrature error at all; the slack is
confined to sub-intervals where the wheel force changes sign *inside* (possible only for
``a`` in ``(-g c_r - f_air v_max^2/m, -g c_r)``) and is bounded by :func:`relaxation_bound`.

Constraints: ``a_min <= a_i <= a_max``, ``0 <= v_i <= v_max``, speed-limit cells, the goal or
the time-horizon termination, the gap inequalities at every check instant (linear in
``s, v, a``), traffic-light windows (``s(t_lo) <= s_L <= s(t_hi)``) and ban-zone sides.

Terminal cost for a time-horizon end (``OCPOptions.terminal``):

* ``"tail"`` (default): the continuous counterpart of V_free, solved jointly: an obstacle-free
  continuation of ``n_tail`` planner steps (``dt``) to the goal under the relaxed speed
  limits, where ``n_tail`` is the step count of the lattice V_free path from the seed's end.
  That lattice path is a feasible tail, so the tail's optimum is <= V_free at the seed's end.
* ``"bound"``: a closed-form admissible lower bound of the continuous free cost-to-go (hence
  of V_free), see :func:`terminal_bound`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize_scalar

from ocp_reference.structure import (
    CELL_MARGIN,
    CHECKS,
    GOAL_MARGIN,
    LIGHT_PAST,
    Cells,
    Structure,
)
from ocp_reference.trajectory import FloatArray, Trajectory
from sbomp.model import VehicleParams, battery_energy_casadi, dissipated_energy_casadi
from sbomp.scenario import Scenario

#: every IPOPT setting in one place (MUMPS, quiet, tight tolerances, bounds honoured exactly)
IPOPT_OPTIONS: dict[str, Any] = {
    "linear_solver": "mumps",
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-9,
    "constr_viol_tol": 1e-9,
    "acceptable_tol": 1e-7,
    "acceptable_constr_viol_tol": 1e-8,
    "bound_relax_factor": 0.0,
    "mu_strategy": "adaptive",
    "max_iter": 1000,
}
#: CasADi nlpsol settings
CASADI_OPTIONS: dict[str, Any] = {
    "expand": True,
    "detect_simple_bounds": True,
    "print_time": False,
}
#: the objective's unit [J] (IPOPT sees kJ)
ENERGY_SCALE = 1e3
TERMINALS = ("tail", "bound")


@dataclass(frozen=True)
class OCPOptions:
    """``quadrature``: drive/regen sub-intervals per control interval; ``terminal``: "tail" or
    "bound" (time-horizon ends); ``checks``: "planner" or "control" (which instants and nodes
    the rules apply to when refining, see :func:`ocp_reference.structure.build_structure`);
    ``max_iter``: IPOPT's iteration limit."""

    quadrature: int = 2
    terminal: str = "tail"
    checks: str = "planner"
    max_iter: int = 1000

    def __post_init__(self) -> None:
        if self.checks not in CHECKS:
            raise ValueError(f"checks: must be one of {CHECKS}, got {self.checks!r}")
        if self.quadrature < 1:
            raise ValueError(f"quadrature: must be >= 1, got {self.quadrature}")
        if self.terminal not in TERMINALS:
            raise ValueError(f"terminal: must be one of {TERMINALS}, got {self.terminal!r}")


@dataclass(frozen=True)
class OCPSolution:
    """IPOPT's result. ``objective`` [J] is the relaxed OCP value at the returned point."""

    success: bool
    solver_status: str
    iterations: int
    build_seconds: float
    solve_seconds: float
    objective: float
    trajectory: Trajectory
    tail: Trajectory | None
    max_dynamics_residual: float


# ------------------------------------------------------------------------- energy model


def _unit_efficiency(params: VehicleParams) -> VehicleParams:
    return dataclasses.replace(params, drive_efficiency=1.0, regen_efficiency=1.0)


def wheel_work_function(params: VehicleParams, h: float) -> ca.Function:
    """``W(v, a)`` [J]: exact wheel work int_0^h P_w dtau of a sub-interval of ``h`` seconds.

    It is the model's battery energy with unit efficiencies (P_b = P_w), so the OCP shares the
    planner's equations; CasADi simplifies the sign split away.
    """
    v, a = ca.SX.sym("v"), ca.SX.sym("a")
    w = battery_energy_casadi(v, a, h, _unit_efficiency(params))
    return ca.Function("wheel_work", [v, a], [w], ["v", "a"], ["W"])


def exact_step_function(params: VehicleParams, h: float) -> ca.Function:
    """``D(v, a)`` [J]: the model's exact dissipated energy of one step of ``h`` seconds."""
    v, a = ca.SX.sym("v"), ca.SX.sym("a")
    return ca.Function("step_cost", [v, a], [dissipated_energy_casadi(v, a, h, params)])


def relaxed_step_energy(
    v: ArrayLike, a: ArrayLike, h: float, params: VehicleParams, quadrature: int
) -> FloatArray:
    """The OCP's own step cost [J] for given (v_i, a_i), with the optimal regen split.

    ``sum_j max(W_j / eta_drive, eta_regen W_j) + P_aux h - m (v'^2 - v^2) / 2``: equal to the
    exact step cost unless the wheel force changes sign inside a sub-interval (then lower).
    """
    vv = np.atleast_1d(np.asarray(v, dtype=np.float64))
    aa = np.atleast_1d(np.asarray(a, dtype=np.float64))
    hs = h / quadrature
    work = wheel_work_function(params, hs).map(vv.size)
    total = np.zeros(vv.shape)
    for j in range(quadrature):
        w = np.asarray(work(vv + aa * (j * hs), aa)).reshape(vv.shape)
        total += np.maximum(w / params.drive_efficiency, params.regen_efficiency * w)
    v1 = vv + aa * h
    return np.asarray(total + params.aux_power * h - 0.5 * params.mass * (v1 * v1 - vv * vv))


def relaxation_bound(a: ArrayLike, h: float, params: VehicleParams, quadrature: int) -> float:
    """A priori bound [J] on exact minus relaxed cost of intervals with accelerations ``a``.

    On a sub-interval of length ``h_s`` where F_w changes sign at tau_c, ``|P_w(tau)| <=
    2 f_air v_max^2 |a| |tau - tau_c|``, so the smaller of the drive and regen parts is at most
    ``f_air v_max^2 |a| h_s^2 / 4`` and the relaxation loses at most ``(1/eta_drive - eta_regen)``
    times that. A sign change needs ``a`` in ``(-g c_r - f_air v_max^2 / m, -g c_r)``.
    """
    acc = np.asarray(a, dtype=np.float64)
    p = params
    a_hi = -p.gravity * p.rolling_coeff
    a_lo = a_hi - p.f_air * p.v_max**2 / p.mass
    n_cross = int(np.count_nonzero((acc > a_lo) & (acc < a_hi))) * quadrature
    hs = h / quadrature
    per = p.f_air * p.v_max**2 * max(abs(a_lo), abs(a_hi)) * hs * hs / 4.0
    return float(n_cross * (1.0 / p.drive_efficiency - p.regen_efficiency) * per)


def terminal_bound(distance: float, v: float, params: VehicleParams) -> tuple[float, float]:
    """Admissible lower bound [J] of the obstacle-free cost to cover ``distance`` [m] from ``v``.

    With road load ``R(u) = m g c_r + f_air u^2``, the space-mean speed ``u`` of any motion and
    ``K = m v^2 / 2``: road work ``A >= d R(u)`` and auxiliary energy ``>= d P_aux / u``
    (Jensen, both convex), and the positive wheel work is at least ``A - K`` and at least the
    kinetic energy gained up to the peak speed, ``m u^2 / 2 - K``; drive losses are
    ``(1/eta_drive - 1)`` times it. So the cost is at least
    ``g(u) = d (R(u) + P_aux / u) + (1/eta_drive - 1) max(0, d R(u) - K, m u^2 / 2 - K)`` for
    the unknown ``u`` in ``(0, v_max]``; the bound is its minimum (``g`` is convex).
    Returns ``(bound, minimiser u)``.
    """
    if distance <= 0.0:
        return 0.0, v
    p = params
    rho = p.mass * p.gravity * p.rolling_coeff
    c_d = 1.0 / p.drive_efficiency - 1.0
    k0 = 0.5 * p.mass * v * v

    def g(u: float) -> float:
        road = rho + p.f_air * u * u
        aux = p.aux_power / u if p.aux_power > 0.0 else 0.0
        return distance * (road + aux) + c_d * max(
            0.0, distance * road - k0, 0.5 * p.mass * u * u - k0
        )

    lo = 1e-9
    res = minimize_scalar(g, bounds=(lo, p.v_max), method="bounded", options={"xatol": 1e-10})
    u = float(res.x)
    best = min(g(u), g(p.v_max))
    return float(best), u


# ---------------------------------------------------------------------------- the OCP


class _Motion:
    """Nodes, controls, dynamics and relaxed energy of ``n`` intervals of ``h`` seconds."""

    def __init__(
        self,
        opti: ca.Opti,
        n: int,
        h: float,
        params: VehicleParams,
        quadrature: int,
    ) -> None:
        self.n, self.h, self.m = n, h, quadrature
        p = params
        self.s = opti.variable(n + 1)  # [m]
        self.v = opti.variable(n + 1)  # [m/s]
        self.a = opti.variable(n)  # [m/s^2]
        s, v, a = self.s, self.v, self.a
        opti.subject_to(s[1:] == s[:-1] + h * v[:-1] + 0.5 * h * h * a)
        opti.subject_to(v[1:] == v[:-1] + h * a)
        opti.subject_to(opti.bounded(p.a_min, a, p.a_max))
        opti.subject_to(opti.bounded(0.0, v[1:], p.v_max))
        # wheel work on every sub-interval j of every interval i (column j * n + i)
        hs = h / quadrature
        work = wheel_work_function(p, hs).map(n * quadrature)
        v_sub = ca.vertcat(*[v[:-1] + a * (j * hs) for j in range(quadrature)])
        a_sub = ca.vertcat(*[a] * quadrature)
        w = work(v_sub.T, a_sub.T).T  # [J]
        battery = ca.sum1(w) / p.drive_efficiency
        self.r: ca.MX | None = None
        split = 1.0 / p.drive_efficiency - p.regen_efficiency
        if split > 1e-12:  # drive/regen split: r >= regen energy [kJ]
            self.r = opti.variable(n * quadrature)
            opti.subject_to(self.r >= 0.0)
            opti.subject_to(self.r >= -w / ENERGY_SCALE)
            battery = battery + split * ENERGY_SCALE * ca.sum1(self.r)
        self.work = w
        self.cost = battery + p.aux_power * n * h - 0.5 * p.mass * (v[n] * v[n] - v[0] * v[0])

    def cells(self, opti: ca.Opti, cells: Cells, first: int = 1) -> None:
        """Speed caps and station intervals of the nodes ``first..n``."""
        idx = np.arange(first, self.n + 1)
        opti.subject_to(self.v[first:] <= cells.cap[first:])
        lo = idx[np.isfinite(cells.lo[first:])]
        hi = idx[np.isfinite(cells.hi[first:])]
        if lo.size:
            opti.subject_to(self.s[lo.tolist()] >= cells.lo[lo])
        if hi.size:
            opti.subject_to(self.s[hi.tolist()] <= cells.hi[hi] - CELL_MARGIN)

    def at(self, idx: np.ndarray, tau: np.ndarray) -> tuple[ca.MX, ca.MX]:
        """Station and speed at offsets ``tau`` into intervals ``idx`` (affine in the nodes)."""
        i = idx.tolist()
        s = self.s[i] + self.v[i] * tau + 0.5 * self.a[i] * tau * tau
        v = self.v[i] + self.a[i] * tau
        return s, v

    def _regen(self, traj: Trajectory, params: VehicleParams) -> FloatArray:
        """The optimal split r = max(0, -W) [kJ] of a trajectory."""
        hs = self.h / self.m
        work = wheel_work_function(params, hs)
        w = np.concatenate(
            [
                np.asarray(work(traj.v[:-1] + traj.a * (j * hs), traj.a)).ravel()
                for j in range(self.m)
            ]
        )
        return np.maximum(-w, 0.0) / ENERGY_SCALE

    def guess(self, opti: ca.Opti, traj: Trajectory, params: VehicleParams) -> None:
        """Warm start at ``traj``."""
        opti.set_initial(self.s, traj.s)
        opti.set_initial(self.v, traj.v)
        opti.set_initial(self.a, traj.a)
        if self.r is not None:
            opti.set_initial(self.r, self._regen(traj, params) + 1e-3)

    def at_point(self, traj: Trajectory, params: VehicleParams) -> list[Any]:
        """Equalities that substitute ``traj`` (with the optimal split) for the variables."""
        subs = [self.s == traj.s, self.v == traj.v, self.a == traj.a]
        if self.r is not None:
            subs.append(self.r == self._regen(traj, params))
        return subs


class LongitudinalOCP:
    """The OCP of a scenario for one structure (see the module docstring)."""

    def __init__(self, sc: Scenario, st: Structure, options: OCPOptions | None = None) -> None:
        t_build = time.perf_counter()
        self.scenario, self.structure = sc, st
        self.options = opt = options or OCPOptions()
        p, pl = sc.vehicle, sc.planning
        self.opti = opti = ca.Opti()
        seed = st.seed
        n, h = st.n, seed.h
        self.x = x = _Motion(opti, n, h, p, opt.quadrature)

        # start
        opti.subject_to(x.s[0] == sc.ego.s)
        opti.subject_to(x.v[0] == sc.ego.v)
        # speed limits at every node after the start
        x.cells(opti, st.cells)

        # termination: only the last node may reach the goal (the nodes the rules apply to)
        every = st.refine if st.checks == "planner" else 1
        before = list(range(every, n, every))
        if before:
            opti.subject_to(x.s[before] <= st.s_goal - GOAL_MARGIN)
        if st.goal:
            opti.subject_to(x.s[n] >= st.s_goal)
        else:
            opti.subject_to(x.s[n] <= st.s_goal - GOAL_MARGIN)

        # safety: the seed's order with every vehicle sharing a lane, at every check instant
        g = st.gaps
        if g.size:
            s_e, v_e = x.at(g.interval, g.tau)
            rear_other = ca.DM(g.s_other - g.length_other)  # other's rear bumper [m]
            ahead = rear_other - s_e - (pl.gap_min + pl.time_headway * v_e)
            behind = (s_e - p.length) - ca.DM(g.s_other) - pl.gap_min
            sel_a = np.flatnonzero(g.ahead).tolist()
            sel_b = np.flatnonzero(~g.ahead).tolist()
            if sel_a:
                opti.subject_to(ahead[sel_a] >= 0.0)
            if sel_b:
                opti.subject_to(behind[sel_b] >= 0.0)

        # traffic lights: cross inside the chosen window (s is non-decreasing since v >= 0)
        t_end = seed.t0 + n * h
        for lc in st.lights:
            if lc.window is None:
                opti.subject_to(x.s[n] <= lc.s)
                continue
            lo, hi = lc.window[0] + st.light_margin, lc.window[1] - st.light_margin
            if lo > seed.t0:
                if lo >= t_end:
                    opti.subject_to(x.s[n] <= lc.s)
                else:
                    idx, tau = seed.at(np.array([lo]))
                    opti.subject_to(x.at(idx, tau)[0] <= lc.s)
            if hi < t_end:  # strictly past the line by then (a stop on it would cross later)
                idx, tau = seed.at(np.array([max(hi, seed.t0)]))
                opti.subject_to(x.at(idx, tau)[0] >= lc.s + LIGHT_PAST)

        # lane-change ban zones: the seed's side
        for b in st.bans:
            if b.before:
                opti.subject_to(x.s[b.end] <= b.zone_from)
            elif b.start > 0:
                opti.subject_to(x.s[b.start] >= b.zone_to)

        objective = x.cost + st.lane_change_cost
        self.tail: _Motion | None = None
        self.u: ca.MX | None = None
        self._z: ca.MX | None = None
        if not st.goal:
            objective = objective + self._terminal(x)
        self.objective = objective
        opti.minimize(objective / ENERGY_SCALE)
        ipopt = dict(IPOPT_OPTIONS)
        ipopt["max_iter"] = opt.max_iter
        opti.solver("ipopt", dict(CASADI_OPTIONS), ipopt)
        self.build_seconds = time.perf_counter() - t_build

    def _terminal(self, x: _Motion) -> Any:
        sc, st, opti = self.scenario, self.structure, self.opti
        p = sc.vehicle
        if self.options.terminal == "tail" and st.tail is not None:
            tail = st.tail
            y = _Motion(opti, tail.seed.n, tail.seed.h, p, self.options.quadrature)
            opti.subject_to(y.s[0] == x.s[x.n])
            opti.subject_to(y.v[0] == x.v[x.n])
            y.cells(opti, tail.cells)
            opti.subject_to(y.s[y.n] >= st.s_goal)
            self.tail = y
            return y.cost
        # closed-form bound, minimised over the space-mean speed u (see terminal_bound)
        rho = p.mass * p.gravity * p.rolling_coeff
        c_d = 1.0 / p.drive_efficiency - 1.0
        d = st.s_goal - x.s[x.n]
        k_end = 0.5 * p.mass * x.v[x.n] ** 2
        self.u = u = opti.variable()
        opti.subject_to(opti.bounded(0.1 if p.aux_power > 0 else 0.0, u, p.v_max))
        road = rho + p.f_air * u * u
        cost = d * road + (d * p.aux_power / u if p.aux_power > 0 else 0.0)
        if c_d > 1e-12:
            z = opti.variable()  # [kJ] drive losses / c_d
            opti.subject_to(z >= 0.0)
            opti.subject_to(z * ENERGY_SCALE >= d * road - k_end)
            opti.subject_to(z * ENERGY_SCALE >= 0.5 * p.mass * u * u - k_end)
            cost = cost + c_d * ENERGY_SCALE * z
            self._z = z
        return cost

    def _point(self, traj: Trajectory, tail: Trajectory | None) -> list[Any]:
        """Substitutions that put the OCP at ``traj`` (and ``tail``) with the optimal split."""
        p = self.scenario.vehicle
        subs = self.x.at_point(traj, p)
        if self.tail is not None:
            if tail is None:
                raise ValueError("tail: this OCP has a tail; give its trajectory")
            subs += self.tail.at_point(tail, p)
        if self.u is not None:
            d = self.structure.s_goal - float(traj.s[-1])
            _, u = terminal_bound(d, float(traj.v[-1]), p)
            u = min(max(u, 0.1 if p.aux_power > 0 else 0.0), p.v_max)
            subs.append(self.u == u)
            if self._z is not None:
                rho = p.mass * p.gravity * p.rolling_coeff
                k_end = 0.5 * p.mass * float(traj.v[-1]) ** 2
                z = max(0.0, d * (rho + p.f_air * u * u) - k_end, 0.5 * p.mass * u * u - k_end)
                subs.append(self._z == z / ENERGY_SCALE)
        return subs

    def objective_at(self, traj: Trajectory, tail: Trajectory | None = None) -> float:
        """The OCP's objective [J] at a given trajectory (regen split at its optimum)."""
        return float(self.opti.value(self.objective, self._point(traj, tail)))

    def constraint_violation(self, traj: Trajectory, tail: Trajectory | None = None) -> float:
        """Largest violation of the OCP's constraints at a given trajectory (0: feasible)."""
        subs = self._point(traj, tail)
        g = np.asarray(self.opti.value(self.opti.g, subs), dtype=np.float64).ravel()
        lo = np.asarray(self.opti.value(self.opti.lbg), dtype=np.float64).ravel()
        hi = np.asarray(self.opti.value(self.opti.ubg), dtype=np.float64).ravel()
        if g.size == 0:
            return 0.0
        return float(max(0.0, np.max(lo - g), np.max(g - hi)))

    def solve(
        self, guess: Trajectory | None = None, tail_guess: Trajectory | None = None
    ) -> OCPSolution:
        """Solve from ``guess`` (default: the structure's seed). Never raises on IPOPT failure."""
        opti, x, st, p = self.opti, self.x, self.structure, self.scenario.vehicle
        guess = guess if guess is not None else st.seed
        x.guess(opti, guess, p)
        if self.tail is not None:
            tg = tail_guess if tail_guess is not None else st.tail.seed  # type: ignore[union-attr]
            self.tail.guess(opti, tg, p)
        if self.u is not None:
            d = st.s_goal - float(guess.s[-1])
            _, u0 = terminal_bound(d, float(guess.v[-1]), p)
            opti.set_initial(self.u, min(max(u0, 0.2), p.v_max))
        t = time.perf_counter()
        try:
            sol = opti.solve_limited()
            stats = sol.stats()
            value = sol.value
        except RuntimeError:  # evaluation errors: report the last iterate
            stats = opti.stats()
            value = opti.debug.value
        seconds = time.perf_counter() - t
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False))
        s = np.asarray(value(x.s), dtype=np.float64).ravel()
        v = np.asarray(value(x.v), dtype=np.float64).ravel()
        a = np.asarray(value(x.a), dtype=np.float64).ravel()
        traj = st.seed.with_motion(s, v, a)
        resid = _dynamics_residual(traj)
        tail = None
        if self.tail is not None:
            y = self.tail
            tail = st.tail.seed.with_motion(  # type: ignore[union-attr]
                np.asarray(value(y.s)).ravel(),
                np.asarray(value(y.v)).ravel(),
                np.asarray(value(y.a)).ravel(),
            )
            resid = max(resid, _dynamics_residual(tail))
        objective = float(value(self.objective))
        return OCPSolution(
            success=success,
            solver_status=status,
            iterations=int(stats.get("iter_count", -1)),
            build_seconds=self.build_seconds,
            solve_seconds=seconds,
            objective=objective,
            trajectory=traj,
            tail=tail,
            max_dynamics_residual=resid,
        )


def _dynamics_residual(traj: Trajectory) -> float:
    h = traj.h
    rs = traj.s[1:] - (traj.s[:-1] + h * traj.v[:-1] + 0.5 * h * h * traj.a)
    rv = traj.v[1:] - (traj.v[:-1] + h * traj.a)
    if rs.size == 0:
        return 0.0
    return float(max(np.max(np.abs(rs)), np.max(np.abs(rv))))


__all__ = [
    "IPOPT_OPTIONS",
    "CASADI_OPTIONS",
    "OCPOptions",
    "OCPSolution",
    "LongitudinalOCP",
    "wheel_work_function",
    "exact_step_function",
    "relaxed_step_energy",
    "relaxation_bound",
    "terminal_bound",
]

"""The energy model: exact integral, backends agree, step costs >= 0, cruising optimum."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import minimize_scalar

from sbomp.model import (
    VehicleParams,
    battery_energy_casadi,
    battery_energy_nb,
    battery_energy_np,
    cruise_energy_per_metre,
    dissipated_energy_casadi,
    dissipated_energy_nb,
    dissipated_energy_np,
    min_energy_per_metre,
    optimal_cruise_speed,
)

P = VehicleParams()


def battery_by_quadrature(v: float, a: float, dt: float, p: VehicleParams) -> float:
    """Adaptive quadrature of P_b, split at the wheel-force sign change found numerically."""

    def pb(t: float) -> float:
        vt = v + a * t
        f = p.mass * a + p.mass * p.gravity * p.rolling_coeff + p.f_air * vt * vt
        pw = f * vt
        return pw / p.drive_efficiency if pw >= 0 else p.regen_efficiency * pw

    grid = np.linspace(0.0, dt, 2001)
    vals = np.array([pb(t) for t in grid])
    pts = [0.0]
    for n in np.nonzero(np.diff(np.sign(vals)))[0]:
        lo, hi = grid[n], grid[n + 1]
        for _ in range(80):  # bisection on the sign of F_w
            mid = 0.5 * (lo + hi)
            if np.sign(pb(mid)) == np.sign(pb(lo)):
                lo = mid
            else:
                hi = mid
        pts.append(0.5 * (lo + hi))
    pts.append(dt)
    return sum(
        quad(pb, pts[n], pts[n + 1], epsabs=0.0, epsrel=1e-13, limit=200)[0]
        for n in range(len(pts) - 1)
    )


@given(
    v=st.floats(0.0, 35.0),
    a=st.floats(-4.0, 3.0),
    dt=st.floats(0.05, 2.0),
)
def test_battery_energy_matches_quadrature(v: float, a: float, dt: float) -> None:
    if v + a * dt < 0:
        a = -v / dt
    ref = battery_by_quadrature(v, a, dt, P)
    got = battery_energy_nb(v, a, dt, *P.energy_args())
    scale = max(abs(ref), P.mass * 1e-3)
    assert abs(got - ref) <= 1e-9 * scale


def test_quadrature_covers_sign_changes() -> None:
    """Random (v, a) with a wheel-force sign change inside the step, 1e-9 relative."""
    rng = np.random.default_rng(7)
    changed = 0
    for _ in range(300):
        a = rng.uniform(-1.5, -0.11)
        dt = rng.uniform(0.2, 2.0)
        k = P.mass * (a + P.gravity * P.rolling_coeff)
        v_star = math.sqrt(max(-k / P.f_air, 0.0))
        v = v_star + rng.uniform(-0.2, 1.2) * (-a * dt)  # mostly straddling v_star
        if v + a * dt < 0:
            continue
        if v + a * dt < v_star < v:
            changed += 1
        ref = battery_by_quadrature(v, a, dt, P)
        got = battery_energy_nb(v, a, dt, *P.energy_args())
        assert abs(got - ref) <= 1e-9 * max(abs(ref), 1.0)
    assert changed > 50


@pytest.mark.parametrize("v,a", [(0.0, 0.0), (0.0, 2.0), (12.0, -3.0), (30.0, -0.1), (8.0, 1.5)])
def test_backends_agree(v: float, a: float) -> None:
    import casadi as ca

    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    f = ca.Function("f", [x, u], [dissipated_energy_casadi(x, u, 1.0, P)])
    fb = ca.Function("fb", [x, u], [battery_energy_casadi(x, u, 1.0, P)])
    nb = dissipated_energy_nb(v, a, 1.0, *P.energy_args())
    npv = float(dissipated_energy_np(v, a, 1.0, P))
    cav = float(f(v, a))
    assert nb == pytest.approx(npv, rel=1e-12, abs=1e-9)
    assert nb == pytest.approx(cav, rel=1e-12, abs=1e-9)
    assert float(fb(v, a)) == pytest.approx(float(battery_energy_np(v, a, 1.0, P)), rel=1e-12)


@given(
    v=st.floats(0.0, 40.0),
    a=st.floats(-5.0, 4.0),
    dt=st.floats(0.05, 2.0),
    eta_d=st.floats(0.3, 1.0),
    eta_r=st.floats(0.0, 1.0),
    drag=st.floats(0.0, 1.5),
    aux=st.floats(0.0, 10000.0),
)
def test_step_cost_nonnegative(
    v: float, a: float, dt: float, eta_d: float, eta_r: float, drag: float, aux: float
) -> None:
    if v + a * dt < 0:
        a = -v / dt
    p = VehicleParams(drive_efficiency=eta_d, regen_efficiency=eta_r, drag_area=drag, aux_power=aux)
    cost = dissipated_energy_nb(v, a, dt, *p.energy_args())
    assert cost >= -1e-9 * (1.0 + p.mass * (v + abs(a) * dt) ** 2)
    # and at least the auxiliary energy plus the rolling work (P_b >= P_w)
    dist = v * dt + 0.5 * a * dt * dt
    lower = aux * dt + p.mass * p.gravity * p.rolling_coeff * dist
    assert cost >= lower - 1e-6 * (1.0 + abs(lower))


def test_cruising_optimum_matches_v_opt() -> None:
    v_opt = optimal_cruise_speed(P)
    assert v_opt == pytest.approx((P.aux_power * P.drive_efficiency / (2 * P.f_air)) ** (1 / 3))

    def per_metre_from_steps(v: float) -> float:
        return float(dissipated_energy_nb(v, 0.0, 1.0, *P.energy_args())) / v

    res = minimize_scalar(
        per_metre_from_steps, bounds=(1.0, 40.0), method="bounded", options={"xatol": 1e-10}
    )
    assert res.x == pytest.approx(v_opt, rel=1e-6)
    assert per_metre_from_steps(v_opt) == pytest.approx(cruise_energy_per_metre(v_opt, P))


def test_min_energy_per_metre_is_a_lower_bound() -> None:
    c = min_energy_per_metre(P)
    for v in np.linspace(0.5, 40, 200):
        assert cruise_energy_per_metre(float(v), P) >= c

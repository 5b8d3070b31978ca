"""Longitudinal vehicle and energy model: the single source of truth.

The step cost of DESIGN.md is written *once*, in :func:`_dissipated_energy_source`, over a
small set of operations (``+ - * /``, ``sqrt``, ``where``, ``fmax``, ``fmin``). Three backends
bind those operations:

* ``numba``  -- :data:`dissipated_energy_nb`, an ``@njit`` scalar kernel for the planner;
* ``numpy``  -- :func:`dissipated_energy_np`, vectorised (used by tables and tests);
* ``casadi`` -- :func:`dissipated_energy_casadi`, symbolic (used by the OCP references).

Each backend is the *same* Python code object re-bound to other globals, so there is no second
copy of the equations to drift apart.

Model (SI units, flat road). Over a step of length ``dt`` with constant acceleration ``a`` from
speed ``v`` (``v + a*dt >= 0``)::

    v(tau)  = v + a tau
    F_w     = m a + m g c_r + f_air v(tau)^2          [N],   f_air = 0.5 rho c_d A  [kg/m]
    P_w     = F_w v(tau)                               [W]
    P_b     = P_w / eta_drive  if P_w >= 0  else  eta_regen P_w
    cost    = int_0^dt (P_b + P_aux) dtau - 0.5 m (v(dt)^2 - v^2)     [J]

F_w changes sign at most once in a step (v(tau) is monotone and F_w is increasing in v), at
``v(tau) = v* = sqrt(-m (a + g c_r) / f_air)``; the integral is split there and each piece is a
polynomial integrated exactly.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    """Ego vehicle parameters (SI units)."""

    mass: float = 1500.0  # kg
    rolling_coeff: float = 0.01  # c_r, dimensionless
    drag_area: float = 0.6  # c_d * A, m^2
    air_density: float = 1.2  # rho, kg/m^3
    drive_efficiency: float = 0.85  # eta_drive, (0, 1]
    regen_efficiency: float = 0.85  # eta_regen, [0, 1]
    aux_power: float = 4500.0  # P_aux, W
    length: float = 4.5  # m
    a_min: float = -3.0  # m/s^2, < 0
    a_max: float = 2.0  # m/s^2, > 0
    v_max: float = 30.0  # m/s
    gravity: float = 9.81  # m/s^2

    @property
    def f_air(self) -> float:
        """Aerodynamic coefficient f_air = 0.5 rho c_d A [kg/m]."""
        return 0.5 * self.air_density * self.drag_area

    def energy_args(self) -> tuple[float, float, float, float, float, float, float]:
        """The model parameters in the argument order of the energy functions."""
        return (
            self.mass,
            self.rolling_coeff,
            self.f_air,
            self.drive_efficiency,
            self.regen_efficiency,
            self.aux_power,
            self.gravity,
        )


# The operations the model is written over. These module-level bindings (NumPy's) are replaced
# per backend by ``_rebind``; they exist so that the source reads (and type-checks) as Python.
sqrt: Callable[..., Any] = np.sqrt
where: Callable[..., Any] = np.where
fmax: Callable[..., Any] = np.maximum
fmin: Callable[..., Any] = np.minimum


def _work_poly(v: Any, a: Any, tau: Any, k_force: Any, f_air: Any) -> Any:
    """W(tau) = int_0^tau P_w, P_w = k_force v(tau) + f_air v(tau)^3 (expanded, no division)."""
    t2 = tau * tau
    return k_force * (v * tau + 0.5 * a * t2) + f_air * (
        v * v * v * tau + 1.5 * v * v * a * t2 + v * a * a * t2 * tau + 0.25 * a * a * a * t2 * t2
    )


def _battery_energy_source(
    v: Any,
    a: Any,
    dt: Any,
    mass: Any,
    rolling_coeff: Any,
    f_air: Any,
    eta_drive: Any,
    eta_regen: Any,
    aux_power: Any,
    gravity: Any,
) -> Any:
    """Traction battery energy int_0^dt P_b dtau [J] (P_aux excluded)."""
    k_force = mass * (a + gravity * rolling_coeff)
    # F_w >= 0 exactly while v(tau) >= v_star; v_star exists only when k_force < 0.
    q = -k_force / fmax(f_air, 1e-300)  # operations bound per backend
    v_star = sqrt(fmax(q, 0.0))
    a_neg = fmin(a, -1e-300)  # only used where k_force < 0 (a < 0)
    tau_cross = fmin(fmax((v_star - v) / a_neg, 0.0), dt)
    tau_split = where(k_force < 0.0, where(f_air > 0.0, tau_cross, 0.0), dt)
    w_drive = _work_poly(v, a, tau_split, k_force, f_air)
    w_total = _work_poly(v, a, dt, k_force, f_air)
    return w_drive / eta_drive + eta_regen * (w_total - w_drive)


def _dissipated_energy_source(
    v: Any,
    a: Any,
    dt: Any,
    mass: Any,
    rolling_coeff: Any,
    f_air: Any,
    eta_drive: Any,
    eta_regen: Any,
    aux_power: Any,
    gravity: Any,
) -> Any:
    """Dissipated energy of one step [J]: battery + auxiliary energy minus kinetic energy stored.

    Arguments: speed ``v`` [m/s] at the step start, acceleration ``a`` [m/s^2], step ``dt`` [s],
    then the model parameters in :meth:`VehicleParams.energy_args` order. Lane-change costs are
    added by the caller.
    """
    v1 = v + a * dt
    e_bat = _battery_energy_source(
        v, a, dt, mass, rolling_coeff, f_air, eta_drive, eta_regen, aux_power, gravity
    )
    return e_bat + aux_power * dt - 0.5 * mass * (v1 * v1 - v * v)


# --------------------------------------------------------------------------- backends


def _rebind(func: Callable[..., Any], namespace: dict[str, Any]) -> Callable[..., Any]:
    """The same code object with another global namespace (the backend's operations)."""
    g = dict(func.__globals__)
    g.update(namespace)
    return types.FunctionType(func.__code__, g, func.__name__, func.__defaults__)


def _backend(namespace: dict[str, Any]) -> dict[str, Callable[..., Any]]:
    ns = dict(namespace)
    work = _rebind(_work_poly, ns)
    ns["_work_poly"] = ns.get("_wrap", lambda f: f)(work)
    battery = _rebind(_battery_energy_source, ns)
    ns["_battery_energy_source"] = ns.get("_wrap", lambda f: f)(battery)
    dissipated = _rebind(_dissipated_energy_source, ns)
    return {"battery": ns["_battery_energy_source"], "dissipated": dissipated}


# numba: scalar operations
@numba.njit(cache=True, inline="always")
def _nb_where(c: bool, x: float, y: float) -> float:
    return x if c else y


@numba.njit(cache=True, inline="always")
def _nb_fmax(x: float, y: float) -> float:
    return x if x > y else y


@numba.njit(cache=True, inline="always")
def _nb_fmin(x: float, y: float) -> float:
    return x if x < y else y


def _nb_wrap(f: Callable[..., Any]) -> Any:
    return numba.njit(cache=False, inline="always")(f)


_NB = _backend(
    {"sqrt": math.sqrt, "where": _nb_where, "fmax": _nb_fmax, "fmin": _nb_fmin, "_wrap": _nb_wrap}
)
battery_energy_nb = _NB["battery"]
dissipated_energy_nb = numba.njit(_NB["dissipated"])  # type: ignore[call-overload]

# numpy: vectorised operations
_NP = _backend({"sqrt": np.sqrt, "where": np.where, "fmax": np.maximum, "fmin": np.minimum})


def dissipated_energy_np(
    v: Any, a: Any, dt: float, params: VehicleParams
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """Vectorised dissipated energy [J] of steps from speed ``v`` [m/s] with acceleration ``a``."""
    v = np.asarray(v, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(_NP["dissipated"](v, a, dt, *params.energy_args()), dtype=np.float64)


def battery_energy_np(
    v: Any, a: Any, dt: float, params: VehicleParams
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """Vectorised traction battery energy [J] (auxiliary power excluded)."""
    v = np.asarray(v, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(_NP["battery"](v, a, dt, *params.energy_args()), dtype=np.float64)


def _casadi_namespace() -> dict[str, Any]:
    import casadi as ca

    return {"sqrt": ca.sqrt, "where": ca.if_else, "fmax": ca.fmax, "fmin": ca.fmin}


_CA: dict[str, Callable[..., Any]] | None = None


def dissipated_energy_casadi(v: Any, a: Any, dt: Any, params: VehicleParams) -> Any:
    """Symbolic (CasADi SX/MX) dissipated energy of one step [J]; same equations as the kernels."""
    global _CA
    if _CA is None:
        _CA = _backend(_casadi_namespace())
    return _CA["dissipated"](v, a, dt, *params.energy_args())


def battery_energy_casadi(v: Any, a: Any, dt: Any, params: VehicleParams) -> Any:
    """Symbolic traction battery energy [J] (auxiliary power excluded)."""
    global _CA
    if _CA is None:
        _CA = _backend(_casadi_namespace())
    return _CA["battery"](v, a, dt, *params.energy_args())


def cruise_energy_per_metre(v: float, params: VehicleParams) -> float:
    """Dissipated energy per metre [J/m] of steady cruising at ``v`` [m/s] > 0."""
    road = params.mass * params.gravity * params.rolling_coeff + params.f_air * v * v
    return road / params.drive_efficiency + params.aux_power / v


def optimal_cruise_speed(params: VehicleParams) -> float:
    """v_opt = (P_aux eta_drive / (2 f_air))^(1/3) [m/s], the minimiser of cruising cost/metre."""
    if params.f_air <= 0.0:
        return math.inf
    return float((params.aux_power * params.drive_efficiency / (2.0 * params.f_air)) ** (1 / 3))


def min_energy_per_metre(params: VehicleParams) -> float:
    """A lower bound [J/m] on dissipated energy per metre travelled, for any motion.

    Dissipated energy >= int (road load * v + P_aux) dt = int (m g c_r + f_air v^2 + P_aux / v) ds,
    because P_b >= P_w everywhere; the integrand's minimum over v > 0 is at
    v = (P_aux / (2 f_air))^(1/3).
    """
    rolling = params.mass * params.gravity * params.rolling_coeff
    if params.f_air <= 0.0 or params.aux_power <= 0.0:
        return rolling
    v = (params.aux_power / (2.0 * params.f_air)) ** (1 / 3)
    return float(rolling + params.f_air * v * v + params.aux_power / v)

"""Valid ranges of scenario fields and the caps on what one input may ask for (CONVENTIONS 27).

Two reasons bound a field. *Physics*: a car's mass, speeds and accelerations, vehicle lengths
and efficiencies have sensible ranges, and a value outside them is a typo, not a scenario.
*Exact lattice arithmetic*: states are ``s = s_base + j ds`` and ``t = t0 + i dt`` in float64,
and the contract compares stations and times with an absolute tolerance of 1e-9 (m, s;
CONVENTIONS 1, 3). With ``|s|, |t| <= 1e6`` the spacing of float64 numbers there is at most
1.2e-10 (< 1e-9), and with ``dt, da >= 0.01`` the smallest steps (``ds >= 5e-7`` m,
``dv >= 1e-4`` m/s) are far above both, so every lattice coordinate is exact to the tolerance.
Beyond 1e6 (ego.s = 1e17: spacing 16 m) the lattice collapses.

Counts are capped so that reading and checking a file stays near-linear and fast, and the
lattice's work is estimated (:func:`sbomp.lattice.estimate_table_work`) so that no accepted
input builds tables beyond the memory limit or the time budget.

The independent checker keeps its own copy of these ranges (verification/checker.py); a test
compares the two tables.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of valid values, with its unit."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, x: float) -> bool:
        """True when ``x`` lies in the interval (big Python ints compare exactly)."""
        if self.lo_open and not x > self.lo:
            return False
        if not self.lo_open and not x >= self.lo:
            return False
        if self.hi_open and not x < self.hi:
            return False
        return self.hi_open or x <= self.hi

    def rule(self) -> str:
        """The rule as text, e.g. ``must be in (0, 1e5] kg``."""
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        unit = f" {self.unit}" if self.unit else ""
        return f"must be in {left}{self.lo:g}, {self.hi:g}{right}{unit}"


#: stations [m] and times [s]: |x| <= 1e6 keeps float64 spacing below the 1e-9 tolerance
STATION = Range(-1e6, 1e6, "m")
TIME = Range(-1e6, 1e6, "s")

#: valid range of every numeric scenario field, by its path with list indices removed
RANGES: dict[str, Range] = {
    "ego.s": STATION,
    "ego.t": TIME,
    "ego.v": Range(0.0, 100.0, "m/s"),
    "vehicle.mass": Range(1.0, 1e5, "kg"),
    "vehicle.rolling_coeff": Range(0.0, 1.0),
    "vehicle.drag_area": Range(0.0, 100.0, "m^2"),
    "vehicle.air_density": Range(0.0, 10.0, "kg/m^3"),
    "vehicle.drive_efficiency": Range(0.01, 1.0),
    "vehicle.regen_efficiency": Range(0.0, 1.0),
    "vehicle.aux_power": Range(0.0, 1e6, "W"),
    "vehicle.length": Range(0.1, 100.0, "m"),
    "vehicle.a_min": Range(-20.0, 0.0, "m/s^2", hi_open=True),
    "vehicle.a_max": Range(0.0, 20.0, "m/s^2", lo_open=True),
    "vehicle.v_max": Range(0.0, 100.0, "m/s", lo_open=True),
    "vehicle.gravity": Range(0.1, 100.0, "m/s^2"),
    "planning.dt": Range(0.01, 60.0, "s"),
    "planning.da": Range(0.01, 20.0, "m/s^2"),
    "planning.horizon_s": Range(0.0, 1e5, "m", lo_open=True),
    "planning.horizon_t": Range(0.0, 1e5, "s", lo_open=True),
    "planning.substeps": Range(1, 100),
    "planning.lane_change_steps": Range(1, 50),
    "planning.lane_change_cost": Range(0.0, 1e9, "J"),
    "planning.gap_min": Range(0.0, 1e3, "m"),
    "planning.time_headway": Range(0.0, 100.0, "s"),
    "road.speed_limits.from": STATION,
    "road.speed_limits.to": STATION,
    "road.speed_limits.v_max": Range(0.0, 1e3, "m/s", lo_open=True),
    "road.no_lane_change.from": STATION,
    "road.no_lane_change.to": STATION,
    "others.length": Range(0.1, 100.0, "m"),
    "others.s": STATION,
    "others.v": Range(0.0, 150.0, "m/s"),
    "others.a": Range(-20.0, 20.0, "m/s^2"),
    "others.trajectory.t": TIME,
    "others.trajectory.s": STATION,
    "traffic_lights.s": STATION,
    "traffic_lights.cycle": Range(0.0, 1e5, "s"),
    "traffic_lights.green": Range(0.0, 1e5, "s"),
    "traffic_lights.yellow": Range(0.0, 1e5, "s"),
    "traffic_lights.offset": TIME,
    "traffic_lights.closed": TIME,
}

#: highest speed [m/s] a sampled trajectory may imply between two samples
MAX_SAMPLED_SPEED = 150.0
#: most accelerations per step: the kernels keep a step's feasible actions in one 64-bit word
MAX_ACCELERATIONS = 64

#: caps on counts (a file asking for more is refused before anything is built)
MAX_COUNTS: dict[str, int] = {
    "others": 1000,
    "others.trajectory": 10_000,
    "traffic_lights": 256,
    "traffic_lights.closed": 1000,
    "road.speed_limits": 1000,
    "road.no_lane_change": 1000,
}
#: total trajectory samples over all vehicles
MAX_TOTAL_SAMPLES = 200_000
#: longest string field (name, ids) [characters]; the description may be longer
MAX_STRING = 256
MAX_DESCRIPTION = 100_000
#: largest scenario file read [bytes]
MAX_FILE_BYTES = 64 * 1024**2


def field_key(path: str) -> str:
    """The :data:`RANGES` key of a JSON path: ``others[3].trajectory[0].t`` ->
    ``others.trajectory.t``."""
    out = []
    depth = 0
    for ch in path:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif depth == 0:
            out.append(ch)
    return "".join(out)


def range_error(path: str, value: float) -> str | None:
    """The rule a numeric field at ``path`` breaks (None when it is in range or unbounded)."""
    rng = RANGES.get(field_key(path))
    if rng is None or rng.contains(value):
        return None
    shown = f"{value:g}" if isinstance(value, float) or abs(value) < 10**15 else "a huge integer"
    return f"{rng.rule()}, got {shown}"

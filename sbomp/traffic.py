"""Random traffic scenarios of the scale rows (issue 32): horizon x lattice x lanes, with
vehicles and lights spread over the whole horizon (benchmarks/scale.py, tests)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbomp.scenario import Scenario, ScenarioError


@dataclass(frozen=True)
class Row:
    """One row of the scale table: horizon [m, s], lattice (dt [s], da [m/s^2]), lanes, other
    vehicles, traffic lights."""

    name: str
    horizon_s: float
    horizon_t: float
    dt: float
    da: float
    lanes: int
    vehicles: int
    lights: int


ROWS = {
    "default": Row("default", 200.0, 20.0, 1.0, 0.5, 2, 6, 1),
    "default-3": Row("default-3", 200.0, 20.0, 1.0, 0.5, 3, 10, 1),
    "fine-0.5": Row("fine-0.5", 200.0, 20.0, 0.5, 0.25, 3, 10, 1),
    "long-600": Row("long-600", 600.0, 60.0, 1.0, 0.5, 3, 10, 1),
    "long-1000": Row("long-1000", 1000.0, 100.0, 1.0, 0.5, 3, 20, 3),
    "fine-0.25": Row("fine-0.25", 200.0, 20.0, 0.25, 0.25, 3, 10, 1),
}


def traffic_scenario(row: Row, seed: int) -> Scenario:
    """A random traffic scenario of a row (deterministic in ``seed``): vehicles spread over
    the horizon in every lane at 4-25 m/s, some braking or accelerating, lights with random
    cycles; redrawn until the start is safe."""
    from sbomp.planner import PlanningInstance
    from sbomp.scenario import SCHEMA, scenario_from_dict

    rng = np.random.default_rng(seed)
    for _ in range(200):
        others = []
        for n in range(row.vehicles):
            others.append(
                {
                    "id": f"v{n}",
                    "lane": int(rng.integers(0, row.lanes)),
                    "s": float(np.round(rng.uniform(-0.1, 0.9) * row.horizon_s, 1)),
                    "v": float(np.round(rng.uniform(4.0, 25.0), 1)),
                    "a": float(np.round(rng.choice([0.0, 0.0, rng.uniform(-0.5, 0.3)]), 2)),
                    "length": float(rng.choice([4.5, 4.5, 4.5, 12.0])),
                }
            )
        lights = []
        for n in range(row.lights):
            cycle = float(rng.choice([30.0, 45.0, 60.0]))
            lights.append(
                {
                    "id": f"tl{n}",
                    "s": float(
                        np.round((n + rng.uniform(0.3, 0.9)) * row.horizon_s / row.lights, 1)
                    ),
                    "cycle": cycle,
                    "green": float(np.round(rng.uniform(0.4, 0.7) * cycle, 1)),
                    "yellow": 3.0,
                    "offset": float(np.round(rng.uniform(0, cycle), 1)),
                }
            )
        d = {
            "schema": SCHEMA,
            "name": f"{row.name}_{seed}",
            "road": {"lanes": row.lanes},
            "ego": {
                "lane": int(rng.integers(0, row.lanes)),
                "s": 0.0,
                "v": float(np.round(rng.uniform(8, 20), 1)),
                "t": 0.0,
            },
            "others": others,
            "traffic_lights": lights,
            "planning": {
                "dt": row.dt,
                "da": row.da,
                "horizon_s": row.horizon_s,
                "horizon_t": row.horizon_t,
            },
        }
        try:
            sc = scenario_from_dict(d)
        except ScenarioError:  # a draw with overlapping vehicles: redraw
            continue
        # (the start check builds only the lattice's small arrays: no memory limit for it)
        if PlanningInstance(sc, memory_limit=2**50, state_index="hash").start_is_safe():
            return sc
    raise RuntimeError(f"no safe start drawn for {row.name} seed {seed}")

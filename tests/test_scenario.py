"""Scenario files: validation names the field and the rule; round trips; the built-in suite."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sbomp.cli import main
from sbomp.lattice import check_size, estimate_memory
from sbomp.scenario import (
    ScenarioError,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)
from sbomp.suite import builtin_dict, builtin_names, builtin_scenarios, random_scenario

BASE: dict[str, Any] = builtin_dict("lane_change_ban")


def _bad(mutate: Any) -> str:
    d = copy.deepcopy(BASE)
    mutate(d)
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(d)
    return str(e.value)


def test_design_example_parses() -> None:
    d = {
        "schema": "sbomp.scenario/1",
        "name": "receding_vehicle",
        "road": {
            "lanes": 2,
            "speed_limits": [{"lanes": [0, 1], "from": 0, "to": 1000, "v_max": 13.9}],
            "no_lane_change": [{"lanes": [0, 1], "from": 120, "to": 180}],
        },
        "ego": {"lane": 0, "s": 0.0, "v": 12.0, "t": 0.0},
        "vehicle": {
            "mass": 1500,
            "rolling_coeff": 0.01,
            "drag_area": 0.6,
            "air_density": 1.2,
            "drive_efficiency": 0.85,
            "regen_efficiency": 0.85,
            "aux_power": 4500,
            "length": 4.5,
            "a_min": -3.0,
            "a_max": 2.0,
            "v_max": 30.0,
            "gravity": 9.81,
        },
        "others": [
            {"id": "purple", "lane": 0, "s": 35.0, "v": 8.0, "a": -0.5, "length": 4.5},
            {
                "id": "truck",
                "length": 12.0,
                "trajectory": [{"t": 0, "s": 80, "lane": 1}, {"t": 10, "s": 150, "lane": 1}],
            },
        ],
        "traffic_lights": [
            {"id": "tl1", "s": 150.0, "cycle": 60.0, "green": 30.0, "yellow": 3.0, "offset": 0.0},
            {"id": "tl2", "s": 400.0, "closed": [[0.0, 25.0], [60.0, 85.0]]},
        ],
        "planning": {
            "dt": 1.0,
            "da": 0.5,
            "horizon_s": 200.0,
            "horizon_t": 20.0,
            "substeps": 4,
            "lane_change_steps": 2,
            "lane_change_cost": 5000.0,
            "gap_min": 2.0,
            "time_headway": 1.0,
        },
    }
    sc = scenario_from_dict(d)
    assert sc.others[1].sampled and sc.traffic_lights[1].closed == ((0.0, 25.0), (60.0, 85.0))
    assert scenario_from_dict(scenario_to_dict(sc)) == sc


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d.update(schema="sbomp.scenario/9"), "schema: unknown schema"),
        (lambda d: d.pop("name"), "name: missing required field"),
        (lambda d: d.pop("ego"), "ego: missing required field"),
        (lambda d: d["others"][0].update(length=-1.0), "others[0].length: must be in [0.1, 100] m"),
        (
            lambda d: d.setdefault("vehicle", {}).update(a_min=0.5),
            "vehicle.a_min: must be in [-20, 0) m/s^2",
        ),
        (lambda d: d["ego"].update(v=float("nan")), "ego.v: must be finite"),
        (lambda d: d["ego"].update(lane=5), "ego.lane: lane 5 out of range"),
        (lambda d: d["others"][0].update(lane=2), "others[0].lane: lane 2 out of range"),
        (lambda d: d["others"][0].update(s=3.0), "overlaps ego"),
        (lambda d: d["road"]["no_lane_change"][0].update(to=0.0), "must be > from"),
        (
            lambda d: d.setdefault("planning", {}).update(dt=0),
            "planning.dt: must be in [0.01, 60] s",
        ),
        (lambda d: d.setdefault("planning", {}).update(substeps=2.5), "must be an integer"),
        (lambda d: d.update(colour="red"), "colour: unknown field"),
        (lambda d: d["ego"].update(v="fast"), "ego.v: must be a number"),
    ],
)
def test_bad_fields_are_named(mutate: Any, needle: str) -> None:
    assert needle in _bad(mutate)


def test_lattice_too_large_is_refused_with_estimate() -> None:
    sc = scenario_from_dict(BASE).with_planning(da=0.01, horizon_s=2000.0, horizon_t=200.0)
    need = estimate_memory(sc)
    assert need > 2 * 1024**3
    with pytest.raises(
        ScenarioError, match=r"planning.horizon_s: lattice too large for memory: about \d+ MiB"
    ):
        check_size(sc)


def test_round_trip_every_builtin(tmp_path: Path) -> None:
    for sc in builtin_scenarios():
        path = tmp_path / f"{sc.name}.json"
        save_scenario(sc, path)
        assert load_scenario(path) == sc
    assert len(builtin_names()) >= 10


def test_random_scenarios_are_valid_and_deterministic() -> None:
    for seed in range(30):
        a, b = random_scenario(seed), random_scenario(seed)
        assert a == b
        assert scenario_from_dict(scenario_to_dict(a)) == a


def test_nan_literal_in_file_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(BASE).replace('"v": 12.0', '"v": NaN'))
    with pytest.raises(ScenarioError, match="ego.v: must be finite, got nan"):
        load_scenario(path)


@pytest.mark.parametrize(
    "content, needle",
    [
        ("{not json", "not valid JSON"),
        ('{"schema": "foo", "name": "x"}', "schema: unknown schema 'foo'"),
        (
            json.dumps({**BASE, "others": [{"id": "x", "lane": 0, "s": 40, "length": -2}]}),
            "others[0].length: must be in [0.1, 100] m",
        ),
    ],
)
def test_cli_bad_scenario_exit_code_2(
    tmp_path: Path, capsys: Any, content: str, needle: str
) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert main(["plan", str(path)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_cli_subprocess_no_traceback(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"schema": "sbomp.scenario/1", "name": "x", "ego": {"lane": 0, "v": -1}}')
    r = subprocess.run(
        [sys.executable, "-m", "sbomp.cli", "plan", str(path)], capture_output=True, text=True
    )
    assert r.returncode == 2
    assert "road: missing required field" in r.stderr and "Traceback" not in r.stderr

"""The user's memory limit (--memory-limit, SBOMP_MEMORY_LIMIT; issue 32 item 4)."""

from __future__ import annotations

import pytest

from sbomp.cli import PLANNING_COMMANDS, build_parser, main
from sbomp.lattice import check_size
from sbomp.memory_limit import (
    DEFAULT_MEMORY_LIMIT,
    ENV_VAR,
    configured_memory_limit,
    parse_memory_limit,
)
from sbomp.planner import PlanningInstance
from sbomp.scenario import ScenarioError
from sbomp.suite import builtin_scenario


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("2147483648", 2**31),
        ("512M", 512 * 2**20),
        ("512m", 512 * 2**20),
        ("2G", 2 * 2**30),
        ("1.5G", 3 * 2**29),
        ("64MiB", 64 * 2**20),
        ("4096K", 4 * 2**20),
        (" 1T ", 2**40),
    ],
)
def test_parse(text: str, value: int) -> None:
    assert parse_memory_limit(text) == value


@pytest.mark.parametrize("text", ["", "abc", "2X", "-1G", "1e9", "nan", "1000", "2000T", "G"])
def test_parse_rejects(text: str) -> None:
    with pytest.raises(ValueError, match=r"^--memory-limit: must"):
        parse_memory_limit(text)


def test_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert configured_memory_limit() == DEFAULT_MEMORY_LIMIT == 2 * 2**30
    monkeypatch.setenv(ENV_VAR, "3G")
    assert configured_memory_limit() == 3 * 2**30
    assert PlanningInstance(builtin_scenario("free_road")).memory_limit == 3 * 2**30
    monkeypatch.setenv(ENV_VAR, "lots")
    with pytest.raises(ValueError, match=f"^{ENV_VAR}: must"):
        PlanningInstance(builtin_scenario("free_road"))


def test_every_planning_command_takes_the_option() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in PLANNING_COMMANDS:
        assert "--memory-limit" in sub.choices[name].format_help(), name  # type: ignore[attr-defined]


def test_refusal_names_the_dominant_table(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(ENV_VAR, "2G")  # main() below sets it: restored after the test
    sc = builtin_scenario("dense_3_lane")
    with pytest.raises(ScenarioError, match=r"mostly the dense state index \(\d+ MiB\)"):
        check_size(sc, 30 * 2**20, oracle=False, index_kind="dense")
    with pytest.raises(ScenarioError, match=r"mostly the oracle's h_\* table"):
        check_size(sc, 30 * 2**20, oracle=True, index_kind="hash")
    # auto: a dense index over half the limit gives way to the hash index
    inst = PlanningInstance(sc, memory_limit=30 * 2**20)
    assert inst.steady_index_kind == "hash"
    assert PlanningInstance(sc).steady_index_kind == "dense"
    assert inst.plan("st").cost == PlanningInstance(sc).plan("st").cost
    code = main(["plan", "builtin:dense_3_lane", "--memory-limit", "5M"])
    err = capsys.readouterr().err
    assert code == 2 and "mostly the h_ST table" in err and "limit 5 MiB" in err


def test_cli_rejects_a_bad_limit(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["plan", "builtin:free_road", "--memory-limit", "2X"]) == 2
    assert "--memory-limit: must be a number of bytes" in capsys.readouterr().err
    monkeypatch.setenv(ENV_VAR, "2X")
    assert main(["plan", "builtin:free_road"]) == 2
    assert f"error: {ENV_VAR}: must be a number of bytes" in capsys.readouterr().err
    # the option wins over the variable, and is put in force for workers
    assert main(["plan", "builtin:free_road", "--memory-limit", "1G"]) == 0
    assert configured_memory_limit() == 2**30

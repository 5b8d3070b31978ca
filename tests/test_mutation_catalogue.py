"""The mutation check's catalogue stays applicable: every mutant's original text occurs as
often as it says in today's sources, its test files exist, and every package that makes a
claim has mutants of its own (issue 30 item 4). (Not in any mutant's selection: a mutated
tree would fail it trivially.)"""

from __future__ import annotations

from pathlib import Path

from verification.mutation import DEFAULT_SELECTION, MUTANTS, OUTSIDE_THE_SEARCH

REPO = Path(__file__).resolve().parents[1]


def test_every_mutant_applies_and_names_existing_tests() -> None:
    assert len({m.name for m in MUTANTS}) == len(MUTANTS)
    for m in MUTANTS:
        text = (REPO / m.path).read_text()
        assert text.count(m.old) == m.count, m.name
        assert m.old != m.new, m.name
        for f in m.tests or DEFAULT_SELECTION:
            assert (REPO / f).is_file(), (m.name, f)
            assert not f.endswith("test_mutation_catalogue.py")


def test_every_claiming_package_has_mutants() -> None:
    paths = {m.path for m in OUTSIDE_THE_SEARCH}
    for must in (
        "verification/checker.py",
        "verification/audit.py",
        "verification/heuristic_check.py",
        "ocp_reference/ocp.py",
        "sbomp/scenario.py",
        "sbomp/heuristics.py",
    ):
        assert must in paths, must
    assert set(OUTSIDE_THE_SEARCH) <= set(MUTANTS)

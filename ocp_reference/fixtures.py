"""Regenerate the committed references of the built-in suite (``tests/fixtures/ocp``).

    python -m ocp_reference.fixtures [OUT_DIR]

writes ``<name>.reference.json`` for every built-in scenario with the default options
(seed: the optimal h_DP plan, refine 1, terminal ``tail``, checks ``planner``), exactly what
``sbomp reference --suite builtin --out tests/fixtures/ocp`` writes. The tests re-check each
file with the independent checker and against a fresh solve.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ocp_reference.cli import ReferenceConfig, run_reference

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "ocp"


def main(argv: list[str] | None = None) -> int:
    """Write the fixtures (default folder: ``tests/fixtures/ocp``); returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    out = args[0] if args else str(FIXTURES)
    return run_reference(ReferenceConfig(suite="builtin"), out_dir=out)


if __name__ == "__main__":
    sys.exit(main())

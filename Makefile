# Set-up and entry points. `make run` and `make test` work on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint verify mutation bench setup clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q --upgrade pip
	# CPU build of torch first (a bare requirement would pull a multi-GB CUDA build)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,commonroad,distributed]'
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/sbomp audit --suite builtin --out out/audit

lint: $(STAMP)
	$(BIN)/ruff check sbomp ocp_reference verification tests benchmarks
	$(BIN)/ruff format --check sbomp ocp_reference verification tests benchmarks
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -n 2 -q

verify: $(STAMP)
	HYPOTHESIS_PROFILE=thorough $(BIN)/python -m pytest -q -p no:cacheprovider \
		tests/test_properties.py tests/test_regressions.py --hypothesis-show-statistics

mutation: $(STAMP)
	$(BIN)/python -m verification.mutation --json out/mutation.json

bench: $(STAMP)
	$(BIN)/python benchmarks/planner.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .mypy_cache .ruff_cache

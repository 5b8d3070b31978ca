# Set-up and entry points. `make run` and `make test` work on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint verify mutation bench setup clean browser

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
	$(BIN)/lint-imports --no-cache

test: lint browser
	$(BIN)/python -m pytest -n 2 -q

# Headless Chromium for tests/test_report_browser.py (report.html in a real browser): installed
# from the Debian package under CI (as root, with apt-get); elsewhere the test is skipped with a
# message saying how to install it. Never fails the build.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	if [ -n "$$CI" ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
			>/dev/null) || echo "browser: apt-get could not install chromium: the browser test is skipped"; \
	else \
		echo "browser: no chromium (Debian: apt-get install -y chromium): the browser test is skipped"; \
	fi

verify: $(STAMP)
	HYPOTHESIS_PROFILE=thorough $(BIN)/python -m pytest -q -p no:cacheprovider \
		tests/test_properties.py tests/test_regressions.py --hypothesis-show-statistics

mutation: $(STAMP)
	$(BIN)/python -m verification.mutation --json out/mutation.json

bench: $(STAMP)
	$(BIN)/python benchmarks/planner.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .mypy_cache .ruff_cache

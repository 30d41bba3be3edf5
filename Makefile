# Two entry points: `make demo` and `make test`. Both create .venv from the pinned files first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-all bench bench-check lint urdf results

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/twin demo $(DEMO_ARGS)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	@# pytest exits 5 when it collects no tests: not a failure; every other non-zero code is.
	$(BIN)/python -m pytest -q $(PYTEST_ARGS) || test $$? -eq 5

test-all: lint
	$(BIN)/python -m pytest -q -m '' $(PYTEST_ARGS)

bench: setup
	$(BIN)/python benchmarks/bench_twin.py

# twin bench --quick against the targets of docs/performance.md (a developer check: noisy)
bench-check: setup
	$(BIN)/python benchmarks/bench_check.py

urdf: setup
	$(BIN)/python -m robots.generate

# README, docs/results.md and docs/performance.md tables from docs/results/*.json
results: setup
	$(BIN)/python benchmarks/results.py $(if $(BENCH),--bench $(BENCH))

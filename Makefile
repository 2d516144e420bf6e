# Two commands for a fresh machine:  `make run` (the default sweep) and `make test` (the suite).
# Each creates .venv on first use and installs the project from its own files.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: run test lint bench clean docs

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	touch $@

run: $(BIN)/.installed
	$(BIN)/sweep run configs/default.toml

test: $(BIN)/.installed
	$(BIN)/ruff check kernels sweep tests benchmarks
	$(BIN)/pytest -q -m "not slow"

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check kernels sweep tests benchmarks scripts

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

docs: $(BIN)/.installed
	$(BIN)/sweep config --reference > docs/CONFIG.md

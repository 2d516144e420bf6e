# Three commands for a fresh machine: `make run` (the default sweep: installs what running
# needs), `make test` (adds the test tools and the benchmark peers, whose results the suite
# checks; runs ruff and the suite) and `make bench` (adds the benchmark peers). Each creates
# .venv on first use and installs the project from its own files; a stamp per extra in .venv
# says what is installed.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: run test lint bench clean docs

$(BIN)/.installed-run: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $@

# the suite also checks the benchmark peers' results (tests/benchmarks), so it takes both extras
$(BIN)/.installed-test: $(BIN)/.installed-run
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	touch $@

$(BIN)/.installed-bench: $(BIN)/.installed-run
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	touch $@

run: $(BIN)/.installed-run
	$(BIN)/sweep run configs/default.toml

test: $(BIN)/.installed-test
	$(BIN)/ruff check kernels sweep tests benchmarks
	$(BIN)/pytest -q -m "not slow"

lint: $(BIN)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/ruff format --check kernels sweep tests benchmarks scripts

bench: $(BIN)/.installed-bench
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

docs: $(BIN)/.installed-run
	$(BIN)/sweep config --reference > docs/CONFIG.md

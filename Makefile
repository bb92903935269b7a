# modeswitch: every target creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUN_STAMP := $(VENV)/.installed-run
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: reproduce test bench lint clean-venv

# reproduce needs only the package's own dependencies; the tests also need the dev extra.
# Nothing is compiled at install: pip would compile every installed file on one core, and
# compileall every file on all cores (25 s in session 16), where a run imports about 2,300 of
# them. Instead the commands below write each module's bytecode the first time any of their
# processes imports it (PYTHONDONTWRITEBYTECODE emptied: where the environment sets it, every
# worker would compile torch and sympy from source again), into .venv and the ignored
# __pycache__ folders: about 11 s, once.
WRITE_BYTECODE := PYTHONDONTWRITEBYTECODE=
$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-compile -e .
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

$(BENCH_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	touch $(BENCH_STAMP)

reproduce: $(RUN_STAMP)
	$(WRITE_BYTECODE) $(BIN)/modeswitch reproduce --profile quick --out runs/quick

# Lint first (seconds), then the suite on two processes; each test file stays on one process,
# so the end-to-end fixture of tests/test_reproduce.py runs once.
test: lint
	$(WRITE_BYTECODE) $(BIN)/python -m pytest -n 2 --dist loadfile

bench: $(BENCH_STAMP)
	$(WRITE_BYTECODE) $(BIN)/python -m benchmarks.run

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

clean-venv:
	rm -rf $(VENV)

# modeswitch: every target creates .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUN_STAMP := $(VENV)/.installed-run
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: reproduce test bench lint clean-venv

# reproduce needs only the package's own dependencies; the tests also need the dev extra.
# pip compiles every installed file on one core (73 s install against 49 s this way, measured
# in session 15); compileall does the same on every core afterwards (a file that does not
# compile is one nothing imports, which pip ignores too).
$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-compile -e .
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

$(BENCH_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	touch $(BENCH_STAMP)

reproduce: $(RUN_STAMP)
	$(BIN)/modeswitch reproduce --profile quick --out runs/quick

# Lint first (seconds), then the suite on two processes; each test file stays on one process,
# so the end-to-end fixture of tests/test_reproduce.py runs once.
test: lint
	$(BIN)/python -m pytest -n 2 --dist loadfile

bench: $(BENCH_STAMP)
	$(BIN)/python -m benchmarks.run

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

clean-venv:
	rm -rf $(VENV)

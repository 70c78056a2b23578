# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-test
BSTAMP := $(VENV)/.installed-bench
DSTAMP := $(VENV)/.installed

.PHONY: test lint pytest bench demo compile clean

# Byte-compile the project's modules: an editable install does not, and where
# PYTHONDONTWRITEBYTECODE is set every start compiles them again (0.1-0.2 s of a console's
# start-up). Only what changed is compiled again.
COMPILE := $(PY) -m compileall -q wmds wm_console wm_robots wm_cot > /dev/null

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(DSTAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $@

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

$(BSTAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

# Two workers, a test file each at a time (its fixtures and order kept): 1601 tests took 5:55
# instead of 10:14 on this 2-core machine. `pytest` alone runs serially.
pytest: $(STAMP)
	$(VENV)/bin/pytest -q -n 2 --dist loadfile

test: lint pytest

# `make bench BENCH_ARGS=` runs the full sizes (1000 nodes: about 15 minutes).
BENCH_ARGS ?= --quick
bench: $(BSTAMP)
	$(PY) bench/bench_sim.py $(BENCH_ARGS)

# DEMO_ARGS: e.g. --reset (forget the last run's world model), --role analyst, --no-console
demo: $(DSTAMP)
	@$(COMPILE)
	$(PY) -m wm_console.demo $(DEMO_ARGS)

compile: $(DSTAMP)
	$(COMPILE)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

# The two commands of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-test
BSTAMP := $(VENV)/.installed-bench
DSTAMP := $(VENV)/.installed

.PHONY: test lint pytest bench demo clean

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

pytest: $(STAMP)
	$(VENV)/bin/pytest -q

test: lint pytest

# `make bench BENCH_ARGS=` runs the full sizes (1000 nodes: about 15 minutes).
BENCH_ARGS ?= --quick
bench: $(BSTAMP)
	$(PY) bench/bench_sim.py $(BENCH_ARGS)

# DEMO_ARGS: e.g. --reset (forget the last run's world model), --role analyst, --no-console
demo: $(DSTAMP)
	$(PY) -m wm_console.demo $(DEMO_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

# Every target creates/uses the local virtual environment .venv and installs what it needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# parallel test workers (pytest-xdist): one per core by default; TEST_WORKERS=0 runs in one process
TEST_WORKERS ?= auto

.PHONY: demo test test-fast lint bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m orchestrator.cli demo

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

# the fast subset (one to three minutes on 2 cores): the core, the scenario, CLI and analysis checks; no FMU
# is built and no closed loop longer than a few seconds runs. `make test` runs everything.
test-fast: $(STAMP)
	$(PY) -m pytest -m "not system and not fmu and not slow"

# ruff over the whole tree (its configuration: pyproject.toml [tool.ruff]); .ci/run runs it first
lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) build .pytest_cache

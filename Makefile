# Every target creates/uses the local virtual environment .venv and installs what it needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m orchestrator.cli demo

test: $(STAMP)
	$(PY) -m pytest

# the fast subset (one to three minutes on 2 cores): the core, the scenario, CLI and analysis checks; no FMU
# is built and no closed loop longer than a few seconds runs. `make test` runs everything.
test-fast: $(STAMP)
	$(PY) -m pytest -m "not system and not fmu and not slow"

bench: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) build .pytest_cache

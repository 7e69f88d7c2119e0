# Two commands on a fresh machine (each sets up .venv first when it is missing or stale):
#   make quickstart   the main job on the built-in `paper` scenario at horizon N = 3
#   make test         lint, the layer contract and the tests (what CI runs, through .ci/run)

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# stamp written after a successful install: the venv is (re)installed only when it is missing or
# pyproject.toml is newer than the last install
STAMP := $(VENV)/.installed

.DEFAULT_GOAL := help
.PHONY: help venv quickstart test

help:
	@echo "make quickstart  set up $(VENV) if needed, then generate, train and bench on 'paper' (N = 3)"
	@echo "make test        set up $(VENV) if needed, then ruff check ., lint-imports (the layers) and python -m pytest -q -n auto --dist loadfile"
	@echo "make venv        only set up $(VENV) (python3 -m venv, pip install -e '.[all]')"

venv: $(STAMP)

# torch==2.13.0 (pinned in pyproject.toml) is the CPU build on this machine's disk; the bench
# extra (Gurobi, DAQP) is installed so the optional peers are cross-checked too
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[all]'
	touch $@

quickstart: $(STAMP)
	$(BIN)/mpcq generate --n 10000
	$(BIN)/mpcq generate --split test
	$(BIN)/mpcq train-surrogate
	$(BIN)/mpcq bench --horizon 3

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q -n auto --dist loadfile

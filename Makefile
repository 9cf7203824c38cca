# encircle developer tasks. Every target builds its own virtual environment from nothing.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
EXTRAS ?= test,dev
# Test processes: one per logical core (pytest-xdist); TEST_WORKERS=0 runs them in one.
TEST_WORKERS ?= logical
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench mutate install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/encircle run paper-sim-case1 --out runs/demo --overwrite

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/ruff format --check src tests benchmarks tools
	$(BIN)/mypy src/encircle

test: lint
	$(BIN)/python -m pytest -n $(TEST_WORKERS)

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

# Mutation testing of the modules that protect robots and data (tools/mutate.py, cosmic-ray;
# docs/testing.md), never part of `make test`. MODULES="safety.py ..." (under src/encircle)
# limits it, SAMPLE=N mutants per module and MINUTES=M per module bound it.
mutate: $(STAMP)
	$(BIN)/python tools/mutate.py $(MODULES) $(if $(SAMPLE),--sample $(SAMPLE)) \
		$(if $(MINUTES),--minutes $(MINUTES))

clean:
	rm -rf $(VENV) build dist .pytest_cache .mypy_cache .ruff_cache

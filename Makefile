PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint format docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[all]'
	touch $(STAMP)

demo: $(STAMP)  ## learn LASA shapes, generalize, write figures, models and errors
	$(BIN)/dmpkit demo --output demo-output --overwrite

test: $(STAMP)  ## the whole test suite
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests bench docs/scripts examples
	$(BIN)/ruff format --check src tests bench docs/scripts examples

format: $(STAMP)
	$(BIN)/ruff format src tests bench docs/scripts examples

$(VENV)/.bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	touch $(VENV)/.bench

bench: $(VENV)/.bench  ## side-by-side benchmarks -> docs/benchmarks.md
	$(BIN)/python bench/run.py --output docs/benchmarks.md

docs: $(STAMP)  ## accuracy tables and figures in docs/
	$(BIN)/python docs/scripts/accuracy.py --output docs/accuracy.md
	$(BIN)/dmpkit demo --output docs/demo --overwrite

clean:
	rm -rf $(VENV) demo-output .pytest_cache .ruff_cache

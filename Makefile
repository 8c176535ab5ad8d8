PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test browser bench lint format docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml setup.py $(wildcard src/dmpkit/*.c src/dmpkit/*/*.c src/dmpkit/*.h) | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[all]'
	touch $(STAMP)

demo: $(STAMP)  ## learn LASA shapes, generalize, write figures, models and errors
	$(BIN)/dmpkit demo --output demo-output --overwrite

test: $(STAMP) browser  ## the whole test suite
	$(BIN)/python -m pytest -q

browser:  ## Debian's chromium for the studio's browser tests (they skip, saying why, without it)
	@command -v chromium >/dev/null 2>&1 \
	  || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
	  || echo "chromium could not be installed here: the studio's browser tests will skip"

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
	$(BIN)/dmpkit study docs/study --overwrite
	DMPKIT_SCREENSHOTS=docs/studio $(BIN)/python -m pytest -q tests/test_studio_browser.py

clean:
	rm -rf $(VENV) demo-output .pytest_cache .ruff_cache

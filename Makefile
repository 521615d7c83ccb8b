# One command per job. Every target builds its own virtual environment first.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test run bench bench-quick lint clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

run: $(STAMP)
	$(BIN)/python -m tacmc

# the full suite (B1, B2, scaling, baseline, roofline); long on 2 cores: see docs/speed.md
bench: $(STAMP)
	$(BIN)/python experiments/bench.py

# every case at small sizes, to check that the suite works (a few minutes)
bench-quick: $(STAMP)
	$(BIN)/python experiments/bench.py --quick

lint: $(STAMP)
	$(BIN)/ruff check tacmc tests experiments

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache

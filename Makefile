# One command per job. Every target builds its own virtual environment first.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test run bench lint clean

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

bench: $(STAMP)
	$(BIN)/python experiments/bench_chain.py

lint: $(STAMP)
	$(BIN)/ruff check tacmc tests experiments

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache

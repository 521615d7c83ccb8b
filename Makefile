# One command per job. Every target builds its own virtual environment first.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
# extra arguments of experiments/bench.py, e.g. BENCH_ARGS="--peer PATH --repeats 3"
BENCH_ARGS ?=

.PHONY: install test run bench bench-quick lint browser slurm clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# the benchmark's extra (numba, for the peer case) on top of the dev install
$(BENCH_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,bench]'
	touch $(BENCH_STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

run: $(STAMP)
	$(BIN)/python -m tacmc

# the full suite (B1 with the peer beside it, B2, scaling, baseline, roofline); long on
# 2 cores: see docs/speed.md. The peer script: TACMC_PEER=PATH or BENCH_ARGS="--peer PATH"
bench: $(BENCH_STAMP)
	$(BIN)/python experiments/bench.py $(BENCH_ARGS)

# every case at small sizes, to check that the suite works (a few minutes)
bench-quick: $(BENCH_STAMP)
	$(BIN)/python experiments/bench.py --quick $(BENCH_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check tacmc tests experiments

# headless Chromium for the test that renders report.html (tests/report/test_report.py):
# Debian's chromium package, installed with apt-get when no Chromium is on PATH (as root, or
# with password-less sudo); fails, saying why, when it cannot be installed
browser:
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then \
	  echo "browser: $$(command -v chromium || command -v chromium-browser)"; \
	elif ! command -v apt-get >/dev/null 2>&1; then \
	  echo "browser: no Chromium and no apt-get here: install Chromium by hand" >&2; exit 1; \
	else \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO="sudo -n"; fi; \
	  $$SUDO apt-get update && \
	  $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; \
	fi

# a one-node SLURM cluster for the test that runs a sweep under a real scheduler
# (tests/results/test_slurm.py starts and stops the daemons itself, in a temporary folder):
# Debian's slurmctld, slurmd, slurm-client and munge, installed with apt-get when missing (as
# root, or with password-less sudo); fails, saying why, when they cannot be installed
slurm:
	@if command -v sbatch >/dev/null 2>&1 && { command -v slurmctld || test -x /usr/sbin/slurmctld; } >/dev/null 2>&1; then \
	  echo "slurm: $$(command -v sbatch)"; \
	elif ! command -v apt-get >/dev/null 2>&1; then \
	  echo "slurm: no SLURM and no apt-get here: install slurmctld, slurmd and munge by hand" >&2; exit 1; \
	else \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO="sudo -n"; fi; \
	  $$SUDO apt-get update && \
	  $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
	    slurmctld slurmd slurm-client munge; \
	fi

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache test-artifacts

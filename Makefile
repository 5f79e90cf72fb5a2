# etnapatrol: the two commands of the README are `make reproduce` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
BUDGET ?= quick
WORKERS ?= 2
STAMP  := $(VENV)/.installed

.PHONY: setup test test-fast reproduce reproduce-smoke benchmarks lab-check lock strip clean-venv

# The venv is rebuilt only when environment.lock or pyproject.toml change (idempotent).
$(STAMP): environment.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade "pip>=24"
	$(PY) -m pip install --quiet --require-hashes -r environment.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

setup: $(STAMP)

test: setup
	$(PY) -m pytest

# everything except the notebook executions
test-fast: setup
	$(PY) -m pytest -m "not notebooks"

reproduce: setup
	$(VENV)/bin/etnapatrol reproduce --budget $(BUDGET) --workers $(WORKERS)

reproduce-smoke: setup
	$(VENV)/bin/etnapatrol reproduce --budget smoke --workers $(WORKERS) --results-dir /tmp/etnapatrol-smoke

benchmarks: setup
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_replay.py
	$(PY) benchmarks/bench_train.py

# open and run every notebook as they are through a JupyterLab server (see scripts/lab_check.py)
lab-check: setup
	$(PY) scripts/lab_check.py

# Regenerate the hashed lock from requirements.in (needs network access to the package index).
lock:
	$(PYTHON) -m pip install --quiet pip-tools
	$(PYTHON) -m piptools compile --generate-hashes --allow-unsafe --strip-extras \
		--no-emit-index-url --no-emit-find-links -o environment.lock requirements.in

strip: setup
	$(VENV)/bin/nbstripout --keep-id notebooks/*.ipynb

clean-venv:
	rm -rf $(VENV)

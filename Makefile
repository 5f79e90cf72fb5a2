# etnapatrol: the two commands of the README are `make reproduce` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
BUDGET ?= quick
WORKERS ?= 2
STAMP  := $(VENV)/.installed

.PHONY: setup kernel kernel-user test test-fast reproduce reproduce-smoke tables benchmarks lab-check lock strip clean-venv

# The project kernel the notebooks name (scripts/notebook_metadata.py holds the same two strings).
KERNEL_NAME    := etnapatrol
KERNEL_DISPLAY := Python 3 (etnapatrol)
KERNEL_SPEC    := $(VENV)/share/jupyter/kernels/$(KERNEL_NAME)/kernel.json

# The venv is rebuilt only when environment.lock or pyproject.toml change (idempotent).
$(STAMP): environment.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade "pip>=24"
	$(PY) -m pip install --quiet --require-hashes -r environment.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

setup: $(STAMP) $(KERNEL_SPEC)

# The kernel "Python 3 (etnapatrol)" in the venv's Jupyter data: a JupyterLab started from .venv
# lists it. It runs .venv/bin/python, so it imports etnapatrol.
$(KERNEL_SPEC): $(STAMP)
	$(PY) -m ipykernel install --sys-prefix --name $(KERNEL_NAME) --display-name "$(KERNEL_DISPLAY)"

kernel: $(KERNEL_SPEC)

# The same kernel for a JupyterLab installed elsewhere (your user's Jupyter data folder).
kernel-user: $(STAMP)
	$(PY) -m ipykernel install --user --name $(KERNEL_NAME) --display-name "$(KERNEL_DISPLAY)"

test: setup
	$(PY) -m pytest

# everything except the notebook executions
test-fast: setup
	$(PY) -m pytest -m "not notebooks"

reproduce: setup
	$(VENV)/bin/etnapatrol reproduce --budget $(BUDGET) --workers $(WORKERS)

reproduce-smoke: setup
	$(VENV)/bin/etnapatrol reproduce --budget smoke --workers $(WORKERS) --results-dir /tmp/etnapatrol-smoke

# the tables generated from the committed records (results/thesis_vs_ours.md, the README's
# thesis, fleet and patrol-goal tables, docs/study.md's times table, results/fleet/README.md):
# run after new records land; nothing is measured or trained
tables: setup
	$(PY) scripts/thesis_tables.py > /dev/null
	$(PY) scripts/times_table.py --write
	$(PY) scripts/fleet_table.py --from-records
	$(PY) scripts/fleet_study.py --report > /dev/null
	$(PY) scripts/patrol_goal.py --write

benchmarks: setup
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_replay.py
	$(PY) benchmarks/bench_train.py
	$(PY) benchmarks/bench_gemm.py

# open and run every notebook as they are through a JupyterLab server (see scripts/lab_check.py)
lab-check: setup
	$(PY) scripts/lab_check.py

# Regenerate the hashed lock from requirements.in (needs network access to the package index).
lock:
	$(PYTHON) -m pip install --quiet pip-tools
	$(PYTHON) -m piptools compile --generate-hashes --allow-unsafe --strip-extras \
		--no-emit-index-url --no-emit-find-links -o environment.lock requirements.in

# outputs and execution counts out, cell ids, tags and the metadata JupyterLab writes back in
# (kernelspec, language_info: opening then saving a notebook leaves git diff empty)
strip: setup
	$(VENV)/bin/nbstripout --keep-id notebooks/*.ipynb
	$(PY) scripts/notebook_metadata.py notebooks/*.ipynb

clean-venv:
	rm -rf $(VENV)

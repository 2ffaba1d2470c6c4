# sydebo: `make demo` and `make test` are the two commands (see README).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip

# Nothing is written outside the repository and /tmp.
UID_ := $(shell id -u)
export MPLCONFIGDIR := /tmp/sydebo-$(UID_)-mpl
export XDG_CACHE_HOME := /tmp/sydebo-$(UID_)-cache
export XDG_CONFIG_HOME := /tmp/sydebo-$(UID_)-config
export XDG_DATA_HOME := /tmp/sydebo-$(UID_)-data
export JUPYTER_CONFIG_DIR := /tmp/sydebo-$(UID_)-jupyter
export JUPYTER_DATA_DIR := /tmp/sydebo-$(UID_)-jupyter-data
export IPYTHONDIR := /tmp/sydebo-$(UID_)-ipython
export PIP_CACHE_DIR := /tmp/sydebo-$(UID_)-pip-cache
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: demo test test-slow bench browser lab clean

# Runtime environment: torch first, on its own, then the pinned rest.
$(VENV)/.runtime: requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet torch==2.13.0
	$(PIP) install --quiet -r requirements.txt
	$(PIP) install --quiet --no-deps --no-build-isolation -e .
	touch $@

# Development environment: the runtime plus test oracles (Pinocchio, Crocoddyl, MuJoCo).
$(VENV)/.dev: $(VENV)/.runtime requirements-dev.txt
	$(PIP) install --quiet -r requirements-dev.txt
	touch $@

# Cluster environment: the runtime plus Ray, the sweeps' cluster backend (docs/sweeps.md).
$(VENV)/.cluster: $(VENV)/.runtime requirements-cluster.txt
	$(PIP) install --quiet -r requirements-cluster.txt
	touch $@

# Headless Chromium renders replay.html in the viewer's test (Debian package; installing it needs
# root, as CI has). Without it the browser tests skip and say so.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
		echo "chromium is not installed: the browser tests will skip"

# JupyterLab on localhost only, with the project's environment, opened on notebooks/.
$(VENV)/.lab: $(VENV)/.runtime requirements-lab.txt
	$(PIP) install --quiet -r requirements-lab.txt
	touch $@

lab: $(VENV)/.lab
	$(VENV)/bin/jupyter lab --ip=127.0.0.1 --no-browser --notebook-dir=notebooks \
		$$([ "$$(id -u)" = 0 ] && echo --allow-root)

demo: $(VENV)/.runtime
	$(PY) -m sydebo demo

test: $(VENV)/.dev $(VENV)/.cluster browser
	$(PY) -m pytest -q

test-slow: $(VENV)/.dev
	$(PY) -m pytest -q -m slow

bench: $(VENV)/.dev
	$(PY) benchmarks/bench_dynamics.py
	$(PY) benchmarks/bench_symbolic.py
	$(PY) benchmarks/bench_collision.py

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis

# manipforce-lite: `make reproduce` and `make test` do all set-up on a fresh machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PROFILE ?= quick
# make test runs on this many processes (pytest-xdist): the cores, at most 4 (the longest notebook
# test takes about a third of the whole suite, so more workers would mostly wait).
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); echo $$(( n < 4 ? n : 4 )))
# Offscreen MuJoCo rendering without a display (EGL; use MUJOCO_GL=osmesa where EGL is missing).
export MUJOCO_GL ?= egl
export PYTHONHASHSEED := 0

.PHONY: venv reproduce book test lab markers clean

venv: $(STAMP)

# torch first, pinned: pip then finds the CPU wheel and never pulls a CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(PY) -m manipforce_lite.cli reproduce --profile $(PROFILE)

book: $(STAMP)
	$(PY) -m manipforce_lite.cli book --profile $(PROFILE)

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadgroup

markers: $(STAMP)
	$(PY) -m manipforce_lite.cli markers

# Courses often run as root in a container, where Jupyter refuses to start without --allow-root.
# LAB_ARGS: more options for the server (the test: --no-browser --port=... --ServerApp.token=).
LAB_ARGS ?=
lab: $(STAMP)
	$(PY) -c "import jupyterlab, ipywidgets" 2>/dev/null || $(PY) -m pip install --quiet -e ".[lab]"
	$(VENV)/bin/jupyter lab notebooks/ $(LAB_ARGS) $$([ "$$(id -u)" = 0 ] && echo --allow-root)

clean:
	rm -rf runs/ .pytest_cache .hypothesis

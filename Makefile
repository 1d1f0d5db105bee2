# Quick start: `make demo` runs the main job on the bundled scene bag, `make test` runs the
# tests; both set up first. Every ROS process started from here stays on loopback.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
# Numba caches compiled kernels beside the sources; keep them out of the way of git.
export NUMBA_CACHE_DIR := $(CURDIR)/.cache/numba

.PHONY: setup test demo bench soak mutants clean

setup:
	@scripts/setup.sh

test: setup
	$(PY) -m pytest -q

# VIEW=1: the Foxglove live view (`nbv view`, ws://127.0.0.1:8765) runs beside the demo.
demo: setup
	$(PY) -m nbv_tools.demo $(if $(VIEW),--view)

bench: setup
	$(VENV)/bin/nbv bench mapping
	$(VENV)/bin/nbv bench plan
	$(VENV)/bin/nbv bench delivery
	$(VENV)/bin/nbv bench idle

# The long forms of the load tests (10 minutes of continuous fusion, a minute of full-size
# maps) and the fault tests once more; make test runs the short forms.
soak: setup
	NBV_SOAK=1 $(PY) -m pytest -q -s test/test_load.py test/test_faults.py

# Mutation testing of the cores with their fast tests (setup.cfg [mutmut]; docs/testing.md).
# About 28 min for every module on two cores: MUTANTS='nbv_planner.strategies*' picks some.
MUTANTS ?=
# mutmut forks a test run per mutant from a process that has run numba's parallel kernels;
# GNU OpenMP, numba's default threading layer here, ends a child forked after it ran
# ("fork() called from a process already using GNU OpenMP"), so every mutant came back
# 'suspicious'. The workqueue layer is fork-safe.
mutants: setup
	NUMBA_CACHE_DIR=$(CURDIR)/.cache/numba-mutants NUMBA_THREADING_LAYER=workqueue PYTHONPATH=$(CURDIR) \
		nice -n 15 $(VENV)/bin/mutmut run $(MUTANTS)
	$(VENV)/bin/mutmut results

clean:
	rm -rf build .cache out mutants

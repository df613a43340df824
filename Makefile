# Two entry points, each installing what it needs into a local virtual environment:
#   make run   - the main job on the built-in default scenario
#   make test  - the test suite (fast by default; RUNSLOW=1 adds the slow runs)
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# -n auto: one test process per core (xdist); each keeps one BLAS thread (tests/conftest.py)
PYTEST_ARGS ?= -n auto --durations=25

.PHONY: run test install bench-ltm clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/polnlos bench

test: $(STAMP)
	$(PY) -m pytest $(if $(RUNSLOW),--runslow,) $(PYTEST_ARGS)

bench-ltm: $(STAMP)
	$(PY) experiments/bench_ltm_build.py

clean:
	rm -rf $(VENV) build *.egg-info

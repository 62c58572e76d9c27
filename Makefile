# labkit: the two set-up commands are `make reproduce` and `make test` (see README.md).
VENV   ?= .venv
PY     := $(VENV)/bin/python
SHARED := $(abspath ../shared/data)
# The tests and notebooks read real sensor data from a data root; ../shared/data when present.
ifeq ($(origin LABKIT_DATA), undefined)
ifneq ($(wildcard $(SHARED)/README.md),)
export LABKIT_DATA := $(SHARED)
endif
endif
export MPLBACKEND := Agg
export PYVISTA_OFF_SCREEN := true

.PHONY: setup reproduce reproduce-quick sweeps test test-fast coverage golden lint lab clean

setup:
	@bash scripts/setup.sh

## the main job: execute every notebook on the simulated rig, figures into reports/
reproduce: setup
	$(PY) -m labkit reproduce

reproduce-quick: setup
	$(PY) -m labkit reproduce --quick

## the notebooks with their studies over 10 seeds (95 % intervals), and docs/results.md's table
sweeps: setup
	$(PY) -m labkit reproduce --seeds 10
	$(PY) -m labkit headline reports/figures --readme docs/results.md

## the test suite, ruff included: one pytest-xdist worker per core, a test file's tests on one
## worker (its module fixtures computed once); PYTEST_JOBS=0 runs them in this process
PYTEST_JOBS ?= auto
test: setup lint
	$(PY) -m pytest -q -ra -n $(PYTEST_JOBS) --dist loadfile $(PYTEST_ARGS)

## the unit tests only (no notebooks, experiments, sweeps or real sequences): the edit-test loop
test-fast: setup lint
	$(PY) -m pytest -q -ra -n $(PYTEST_JOBS) --dist loadfile -m "not slow" $(PYTEST_ARGS)

## the whole suite with its time, CPU time and line coverage of labkit/, recorded in
## docs/benchmarks.md (experiments/benchmarks/bench_test_suite.py)
coverage: setup
	$(PY) experiments/benchmarks/bench_test_suite.py --cov --record

## rewrite tests/golden/*.json from this checkout's QUICK runs: a change of numbers on purpose
golden: setup
	$(PY) -m pytest -q tests/test_scans.py tests/depth/test_study.py tests/test_calibration.py \
	    -k "golden or quick_calibration" --refresh-golden

lint: setup
	$(PY) -m ruff check .

lab: setup
	$(VENV)/bin/jupyter lab notebooks/

clean:
	rm -rf reports .pytest_cache .ruff_cache

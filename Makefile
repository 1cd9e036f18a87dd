# The two commands a new user needs: `make demo` and `make test`.
# Each creates .venv if it is missing and installs the project with its test extras.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-all venv bytecode kernels bench fuzz clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# Byte-compile the project once: a run starts hundreds of Python processes (every serve,
# onboard and gcs), and where PYTHONDONTWRITEBYTECODE is set (container images often set it)
# each of them would compile every module from source again. compileall writes the caches
# regardless and only recompiles what changed; Python still reads them with that variable set.
bytecode: $(STAMP)
	$(BIN)/python -m compileall -q -j 0 onboard sim_vehicle gcs benchmarks

# Compile the numba kernels once, in one process, before the parallel suite's workers and their
# SITL processes would all compile the same ones at once (tests/support/warm_kernels.py; about a
# second once they are cached).
kernels: bytecode
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m tests.support.warm_kernels

demo: $(STAMP) bytecode
	$(BIN)/sim_vehicle fly hinf-quat-path1 --processes --plot out/demo --json out/demo/results.json

# `make test` leaves out the tests marked slow: the long wall-clock flights with real clients
# (each capability keeps a shorter test in `make test`); `make test-slow` runs them, `make
# test-all` everything.
# The suite runs on every core it may use and one worker more (pytest-xdist; tests/conftest.py
# counts the affinity mask and a cgroup CPU quota), one test file per worker at a time so that a
# module's SITL fixture starts once; most process-level tests wait on paced simulated time, so
# they overlap well, and the extra worker fills those waits. OPENBLAS_NUM_THREADS=1: numpy's BLAS
# threads would only fight the workers.
PYTEST_WORKERS ?= auto
test: $(STAMP) kernels
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -m "not slow" -n $(PYTEST_WORKERS) --dist loadfile

test-slow: $(STAMP) bytecode
	$(BIN)/python -m pytest -q -m slow

test-all: $(STAMP) bytecode
	$(BIN)/python -m pytest -q

# Every fuzz harness (fuzz/README.md) for FUZZ_S seconds each (or FUZZ_RUNS executions if
# given and reached first), from the committed seed corpora; figures in out/fuzz/summary.json.
# The full run of issue 15: make fuzz FUZZ_S=1800 FUZZ_RUNS=1000000
FUZZ_S ?= 60
FUZZ_RUNS ?=
fuzz: $(STAMP)
	$(BIN)/python fuzz/run.py --seconds $(FUZZ_S) $(if $(FUZZ_RUNS),--runs $(FUZZ_RUNS))

bench: $(STAMP)
	$(BIN)/python benchmarks/physics_speed.py

clean:
	rm -rf $(VENV) out .pytest_cache

# safeacc: set-up and the two main jobs.  Needs only python3 (plus, for test-vcan,
# root with apt-get to install QEMU).  Every target creates .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CYCLES ?=
EXAMPLES := $(wildcard examples/*.toml)
# pytest-xdist workers of test and test-slow (JOBS=1: one process).
JOBS ?= 2

.PHONY: evaluate test test-slow test-vcan mutants ci bench lint clean train learn-study

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench,ray,fast,secoc]'
	touch $(STAMP)

## The main job: the paper's whole evaluation, with the 55 drive cycles the package ships
## (CYCLES=FOLDER for others).
evaluate: $(STAMP)
	$(BIN)/safeacc evaluate --config examples/paper.toml --out results $(if $(CYCLES),--cycles $(CYCLES))

## The learned controller (issue 18): the shipped weights safeacc/control/learned.npz by
## `safeacc train` (seed 0; imitation of the MPC, numpy only), then the held-out study.
train: $(STAMP)
	$(BIN)/safeacc train --out safeacc/control/learned.npz $(if $(wildcard $(CYCLES)),--cycles $(CYCLES))
	$(MAKE) learn-study

## The learned controllers against the MPC and the Hybrid on held-out scenarios.
learn-study: $(STAMP)
	$(BIN)/safeacc learn-study --out results/learn $(if $(wildcard $(CYCLES)),--cycles $(CYCLES))

## The tests: proofs for the default and every example configuration, lint and format
## (ruff), types (mypy: its settings in pyproject.toml), fast tests.
test: $(STAMP)
	$(BIN)/safeacc prove
	for f in $(EXAMPLES); do $(BIN)/safeacc prove --config $$f || exit 1; done
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -m "not slow and not vcan" -q -n $(JOBS)

## Long runs: every property test with the ci profile (1000 examples), every drive
## cycle with instant stops, every obligation on every example configuration.
test-slow: $(STAMP)
	HYPOTHESIS_PROFILE=ci $(BIN)/python -m pytest -m "(slow or hypothesis) and not vcan" -q -n $(JOBS)

## Real SocketCAN tests, inside a QEMU guest with vcan0 (tools/vcan-vm).
test-vcan: $(STAMP)
	command -v qemu-system-x86_64 >/dev/null && command -v busybox >/dev/null || \
	  (apt-get update -qq && apt-get install -y -qq --no-install-recommends qemu-system-x86 busybox-static)
	VCAN_TIMEOUT=$${VCAN_TIMEOUT:-1800} tools/vcan-vm/run-in-vcan-vm.sh \
	  env HYPOTHESIS_STORAGE_DIRECTORY=/tmp/hypothesis \
	  $(CURDIR)/$(BIN)/python -m pytest -m vcan -q -p no:cacheprovider tests/monitor/test_vcan.py

## Mutation testing of the proved functions (tools/mutate.py): each mutant is killed by
## `safeacc prove`, killed by the behaviour checks, equivalent (every trace of a driving
## study byte-identical), or a survivor, which must be listed in tools/mutants_open.toml.
mutants: $(STAMP)
	$(BIN)/python tools/mutate.py --workers 2 --out results/mutants

## What CI runs on every submission (.ci/run).
ci: test test-slow test-vcan mutants

## Benchmarks (figures in the README), from the repository root: benchmarks/.
## The campaign benchmark runs CAMPAIGN_N random Hybrid scenarios (about an hour on 2
## cores for the default million; `make bench CAMPAIGN_N=20000` for a quick one).
CAMPAIGN_N ?= 1000000
bench: $(STAMP)
	mkdir -p results/bench
	$(BIN)/python -m benchmarks.controllers --json results/bench/controllers.json
	$(BIN)/python -m benchmarks.monitor_latency
	$(BIN)/python -m benchmarks.batch --json results/bench/batch.json
	$(BIN)/python -m benchmarks.vec_env --json results/bench/vec_env.json
	$(BIN)/python -m benchmarks.start --json results/bench/start.json
	$(BIN)/python -m benchmarks.readme --dir results/bench
	$(BIN)/python -m benchmarks.robustness
	$(BIN)/python -m benchmarks.campaign --n $(CAMPAIGN_N)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis .ruff_cache

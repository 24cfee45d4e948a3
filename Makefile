# Two entry points for users: `make demo` and `make test`. Both set up everything they need.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out
FMU := build/RobotPlant.fmu
# What the FMU is built from: a change to any of these (and only these) rebuilds it.
FMU_INPUTS := $(wildcard fmu_plant/*.py fmu_plant/native/*.c fmu_plant/native/fmi2/*.h)

.PHONY: setup fmu demo test test-host test-vcan lint bench bench-long bench-vcan paper clean

$(VENV)/.installed: pyproject.toml tools/ensure-system-deps.sh
	@tools/ensure-system-deps.sh "$(PYTHON)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $@

setup: $(VENV)/.installed

$(FMU): $(FMU_INPUTS) | $(VENV)/.installed
	$(VENV)/bin/fmu-plant build -o build

fmu: $(FMU)

demo: fmu
	$(VENV)/bin/robot-hil run --preset paper-circle --bus inprocess --clock lockstep --fmu $(FMU) --out $(OUT)/demo

# Linters and layer contracts, then the host suite, then the vcan suite (natively where vcan0 exists,
# else in a virtme-ng VM).
test: lint test-host test-vcan

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports --no-logo

test-host: fmu
	$(VENV)/bin/pytest -m "not vcan" -p no:cacheprovider

test-vcan: fmu
	tools/run-vcan-suite.sh

bench: fmu
	$(PY) -m bench

# Max RSS of a 1,000 s and a 10,000 s lockstep HIL run (flat memory; about 20 minutes).
bench-long: fmu
	$(PY) -m bench.bench_hil --long

# The HIL's per-cycle cost over vcan against a bare python-can echo, where vcan0 is (natively or in the VM).
bench-vcan: fmu
	tools/vcan-exec.sh $(CURDIR)/$(PY) -m bench.bench_hil --vcan

paper: setup
	$(VENV)/bin/robot-sim paper --out docs/paper

clean:
	rm -rf build $(OUT) .pytest_cache

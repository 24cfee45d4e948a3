# Two entry points for users: `make demo` and `make test`. Both set up everything they need.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out
FMU := build/RobotPlant.fmu

.PHONY: setup fmu demo test test-host test-vcan bench bench-vcan paper clean

$(VENV)/.installed: pyproject.toml
	@tools/ensure-system-deps.sh "$(PYTHON)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $@

setup: $(VENV)/.installed

$(FMU): setup $(wildcard fmu_plant/*.py fmu_plant/native/*.c fmu_plant/native/fmi2/*.h)
	$(VENV)/bin/fmu-plant build -o build

fmu: $(FMU)

demo: fmu
	$(VENV)/bin/robot-hil run --preset paper-circle --bus virtual --clock lockstep --fmu $(FMU) --out $(OUT)/demo

# Host suite first, then the vcan suite (natively where vcan0 exists, else in a virtme-ng VM).
test: test-host test-vcan

test-host: fmu
	$(PY) -m pytest -m "not vcan" -p no:cacheprovider

test-vcan: fmu
	tools/run-vcan-suite.sh

bench: fmu
	$(PY) -m bench

# The HIL's per-cycle cost over vcan against a bare python-can echo, where vcan0 is (natively or in the VM).
bench-vcan: fmu
	tools/vcan-exec.sh $(CURDIR)/$(PY) -m bench.bench_hil --vcan

paper: setup
	$(VENV)/bin/controller-service paper --out docs/paper

clean:
	rm -rf build $(OUT) .pytest_cache

# Two entry points for users: `make demo` and `make test`. Both set up everything they need.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
OUT ?= out
FMU := build/RobotPlant.fmu
# What the FMU is built from: a change to any of these (and only these) rebuilds it.
FMU_INPUTS := $(wildcard fmu_plant/*.py fmu_plant/native/*.c fmu_plant/native/fmi2/*.h)
# The controller FMU and the SSP package: the law, the service's odometry, the co-simulation package.
SSP := build/RobotClosedLoop.ssp
SSP_INPUTS := $(wildcard controller_service/law/*.py controller_service/service/odometry.py robot_cosim/*.py robot_sim/scenario.py)

.PHONY: setup fmu cosim demo test test-host test-vcan lint bench bench-long bench-vcan soak soak-load soak-vcan paper clean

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

# RobotController.fmu and RobotClosedLoop.ssp (paper circle) next to the plant FMU.
$(SSP): $(FMU) $(SSP_INPUTS) $(FMU_INPUTS) | $(VENV)/.installed
	$(VENV)/bin/robot-cosim build -o build --plant $(FMU)

cosim: $(SSP)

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

test-host: fmu cosim
	$(VENV)/bin/pytest -m "not vcan" -p no:cacheprovider

test-vcan: fmu
	tools/run-vcan-suite.sh

bench: fmu cosim
	$(PY) -m bench

# Max RSS of a 1,000 s and a 10,000 s lockstep HIL run (flat memory; about 20 minutes).
bench-long: fmu
	$(PY) -m bench.bench_hil --long

# The HIL's per-cycle cost over vcan against a bare python-can echo, where vcan0 is (natively or in the VM).
bench-vcan: fmu
	tools/vcan-exec.sh $(CURDIR)/$(PY) -m bench.bench_hil --vcan

# The real-time soak (not part of `make test`: it needs wall time): SOAK_S of the closed loop on
# the wall clock, a report line every minute, exit 1 unless it converged and stayed converged
# (docs/adaptation.md). The rig's default pose, the protocol's 100 Hz with odometry between frames: two
# 10-minute soaks on 2026-12-24 peaked at 0.0019 and 0.0020 after the first minute (the hour-long soaks
# before ran the 1 kHz pose: add --pose-every-n-cycles 1).
# soak-vcan: over vcan0 in the VM (or natively), shorter, the small robot's
# slow circle at 100 Hz (the software-emulated VM cannot hold 1 kHz in real time).
# soak-load: SOAK_LOAD_S of the soak under a repeatable CPU load (tools/with-cpu-load.sh: three busy
# loops for 10 s every minute), a report every 30 s; what found the reference paused behind a
# coasting robot after incomplete sets (2026-12-25, docs/adaptation.md).
SOAK_S ?= 3600
SOAK_VCAN_S ?= 600
SOAK_LOAD_S ?= 300
soak: fmu
	$(VENV)/bin/robot-hil soak --bus virtual --duration-s $(SOAK_S) --fmu $(FMU) --out $(OUT)/soak

soak-load: fmu
	tools/with-cpu-load.sh $(VENV)/bin/robot-hil soak --bus virtual --duration-s $(SOAK_LOAD_S) --interval-s 30 \
		--fmu $(FMU) --out $(OUT)/soak-load

soak-vcan: fmu
	tools/vcan-exec.sh $(CURDIR)/$(VENV)/bin/python -m robot_hil.cli soak -i socketcan -c vcan0 \
		--preset slow-circle --control-rate-hz 100 --duration-s $(SOAK_VCAN_S) \
		--fmu $(CURDIR)/$(FMU) --out $(CURDIR)/$(OUT)/soak-vcan

paper: setup
	$(VENV)/bin/robot-sim paper --out docs/paper

clean:
	rm -rf build $(OUT) .pytest_cache

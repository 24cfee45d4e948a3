"""The binary hosts any pythonfmu Fmi2Slave: a small slave with every variable type, built with add_runtime."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Error

from fmu_plant.build import add_runtime, write_fmu

SLAVE = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String


class Counter(Fmi2Slave):
    """Integrates its input; counts its steps; echoes a string parameter."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.gain = 2.0
        self.steps = 0
        self.enabled = True
        self.label = "start"
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Integer("steps", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("enabled", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(String("label", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        if self.enabled:
            self.y += self.gain * self.u * step_size
        self.steps += 1
        return True
'''
VR = {"u": 0, "y": 1, "gain": 2, "steps": 3, "enabled": 4, "label": 5}


@pytest.fixture(scope="module")
def counter_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("counter")
    (tmp / "counter_slave.py").write_text(SLAVE)
    raw = tmp / "raw"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pythonfmu",
            "build",
            "-f",
            str(tmp / "counter_slave.py"),
            "-d",
            str(raw),
            "--handle-state",
            "--serialize-state",
        ],
        check=True,
        cwd=tmp,
        capture_output=True,
    )
    with zipfile.ZipFile(raw / "Counter.fmu") as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    target = tmp / "Counter.fmu"
    write_fmu(target, add_runtime(entries, "Counter", tmp / "work"))
    return target


def test_every_variable_type_through_the_binary(counter_fmu: Path, tmp_path: Path) -> None:
    md = read_model_description(str(counter_fmu))
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=extract(str(counter_fmu), str(tmp_path)), modelIdentifier="Counter", instanceName="counter"
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([VR["gain"]], [3.0])
    fmu.setString([VR["label"]], ["grüß"])
    fmu.exitInitializationMode()
    for k in range(10):
        fmu.setReal([VR["u"]], [1.0])
        fmu.doStep(k * 0.1, 0.1)
    assert fmu.getReal([VR["y"]]) == pytest.approx([3.0])
    assert fmu.getInteger([VR["steps"]]) == [10]
    assert fmu.getBoolean([VR["enabled"]]) == [True]
    assert fmu.getString([VR["label"]]) == ["grüß".encode()]
    state = fmu.getFMUstate()
    fmu.setBoolean([VR["enabled"]], [False])  # tunable: may be set in step mode
    fmu.doStep(1.0, 0.1)
    assert fmu.getReal([VR["y"]]) == pytest.approx([3.0]) and fmu.getInteger([VR["steps"]]) == [11]
    with pytest.raises(FMICallException) as info:
        fmu.setReal([VR["gain"]], [5.0])  # fixed: not after initialization
    assert info.value.status == fmi2Error
    with pytest.raises(FMICallException):
        fmu.setInteger([VR["steps"]], [0])  # an output
    with pytest.raises(FMICallException):
        fmu.setReal([VR["steps"]], [0.0])  # an Integer, not a Real
    blob = fmu.serializeFMUstate(state)
    fmu.freeFMUstate(state)
    restored = fmu.deSerializeFMUstate(blob)
    fmu.setFMUstate(restored)
    fmu.freeFMUstate(restored)
    assert fmu.getInteger([VR["steps"]]) == [10] and fmu.getBoolean([VR["enabled"]]) == [True]
    fmu.terminate()
    fmu.freeInstance()


def test_the_generic_fmu_carries_its_own_configuration(counter_fmu: Path) -> None:
    with zipfile.ZipFile(counter_fmu) as z:
        cfg = z.read("resources/fmi2python.cfg").decode()
        names = set(z.namelist())
    assert "module = counter_slave" in cfg and "class = Counter" in cfg
    assert {"binaries/linux64/Counter.so", "resources/python3.11-stdlib.zip"} <= names

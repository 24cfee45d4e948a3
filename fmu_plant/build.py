"""Build RobotPlant.fmu: pythonfmu packaging, then the project's own binary and a modelDescription up to standard.

The same steps build any of the project's pythonfmu FMUs from an :class:`FmuSpec` (the lab's
``RobotController.fmu`` too); :data:`PLANT` is the plant's.

pythonfmu 0.7 writes variables without units, bounds or types and a ModelStructure without
InitialUnknowns, and its linux64 binary needs a shared CPython on the importing machine and has
defects that crash or mislead the host. :func:`build_fmu` keeps pythonfmu's packaging (slave
script, ``resources/``, the win64 binary) and replaces the rest:

* ``binaries/linux64/RobotPlant.so`` is :mod:`fmu_plant.embedded`'s generic FMI 2.0 binary with
  CPython embedded statically; ``resources/`` gets the standard-library zip it runs on and its
  ``fmi2python.cfg`` (see :func:`add_runtime`, which does this for any pythonfmu FMU);
* modelDescription.xml gets UnitDefinitions, TypeDefinitions, a unit, declared type and bounds
  on every physical variable, and a complete ModelStructure (Outputs and InitialUnknowns with
  their dependencies), all derived from the interface table (:data:`fmu_plant.interface.VARIABLES`
  for the plant);
* the GUID is derived from the content (so the same sources give the same FMU, byte for byte),
  and every zip entry gets a fixed date and mode 0644 (0755 for binaries).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.embedded import (
    CONFIG_NAME,
    EmbeddedPython,
    MissingPrerequisite,
    c_compiler,
    compile_binary,
    config_text,
    content_digest,
    stdlib_modules,
    stdlib_zip,
    zip_entry,
)
from fmu_plant.interface import QUANTITY_UNITS, VARIABLES

MODEL_IDENTIFIER = "RobotPlant"
DISTRIBUTION = "robot-adaptive-tracking"
"""The distribution whose version (pyproject.toml, the one place it is written) the FMU carries."""
PACKAGE_DIR = Path(__file__).resolve().parent
SLAVE_SCRIPT = PACKAGE_DIR / "robot_plant_slave.py"
SHIPPED_MODULES = ("__init__.py", "model.py", "interface.py")
"""The fmu_plant modules the slave imports (standard library only), shipped in resources/fmu_plant/."""

LINUX_BINARY = f"binaries/linux64/{MODEL_IDENTIFIER}.so"
GUID_NAMESPACE = uuid.UUID("6f1d6c1e-3c55-4d0b-9a51-0c6e2b1d7f42")
"""Namespace of the content-derived GUIDs (uuid5 of the content's SHA-256)."""


@dataclass(frozen=True)
class FmuSpec:
    """What one FMU is built from.

    ``resources`` lists, per Python package shipped in resources/, the package's source directory
    and its module paths relative to it (only those are shipped). ``variables`` is the interface
    table in value-reference order: objects with ``name``, ``causality``, ``quantity``, ``unit``,
    ``min``, ``max``, ``is_integer``, ``start`` and ``depends_on`` as
    :class:`fmu_plant.interface.FmuVariable`, and optionally ``feedthrough`` (the inputs an output
    depends on directly, ModelStructure/Outputs). ``generated`` adds files written by the build
    (path under resources/, text), e.g. a package ``__init__.py`` that exposes only shipped modules.
    """

    model_identifier: str
    slave_script: Path
    resources: tuple[tuple[Path, tuple[str, ...]], ...]
    variables: Sequence[Any]
    quantity_units: Mapping[str, str]
    generated: tuple[tuple[str, str], ...] = ()


PLANT = FmuSpec(MODEL_IDENTIFIER, SLAVE_SCRIPT, ((PACKAGE_DIR, SHIPPED_MODULES),), VARIABLES, QUANTITY_UNITS)

# SI base-unit exponents of each unit (FMI 2.0 BaseUnit attributes).
_BASE_UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "Hz": {"s": -1},
    "s": {"s": 1},
}


def check_prerequisites() -> None:
    """Raise MissingPrerequisite, naming what to install, unless pythonfmu (the ``[fmu]`` extra), a C
    compiler and Debian's static CPython are here: before anything is built, not halfway."""
    if importlib.util.find_spec("pythonfmu") is None:
        raise MissingPrerequisite("building the FMU needs pythonfmu: pip install 'robot-adaptive-tracking[fmu]'")
    c_compiler()
    EmbeddedPython.find()


def build_fmu(out_dir: Path, spec: FmuSpec = PLANT) -> Path:
    """Write ``out_dir/<model identifier>.fmu`` (RobotPlant.fmu by default; creating ``out_dir``) and
    return its path. Raises MissingPrerequisite first where a build tool is not installed."""
    check_prerequisites()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{spec.model_identifier}.fmu"
    with tempfile.TemporaryDirectory(prefix="fmu_plant_") as tmp:
        tmp_dir = Path(tmp)
        stage = tmp_dir / "stage"
        stage.mkdir()
        shutil.copy2(spec.slave_script, stage)
        for package_dir, modules in spec.resources:
            for name in modules:
                (stage / package_dir.name / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(package_dir / name, stage / package_dir.name / name)
        for name, text in spec.generated:
            (stage / name).parent.mkdir(parents=True, exist_ok=True)
            (stage / name).write_text(text)
        packages = sorted({package_dir.name for package_dir, _ in spec.resources} | {Path(n).parts[0] for n, _ in spec.generated})
        raw = tmp_dir / f"{spec.model_identifier}.fmu"
        # A separate process: pythonfmu's builder imports the script and edits sys.path, and a
        # process that has loaded a pythonfmu FMU may have the FMU's (binary-less) pythonfmu copy imported.
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pythonfmu",
                "build",
                "-f",
                str(stage / spec.slave_script.name),
                "-d",
                str(raw),
                "--handle-state",
                "--serialize-state",
                *(str(stage / package) for package in packages),
            ],
            check=True,
            cwd=tmp_dir,
            capture_output=True,
            text=True,
        )
        with zipfile.ZipFile(raw) as src:
            entries = {info.filename: src.read(info) for info in src.infolist() if not info.is_dir()}
        description = entries["modelDescription.xml"]
        entries["modelDescription.xml"] = improve_model_description(description, spec.variables, spec.quantity_units)
        entries = add_runtime(entries, spec.model_identifier, tmp_dir)
        partial = target.with_suffix(".fmu.part")
        write_fmu(partial, entries)
    os.replace(partial, target)
    return target


def add_runtime(entries: dict[str, bytes], class_name: str, work_dir: Path) -> dict[str, bytes]:
    """Make a pythonfmu FMU (its entries, name -> bytes) need no Python on the importing machine.

    ``class_name`` is the Fmi2Slave subclass in the module named by ``resources/slavemodule.txt``;
    ``work_dir`` an empty scratch directory. Adds the embedded-CPython linux64 binary,
    the standard-library zip and ``resources/fmi2python.cfg``, and gives the modelDescription a
    GUID derived from all of it.
    """
    python = EmbeddedPython.find()
    work_dir.mkdir(parents=True, exist_ok=True)
    model_identifier = re.search(rb'modelIdentifier="([^"]+)"', entries["modelDescription.xml"])
    if model_identifier is None:
        raise RuntimeError("modelDescription.xml has no CoSimulation modelIdentifier")
    binary = f"binaries/linux64/{model_identifier.group(1).decode()}.so"
    module = entries["resources/slavemodule.txt"].decode().strip()
    entries = dict(entries)
    entries[binary] = compile_binary(python, work_dir / "fmi2_python_slave.so").read_bytes()
    resources = work_dir / "resources"
    for name, data in entries.items():
        if name.startswith("resources/") and name.endswith(".py"):
            (work_dir / name).parent.mkdir(parents=True, exist_ok=True)
            (work_dir / name).write_bytes(data)
    entries[f"resources/{python.zip_name}"] = stdlib_zip(python, stdlib_modules(python, resources, module))
    description = _standalone_description(entries["modelDescription.xml"])
    digest = content_digest(entries | {"modelDescription.xml": _with_guid(description, "")})
    guid = str(uuid.uuid5(GUID_NAMESPACE, digest))
    entries["modelDescription.xml"] = _with_guid(description, guid)
    entries[f"resources/{CONFIG_NAME}"] = config_text(module, class_name, guid, python).encode()
    return entries


def write_fmu(path: Path, entries: dict[str, bytes]) -> None:
    """The FMU archive: entries in name order, fixed dates, sane modes (reproducible bytes)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for name in sorted(entries):
            dst.writestr(*zip_entry(name, entries[name]))


def _standalone_description(xml: bytes) -> bytes:
    """The binary needs no execution tool, and the file carries no build time (reproducible)."""
    xml = re.sub(rb'\s+generationDateAndTime="[^"]*"', b"", xml)
    return xml.replace(b'needsExecutionTool="true"', b'needsExecutionTool="false"')


def _with_guid(xml: bytes, guid: str) -> bytes:
    out, n = re.subn(rb'\bguid="[^"]*"', f'guid="{guid}"'.encode(), xml, count=1)
    if n != 1:
        raise RuntimeError("modelDescription.xml has no guid attribute")
    return out


def _fmt(value: float) -> str:
    """xs:double lexical form (INF, not Python's inf)."""
    if value == float("inf"):
        return "INF"
    if value == float("-inf"):
        return "-INF"
    return repr(float(value))


def improve_model_description(
    xml: bytes, variables: Sequence[Any] = VARIABLES, quantity_units: Mapping[str, str] = QUANTITY_UNITS
) -> bytes:
    """Add units, types, bounds and a complete ModelStructure to pythonfmu's modelDescription.xml.

    Raises RuntimeError if pythonfmu's variables do not match ``variables`` by name and value
    reference (the binary addresses variables by value reference, so nothing may be renumbered).
    """
    root = ET.fromstring(xml)
    for element in root.iter():  # drop pythonfmu's pretty-printing so the output indents cleanly
        element.text = element.text if element.text and element.text.strip() else None
        element.tail = None
    scalars = root.findall("ModelVariables/ScalarVariable")
    found = [(sv.get("name"), int(sv.get("valueReference", "-1"))) for sv in scalars]
    expected = [(v.name, i) for i, v in enumerate(variables)]
    if found != expected:
        raise RuntimeError(f"pythonfmu's variables {found} do not match the interface table {expected}")

    version = importlib.metadata.version(DISTRIBUTION)  # written once, in pyproject.toml
    root.set("version", version)
    root.set("generationTool", f"fmu-plant {version} (pythonfmu {importlib.metadata.version('pythonfmu')} slave API)")
    cosim = root.find("CoSimulation")
    if cosim is None:
        raise RuntimeError("pythonfmu's modelDescription.xml has no CoSimulation element")
    insert_at = list(root).index(cosim) + 1
    root.insert(insert_at, _unit_definitions(variables))
    root.insert(insert_at + 1, _type_definitions(variables, quantity_units))

    vr = {v.name: i for i, v in enumerate(variables)}
    for var, sv in zip(variables, scalars):
        typed = sv[0]
        if var.causality == "output":
            sv.set("initial", "calculated")
        if var.quantity is not None:
            typed.set("declaredType", var.quantity)
            typed.set("unit", quantity_units[var.quantity])
        if var.min is not None:
            typed.set("min", _fmt(var.min) if not var.is_integer else str(int(var.min)))
        if var.max is not None:
            typed.set("max", _fmt(var.max) if not var.is_integer else str(int(var.max)))
        if "start" in typed.attrib and isinstance(var.start, float):
            typed.set("start", _fmt(var.start))

    old = root.find("ModelStructure")
    structure = ET.Element("ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for i, var in enumerate(variables):
        if var.causality != "output":
            continue
        # Co-simulation: outputs depend on the inputs they feed through (none for the plant: its outputs are states).
        feedthrough = " ".join(str(j + 1) for j in sorted(vr[name] for name in getattr(var, "feedthrough", ())))
        ET.SubElement(outputs, "Unknown", index=str(i + 1), dependencies=feedthrough)
        deps = " ".join(str(j + 1) for j in sorted(vr[name] for name in var.depends_on))
        ET.SubElement(initial, "Unknown", index=str(i + 1), dependencies=deps)
    if old is not None:
        root.remove(old)
    root.append(structure)
    return parseString(ET.tostring(root, "UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def _unit_definitions(variables: Sequence[Any]) -> ET.Element:
    units = ET.Element("UnitDefinitions")
    for name in sorted({v.unit for v in variables if v.unit is not None}):
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in _BASE_UNITS[name].items()})
    return units


def _type_definitions(variables: Sequence[Any], quantity_units: Mapping[str, str]) -> ET.Element:
    types = ET.Element("TypeDefinitions")
    for quantity in sorted({v.quantity for v in variables if v.quantity is not None}):
        simple = ET.SubElement(types, "SimpleType", name=quantity)
        ET.SubElement(simple, "Real", quantity=quantity, unit=quantity_units[quantity])
    return types

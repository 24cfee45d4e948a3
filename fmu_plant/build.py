"""Build RobotPlant.fmu: pythonfmu packaging, then the modelDescription and binary brought up to standard.

The same steps build any of the project's pythonfmu FMUs from an :class:`FmuSpec` (the lab's
``RobotController.fmu`` too); :data:`PLANT` is the plant's.

pythonfmu 0.7 writes variables without units, bounds or types and a ModelStructure without
InitialUnknowns; its linux64 binary does not declare libpython as a needed library, so a C host
cannot load it without LD_PRELOAD. :func:`build_fmu` fixes both:

* modelDescription.xml gets UnitDefinitions, TypeDefinitions, a unit, declared type and bounds
  on every physical variable, and a complete ModelStructure (Outputs and InitialUnknowns with
  their dependencies), all derived from :data:`fmu_plant.interface.VARIABLES`;
* ``binaries/linux64/RobotPlant.so`` gets ``libpython3.X.so.1.0`` (X = the building Python's
  minor version) as DT_NEEDED, with patchelf.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant.interface import QUANTITY_UNITS, VARIABLES

MODEL_IDENTIFIER = "RobotPlant"
PACKAGE_DIR = Path(__file__).resolve().parent
SLAVE_SCRIPT = PACKAGE_DIR / "robot_plant_slave.py"
SHIPPED_MODULES = ("__init__.py", "model.py", "interface.py")
"""The fmu_plant modules the slave imports (standard library only), shipped in resources/fmu_plant/."""

LINUX_BINARY = f"binaries/linux64/{MODEL_IDENTIFIER}.so"
LIBPYTHON = f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"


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


def build_fmu(out_dir: Path, spec: FmuSpec = PLANT) -> Path:
    """Write ``out_dir/<model identifier>.fmu`` (RobotPlant.fmu by default; creating ``out_dir``) and return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{spec.model_identifier}.fmu"
    linux_binary = f"binaries/linux64/{spec.model_identifier}.so"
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
        binary = tmp_dir / f"{spec.model_identifier}.so"
        with zipfile.ZipFile(raw) as src:
            binary.write_bytes(src.read(linux_binary))
            _add_needed_libpython(binary)
            description = improve_model_description(src.read("modelDescription.xml"), spec.variables, spec.quantity_units)
            partial = target.with_suffix(".fmu.part")
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
                for info in src.infolist():
                    if info.filename == "modelDescription.xml":
                        dst.writestr(info.filename, description)
                    elif info.filename == linux_binary:
                        dst.write(binary, info.filename)
                    else:
                        dst.writestr(info.filename, src.read(info))
    os.replace(partial, target)
    return target


def _patchelf() -> str:
    search = os.pathsep.join([sysconfig.get_path("scripts"), os.environ.get("PATH", "")])
    exe = shutil.which("patchelf", path=search)
    if exe is None:
        raise RuntimeError("patchelf not found: pip install patchelf (a dependency of this project)")
    return exe


def _add_needed_libpython(binary: Path) -> None:
    """Declare libpython3.X.so.1.0 as DT_NEEDED so C hosts resolve the Python C API themselves."""
    exe = _patchelf()
    needed = subprocess.run([exe, "--print-needed", str(binary)], check=True, capture_output=True, text=True)
    if LIBPYTHON not in needed.stdout.split():
        subprocess.run([exe, "--add-needed", LIBPYTHON, str(binary)], check=True)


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

    children = list(root)
    insert_at = children.index(root.find("CoSimulation")) + 1
    root.insert(insert_at, _unit_definitions(variables))
    root.insert(insert_at + 1, _type_definitions(variables, quantity_units))

    vr = {v.name: i for i, v in enumerate(variables)}
    for var, sv in zip(variables, scalars):
        typed = sv[0]
        if var.causality == "output":
            sv.set("initial", "calculated")
        if var.quantity is not None:
            typed.set("declaredType", var.quantity)
            typed.set("unit", var.unit)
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

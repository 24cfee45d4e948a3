"""Fixtures of the FMU tests: its model description, an extracted copy, and the C host."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.model_description import ModelDescription

HERE = Path(__file__).resolve().parent
FMI2_HEADERS = HERE.parents[1] / "fmu_plant" / "native" / "fmi2"


@pytest.fixture(scope="session")
def md(fmu_path: Path) -> ModelDescription:
    return read_model_description(str(fmu_path))


@pytest.fixture(scope="session")
def unzipped(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return Path(extract(str(fmu_path), unzipdir=str(tmp_path_factory.mktemp("unzipped"))))


@pytest.fixture(scope="session")
def c_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/fmu_plant/c_host.c, compiled against the standard's FMI 2.0 headers."""
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "the C-host tests need a C compiler: apt-get install gcc"
    host = tmp_path_factory.mktemp("c_host") / "c_host"
    subprocess.run(
        [
            cc,
            "-Wall",
            "-Wextra",
            "-Werror",
            "-O1",
            f"-I{FMI2_HEADERS}",
            "-o",
            str(host),
            str(HERE / "c_host.c"),
            "-ldl",
            "-lpthread",
            "-lm",
        ],
        check=True,
    )
    return host

"""The FMU's own linux64 binary: a generic FMI 2.0 co-simulation host for a pythonfmu ``Fmi2Slave``.

``native/fmi2_python_slave.c`` is compiled with gcc against Debian's position-independent static
CPython (``libpython3.11-pic.a``, package python3.11-dev), every CPython symbol hidden
(``-fvisibility=hidden``, ``-Wl,--exclude-libs,ALL``), zlib and expat linked statically: the
binary needs only libc and libm. The FMU carries what the interpreter runs, under ``resources/``:

* ``fmi2python.cfg``: ``module``, ``class``, ``guid`` and ``stdlib`` (``key = value`` lines);
* the standard-library subset the slave imports, as a zip (``python3.11-stdlib.zip``), found by
  :mod:`modulefinder` from the slave script, from the same CPython build as the static library;
* the slave module and its packages (pythonfmu's builder puts them there).

Nothing in the binary is specific to the robot plant: :func:`fmu_plant.build.add_runtime` turns
any FMU built by pythonfmu into one that needs no Python (see docs/fmu-binary.md).
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import modulefinder
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

NATIVE_DIR = Path(__file__).resolve().parent / "native"
SOURCE = NATIVE_DIR / "fmi2_python_slave.c"
CONFIG_NAME = "fmi2python.cfg"
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
"""Timestamp of every zip entry: the same sources give the same bytes."""

ALWAYS_IMPORTED = ("encodings", "traceback", "uuid")
"""Imported by the interpreter itself (codecs are looked up by name) and by the binary."""

NOT_SHIPPED = (
    "asyncio",
    "concurrent",
    "ctypes",
    "curses",
    "dbm",
    "multiprocessing",
    "sqlite3",
    "tkinter",
    "distutils",
    "doctest",
    "ensurepip",
    "idlelib",
    "lib2to3",
    "pdb",
    "pydoc",
    "pydoc_data",
    "test",
    "turtle",
    "turtledemo",
    "unittest",
    "venv",
    "webbrowser",
    "xmlrpc",
)
"""Never shipped, nor their imports followed: they need C extensions or an executable that the
embedded interpreter does not have, or are development tools (found by following pythonfmu's
builder and xml.sax's lazy imports, never imported when a slave runs)."""


@dataclass(frozen=True)
class EmbeddedPython:
    """Debian's CPython build that the binary embeds: static library, headers, standard library."""

    version: str
    static_lib: Path
    include_dir: Path
    stdlib_dir: Path

    @property
    def zip_name(self) -> str:
        return f"python{self.version}-stdlib.zip"

    @classmethod
    def find(cls, version: str = f"{sys.version_info.major}.{sys.version_info.minor}") -> EmbeddedPython:
        """Locate Debian's python3.X-dev files; MissingPrerequisite naming the package if absent."""
        stdlib = Path(f"/usr/lib/python{version}")
        libs = sorted(stdlib.glob(f"config-{version}-*/libpython{version}-pic.a"))
        include = Path(f"/usr/include/python{version}")
        if not libs or not (include / "Python.h").exists() or not (stdlib / "os.py").exists():
            raise MissingPrerequisite(
                f"building the FMU's binary needs Debian's static CPython {version} "
                f"(libpython{version}-pic.a, Python.h): apt-get install python{version}-dev "
                "(tools/ensure-system-deps.sh does this)"
            )
        return cls(version, libs[0], include, stdlib)

    def patch_version(self) -> str:
        """The embedded interpreter's full version, e.g. '3.11.2' (from patchlevel.h)."""
        text = (self.include_dir / "patchlevel.h").read_text()
        match = re.search(r'#define PY_VERSION\s+"([^"]+)"', text)
        return match.group(1) if match else self.version


class MissingPrerequisite(RuntimeError):
    """Something the FMU's build needs is not installed; the message says what and how to install it."""


def c_compiler() -> str:
    """The C compiler the binary is built with (gcc, else cc); MissingPrerequisite if there is none."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise MissingPrerequisite("building the FMU's binary needs gcc: apt-get install gcc")
    return cc


def compile_binary(python: EmbeddedPython, out: Path) -> Path:
    """gcc the generic FMI 2.0 binary to ``out`` (a shared object exporting only fmi2*)."""
    cc = c_compiler()
    cmd = [
        cc,
        "-std=gnu11",
        "-O2",
        "-fPIC",
        "-shared",
        "-fvisibility=hidden",
        "-Wall",
        "-Wextra",
        "-Wno-format-truncation",
        "-s",
        f"-ffile-prefix-map={NATIVE_DIR}=.",
        f"-I{NATIVE_DIR}",
        f"-I{python.include_dir}",
        "-o",
        str(out),
        str(SOURCE),
        str(python.static_lib),
        "-Wl,--exclude-libs,ALL",
        "-Wl,-z,nodelete",
        "-Wl,-z,defs",
        "-Wl,--as-needed",
        "-l:libexpat.a",
        "-l:libz.a",
        "-lm",
    ]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"compiling the FMU's binary failed:\n{' '.join(cmd)}\n{run.stderr}")
    return out


def stdlib_modules(python: EmbeddedPython, resources: Path, module: str) -> dict[str, Path]:
    """Standard-library files the slave module in ``resources`` can import: archive name -> file.

    :mod:`modulefinder` follows every import statement (also those inside functions) from the
    module, with the resources directory and the embedded build's standard library on its path.
    """
    finder = modulefinder.ModuleFinder(path=[str(resources), str(python.stdlib_dir)], excludes=list(NOT_SHIPPED))
    script = resources / f"{module}.py"
    finder.run_script(str(script))
    for name in ALWAYS_IMPORTED:
        finder.import_hook(name)
    files: dict[str, Path] = {}
    root = python.stdlib_dir
    for found in finder.modules.values():
        file: str | None = getattr(found, "__file__", None)  # modulefinder.Module; None for built-ins
        if file is None:
            continue
        path = Path(file)
        if path.suffix == ".py" and path.is_relative_to(root) and path.parent.name != "site-packages":
            files[path.relative_to(root).as_posix()] = path
    for path in (root / "encodings").glob("*.py"):  # codecs are looked up by name at run time
        files[path.relative_to(root).as_posix()] = path
    return dict(sorted(files.items()))


def _entry(name: str, mode: int = 0o644) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, ZIP_DATE)
    info.external_attr = (0o100000 | mode) << 16
    info.create_system = 3  # unix, so the mode is read
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


_COMPILE = """
import json, py_compile, sys
for src, dst, name in json.load(sys.stdin):
    py_compile.compile(src, cfile=dst, dfile=name, doraise=True,
                       invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
"""
"""Run in a fresh interpreter: marshal's output depends on the compiling process's state."""


def stdlib_zip(python: EmbeddedPython, files: dict[str, Path]) -> bytes:
    """The zip on the embedded interpreter's sys.path: sources and unchecked-hash bytecode."""
    compile_pyc = _magic_of(python) == importlib.util.MAGIC_NUMBER
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z, tempfile.TemporaryDirectory(prefix="fmu_pyc_") as tmp:
        pycs = {name: Path(tmp) / f"{i}.pyc" for i, name in enumerate(files)}
        if compile_pyc:
            jobs = [(str(files[name]), str(pyc), name) for name, pyc in pycs.items()]
            subprocess.run(
                [sys.executable, "-I", "-c", _COMPILE], input=json.dumps(jobs), text=True, check=True, env={"PYTHONHASHSEED": "0"}
            )
        for name, path in files.items():
            z.writestr(_entry(name), path.read_bytes())
            if compile_pyc:
                z.writestr(_entry(name[:-3] + ".pyc"), pycs[name].read_bytes())
    return buf.getvalue()


def _magic_of(python: EmbeddedPython) -> bytes:
    """Bytecode magic of the embedded build (the same for every 3.X.y release)."""
    text = (python.stdlib_dir / "importlib" / "_bootstrap_external.py").read_text()
    match = re.search(r"^MAGIC_NUMBER = \((\d+)\)\.to_bytes\(2, 'little'\) \+ b'\\r\\n'", text, re.M)
    if match is None:
        return b""
    return int(match.group(1)).to_bytes(2, "little") + b"\r\n"


def config_text(module: str, cls: str, guid: str, python: EmbeddedPython) -> str:
    return (
        "# Read by binaries/linux64: which pythonfmu Fmi2Slave to run, and the interpreter's stdlib.\n"
        f"module = {module}\nclass = {cls}\nguid = {guid}\nstdlib = {python.zip_name}\n"
    )


def content_digest(entries: dict[str, bytes]) -> str:
    """SHA-256 over every entry's name and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(entries):
        h.update(name.encode() + b"\0" + len(entries[name]).to_bytes(8, "little") + entries[name])
    return h.hexdigest()


def zip_entry(name: str, data: bytes) -> tuple[zipfile.ZipInfo, bytes]:
    """An FMU archive entry: fixed date, mode 0755 for binaries and 0644 for everything else.

    A zip inside the FMU (the standard library) is stored as it is: its entries are compressed
    already, and an importer then extracts it by copying.
    """
    info = _entry(name, 0o755 if name.startswith("binaries/") else 0o644)
    if name.endswith(".zip"):
        info.compress_type = zipfile.ZIP_STORED
    return info, data

"""The FMU's own linux64 binary, held to FMI 2.0 by a C host, and where no Python is visible.

Every defect check also runs against pythonfmu's export binary (the one the FMU shipped before),
where it must fail: proof that each check catches the defect it is written for.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import uuid
import zipfile
from importlib.metadata import distribution
from pathlib import Path
from urllib.parse import quote

import pytest
from fmpy.model_description import ModelDescription

from fmu_plant.build import GUID_NAMESPACE, LINUX_BINARY
from fmu_plant.embedded import content_digest
from fmu_plant.interface import VR
from fmu_plant.model import PlantParams, RobotModel

OLD_BINARY = Path(str(distribution("pythonfmu").locate_file("pythonfmu/resources/binaries/linux64/libpythonfmu-export.so")))
"""pythonfmu's binary, located through the distribution (an FMU's embedded pythonfmu copy has none)."""
SHARED_LIBPYTHON = Path("/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0")
"""What pythonfmu's binary needs preloaded (it does not declare it)."""
CHECK_TIMEOUT_S = 300


def model_outputs(steps: int, tau_right: float, tau_left: float, dt_s: float = 1e-3) -> list[float]:
    model = RobotModel(PlantParams())
    for _ in range(steps):
        model.do_step(dt_s, tau_right, tau_left)
    return list(model.output_values())


def run_check(
    host: Path,
    root: Path,
    guid: str,
    check: str,
    *args: str,
    uri: str | None = None,
    env: dict[str, str] | None = None,
    wrapper: tuple[str, ...] = (),
) -> subprocess.CompletedProcess:
    """Run one c_host check on the FMU extracted at ``root``; a clean environment unless ``env``."""
    cmd = [
        *wrapper,
        str(host),
        str(root / LINUX_BINARY),
        guid,
        (root / "resources").as_uri() if uri is None else uri,
        check,
        *args,
    ]
    return subprocess.run(
        cmd, env={"C_HOST_QUIET": "1"} if env is None else env, capture_output=True, text=True, timeout=CHECK_TIMEOUT_S
    )


def passed(run: subprocess.CompletedProcess) -> bool:
    return run.returncode == 0 and run.stdout.startswith("PASS")


def printed_floats(run: subprocess.CompletedProcess) -> list[float]:
    return [float(x) for x in run.stdout.split("\n")[1:] if x]


@pytest.fixture(scope="session")
def old_fmu(unzipped: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same FMU with pythonfmu's binary in place of ours."""
    root = tmp_path_factory.mktemp("old") / "fmu"
    shutil.copytree(unzipped, root)
    shutil.copy2(OLD_BINARY, root / LINUX_BINARY)
    return root


def run_old(host: Path, old_fmu: Path, guid: str, check: str, *args: str, **kw: object) -> subprocess.CompletedProcess:
    return run_check(host, old_fmu, guid, check, *args, env={"C_HOST_QUIET": "1", "LD_PRELOAD": str(SHARED_LIBPYTHON)}, **kw)  # type: ignore[arg-type]


# ---- the defects, one check each ---------------------------------------------------------------

DEFECT_CHECKS = {
    "free-state": (),  # 2: fmi2FreeFMUstate sets *FMUstate = NULL
    "state-reuse": ("100000",),  # 3: fmi2GetFMUstate into an existing state reuses it, flat memory
    "discard": (),  # 4: a discard does not terminate the instance, not after good steps nor reset
    "guid-and-type": (),  # 5: wrong GUID / ModelExchange give NULL with a logged reason
    "refused-calls": (),  # 6: fixed parameter after init, an output, doStep at the wrong time: fmi2Error
    "logger": (),  # 7: declared categories only, never NULL; fmi2SetDebugLogging honoured
    "instantiate-free": ("1000",),  # 10: 1,000 instantiate/free cycles with flat memory
    "step-before-init": (),  # 12: doStep before initialization is an error
}


@pytest.mark.parametrize("check", sorted(DEFECT_CHECKS))
def test_defect_check_passes(c_host: Path, unzipped: Path, md: ModelDescription, check: str) -> None:
    run = run_check(c_host, unzipped, md.guid, check, *DEFECT_CHECKS[check])
    assert passed(run), run.stdout + run.stderr


@pytest.mark.parametrize("check", sorted(DEFECT_CHECKS))
def test_defect_check_fails_with_pythonfmus_binary(c_host: Path, old_fmu: Path, md: ModelDescription, check: str) -> None:
    assert passed(run_old(c_host, old_fmu, md.guid, "run", "10", "1.0", "0.5")), "pythonfmu's binary does not even run"
    run = run_old(c_host, old_fmu, md.guid, check, *DEFECT_CHECKS[check])
    assert not passed(run), run.stdout


def test_states_left_to_fmi2_free_instance_are_freed(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    run = run_check(c_host, unzipped, md.guid, "states-freed-with-instance")
    assert passed(run), run.stdout + run.stderr


# ---- the standard's text, one check each (tests/fmu_plant/c_host.c) -------------------------------

CONFORMANCE_CHECKS = {
    # FMI 2.0, 2.1.8: every state fmi2GetFMUstate returned restores, also serialized: a NaN/inf
    # torque set for the next step, parameters inconsistent while set one by one, or refused
    "state-restores": (),
    # 2.1.6: a step past stopTime is fmi2Error (logged in logStatusError), the state unchanged;
    # rounding of 1e-9 * max(1, |stopTime|) allowed; fmi2SetFMUstate restores it, fmi2Reset clears it
    "stop-time": (),
    # 2.2.4: fmi2SetDebugLogging(on, {"logAll"}) passes every message, off none but errors
    "log-all": (),
    # 2.1.3: a message has its call's status; discards only with logging on; invalid parameters
    # make fmi2ExitInitializationMode fmi2Error (the instance stays in initialization mode)
    "log-status": (),
    # canNotUseMemoryManagementFunctions = "true": allocateMemory = freeMemory = NULL work
    "no-memory-callbacks": (),
}


@pytest.mark.parametrize("check", sorted(CONFORMANCE_CHECKS))
def test_conformance_check_passes(c_host: Path, unzipped: Path, md: ModelDescription, check: str) -> None:
    run = run_check(c_host, unzipped, md.guid, check, *CONFORMANCE_CHECKS[check])
    assert passed(run), run.stdout + run.stderr


SAME_DIRECTORY_FORMS = ("double-slash", "dot-segment", "dot-dot-segment", "escaped-letter", "symbolic-link")


def same_directory_uri(root: Path, form: str, links: Path) -> str:
    """Another spelling of ``root/resources`` (``links``: a directory for a symbolic link to it)."""
    if form == "symbolic-link":
        link = links / "resources-link"
        link.symlink_to(root / "resources", target_is_directory=True)
        return link.as_uri()
    tails = {
        "double-slash": "//resources",
        "dot-segment": "/./resources",
        "dot-dot-segment": "/binaries/../resources",
        "escaped-letter": "/resource%73",
    }
    return "file://" + quote(str(root)) + tails[form]


@pytest.mark.parametrize("form", SAME_DIRECTORY_FORMS)
def test_another_spelling_of_the_resources_directory_instantiates_next_to_the_first(
    c_host: Path, unzipped: Path, md: ModelDescription, tmp_path: Path, form: str
) -> None:
    """canBeInstantiatedOnlyOncePerProcess = false: the directory is compared, not its path string."""
    run = run_check(c_host, unzipped, md.guid, "same-directory", same_directory_uri(unzipped, form, tmp_path))
    assert passed(run), run.stdout + run.stderr


def test_a_copy_in_another_directory_is_left_to_its_own_library(
    c_host: Path, unzipped: Path, md: ModelDescription, tmp_path: Path
) -> None:
    """The library runs one directory's slave: a copy extracted elsewhere is refused, with the reason."""
    other = tmp_path / "copy"
    shutil.copytree(unzipped, other)
    run = run_check(c_host, unzipped, md.guid, "other-directory", (other / "resources").as_uri())
    assert passed(run), run.stdout + run.stderr


def fmu_in(unzipped: Path, parent: Path) -> Path:
    root = parent / "fmü+plus 100%"
    shutil.copytree(unzipped, root)
    return root


def uri_forms(resources: Path) -> dict[str, str]:
    """Valid spellings of the same resources directory (RFC 8089, RFC 3986)."""
    encoded = quote(str(resources))  # /.../fm%C3%BC%2Bplus%20100%25/resources
    return {
        "file-triple-slash": "file://" + encoded,
        "file-single-slash": "file:" + encoded,
        "file-localhost": "file://localhost" + encoded,
        "lowercase-escapes": "file://" + re.sub(r"%[0-9A-F]{2}", lambda m: m.group(0).lower(), encoded),
        "trailing-slash": "file://" + encoded + "/",
        "case-insensitive-scheme-and-host": "FILE://LocalHost" + encoded,
    }


@pytest.mark.parametrize("form", sorted(uri_forms(Path("/x"))))
def test_every_file_uri_form_instantiates(c_host: Path, unzipped: Path, md: ModelDescription, tmp_path: Path, form: str) -> None:
    """1: in a folder named 'fmü+plus 100%', every valid spelling of the resource URI works."""
    root = fmu_in(unzipped, tmp_path)
    run = run_check(c_host, root, md.guid, "run", "100", "1.5", "0.5", uri=uri_forms(root / "resources")[form])
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == model_outputs(100, 1.5, 0.5)


def test_pythonfmus_binary_crashes_on_an_escaped_uri(c_host: Path, old_fmu: Path, md: ModelDescription, tmp_path: Path) -> None:
    root = fmu_in(old_fmu, tmp_path)
    run = run_old(c_host, root, md.guid, "run", "10", "1.5", "0.5", uri=uri_forms(root / "resources")["file-single-slash"])
    assert not passed(run)


@pytest.mark.parametrize(
    "uri",
    [
        "http://example.com/resources",
        "file://otherhost/tmp/resources",
        "file:///tmp/bad%G1escape",
        "file:///tmp/cut%2",
        "file:///tmp/nul%00byte",
        "relative/resources",
        "file:relative/resources",
        "file:///nonexistent/resources",
        "file:///tmp/query?x=1",
        "",
    ],
)
def test_unusable_uri_gives_null_and_a_reason(c_host: Path, unzipped: Path, md: ModelDescription, uri: str) -> None:
    """1: anything that is not a local file URI of the resources directory: NULL, logged, no crash."""
    run = run_check(c_host, unzipped, md.guid, "uri-rejected", uri=uri)
    assert passed(run), run.stdout + run.stderr


CORRUPT_PAYLOADS = {
    "deeply-nested": b"[" * 200_000 + b"]" * 200_000,
    "not-json": b"\xff\xfe garbage",
    "empty": b"",
    "nan-model-state": None,  # derived from a good state below
    "invalid-parameter-after-initialization": None,
    "bool-value": None,
    "string-value": None,
}
"""Payloads no state of this FMU can have (a NaN torque can: it restores, and the step refuses it)."""


def corrupt_payload(name: str, good: dict) -> bytes:
    if CORRUPT_PAYLOADS[name] is not None:
        return CORRUPT_PAYLOADS[name]  # type: ignore[return-value]
    if name == "nan-model-state":
        return json.dumps(good | {"state": [float("nan"), *good["state"][1:]]}).encode()
    values = list(good["values"])
    replace = {
        "invalid-parameter-after-initialization": (VR["m"], -1.0),
        "bool-value": (VR["m"], True),
        "string-value": (VR["m"], "10.0"),
    }
    vr, value = replace[name]
    values[vr] = value
    return json.dumps(good | {"values": values}).encode()


@pytest.fixture(scope="session")
def good_state(c_host: Path, unzipped: Path, md: ModelDescription) -> dict:
    run = subprocess.run(
        [str(c_host), str(unzipped / LINUX_BINARY), md.guid, (unzipped / "resources").as_uri(), "dump-state"],
        capture_output=True,
        check=True,
        env={"C_HOST_QUIET": "1"},
    )
    return json.loads(run.stdout)


@pytest.mark.parametrize("name", sorted(CORRUPT_PAYLOADS))
def test_corrupt_serialized_state_is_an_error(
    c_host: Path, unzipped: Path, md: ModelDescription, good_state: dict, tmp_path: Path, name: str
) -> None:
    """6, 11: validated completely before adoption; fmi2Error (not fmi2Fatal), nothing changes."""
    payload = tmp_path / "payload"
    payload.write_bytes(corrupt_payload(name, good_state))
    run = run_check(c_host, unzipped, md.guid, "corrupt-state", str(payload))
    assert passed(run), run.stdout + run.stderr


@pytest.mark.parametrize("name", ["deeply-nested", "not-json"])
def test_corrupt_state_check_fails_with_pythonfmus_binary(
    c_host: Path, old_fmu: Path, md: ModelDescription, good_state: dict, tmp_path: Path, name: str
) -> None:
    payload = tmp_path / "payload"
    payload.write_bytes(corrupt_payload(name, good_state))
    assert not passed(run_old(c_host, old_fmu, md.guid, "corrupt-state", str(payload)))


# ---- process exit (9) -----------------------------------------------------------------------------


@pytest.mark.slow
def test_exit_is_clean_in_100_of_100_runs(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    failures = [run for run in (run_check(c_host, unzipped, md.guid, "exit") for _ in range(100)) if not passed(run)]
    assert not failures, failures[0].stdout + failures[0].stderr


def valgrind(*args: str) -> tuple[str, ...]:
    exe = shutil.which("valgrind")
    assert exe is not None, "the exit test needs valgrind: apt-get install valgrind (tools/ensure-system-deps.sh)"
    return (exe, "-q", "--error-exitcode=99", *args)


@pytest.mark.slow
def test_exit_is_clean_under_valgrind(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    run = run_check(c_host, unzipped, md.guid, "exit", wrapper=valgrind())
    assert passed(run) and "Invalid" not in run.stderr, run.stderr[-3000:]


@pytest.mark.slow
def test_pythonfmus_binary_reads_freed_memory_at_exit(c_host: Path, old_fmu: Path, md: ModelDescription) -> None:
    run = run_old(c_host, old_fmu, md.guid, "exit", wrapper=valgrind())
    assert run.returncode == 99 and "Invalid read" in run.stderr, run.stderr[-3000:]


# ---- many instances, threads, two copies ------------------------------------------------------------


def test_50_instances_at_once(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    run = run_check(c_host, unzipped, md.guid, "instances", "50")
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == [model_outputs(500, 1.0 + i / 50, 0.5)[0] for i in range(50)]


def test_two_threads_each_with_its_own_instance(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    run = run_check(c_host, unzipped, md.guid, "threads")
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == model_outputs(2000, 1.0, 0.5) + model_outputs(2000, 2.0, 0.5)


def test_threads_that_come_and_go_step_one_instance_with_flat_memory(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    """Each host thread's Python state lives from its first call until the thread ends (a pool that
    replaces its threads): 2,000 threads in turn, 5 steps each, memory flat. Without the state's
    destructor this grows by about 4 kB a thread (8.8 MB here, measured 2026-12-23)."""
    run = run_check(c_host, unzipped, md.guid, "thread-churn", "2000")
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == model_outputs(10_000, 1.0, 0.5)


def test_the_fmu_loaded_from_two_paths(c_host: Path, unzipped: Path, md: ModelDescription, tmp_path: Path) -> None:
    """Two extracted copies in one process: two libraries, two interpreters, both correct."""
    other = tmp_path / "second"
    shutil.copytree(unzipped, other)
    run = run_check(c_host, unzipped, md.guid, "two-copies", str(other / LINUX_BINARY), (other / "resources").as_uri())
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == model_outputs(1000, 1.5, 0.5)


# ---- isolation: nothing from the host's Python ------------------------------------------------------


def test_host_python_environment_is_ignored(c_host: Path, unzipped: Path, md: ModelDescription, tmp_path: Path) -> None:
    """PYTHONHOME used to abort the host (init_fs_encoding); a foreign PYTHONPATH broke instantiation."""
    poison = tmp_path / "poison"
    poison.mkdir()
    for module in ("json", "encodings", "pythonfmu", "uuid", "dataclasses"):
        (poison / f"{module}.py").write_text("raise SystemExit('imported from PYTHONPATH')\n")
    env = {
        "C_HOST_QUIET": "1",
        "PYTHONHOME": "/nonexistent",
        "PYTHONPATH": str(poison),
        "PYTHONSTARTUP": str(poison / "json.py"),
        "PYTHONVERBOSE": "1",
        "PYTHONMALLOC": "debug",
        "PYTHONWARNINGS": "error",
    }
    run = run_check(c_host, unzipped, md.guid, "run", "1000", "1.5", "0.5", env=env)
    assert passed(run), run.stdout + run.stderr
    assert printed_floats(run) == model_outputs(1000, 1.5, 0.5)


def _python_locations() -> tuple[list[str], list[str]]:
    """Directories and files holding a Python installation or libpython on this machine."""
    dirs = {
        sys.prefix,
        sys.base_prefix,
        *(str(p) for p in Path("/usr/lib").glob("python3*")),
        *(str(p) for p in Path("/usr/local/lib").glob("python3*")),
        "/root/.pyenv",
        "/opt",
    }
    files = set()
    for pattern in (
        "/usr/lib/x86_64-linux-gnu/libpython3*",
        "/usr/local/lib/libpython3*",
        "/usr/bin/python3*",
        "/usr/local/bin/python3*",
        "/lib/x86_64-linux-gnu/libpython3*",
    ):
        files |= {os.path.realpath(p) for p in map(str, Path("/").glob(pattern.lstrip("/"))) if os.path.isfile(p)}
    real = {os.path.realpath(d) for d in dirs if os.path.isdir(d)}
    outer = sorted(d for d in real if not any(d != o and Path(d).is_relative_to(o) for o in real))
    return outer, sorted(f for f in files if not any(Path(f).is_relative_to(d) for d in outer))


@pytest.mark.skipif(os.geteuid() != 0, reason="mount namespaces need root (CI runs as root)")
def test_steps_bit_identically_where_no_python_is_visible(c_host: Path, unzipped: Path, md: ModelDescription) -> None:
    """unshare -m: every Python installation and libpython hidden, env -i PYTHONHOME=/nonexistent."""
    dirs, files = _python_locations()
    hide = [f"mount -t tmpfs none {d!r}" for d in dirs] + [f"mount --bind /dev/null {f!r}" for f in files]
    check_hidden = [f'[ -z "$(ls -A {d!r})" ] || exit 90' for d in dirs] + [f"[ ! -s {f!r} ] || exit 91" for f in files]
    cmd = [str(c_host), str(unzipped / LINUX_BINARY), md.guid, (unzipped / "resources").as_uri(), "run", "10000", "1.5", "0.5"]
    script = (
        " && ".join(hide)
        + "; "
        + "; ".join(check_hidden)
        + "; exec env -i PYTHONHOME=/nonexistent C_HOST_QUIET=1 "
        + " ".join(f"{c!r}" for c in cmd)
    )
    assert unzipped.resolve().is_relative_to("/tmp") or not any(unzipped.resolve().is_relative_to(d) for d in dirs)
    run = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "sh", "-c", script], capture_output=True, text=True, timeout=CHECK_TIMEOUT_S
    )
    assert passed(run), f"rc {run.returncode}\n{run.stdout}\n{run.stderr}"
    assert printed_floats(run) == model_outputs(10000, 1.5, 0.5)


CTYPES_HOST = r"""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
CB = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
logger = CB(lambda *a: print("log", a[4], file=sys.stderr))
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", CB), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("step_finished", ctypes.c_void_p), ("env", ctypes.c_void_p)]
cb = Callbacks(logger, None, None, None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_void_p,
                                ctypes.c_int, ctypes.c_int]
c = ctypes.c_void_p(lib.fmi2Instantiate(b"py", 1, sys.argv[2].encode(), sys.argv[3].encode(), ctypes.byref(cb), 0, 0))
assert c.value, "instantiate failed"
D, I = ctypes.c_double, ctypes.c_int
lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, I, D, D, I, D]
lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
assert lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == 0
assert lib.fmi2EnterInitializationMode(c) == 0 and lib.fmi2ExitInitializationMode(c) == 0
vr_in = (ctypes.c_uint * 2)(0, 1)
tau = (ctypes.c_double * 2)(1.5, 0.5)
vr_out = (ctypes.c_uint * 11)(*range(2, 13))
out = (ctypes.c_double * 11)()
for k in range(1000):
    assert lib.fmi2SetReal(c, vr_in, 2, tau) == 0
    assert lib.fmi2DoStep(c, k * 1e-3, 1e-3, 1) == 0
assert lib.fmi2GetReal(c, vr_out, 11, out) == 0
import json  # the host's own interpreter is untouched: its modules still import
print(json.dumps(list(out)))
print(sys.version.split()[0], file=sys.stderr)
lib.fmi2FreeInstance(c)
"""


def _pythons() -> list[str]:
    """Every Python on this machine: the test's own (in a fresh process), Debian's python3.11
    (CPython 3.11.2 like the embedded one, so a symbol clash would show) and any other version
    installed (on PATH, pyenv's)."""
    candidates = [sys.executable, *(shutil.which(f"python3.{minor}") for minor in range(6, 15))]
    candidates += map(str, [*Path("/usr/bin").glob("python3.*"), *Path("/root/.pyenv/versions").glob("3.*/bin/python3")])
    found = {os.path.realpath(p) for p in candidates if p and os.path.exists(p)}
    # pyenv's shims are scripts choosing one of these; python3.11-config is no interpreter
    return sorted(p for p in found if re.fullmatch(r"python3\.\d+", Path(p).name) and "/shims/" not in p)


@pytest.mark.parametrize("python", _pythons())
def test_runs_inside_a_python_process_of_any_version(python: str, unzipped: Path, md: ModelDescription) -> None:
    run = subprocess.run(
        [python, "-I", "-c", CTYPES_HOST, str(unzipped / LINUX_BINARY), md.guid, (unzipped / "resources").as_uri()],
        capture_output=True,
        text=True,
        timeout=CHECK_TIMEOUT_S,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == model_outputs(1000, 1.5, 0.5)


# ---- what the binary is -----------------------------------------------------------------------------


@pytest.fixture(scope="session")
def binary_headers(unzipped: Path) -> str:
    return subprocess.run(
        ["objdump", "-p", "-T", str(unzipped / LINUX_BINARY)], capture_output=True, text=True, check=True
    ).stdout


def test_binary_exports_only_fmi2_functions(binary_headers: str) -> None:
    exported = [
        line.split()[-1] for line in binary_headers.splitlines() if re.search(r"\s(DF|DO)\s", line) and "*UND*" not in line
    ]
    assert exported and all(name.startswith("fmi2") for name in exported), exported


def test_binary_needs_only_libc_and_libm(binary_headers: str) -> None:
    needed = re.findall(r"NEEDED\s+(\S+)", binary_headers)
    assert sorted(needed) == ["libc.so.6", "libm.so.6"]
    versions = {tuple(map(int, v.split("."))) for v in re.findall(r"\(GLIBC_([0-9.]+)\)", binary_headers)}
    assert max(versions) <= (2, 35), "README/docs state glibc >= 2.35"


def test_guid_is_derived_from_the_content(fmu_path: Path, md: ModelDescription) -> None:
    with zipfile.ZipFile(fmu_path) as z:
        entries = {name: z.read(name) for name in z.namelist()}
    del entries["resources/fmi2python.cfg"]
    entries["modelDescription.xml"] = entries["modelDescription.xml"].replace(md.guid.encode(), b"")
    assert md.guid == str(uuid.uuid5(GUID_NAMESPACE, content_digest(entries)))


def test_zip_entries_have_fixed_dates_and_sane_modes(fmu_path: Path) -> None:
    with zipfile.ZipFile(fmu_path) as z:
        infos = z.infolist()
    assert [i.filename for i in infos] == sorted(i.filename for i in infos)
    for info in infos:
        mode = info.external_attr >> 16
        assert mode == (0o100755 if info.filename.startswith("binaries/") else 0o100644), (info.filename, oct(mode))
        assert info.date_time == (1980, 1, 1, 0, 0, 0)


@pytest.mark.slow
def test_the_same_sources_give_the_same_fmu(fmu_path: Path, tmp_path: Path) -> None:
    from fmu_plant.build import build_fmu

    assert build_fmu(tmp_path).read_bytes() == fmu_path.read_bytes()

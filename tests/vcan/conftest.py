"""The vcan suite: every test under tests/vcan runs over a real SocketCAN bus.

`tools/run-vcan-suite.sh` runs them (`pytest -m vcan`), natively where the host has vcan0, else inside a
virtme-ng VM. A vcan test never skips: without vcan0 the fixtures below FAIL with the reason.
"""

from __future__ import annotations

import itertools
import os
import shutil
import socket
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

VCAN_DIR = Path(__file__).resolve().parent
CHANNEL = "vcan0"
HOW_TO_RUN = "run the vcan suite with `make test-vcan` (tools/run-vcan-suite.sh), which boots a VM where needed"

BusFactory = Callable[..., can.BusABC]

_private_names = itertools.count()


@pytest.hookimpl(tryfirst=True)  # before pytest's own `-m` selection sees the items
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test collected under tests/vcan with `vcan`."""
    for item in items:
        if VCAN_DIR in item.path.parents:
            item.add_marker(pytest.mark.vcan)


def _bind_problem(channel: str) -> str | None:
    """Why a raw CAN socket cannot be bound to ``channel`` (None when it can)."""
    if not Path("/sys/class/net", channel).exists():
        return f"there is no network interface {channel!r}"
    try:
        with socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
    except (AttributeError, OSError) as error:
        return f"a SocketCAN socket cannot be bound to {channel!r}: {error}"
    return None


@pytest.fixture(scope="session")
def vcan_channel() -> Iterator[str]:
    """The SocketCAN channel of the vcan suite, ``"vcan0"``; fails (never skips) when it is not usable."""
    problem = _bind_problem(CHANNEL)
    if problem is not None:
        pytest.fail(f"vcan suite: {problem}; {HOW_TO_RUN}", pytrace=False)
    yield CHANNEL


@pytest.fixture
def open_bus() -> Iterator[BusFactory]:
    """``open_bus(channel, **kwargs)`` opens a python-can socketcan bus; all are shut down at teardown."""
    buses: list[can.BusABC] = []

    def _open(channel: str, **kwargs: object) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=channel, **kwargs)
        buses.append(bus)
        return bus

    yield _open
    for bus in buses:
        bus.shutdown()


NetAdmin = Callable[..., None]


def _net_admin(tool: str, *args: str) -> None:
    """Run the iproute2 command ``tool ARGS`` (``ip`` or ``tc``); a failure fails the test with its message."""
    path = shutil.which(tool, path="/usr/sbin:/sbin:/usr/bin:/bin")
    if path is None:
        pytest.fail(f"vcan suite: the `{tool}` command (iproute2) is missing", pytrace=False)
    done = subprocess.run([path, *args], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        hint = " (needs CAP_NET_ADMIN: run as root)" if os.geteuid() != 0 else ""
        pytest.fail(f"vcan suite: `{tool} {' '.join(args)}` failed{hint}: {done.stderr.strip()}", pytrace=False)


@pytest.fixture
def net_admin() -> NetAdmin:
    """``net_admin("ip" | "tc", *args)`` runs an iproute2 command and fails the test when it fails."""
    return _net_admin


@pytest.fixture
def private_vcan(vcan_channel: str) -> Iterator[str]:
    """A vcan interface of this test alone (created up, deleted at teardown), for tests that take a link down,
    change its queueing discipline or delete it without disturbing vcan0. Needs CAP_NET_ADMIN (root)."""
    name = f"vct{os.getpid() % 100000}x{next(_private_names)}"
    _net_admin("ip", "link", "add", "dev", name, "type", "vcan")
    try:
        _net_admin("ip", "link", "set", "up", name)
        yield name
    finally:
        if Path("/sys/class/net", name).exists():
            _net_admin("ip", "link", "del", name)

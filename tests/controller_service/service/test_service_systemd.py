"""systemd's notification protocol: which environment is a watchdog, and the datagrams sent."""

from __future__ import annotations

import math
import os
import socket
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from controller_service.service.systemd import MIN_KEEPALIVE_INTERVAL_S, Notifier


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    """A datagram socket where systemd would listen: (its NOTIFY_SOCKET address, the socket)."""
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(2.0)
        yield str(path), sock


@pytest.mark.parametrize(
    ("environ", "watchdog_s"),
    [
        ({}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify"}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "2000000"}, 2.0),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}, 0.5),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4243"}, math.inf),
        ({"WATCHDOG_USEC": "2000000"}, math.inf),  # nowhere to send the pings
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "0"}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "-5"}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "2e6"}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "x"}, math.inf),
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "\u00b2"}, math.inf),  # str.isdigit says yes
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "\u0663" * 6}, math.inf),  # Arabic-Indic digits
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "9" * 400}, math.inf),  # int() of it, then 1e6 overflows
        ({"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "1"}, 1e-6),
    ],
    ids=[
        "none",
        "notify-only",
        "watchdog",
        "this-pid",
        "another-pid",
        "no-socket",
        "zero",
        "negative",
        "float",
        "bad-pid",
        "superscript",
        "arabic-indic",
        "400-digits",
        "one-microsecond",
    ],
)
def test_the_watchdog_is_what_systemd_set_for_this_process(environ: dict[str, str], watchdog_s: float) -> None:
    notifier = Notifier.from_environment(environ, pid=4242)
    assert notifier.address == environ.get("NOTIFY_SOCKET")
    assert notifier.watchdog_s == watchdog_s and notifier.watched == (watchdog_s < math.inf)
    assert notifier.keepalive_interval_s == max(watchdog_s / 2.0, MIN_KEEPALIVE_INTERVAL_S)


def test_a_full_queue_drops_the_line_instead_of_blocking_the_loop(notify_socket: tuple[str, socket.socket]) -> None:
    """A listener that does not read (a busy PID 1): the datagram queue fills, and the next send
    must return (dropped, logged) rather than wait: the loop that sends it controls the robot."""
    address, _ = notify_socket
    notifier = Notifier(address, 1.0)
    sender = threading.Thread(target=lambda: [notifier.keepalive() for _ in range(1000)], daemon=True)
    sender.start()
    sender.join(timeout=30.0)
    assert not sender.is_alive(), "keepalive blocked on a full queue"


def test_state_lines_reach_the_socket(notify_socket: tuple[str, socket.socket]) -> None:
    address, sock = notify_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "1000000"})
    notifier.notify("READY=1")
    notifier.keepalive()
    assert [sock.recv(64), sock.recv(64)] == [b"READY=1", b"WATCHDOG=1"]


def test_an_abstract_socket_is_written_with_a_leading_at() -> None:
    name = f"controller-service-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(2.0)
        Notifier(f"@{name}").notify("STOPPING=1")
        assert sock.recv(64) == b"STOPPING=1"


@pytest.mark.parametrize("address", [None, "/nonexistent/notify", "@" + "x" * 200])
def test_nobody_listening_is_no_error(address: str | None) -> None:
    Notifier(address).notify("READY=1")  # outside systemd, or its socket gone: control goes on


def test_from_environment_reads_this_process_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", "/run/systemd/notify")
    monkeypatch.setenv("WATCHDOG_USEC", "3000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert Notifier.from_environment().watchdog_s == 3.0

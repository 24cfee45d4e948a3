"""The CAN interface's own state from the kernel (rtnetlink), not from frames anyone can send.

Error frames are ordinary frames: any process with a raw CAN socket can send a CAN_ERR_FLAG frame
saying "bus-off" or "restarted". A forged bus-off only stops the robot (fail-safe); a forged
"restarted" must not clear a real bus-off. So a recovery that error frames announce is confirmed
here: ``RTM_GETLINK`` for the interface, whose ``IFLA_LINKINFO`` / ``IFLA_INFO_DATA`` carries
``IFLA_CAN_STATE`` (``linux/can/netlink.h``, ``enum can_state``) for real CAN controllers.
Virtual interfaces (vcan, vxcan) have no controller and no such attribute: there the state is
unknown (None) and the error frames are all there is (docs/deployment.md, threat model).

Standard library only (``socket.AF_NETLINK``); one request and one answer per call, used only
when an error frame announces a recovery, never in the per-frame path.
"""

from __future__ import annotations

import enum
import os
import socket
import struct
from dataclasses import dataclass

# linux/netlink.h, linux/rtnetlink.h, linux/if_link.h, linux/can/netlink.h
NLMSG_ERROR = 2
RTM_NEWLINK = 16
RTM_GETLINK = 18
NLM_F_REQUEST = 0x1
IFLA_IFNAME = 3
IFLA_LINKINFO = 18
IFLA_INFO_KIND = 1
IFLA_INFO_DATA = 2
IFLA_CAN_STATE = 4
NLA_TYPE_MASK = 0x3FFF  # without NLA_F_NESTED / NLA_F_NET_BYTEORDER
_NLMSGHDR = struct.Struct("=IHHII")
_IFINFOMSG = struct.Struct("=BxHiII")
_RTATTR = struct.Struct("=HH")


class CanState(enum.IntEnum):
    """``enum can_state`` of linux/can/netlink.h."""

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1
    ERROR_PASSIVE = 2
    BUS_OFF = 3
    STOPPED = 4
    SLEEPING = 5


@dataclass(frozen=True)
class LinkState:
    """What the kernel says about a network interface: its kind ("can", "vcan", ...) and CAN state
    (None where the interface has no CAN controller, e.g. vcan)."""

    kind: str | None
    can_state: CanState | None


def _align(n: int) -> int:
    return (n + 3) & ~3


def _attributes(data: bytes) -> dict[int, bytes]:
    """The rtattrs in ``data`` by type (the last of each type wins)."""
    out: dict[int, bytes] = {}
    offset = 0
    while offset + _RTATTR.size <= len(data):
        length, kind = _RTATTR.unpack_from(data, offset)
        if length < _RTATTR.size or offset + length > len(data):
            break
        out[kind & NLA_TYPE_MASK] = data[offset + _RTATTR.size : offset + length]
        offset += _align(length)
    return out


def parse_link(message: bytes) -> LinkState:
    """The state in one RTM_NEWLINK payload (after the nlmsghdr): ifinfomsg, then rtattrs."""
    attrs = _attributes(message[_IFINFOMSG.size :])
    info = _attributes(attrs.get(IFLA_LINKINFO, b""))
    kind = info[IFLA_INFO_KIND].rstrip(b"\0").decode("ascii", "replace") if IFLA_INFO_KIND in info else None
    data = _attributes(info.get(IFLA_INFO_DATA, b""))
    raw = data.get(IFLA_CAN_STATE)
    state = None
    if raw is not None and len(raw) >= 4:
        value = struct.unpack_from("=I", raw)[0]
        state = CanState(value) if value in CanState._value2member_map_ else None
    return LinkState(kind, state)


def link_state(ifname: str, timeout_s: float = 0.05) -> LinkState | None:
    """The kernel's view of ``ifname``, or None when it cannot be had (no netlink, no such interface)."""
    name = ifname.encode() + b"\0"
    attr = _RTATTR.pack(_RTATTR.size + len(name), IFLA_IFNAME) + name
    attr += b"\0" * (_align(len(attr)) - len(attr))
    body = _IFINFOMSG.pack(socket.AF_UNSPEC, 0, 0, 0, 0) + attr
    seq = os.getpid() & 0xFFFF
    request = _NLMSGHDR.pack(_NLMSGHDR.size + len(body), RTM_GETLINK, NLM_F_REQUEST, seq, 0) + body
    try:
        with socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, socket.NETLINK_ROUTE) as sock:
            sock.settimeout(timeout_s)
            sock.send(request)
            reply = sock.recv(65536)
    except (OSError, AttributeError):  # AttributeError: a platform without AF_NETLINK
        return None
    offset = 0
    while offset + _NLMSGHDR.size <= len(reply):
        length, kind, _, _, _ = _NLMSGHDR.unpack_from(reply, offset)
        if length < _NLMSGHDR.size:
            break
        payload = reply[offset + _NLMSGHDR.size : offset + length]
        if kind == RTM_NEWLINK:
            return parse_link(payload)
        if kind == NLMSG_ERROR:
            return None
        offset += _align(length)
    return None

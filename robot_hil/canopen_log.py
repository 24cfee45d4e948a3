"""A candump log of a CiA 402 run, read as CANopen with the ``canopen`` library's own decoding.

Each frame is named by the CiA 301 predefined connection set and decoded with the library:
PDOs through the PDO maps of the drives' EDS (``PdoMap`` / ``PdoVariable``, the mapping the
service writes at bring-up), EMCY through ``EmcyError`` (code, register, description), NMT
commands and heartbeats through the library's state tables, SDO by index and sub-index.
``robot-hil canopen-log frames.log`` prints one line per frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import can
import canopen
from canopen.emcy import EMCY_STRUCT, EmcyError
from canopen.nmt import NMT_COMMANDS, NMT_STATES

from can_protocol import CanProtocol
from can_protocol.e2e import MAX_DELTA_COUNTER_LIMIT
from controller_service.service.drives.cia402 import SYNC_ID, shipped_eds

_COMMAND_NAMES = {code: name for name, code in NMT_COMMANDS.items() if name != "RESET"}


@dataclass(frozen=True)
class CanopenFrame:
    """One frame read as CANopen: its service, the node, and the decoded content."""

    timestamp: float
    service: str
    node: int | None
    content: str

    def __str__(self) -> str:
        node = f" node {self.node}" if self.node is not None else ""
        return f"({self.timestamp:.6f}) {self.service}{node}: {self.content}"


class CanopenReader:
    """Reads frames of the CiA 402 drives ``node_ids`` (object dictionary from ``eds``)."""

    def __init__(self, node_ids: Iterable[int] = (1, 2), eds: str | None = None, protocol: CanProtocol | None = None) -> None:
        self._native = (protocol or CanProtocol()).receiver(MAX_DELTA_COUNTER_LIMIT)
        self.nodes: dict[int, canopen.RemoteNode] = {}
        network = canopen.Network()
        for node_id in node_ids:
            node = canopen.RemoteNode(node_id, eds or shipped_eds())
            network.add_node(node)
            node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            self.nodes[node_id] = node

    def read(self, msg: can.Message) -> CanopenFrame:
        can_id, data, t = msg.arbitration_id, bytes(msg.data), msg.timestamp
        if msg.is_error_frame or msg.is_extended_id:
            return CanopenFrame(t, "not CANopen", None, str(msg))
        if can_id == 0x000 and len(data) == 2:
            return CanopenFrame(t, "NMT", data[1] or None, _COMMAND_NAMES.get(data[0], f"command {data[0]:#x}"))
        if can_id == SYNC_ID:
            return CanopenFrame(t, "SYNC", None, f"counter {data[0]}" if data else "")
        function, node_id = can_id & 0x780, can_id & 0x7F
        if function == 0x080 and len(data) == 8:
            code, register, extra = EMCY_STRUCT.unpack(data)
            error = EmcyError(code, register, extra, t)
            return CanopenFrame(t, "EMCY", node_id, f"{code:#06x} {error.get_desc() or ''} register {register:#04x}".strip())
        if function == 0x700 and len(data) == 1:
            state = data[0] & 0x7F
            return CanopenFrame(t, "heartbeat", node_id, "boot-up" if state == 0 else NMT_STATES.get(state, f"{state:#x}"))
        if function in (0x580, 0x600) and len(data) == 8:
            index, sub = int.from_bytes(data[1:3], "little"), data[3]
            name = self._name(node_id, index, sub)
            return CanopenFrame(
                t,
                "SDO " + ("response" if function == 0x580 else "request"),
                node_id,
                f"{index:04X}:{sub:02X} {name} cs {data[0]:#04x} data {data[4:].hex()}",
            )
        node = self.nodes.get(node_id)
        if node is not None:
            for kind, maps in (("TPDO", node.tpdo), ("RPDO", node.rpdo)):
                for number, pdo in (maps.map or {}).items():
                    if pdo.cob_id == can_id and len(data) == pdo.length // 8:
                        pdo.data = bytearray(data)
                        values = ", ".join(f"{var.name}={var.raw}" for var in pdo.map)
                        return CanopenFrame(t, f"{kind}{number}", node_id, values)
        native = self._native.decode(msg)
        if native is not None and native.value is not None:
            return CanopenFrame(t, "project protocol", None, repr(native.value))
        return CanopenFrame(t, "not CANopen", None, f"{can_id:03X}#{data.hex()}")

    def _name(self, node_id: int, index: int, sub: int) -> str:
        node = self.nodes.get(node_id)
        od = node.object_dictionary if node is not None else None
        if od is None or index not in od:
            return "?"
        obj = od[index]
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            return obj.name
        return f"{obj.name}/{obj[sub].name}" if sub in obj else obj.name


def read_log(frames: Iterable[can.Message], node_ids: Iterable[int] = (1, 2), eds: str | None = None) -> Iterator[CanopenFrame]:
    """Every frame of a log (e.g. ``can.LogReader("frames.log")``) read as CANopen; the project's own
    frames on the same bus (pose, controller heartbeat) are named by ``can_protocol``."""
    reader = CanopenReader(node_ids, eds)
    for msg in frames:
        yield reader.read(msg)

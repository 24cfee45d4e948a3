"""Two emulated CiA 402 drives in cyclic synchronous torque, on the ``canopen`` library's LocalNode.

Each drive is a ``canopen.LocalNode`` with the object dictionary of the project's EDS
(``controller_service/service/drives/cia402_drive.eds``): the library's SDO server answers the
master's bring-up, its NMT slave follows NMT commands and produces the heartbeat (0x1017), its
EMCY producer sends the emergencies. The rest is this module's, because the library does not do
it for a LocalNode: the PDO maps are re-read from the object dictionary when the master starts
the node (the master maps them by SDO), the 402 state machine runs on the controlword of each
RPDO (CiA 402-2 device control: the drive state machine), the TPDOs (statusword, velocity actual, position actual) go out on every
SYNC, and the heartbeat consumer (0x1016, written by the master) watches the master: no
heartbeat within the consumer time is a fault (EMCY 0x8130, state FAULT, zero torque).

SYNC: with ``sync_producer`` the emulator is the SYNC producer (each cycle starts with its SYNC,
the lockstep rig); else it answers every SYNC on the bus with its TPDOs, sampled at the latest
cycle (the service produces SYNC). Torque: target torque 0x6071 [per mille of 0x6076] applied
only in OPERATION ENABLED with mode 10 (CST); ``velocity_units_per_rev_s`` converts to 0x606C.
The heartbeat consumer runs on the wall clock, also in lockstep: it watches a process on the
other side of the bus, not the simulation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import canopen

from can_protocol import DriveFault, DriveState, TorqueCommand
from controller_service.service.drives.cia402 import EMCY_HEARTBEAT_LOST, SYNC_ID, drive_state, shipped_eds
from robot_hil.emulated_drives import Applied, EmulatedPair, Frames, limit

EMCY_HEARTBEAT = EMCY_HEARTBEAT_LOST
"""CiA 301 emergency code: life guard or heartbeat error."""
EMCY_DEVICE_HARDWARE = 0x5000
EMCY_OVERCURRENT = 0x2310
"""CiA 402 emergency code: continuous over-current."""
ERROR_REGISTER_GENERIC, ERROR_REGISTER_CURRENT, ERROR_REGISTER_COMMUNICATION = 0x01, 0x02, 0x10
CST = 10
NMT_STATE_CODES = {"OPERATIONAL": 0x05, "STOPPED": 0x04, "PRE-OPERATIONAL": 0x7F}
# Statuswords of the states (CiA 402-2 statusword 0x6041 state bits, bit 9 "remote" set).
STATUSWORD = {
    "SWITCH ON DISABLED": 0x0240,
    "READY TO SWITCH ON": 0x0221,
    "SWITCHED ON": 0x0223,
    "OPERATION ENABLED": 0x0227,
    "QUICK STOP ACTIVE": 0x0207,
    "FAULT": 0x0208,
}


def next_state(state: str, controlword: int, previous: int) -> str:
    """The device's state after a controlword (CiA 402-2 device control commands of the controlword 0x6040)."""
    if state == "FAULT":
        return "SWITCH ON DISABLED" if controlword & 0x80 and not previous & 0x80 else state
    if controlword & 0x80 or not controlword & 0x02:  # fault reset outside FAULT / disable voltage
        return "SWITCH ON DISABLED"
    if not controlword & 0x04:  # quick stop
        return "QUICK STOP ACTIVE" if state == "OPERATION ENABLED" else "SWITCH ON DISABLED"
    command = controlword & 0x0F
    if command == 0x06:
        return "READY TO SWITCH ON" if state != "QUICK STOP ACTIVE" else state
    if command == 0x07:
        return {"READY TO SWITCH ON": "SWITCHED ON", "OPERATION ENABLED": "SWITCHED ON"}.get(state, state)
    if command == 0x0F:
        return "OPERATION ENABLED" if state in ("READY TO SWITCH ON", "SWITCHED ON", "QUICK STOP ACTIVE") else state
    return state


def _mode_display_follows(node: canopen.LocalNode) -> Callable[..., None]:
    """A LocalNode write callback: the mode of operation written to 0x6060 is shown in 0x6061 at once."""

    def on_write(index: int, subindex: int, od: object, data: bytes) -> None:
        if index == 0x6060:
            node.data_store.setdefault(0x6061, {})[0] = bytes(data)

    return on_write


@dataclass
class _Drive:
    node_id: int
    node: canopen.LocalNode
    direction: int
    state: str = "SWITCH ON DISABLED"
    controlword: int = 0
    target_per_mille: int = 0
    mapped: bool = False
    rpdo_fresh: bool = False
    fault_code: int = 0
    heartbeat_s: float = -math.inf
    """Drive time of its latest heartbeat."""
    master_beat_s: float | None = None
    """Wall time of the latest master heartbeat (None before the first)."""

    def od(self, index: int, subindex: int = 0) -> int:
        """An integer object of the drive's dictionary (what the master wrote, else the EDS default)."""
        sdo: Any = self.node.sdo
        return int(sdo[index].raw if subindex == 0 else sdo[index][subindex].raw)


class Cia402Pair(EmulatedPair):
    """The right and left CiA 402 drives (nodes ``node_ids``)."""

    profile = "cia402"
    command_name = "RPDO1"
    feedback_names = frozenset({"TPDO1"})

    def __init__(
        self,
        cmd_timeout_s: float,
        tau_max_Nm: float,
        period_s: float,
        node_ids: tuple[int, int] = (1, 2),
        directions: tuple[int, int] = (1, -1),
        gear_ratio: float = 1.0,
        velocity_units_per_rev_s: float = 60.0,
        sync_producer: bool = True,
        eds: str | None = None,
    ) -> None:
        super().__init__(cmd_timeout_s, tau_max_Nm)
        self.period_s = period_s
        self.gear_ratio = gear_ratio
        self.velocity_units_per_rev_s = velocity_units_per_rev_s
        self.sync_producer = sync_producer
        self.network = canopen.Network()
        self.drives = tuple(
            _Drive(n, self.network.create_node(n, eds or shipped_eds()), direction) for n, direction in zip(node_ids, directions)
        )
        self._routes: dict[int, tuple[_Drive, str]] = {}
        for d in self.drives:
            self._routes[0x200 + d.node_id] = (d, "RPDO1")
            d.node.add_write_callback(_mode_display_follows(d.node))  # type: ignore[no-untyped-call]
            # The heartbeat follows the emulator's clock (simulated time in lockstep), not the
            # library's wall-clock timer that a write of 0x1017 would start.
            d.node._write_callbacks.remove(d.node.nmt.on_write)
        self._sample = (0.0, 0.0, 0.0, 0.0)
        self.consumer_expired_after_s: float | None = None
        """Wall time from the master's last heartbeat to the detection of its loss (None: never lost)."""
        self._pending: Frames = []

    def attach(self, bus: can.BusABC) -> None:
        super().attach(bus)
        self.network.bus = bus
        for d in self.drives:
            d.node.nmt.state = "PRE-OPERATIONAL"  # boot-up message

    def is_command(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self._routes and not msg.is_extended_id and not msg.is_remote_frame

    # -- frames in --------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float) -> str | None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        can_id = msg.arbitration_id
        if can_id == SYNC_ID and not self.sync_producer:
            for kind, frame in self._tpdos():
                self._send_now(kind, frame)
            return None
        if 0x701 <= can_id <= 0x77F:
            for d in self.drives:
                if d.mapped and can_id - 0x700 == self._consumed_master(d):
                    d.master_beat_s = time.monotonic()
            return None
        route = self._routes.get(can_id)
        if route is None:
            self.network.notify(can_id, bytearray(msg.data), msg.timestamp)  # SDO server, NMT slave
            self._after_nmt()
            return None
        d, kind = route
        if not d.mapped or d.node.nmt.state != "OPERATIONAL":
            return None
        rpdo = d.node.rpdo[1]
        if len(msg.data) != rpdo.length // 8:
            self.rejected[f"{kind} wrong length"] += 1
            return None
        self.received[kind] += 1
        rpdo.data = bytearray(msg.data)
        controlword, target = int(rpdo[0].raw), int(rpdo[1].raw)
        new = next_state(d.state, controlword, d.controlword)
        if d.state == "FAULT" and new != "FAULT":
            d.fault_code = 0
            d.node.emcy.reset()
            d.node.set_data(0x1001, 0, b"\x00")
        d.state, d.controlword, d.target_per_mille, d.rpdo_fresh = new, controlword, target, True
        self.command = TorqueCommand(*(self._wheel_torque(x) for x in self.drives))
        if all(x.rpdo_fresh for x in self.drives):
            for x in self.drives:
                x.rpdo_fresh = False
            return "command"
        return None

    def _consumed_master(self, d: _Drive) -> int:
        return d.od(0x1016, 1) >> 16 & 0x7F

    def _after_nmt(self) -> None:
        """A node the master has just started reads the PDO maps the master wrote by SDO."""
        for d in self.drives:
            if d.node.nmt.state == "OPERATIONAL" and not d.mapped:
                d.node.rpdo.read()  # type: ignore[no-untyped-call]
                d.node.tpdo.read()  # type: ignore[no-untyped-call]
                d.mapped = True
            elif d.node.nmt.state != "OPERATIONAL":
                d.mapped = False

    def _wheel_torque(self, d: _Drive) -> float:
        rated_Nm = d.od(0x6076) / 1000.0
        return d.target_per_mille / 1000.0 * rated_Nm * d.direction * self.gear_ratio

    # -- frames out -------------------------------------------------------------------------
    def _send_now(self, kind: str, frame: can.Message) -> None:
        assert self.reply is not None
        try:
            self.reply.send(frame)
            self.sent[kind] += 1
        except can.CanError:
            self.sent[f"{kind} (send failed)"] += 1

    def _tpdos(self) -> Frames:
        w_r, w_l, phi_r, phi_l = self._sample
        frames: Frames = []
        for number in (1, 2):
            for d, w, phi in zip(self.drives, (w_r, w_l), (phi_r, phi_l)):
                if not d.mapped:
                    continue
                tpdo = d.node.tpdo[number]
                if not tpdo.enabled:
                    continue
                rev_per_rad = d.direction * self.gear_ratio / (2.0 * math.pi)
                values = {
                    0x6041: STATUSWORD[d.state],
                    0x606C: round(w * rev_per_rad * self.velocity_units_per_rev_s),
                    0x6064: (round(phi * rev_per_rad * 4096) + (1 << 31)) % (1 << 32) - (1 << 31),
                    0x6077: 0,
                }
                for var in tpdo.map:
                    var.raw = values.get(var.index, 0)
                frame = can.Message(arbitration_id=tpdo.cob_id, is_extended_id=False, data=bytes(tpdo.data))
                frames.append((f"TPDO{number}", frame))
        return frames

    def feedback(
        self, wheel_speed_right_radps: float, wheel_speed_left_radps: float, phi_right_rad: float, phi_left_rad: float
    ) -> Frames:
        self._sample = (wheel_speed_right_radps, wheel_speed_left_radps, phi_right_rad, phi_left_rad)
        if not self.sync_producer:
            return []
        return [("SYNC", can.Message(arbitration_id=SYNC_ID, is_extended_id=False, dlc=0, data=b"")), *self._tpdos()]

    def applied(self, now_s: float) -> Applied:
        flags = 0
        wall = time.monotonic()
        for d in self.drives:
            consumer_ms = d.od(0x1016, 1) & 0xFFFF if d.mapped else 0
            beat = d.master_beat_s
            if consumer_ms and beat is not None and wall - beat > consumer_ms / 1000.0 and d.fault_code != EMCY_HEARTBEAT:
                self.consumer_expired_after_s = wall - beat
                self._fault(d, EMCY_HEARTBEAT, ERROR_REGISTER_GENERIC | ERROR_REGISTER_COMMUNICATION)
            if d.fault_code == EMCY_HEARTBEAT:
                flags |= DriveFault.CMD_TIMEOUT
        enabled = [d.state == "OPERATION ENABLED" and d.od(0x6061) == CST for d in self.drives]
        torques = [self._wheel_torque(d) if on else 0.0 for d, on in zip(self.drives, enabled)]
        if any(d.state == "FAULT" for d in self.drives):
            state = DriveState.FAULT
        else:
            state = DriveState.ENABLED if all(enabled) else DriveState.READY
        return limit(torques[0], torques[1], self.tau_max_Nm, state, flags)

    def _fault(self, d: _Drive, code: int, register: int) -> None:
        d.state, d.fault_code = "FAULT", code
        d.master_beat_s = None  # watch again once the master is back
        d.node.set_data(0x1001, 0, bytes([register]))
        d.node.emcy.send(code, register)
        self.sent["EMCY"] += 1

    def status(self, applied: Applied, changed: bool, periodic: bool, now_s: float) -> Frames:
        """The NMT heartbeat of each drive every 0x1017 ms of drive time (the statusword rides TPDO1)."""
        frames: Frames = []
        for d in self.drives:
            d.node.set_data(0x6041, 0, STATUSWORD[d.state].to_bytes(2, "little"))
            period_s = d.od(0x1017) / 1000.0
            if period_s > 0.0 and now_s - d.heartbeat_s >= period_s - 1e-9:
                d.heartbeat_s = now_s
                state = NMT_STATE_CODES.get(d.node.nmt.state, 0x7F)
                frames.append(
                    ("Heartbeat", can.Message(arbitration_id=0x700 + d.node_id, is_extended_id=False, data=bytes([state])))
                )
        return frames

    def inject_fault(self) -> Frames:
        """The right drive: EMCY 0x2310 (continuous over-current), FAULT (fault reset clears it)."""
        right = self.drives[0]
        if right.state != "FAULT":
            self._fault(right, EMCY_OVERCURRENT, ERROR_REGISTER_GENERIC | ERROR_REGISTER_CURRENT)
        return []

    def on_plant_fault(self) -> Frames:
        for d in self.drives:
            if d.state != "FAULT":
                self._fault(d, EMCY_DEVICE_HARDWARE, ERROR_REGISTER_GENERIC)
        return []


__all__ = ["Cia402Pair", "drive_state", "next_state"]

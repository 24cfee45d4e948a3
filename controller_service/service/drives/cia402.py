"""The ``cia402`` profile: two CiA 402 drives (one node per wheel) in cyclic synchronous torque.

Built on the ``canopen`` library (extra ``[cia402]``; imported only when this profile is
selected): its ``BaseNode402`` nodes, SDO client, PDO maps, EMCY and heartbeat consumers and
the CiA 402 state table (``State402``). The library's receive thread runs only during bring-up;
afterwards the loop hands every frame of the drives to ``Network.notify`` itself, so reception
stays in the loop's one thread.

Bring-up (``start``, CiA 301 NMT and SDO, PDO parameters): NMT pre-operational; producer heartbeat
0x1017 and the heartbeat consumer 0x1016 watching this master; 0x6502 must offer CST (bit 9);
rated torque 0x6076 read (or configured); modes of operation 0x6060 = 10 (CST), checked on 0x6061;
interpolation period 0x60C2 = the control period, exactly (``Cia402Config.interpolation_period``: a
period it cannot carry is refused when the pair is built, and so is an EDS the library cannot read or
that lacks an object used here, ``Cia402Config.eds_objects``); RPDO1 {0x6040 controlword, 0x6071 target
torque} synchronous (transmission type 1), TPDO1 {0x6041 statusword, 0x606C velocity actual} and
TPDO2 {0x6064 position actual} sent on every SYNC (type 1), the other PDOs disabled; NMT start.

Cyclic: SYNC (by this service each control period, or by an external producer); both drives'
TPDO1 after a SYNC make one feedback set; each torque set is one RPDO1 per drive, target torque in
per mille of the rated torque (CiA 402-2, cyclic synchronous torque mode; saturated at int16, i.e.
``tau_max_Nm`` = 32.767 x rated torque x gear ratio) with the controlword that steps the drive's state
machine towards OPERATION ENABLED (``State402.TRANSITIONTABLE``, one transition per cycle), or,
in SAFE_STOP, quick stop then disable voltage. Sets are not ``ready`` until both drives have sent a
heartbeat and both statuswords show OPERATION ENABLED. Health: an EMCY (error code and register in
the detail), the statusword's fault bit, a drive out of NMT OPERATIONAL, its heartbeat older than
``heartbeat_timeout_s`` or none within ``heartbeat_timeout_s`` of the bring-up (the loop's first
turn after ``start``), or not OPERATION ENABLED within ``enable_timeout_s`` of the request (counted
from the same instant after the bring-up). Velocity actual values that scale to a non-finite or
implausible speed are refused. In a recoverable SAFE_STOP the drives
are re-armed ``rearm_after_s`` after the stop, once no EMCY is active but the heartbeat
consumer's (0x8130, which this master caused): fault reset (controlword bit 7, an edge), then the
state machine up again. A fault the drive reports and does not clear (e.g. over-current) is left
for an operator, as on the ODrive.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from importlib import resources

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.profiles.p402 import OperationMode, State402

from can_protocol import EncoderFeedback, FrameReceiver
from can_protocol.messages import ControllerState
from controller_service.law.validation import ValidationError
from controller_service.service.config import Cia402Config
from controller_service.service.drives.base import (
    HEALTHY,
    DriveBringUpError,
    DriveCondition,
    DriveEvent,
    DrivePair,
    localization_event,
)

SYNC_ID = 0x080
BOOT_RETRY_S = 0.1
"""Pause between bring-up attempts while a drive does not answer yet [s] (``boot_timeout_s``)."""
NMT_OPERATIONAL = 0x05
NMT_START = 0x01
"""NMT command specifier: start remote node (the bring-up's last step)."""
CST_SUPPORTED = 0x0200
"""0x6502 bit 9: cyclic synchronous torque mode supported."""
FAULT_RESET = 0x0080
EMCY_HEARTBEAT_LOST = 0x8130
"""CiA 301 emergency code of a heartbeat consumer that lost its producer (here: the drive lost this master)."""
STATUS_FAULT = 0x0008
INT16_MAX = 0x7FFF
"""Largest target torque 0x6071 [per mille of the rated torque], either sign."""
EDS_FIELD = "drive.cia402.eds"


def torque_limit_Nm(rated_Nm: Sequence[float], gear_ratio: float) -> float:
    """The largest wheel torque [N·m] the target torque 0x6071 (int16, per mille of each drive's
    rated torque ``rated_Nm`` [N·m]) carries on every drive: 32.767 x rated x ``gear_ratio``;
    inf while a rated torque is unknown (0)."""
    if not all(rated_Nm):
        return math.inf
    return min(INT16_MAX / 1000.0 * rated * gear_ratio for rated in rated_Nm)


def eds_missing(config: Cia402Config, od: ObjectDictionary) -> list[str]:
    """The objects of ``Cia402Config.eds_objects`` the library's reading ``od`` of the EDS lacks
    (a variable where a record is expected counts as missing)."""
    missing = []
    for index, sub, name in config.eds_objects(od.indices):
        entry = od.indices.get(index)
        if sub is None and not isinstance(entry, ODVariable):
            missing.append(f"0x{index:04X} {name}")
        elif sub is not None and not (isinstance(entry, (ODRecord, ODArray)) and sub in entry):
            missing.append(f"0x{index:04X}:{sub:02X} {name}")
    return missing


def shipped_eds() -> str:
    """Path of the project's generic CST drive EDS."""
    return str(resources.files("controller_service.service.drives").joinpath("cia402_drive.eds"))


def drive_state(statusword: int) -> str:
    """The CiA 402 state the statusword shows (``State402.SW_MASK``)."""
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "NOT READY TO SWITCH ON"


def next_controlword(state: str, target: str, previous: int) -> int:
    """The controlword for one step from ``state`` towards ``target`` (``State402`` transitions).

    Fault reset is the rising edge of bit 7, so after a controlword with it comes one without; it
    is sent only on the way to OPERATION ENABLED (re-arming), never to leave a fault standing still.
    """
    if state == "FAULT":
        if target != "OPERATION ENABLED":
            return State402.CW_DISABLE_VOLTAGE
        return 0x0000 if previous & FAULT_RESET else FAULT_RESET
    if state == target:
        return State402.CW_COMMANDS_CODE.get(target, 0x0000)
    direct = State402.TRANSITIONTABLE.get((state, target))
    if direct is not None:
        return direct
    if target == "SWITCH ON DISABLED" and state == "OPERATION ENABLED":
        return State402.CW_QUICK_STOP  # quick stop first, then disable voltage (transitions 11, 12)
    step = State402.next_state_indirect(state)  # type: ignore[no-untyped-call]
    return State402.TRANSITIONTABLE.get((state, step), previous) if step else previous


class _Tap(can.Listener):
    """Forwards received frames to the frame log; the bring-up's notifier stopping must not close it."""

    def __init__(self, frame_log: Callable[[can.Message], object]) -> None:
        self._frame_log = frame_log

    def on_message_received(self, msg: can.Message) -> None:
        self._frame_log(msg)

    def stop(self) -> None:
        """The frame log is the loop's: it stops it."""


class _LoggedNetwork(canopen.Network):
    """A canopen Network whose sent frames (the bring-up's SDO and NMT) also go to the frame log."""

    frame_log: Callable[[can.Message], object] | None = None

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        if self.frame_log is not None:
            sent = can.Message(
                timestamp=time.time(), arbitration_id=can_id, is_extended_id=can_id > 0x7FF, data=data, is_rx=False
            )
            self.frame_log(sent)


class _Drive:
    """One wheel's CiA 402 node and what the pair knows of it."""

    def __init__(self, wheel: str, node_id: int, node: canopen.BaseNode402, direction: int, gear_ratio: float) -> None:
        self.wheel, self.node_id, self.node = wheel, node_id, node
        self.direction, self.gear_ratio = direction, gear_ratio
        self.rated_Nm = 0.0
        self.statusword = 0
        self.speed: float | None = None
        self.velocity_scale = 0.0
        self.controlword = 0
        self.heartbeat_s = -math.inf

    def name(self) -> str:
        return f"{self.wheel} wheel (node {self.node_id})"


class Cia402Pair(DrivePair):
    profile = "cia402"

    def __init__(self, config: Cia402Config, period_s: float, localization: FrameReceiver) -> None:
        super().__init__()
        self.config = config
        self.period_s = period_s
        self._localization = localization
        self._interpolation = Cia402Config.check_control_period(period_s)
        """0x60C2 sub1 (mantissa) and sub2 (index): mantissa x 10**index s = the control period."""
        eds = config.eds or shipped_eds()
        self.network = _LoggedNetwork()
        wheels = (
            ("right", config.node_id_right, config.direction_right),
            ("left", config.node_id_left, config.direction_left),
        )
        try:
            self._drives = tuple(
                _Drive(wheel, node_id, canopen.BaseNode402(node_id, eds), direction, config.gear_ratio)  # type: ignore[no-untyped-call]
                for wheel, node_id, direction in wheels
            )
        except Exception as error:  # the library's parser raises whatever it meets (configparser, KeyError, ValueError)
            allowed = f"an EDS file the canopen library reads ({type(error).__name__}: {error})"
            raise ValidationError(EDS_FIELD, eds, allowed) from None
        missing = eds_missing(config, self._drives[0].node.object_dictionary)
        if missing:
            allowed = "an EDS file with the objects the cia402 profile uses; missing: " + ", ".join(missing)
            raise ValidationError(EDS_FIELD, eds, allowed)
        for d in self._drives:
            self.network.add_node(d.node)
            d.velocity_scale = d.direction * 2.0 * math.pi / (config.velocity_units_per_rev_s * config.gear_ratio)
        self._own_kinds = {"TPDO1": 0x180, "TPDO2": 0x280, "EMCY": 0x080, "Heartbeat": 0x700}
        """COB-ID bases of what a drive sends (CiA 301 predefined connection set)."""
        self._ids = {base + d.node_id: (d, kind) for d in self._drives for kind, base in self._own_kinds.items()}
        self._started = False
        self._armed = False
        self._armed_s = -math.inf
        self._up_s = math.inf
        """When the bring-up ended (the loop's clock): the first heartbeats are due within ``heartbeat_timeout_s``."""
        self._up_pending = False
        """True from ``start`` until the loop's first turn, which sets ``_up_s`` and ``_armed_s``."""
        self._can_recover = False
        self._rearm_s = math.inf
        self._next_sync_s = math.inf
        self._next_heartbeat_s = math.inf
        self.unpaired = 0
        self.tau_max_Nm = torque_limit_Nm([config.rated_torque_mNm / 1000.0] * 2, config.gear_ratio)

    @property
    def rated_torques_Nm(self) -> tuple[float, float]:
        """Rated torque 0x6076 of the right and left drive [N·m] (0 before bring-up)."""
        right, left = self._drives
        return right.rated_Nm, left.rated_Nm

    # -- bring-up ---------------------------------------------------------------------------
    def start(self, bus: can.BusABC, now: float, frame_log: Callable[[can.Message], object] | None = None) -> None:
        cfg = self.config
        self.network.bus = bus
        self.network.frame_log = frame_log
        listeners = [*self.network.listeners, *([_Tap(frame_log)] if frame_log is not None else [])]
        self.network.notifier = can.Notifier(bus, listeners, 0.05)
        try:
            for d in self._drives:
                self._bring_up_when_booted(d, cfg)
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as error:
            raise DriveBringUpError(f"cia402 bring-up: {error}") from None
        finally:
            self.network.notifier.stop(1.0)
            self.network.notifier = None
        self._after_start(now, None)

    def replay_start(self, logged: Sequence[can.Message], now: float) -> Sequence[can.Message]:
        """The rated torques from the log's SDO upload responses of 0x6076 (or the config), the PDO
        maps as ``start`` writes them, armed; the SYNC and heartbeat timers as after ``start``; the
        bring-up ended at the log's last NMT start of the drives (else at the replay's first turn)."""
        ours = {0, *(d.node_id for d in self._drives)}
        starts = [
            msg.timestamp
            for msg in logged
            if msg.arbitration_id == 0x000 and len(msg.data) == 2 and msg.data[0] == NMT_START and msg.data[1] in ours
        ]
        for d in self._drives:
            d.rated_Nm = self.config.rated_torque_mNm / 1000.0
            for msg in logged:
                data = bytes(msg.data)
                if (
                    msg.arbitration_id == 0x580 + d.node_id
                    and len(data) == 8
                    and data[0] == 0x43
                    and data[1:4] == b"\x76\x60\x00"
                ):
                    d.rated_Nm = d.rated_Nm or int.from_bytes(data[4:8], "little") / 1000.0
            node = d.node
            maps: list[tuple[canopen.pdo.PdoMap, tuple[int, ...]]] = [
                (node.rpdo[1], (0x6040, 0x6071)),
                (node.tpdo[1], (0x6041, 0x606C)),
            ]
            if self.config.position_pdo:
                maps.append((node.tpdo[2], (0x6064,)))
            for pdo, objects in maps:
                pdo.clear()
                for index in objects:
                    pdo.add_variable(index)
                pdo.cob_id, pdo.trans_type, pdo.enabled = pdo.predefined_cob_id, 1, True
                pdo.subscribe()
        self._after_start(now, starts[-1] if starts else None)
        return ()

    def _after_start(self, now: float, up_s: float | None) -> None:
        """Armed, the timers due at ``now``, ``tau_max_Nm`` from the rated torques. ``up_s``: when
        the bring-up ended on the loop's clock; None: at the loop's first turn after this call
        (``start`` blocks for its SDO, seconds while a drive boots, and ``now`` is from before it)."""
        self._started = True
        self._armed = True
        self._up_s = self._armed_s = now if up_s is None else up_s
        self._up_pending = up_s is None
        self._next_heartbeat_s = now
        self._next_sync_s = now if self.config.sync == "service" else math.inf
        self.deadline_s = now
        self.tau_max_Nm = torque_limit_Nm(self.rated_torques_Nm, self.config.gear_ratio)

    def _first_turn(self, now: float) -> None:
        """The loop's first turn after ``start``: the bring-up is over, the first heartbeats and
        OPERATION ENABLED are awaited from ``now``."""
        self._up_s = self._armed_s = now
        self._up_pending = False

    def is_own(self, msg: can.Message) -> bool:
        can_id = msg.arbitration_id
        ours = {d.node_id for d in self._drives}
        own_sync = self.config.sync == "service"
        return not msg.is_extended_id and (
            can_id in (0x000, 0x700 + self.config.master_node_id)
            or (own_sync and can_id == SYNC_ID)
            or can_id - 0x200 in ours
            or can_id - 0x600 in ours
        )

    def torque_values(self, msg: can.Message) -> list[float] | None:
        for d in self._drives:
            rpdo = d.node.rpdo[1]
            if msg.arbitration_id == rpdo.cob_id and not msg.is_extended_id and len(msg.data) == rpdo.length // 8:
                per_mille = int.from_bytes(bytes(msg.data)[2:4], "little", signed=True)
                return [per_mille / 1000.0 * d.rated_Nm * d.direction * d.gear_ratio]
        return None

    def _bring_up_when_booted(self, d: _Drive, cfg: Cia402Config) -> None:
        """``_bring_up``, retried while the drive does not answer at all (it may boot after the
        service: a drive powered with the motors, a slower emulator) for up to ``boot_timeout_s``;
        a drive that answers with an SDO abort is refused at once. Every step is idempotent."""
        give_up_s = time.monotonic() + cfg.boot_timeout_s
        while True:
            try:
                self._bring_up(d, cfg)
                return
            except canopen.SdoCommunicationError:
                if time.monotonic() >= give_up_s:
                    raise
                time.sleep(BOOT_RETRY_S)

    def _bring_up(self, d: _Drive, cfg: Cia402Config) -> None:
        node = d.node
        node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        node.nmt.state = "PRE-OPERATIONAL"
        if not node.sdo[0x6502].raw & CST_SUPPORTED:
            raise DriveBringUpError(f"cia402 {d.name()}: 0x6502 says cyclic synchronous torque is not supported")
        node.sdo[0x1017].raw = round(cfg.drive_heartbeat_period_s * 1000)
        node.sdo[0x1016][1].raw = cfg.master_node_id << 16 | round(cfg.consumer_time_s * 1000)
        rated = cfg.rated_torque_mNm or int(node.sdo[0x6076].raw)
        if rated <= 0:
            raise DriveBringUpError(f"cia402 {d.name()}: rated torque 0x6076 = {rated} mN·m")
        d.rated_Nm = rated / 1000.0
        node.sdo[0x6060].raw = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
        shown = node.sdo[0x6061].raw
        if shown != OperationMode.CYCLIC_SYNCHRONOUS_TORQUE:
            raise DriveBringUpError(f"cia402 {d.name()}: mode of operation display 0x6061 = {shown}, not 10 (CST)")
        node.sdo[0x60C2][1].raw, node.sdo[0x60C2][2].raw = self._interpolation
        self._map(node.rpdo[1], (0x6040, 0x6071))
        self._map(node.tpdo[1], (0x6041, 0x606C))
        position = (2,) if cfg.position_pdo else ()
        if cfg.position_pdo:
            self._map(node.tpdo[2], (0x6064,))
        unused = [node.rpdo[n] for n in (2, 3, 4) if n in node.rpdo]
        unused += [node.tpdo[n] for n in (2, 3, 4) if n in node.tpdo and n not in position]
        for pdo in unused:
            pdo.cob_id, pdo.enabled = pdo.predefined_cob_id, False
            pdo.clear()
            pdo.save()
        node.nmt.state = "OPERATIONAL"

    @staticmethod
    def _map(pdo: canopen.pdo.PdoMap, objects: tuple[int, ...]) -> None:
        pdo.clear()
        for index in objects:
            pdo.add_variable(index)
        pdo.cob_id, pdo.trans_type, pdo.enabled = pdo.predefined_cob_id, 1, True
        pdo.save()

    # -- timers and states ----------------------------------------------------------------
    def poll(self, now: float, state: ControllerState) -> Sequence[can.Message]:
        if self._up_pending:
            self._first_turn(now)
        frames: list[can.Message] = []
        if now >= self._next_sync_s:
            frames.append(can.Message(arbitration_id=SYNC_ID, is_extended_id=False, dlc=0, data=b""))
            self._next_sync_s = max(self._next_sync_s + self.period_s, now)
        if now >= self._next_heartbeat_s:
            frames.append(self._master_heartbeat())
            self._next_heartbeat_s = max(self._next_heartbeat_s + self.config.master_heartbeat_period_s, now)
        if now >= self._rearm_s and state is ControllerState.SAFE_STOP and self._can_recover:
            if self._drive_reported_fault() is None:
                self._armed, self._armed_s, self._rearm_s = True, now, math.inf
            else:  # a fault the drive reports and has not cleared: an operator's matter; look again later
                self._rearm_s = now + self.config.rearm_after_s
        self.deadline_s = min(self._next_sync_s, self._next_heartbeat_s, self._rearm_s)
        return frames

    def _drive_reported_fault(self) -> str | None:
        """An active EMCY other than the heartbeat consumer's (0x8130, caused by this master), if any."""
        for d in self._drives:
            active = [e for e in d.node.emcy.active if e.code != EMCY_HEARTBEAT_LOST]
            if active:
                return f"{d.name()}: EMCY {active[-1].code:#06x}"
        return None

    def _master_heartbeat(self) -> can.Message:
        return can.Message(arbitration_id=0x700 + self.config.master_node_id, is_extended_id=False, data=bytes([NMT_OPERATIONAL]))

    def on_state(self, new: ControllerState, can_recover: bool, now: float) -> Sequence[can.Message]:
        if new is not ControllerState.SAFE_STOP:
            return ()
        self._armed, self._can_recover = False, can_recover
        self._rearm_s = now + self.config.rearm_after_s if can_recover else math.inf
        self.deadline_s = min(self.deadline_s, self._rearm_s)
        return self.torque_frames(0.0, 0.0)

    def stop_frames(self) -> Sequence[can.Message]:
        self._armed = False
        return self.torque_frames(0.0, 0.0)

    # -- frames out -----------------------------------------------------------------------
    def torque_frames(self, tau_right_Nm: float, tau_left_Nm: float) -> Sequence[can.Message]:
        if not self._started:
            return ()  # no RPDO mapped yet (bring-up failed or not done): nothing the drives would take
        target = "OPERATION ENABLED" if self._armed else "SWITCH ON DISABLED"
        limit_Nm = self.tau_max_Nm
        frames = []
        for d, commanded_Nm in zip(self._drives, (tau_right_Nm, tau_left_Nm)):
            rpdo = d.node.rpdo[1]
            d.controlword = next_controlword(drive_state(d.statusword), target, d.controlword)
            tau = max(-limit_Nm, min(limit_Nm, commanded_Nm))
            per_mille = round(tau / (d.direction * d.gear_ratio * d.rated_Nm) * 1000.0) if d.rated_Nm else 0
            rpdo[0].raw = d.controlword
            rpdo[1].raw = max(-INT16_MAX, min(INT16_MAX, per_mille))
            frames.append(can.Message(arbitration_id=rpdo.cob_id, is_extended_id=False, data=bytes(rpdo.data)))
        return frames

    # -- frames in ------------------------------------------------------------------------
    def decode(self, msg: can.Message, now: float) -> DriveEvent | None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        if self._up_pending:
            self._first_turn(now)
        route = self._ids.get(msg.arbitration_id)
        if route is None:
            if self.is_own(msg):
                return DriveEvent("cia402.own", foreign=(f"CANopen {msg.arbitration_id:#05x}", "not sent by this master"))
            native = localization_event(self._localization, msg)
            if native is not None:
                return native
            for kind, base in self._own_kinds.items():
                if 1 <= msg.arbitration_id - base <= 127 and msg.arbitration_id != SYNC_ID:
                    return self.reject(f"cia402.{kind}", f"unexpected node {msg.arbitration_id - base}")
            return None
        d, kind = route
        label = f"cia402.{kind}"
        data = bytes(msg.data)
        if kind in ("TPDO1", "TPDO2"):
            expected = d.node.tpdo[1 if kind == "TPDO1" else 2].length // 8
            if len(data) != expected:
                return self.reject(label, f"wrong PDO length {len(data)} (expected {expected})")
        elif kind == "EMCY" and len(data) != 8:
            return self.reject(label, f"wrong EMCY length {len(data)} (expected 8)")
        elif kind == "Heartbeat" and len(data) != 1:
            return self.reject(label, f"wrong heartbeat length {len(data)} (expected 1)")
        self.network.notify(msg.arbitration_id, bytearray(data), msg.timestamp)
        if kind == "Heartbeat":
            d.heartbeat_s = now
            return DriveEvent(label, condition=self._condition(now))
        if kind == "EMCY":
            return DriveEvent(label, condition=self._condition(now))
        if kind == "TPDO2":
            return DriveEvent(label)
        tpdo = d.node.tpdo[1]
        d.statusword = int(tpdo[0].raw)
        speed = int(tpdo[1].raw) * d.velocity_scale
        if not math.isfinite(speed) or abs(speed) > self.config.max_speed_radps:
            return self.reject(label, "implausible velocity actual value")
        if d.speed is not None:
            self.unpaired += 1
        d.speed = speed
        right, left = self._drives
        if right.speed is None or left.speed is None:
            return DriveEvent(label)
        feedback = EncoderFeedback(right.speed, left.speed)
        right.speed = left.speed = None
        ready = self._armed and all(
            x.heartbeat_s > -math.inf and drive_state(x.statusword) == "OPERATION ENABLED" for x in self._drives
        )
        return DriveEvent(label, feedback=feedback, ready=ready, condition=self._condition(now))

    def _drive_fault(self, d: _Drive, now: float) -> str | None:
        active = d.node.emcy.active
        if active:
            e = active[-1]
            return f"cia402 {d.name()}: EMCY {e.code:#06x} ({e.get_desc() or 'no description'}), error register {e.register:#04x}"
        if d.statusword & STATUS_FAULT and drive_state(d.statusword) in ("FAULT", "FAULT REACTION ACTIVE"):
            return f"cia402 {d.name()}: statusword {d.statusword:#06x} shows FAULT"
        timeout_s = self.config.heartbeat_timeout_s
        if d.heartbeat_s == -math.inf:
            if now - self._up_s > timeout_s:
                return f"cia402 {d.name()}: no heartbeat within heartbeat_timeout_s = {timeout_s} s of the bring-up"
        elif now - d.heartbeat_s > timeout_s:
            return f"cia402 {d.name()}: no heartbeat for {now - d.heartbeat_s:.3g} s"
        nmt = d.node.nmt.state
        if d.heartbeat_s > -math.inf and nmt != "OPERATIONAL":
            return f"cia402 {d.name()}: NMT state {nmt}"
        if self._armed and now - self._armed_s > self.config.enable_timeout_s:
            state = drive_state(d.statusword)
            if state != "OPERATION ENABLED":
                return f"cia402 {d.name()}: {state}, not OPERATION ENABLED {self.config.enable_timeout_s} s after the request"
        return None

    def _condition(self, now: float) -> DriveCondition:
        faults = [f for d in self._drives if (f := self._drive_fault(d, now)) is not None]
        return DriveCondition("; ".join(faults)) if faults else HEALTHY


__all__ = ["Cia402Pair", "drive_state", "next_controlword", "shipped_eds"]

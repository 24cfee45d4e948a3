"""One abstraction for the two wheel drives, whatever protocol they speak.

A :class:`DrivePair` turns the wheel torques of the law into the frames its drives understand,
and the frames its drives send into :class:`DriveEvent` values: a complete feedback set of
wheel speeds, the drives' condition (healthy, or a fault with its reason), a rejected frame
with its reason. The control loop, the law, the state machine and the safety behaviour are the
same for every profile; only this object differs (like python-can's interfaces behind
``BusABC``). The profiles: ``native`` (the project's DBC protocol, E2E-protected), ``odrive``
(ODrive CAN Simple), ``cia402`` (CiA 402 over CANopen with the ``canopen`` library).

Wheel quantities are at the wheel, right wheel first, SI units: torque [N·m], speed [rad/s]
(the paper's tau and the wheel speeds that give v = r (wR + wL)/2, w = r (wR - wL)/(2R)).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import can

from can_protocol import ControllerHeartbeat, Decoded, DriveStatus, E2EStatus, EncoderFeedback, FrameReceiver, PoseMeasurement
from can_protocol.messages import ControllerState

NOT_A_FRAME_OF_OURS = frozenset({E2EStatus.WRONGCRC, E2EStatus.WRONGDLC})
"""Statuses of a frame on one of our own ids that do not prove another sender (noise, a bad frame)."""


class DriveBringUpError(RuntimeError):
    """The drives could not be brought up (no answer, refused configuration); names the drive and the step."""


@dataclass(frozen=True, slots=True)
class DriveCondition:
    """What the drives report about themselves: ``fault`` None when both are healthy, else why not."""

    fault: str | None


HEALTHY = DriveCondition(None)


class DriveEvent(NamedTuple):
    """What one received frame meant (at most one of the optional fields is set).

    ``label`` names the frame (the loop's receive counters). ``feedback``: a complete set of
    both wheels' speeds, ``lost`` sets lost just before it (known from a counter, else 0; for a
    ``pose``, the pose frames lost before it);
    ``ready`` False when the drives do not apply torque yet (bring-up, re-arming): the set is then
    incomplete for the loop (zero torque, no law update). ``condition``: a health report.
    ``rejected``: the reason the frame was refused (counted and dropped by the loop). ``foreign``:
    (kind, status) of a frame of the kinds this service sends that it did not send (another
    controller on the bus). ``decoded``: the E2E receiver's result (native), for the loop to revoke.
    A NamedTuple: immutable, and one is built per received frame (a third of a frozen dataclass's cost).
    """

    label: str
    feedback: EncoderFeedback | None = None
    lost: int = 0
    ready: bool = True
    pose: PoseMeasurement | None = None
    condition: DriveCondition | None = None
    rejected: str | None = None
    foreign: tuple[str, str] | None = None
    status: DriveStatus | None = None
    """The native drives' status frame as sent (the adaptation freeze reads its flags)."""
    decoded: Decoded[Any] | None = None


class DrivePair(ABC):
    """The right and the left wheel drive on one bus, in one protocol (a profile).

    The loop calls ``start`` once before its first turn (bring-up; may block, e.g. for SDO),
    ``decode`` on every received frame, ``torque_frames`` for every torque set, ``on_state`` on
    every state change of the service (SAFE_STOP: stop the drives; RUNNING: arm them), ``poll``
    when ``deadline_s`` (monotonic, the loop's clock) has passed, and ``stop_frames`` at
    shutdown. No method raises for a received frame. Frames are sent by the loop, never here
    (except during ``start``), so send failures are counted in one place.
    """

    profile: str = ""
    deadline_s: float = float("inf")
    """Monotonic time of this pair's next timer (SYNC, master heartbeat, re-arm); inf: none."""
    tau_max_Nm: float = float("inf")
    """Largest wheel torque [N·m] this pair's torque frames carry as commanded: ``torque_frames``
    saturates beyond it, and the loop counts a torque at it as saturated (the adaptation freezes).
    A profile that learns its range at bring-up (the CiA 402 rated torque) sets it in ``start``."""

    def __init__(self) -> None:
        self.rejected: Counter[str] = Counter()
        """Refused frames by reason, over the run."""

    def start(self, bus: can.BusABC, now: float, frame_log: Callable[[can.Message], object] | None = None) -> None:  # noqa: B027
        """Bring the drives up before the loop's first turn (``bus`` is the loop's own); frames sent
        here are for ``frame_log`` too, and so are frames received here when the pair reads the bus."""

    def replay_start(self, logged: Sequence[can.Message], now: float) -> Sequence[can.Message]:
        """Take the state a bring-up left, as the frame log ``logged`` shows it, sending nothing
        (replaying a log through a second loop); returns the frames ``start`` would have sent."""
        return ()

    @abstractmethod
    def is_own(self, msg: can.Message) -> bool:
        """True for a frame this pair sends (what a replay of a log must not feed back in)."""

    @abstractmethod
    def torque_values(self, msg: can.Message) -> list[float] | None:
        """The wheel torques [N·m] a torque frame of this pair carries, in wheel order; None for other frames."""

    @abstractmethod
    def decode(self, msg: can.Message, now: float) -> DriveEvent | None:
        """The meaning of one received frame; None when it is not this pair's (nor a pose frame)."""

    @abstractmethod
    def torque_frames(self, tau_right_Nm: float, tau_left_Nm: float) -> Sequence[can.Message]:
        """The frames that command these wheel torques [N·m] (finite, checked by the loop), each
        saturated to +-``tau_max_Nm``."""

    def on_state(self, new: ControllerState, can_recover: bool, now: float) -> Sequence[can.Message]:
        """Frames to send when the service enters ``new`` (after its heartbeat)."""
        return ()

    def poll(self, now: float, state: ControllerState) -> Sequence[can.Message]:
        """Frames due at ``now`` (called once ``deadline_s`` has passed); sets the next ``deadline_s``."""
        return ()

    def stop_frames(self) -> Sequence[can.Message]:
        """At shutdown, after the final zero torque: what puts the drives in a safe state."""
        return ()

    def reject(self, label: str, reason: str) -> DriveEvent:
        """Count a refused frame and say why."""
        self.rejected[reason] += 1
        return DriveEvent(label, rejected=reason)


def localization_event(receiver: FrameReceiver, msg: can.Message) -> DriveEvent | None:
    """A frame of the project's own protocol on a bus of other drives: the pose frame (from a
    localization unit) is used; the others are labelled and ignored; a rejected one is refused."""
    decoded = receiver.decode(msg)
    if decoded is None:
        return None
    if decoded.message_type is ControllerHeartbeat and decoded.status not in NOT_A_FRAME_OF_OURS:
        return DriveEvent("ControllerHeartbeat", foreign=("ControllerHeartbeat", decoded.status.name))
    value = decoded.value
    if value is None:  # counted by the receiver
        return DriveEvent(decoded.message_type.__name__ if decoded.message_type else "rejected", rejected=decoded.status.name)
    if isinstance(value, PoseMeasurement):
        return DriveEvent("PoseMeasurement", pose=value, lost=decoded.lost)
    return DriveEvent(type(value).__name__)

"""The drive profiles behind one drive-pair abstraction (``DrivePair``, see ``base``).

``make_drive_pair`` builds the pair the config's ``[drive] profile`` names. The ``cia402``
profile needs the ``canopen`` library (extra ``[cia402]``); it is imported only when selected,
so the bare install stays python-can + cantools.
"""

from __future__ import annotations

from can_protocol import CanProtocol, FrameReceiver
from can_protocol.protocol import FrameSender
from controller_service.service.config import ServiceConfig
from controller_service.service.drives.base import HEALTHY, DriveBringUpError, DriveCondition, DriveEvent, DrivePair

__all__ = [
    "HEALTHY",
    "DriveBringUpError",
    "DriveCondition",
    "DriveEvent",
    "DrivePair",
    "check_drive_config",
    "drive_can_filters",
    "make_drive_pair",
]


def make_drive_pair(config: ServiceConfig, protocol: CanProtocol, sender: FrameSender, receiver: FrameReceiver) -> DrivePair:
    """The drive pair of ``config.drive.profile``; ``sender``/``receiver`` are the service's own
    protocol (native: the drives' protocol; other profiles: the pose frames of localization)."""
    profile = config.drive.profile
    if profile == "odrive":
        from controller_service.service.drives.odrive import ODrivePair

        return ODrivePair(config.drive.odrive, receiver)
    if profile == "cia402":
        try:
            from controller_service.service.drives.cia402 import Cia402Pair
        except ImportError as error:
            raise DriveBringUpError(
                f"drive.profile = 'cia402' needs the canopen library: pip install 'robot-adaptive-tracking[cia402]' ({error})"
            ) from None
        return Cia402Pair(config.drive.cia402, config.control.period_s, receiver)
    from controller_service.service.drives.native import NativePair

    return NativePair(protocol, sender, receiver)


def check_drive_config(config: ServiceConfig) -> None:
    """Build the drive pair ``config`` names once, without a bus, and drop it: what only the
    profile's own library refuses (the CiA 402 EDS as canopen reads it, beyond the config's own
    reading) is then a ValidationError before any bus opens, not a failure after. Raises
    DriveBringUpError where the profile's library is not installed."""
    protocol = config.protocol.make_protocol()
    make_drive_pair(config, protocol, protocol.sender(), config.protocol.make_receiver(protocol))


def drive_can_filters(config: ServiceConfig, protocol: CanProtocol) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` (the kernel's CAN_RAW_FILTER on SocketCAN) passing what the
    configured drive pair and the service need: the project's frames (pose, the heartbeat, and in
    the native profile the drives), plus every frame of the ODrive axes (``node_id << 5``, any
    command) or of the CiA 402 nodes (any function code of the node id), NMT, SYNC and this
    master's heartbeat id (a second master's frames must be seen)."""
    filters = protocol.can_filters()
    drive = config.drive
    if drive.profile == "odrive":
        nodes = (drive.odrive.node_id_right, drive.odrive.node_id_left)
        filters += [{"can_id": n << 5, "can_mask": 0x7E0, "extended": False} for n in nodes]
    elif drive.profile == "cia402":
        c = drive.cia402
        filters += [
            {"can_id": n, "can_mask": 0x07F, "extended": False} for n in (c.node_id_right, c.node_id_left, c.master_node_id)
        ]
        filters += [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x000, 0x080)]
    return filters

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

__all__ = ["HEALTHY", "DriveBringUpError", "DriveCondition", "DriveEvent", "DrivePair", "make_drive_pair"]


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

"""The service's state machine: INIT -> RUNNING -> SAFE_STOP (-> RUNNING if recovery is allowed).

States and reasons are the protocol's ``ControllerState`` and ``StopReason`` (the DBC's value
tables of ControllerHeartbeat), so the heartbeat carries them unchanged; each transition also
keeps a free-text ``detail`` (e.g. "bus-off", "12 rejected frames in 1.0 s") for the logs.

INIT       waiting for the first complete valid feedback set; zero torque is commanded.
RUNNING    each complete valid feedback set gives one law update and one torque frame.
SAFE_STOP  zero torque is commanded and the law is not updated (adaptation frozen). The reason
           says why. Recovery to RUNNING needs ``recovery_sets`` consecutive valid feedback sets
           with no active fault, and is possible only when the config allows it and the reason
           is not latching (a non-finite law output, a supervisor stop or a shutdown always needs
           a restart by an operator).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from can_protocol.messages import ControllerState, StopReason

# A non-finite law output or a supervisor stop means the law's states may be poisoned (recovery:
# an operator restarts the service); OPERATOR is the shutdown. Another controller on the bus, or a
# frame log that must not fail, need an operator as well.
LATCHING_REASONS = frozenset(
    {
        StopReason.NON_FINITE_OUTPUT,
        StopReason.SUPERVISOR,
        StopReason.OPERATOR,
        StopReason.SECOND_CONTROLLER,
        StopReason.FRAME_LOG,
    }
)


@dataclass(frozen=True)
class Transition:
    """One state change, at monotonic time ``t_s``."""

    t_s: float
    old: ControllerState
    new: ControllerState
    reason: StopReason
    detail: str = ""


class StateMachine:
    """Holds the state and reason; the loop reports valid feedback sets and faults to it.

    ``on_transition`` is called after every state change (the loop logs it and sends a heartbeat).
    """

    def __init__(
        self,
        allow_recovery: bool,
        recovery_sets: int,
        on_transition: Callable[[Transition], None] | None = None,
    ) -> None:
        if recovery_sets < 1:
            raise ValueError(f"recovery_sets = {recovery_sets!r}: must be >= 1")
        self.allow_recovery = allow_recovery
        self.recovery_sets = recovery_sets
        self.state = ControllerState.INIT
        self.reason = StopReason.NONE
        self.transitions: deque[Transition] = deque(maxlen=1000)
        """The latest transitions, oldest first."""
        self._on_transition = on_transition
        self._healthy_sets = 0

    def _go(self, new: ControllerState, reason: StopReason, t_s: float, detail: str = "") -> None:
        transition = Transition(t_s, self.state, new, reason, detail)
        self.state, self.reason = new, reason
        self._healthy_sets = 0
        self.transitions.append(transition)
        if self._on_transition is not None:
            self._on_transition(transition)

    @property
    def running(self) -> bool:
        return self.state is ControllerState.RUNNING

    @property
    def can_recover(self) -> bool:
        """True when valid feedback can bring the current SAFE_STOP back to RUNNING."""
        return self.allow_recovery and self.reason not in LATCHING_REASONS

    def on_valid_set(self, healthy: bool, t_s: float) -> bool:
        """Report one complete valid feedback set; ``healthy`` is False while a fault is active.

        Returns True when the law must be updated for this set (the state is RUNNING after the call).
        """
        if self.state is ControllerState.RUNNING:
            return True
        if not healthy:
            self._healthy_sets = 0
            return False
        if self.state is ControllerState.INIT:
            self._go(ControllerState.RUNNING, StopReason.NONE, t_s)
            return self.running  # the callback (heartbeat send) may have faulted
        if not self.can_recover:
            return False
        self._healthy_sets += 1
        if self._healthy_sets >= self.recovery_sets:
            self._go(ControllerState.RUNNING, StopReason.NONE, t_s)
            return self.running  # the callback (heartbeat send) may have faulted
        return False

    def on_incomplete_set(self) -> None:
        """Report a feedback set that could not be used (no current pose): it breaks the run of
        consecutive valid sets that recovery needs."""
        self._healthy_sets = 0

    def fault(self, reason: StopReason, t_s: float, detail: str = "") -> bool:
        """Enter SAFE_STOP for ``reason``; returns True when the state or reason changed.

        A fault while already in SAFE_STOP restarts the recovery count; a latching reason
        replaces a non-latching one, never the other way round.
        """
        if reason is StopReason.NONE:
            raise ValueError("fault() needs a reason other than NONE")
        self._healthy_sets = 0
        if self.state is ControllerState.SAFE_STOP and (self.reason is reason or self.reason in LATCHING_REASONS):
            return False
        self._go(ControllerState.SAFE_STOP, reason, t_s, detail)
        return True

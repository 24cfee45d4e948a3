"""StateMachine: INIT -> RUNNING, faults, recovery rules, latching reasons."""

from __future__ import annotations

import pytest

from controller_service.service.states import ControllerState, StateMachine, StopReason, Transition


def test_first_healthy_set_starts_running_and_reports_the_transition() -> None:
    seen: list[Transition] = []
    sm = StateMachine(allow_recovery=True, recovery_sets=3, on_transition=seen.append)
    assert sm.state is ControllerState.INIT
    assert not sm.on_valid_set(healthy=False, t_s=0.0)
    assert sm.state is ControllerState.INIT
    assert sm.on_valid_set(healthy=True, t_s=1.0)
    assert seen == [Transition(1.0, ControllerState.INIT, ControllerState.RUNNING, StopReason.NONE)]


def test_recovery_needs_consecutive_healthy_sets() -> None:
    sm = StateMachine(allow_recovery=True, recovery_sets=3)
    sm.on_valid_set(True, 0.0)
    assert sm.fault(StopReason.FEEDBACK_TIMEOUT, 1.0, "stale")
    assert sm.state is ControllerState.SAFE_STOP and sm.reason is StopReason.FEEDBACK_TIMEOUT
    assert [sm.on_valid_set(True, 2.0), sm.on_valid_set(True, 2.1)] == [False, False]
    assert not sm.on_valid_set(False, 2.2)  # an unhealthy set restarts the count
    assert [sm.on_valid_set(True, 3.0), sm.on_valid_set(True, 3.1), sm.on_valid_set(True, 3.2)] == [False, False, True]
    assert sm.state is ControllerState.RUNNING and sm.reason is StopReason.NONE


def test_no_recovery_when_not_allowed() -> None:
    sm = StateMachine(allow_recovery=False, recovery_sets=1)
    sm.on_valid_set(True, 0.0)
    sm.fault(StopReason.E2E_ERROR, 1.0)
    assert not any(sm.on_valid_set(True, 2.0 + i) for i in range(10))
    assert sm.state is ControllerState.SAFE_STOP


@pytest.mark.parametrize("latching", [StopReason.NON_FINITE_OUTPUT, StopReason.OPERATOR])
def test_latching_reasons_never_recover_nor_get_replaced(latching: StopReason) -> None:
    sm = StateMachine(allow_recovery=True, recovery_sets=1)
    sm.on_valid_set(True, 0.0)
    sm.fault(latching, 1.0)
    assert not sm.fault(StopReason.BUS_ERROR, 1.5)
    assert not sm.on_valid_set(True, 2.0)
    assert sm.reason is latching


def test_repeated_fault_is_not_a_new_transition_but_a_new_reason_is() -> None:
    seen: list[Transition] = []
    sm = StateMachine(allow_recovery=True, recovery_sets=1, on_transition=seen.append)
    sm.fault(StopReason.BUS_ERROR, 0.0)
    assert not sm.fault(StopReason.BUS_ERROR, 0.1)
    assert sm.fault(StopReason.DRIVE_FAULT, 0.2)
    assert [t.reason for t in seen] == [StopReason.BUS_ERROR, StopReason.DRIVE_FAULT]
    with pytest.raises(ValueError, match="NONE"):
        sm.fault(StopReason.NONE, 0.3)


@pytest.mark.parametrize("start", [ControllerState.INIT, ControllerState.SAFE_STOP])
def test_a_fault_from_the_transition_callback_wins_over_the_transition_to_running(start: ControllerState) -> None:
    """The loop's callback sends a heartbeat; if that send fails into a fault, the set is not a RUNNING one."""

    def fail_on_running(transition: Transition) -> None:
        if transition.new is ControllerState.RUNNING:
            sm.fault(StopReason.BUS_ERROR, transition.t_s, "heartbeat send failed")

    sm = StateMachine(allow_recovery=True, recovery_sets=1, on_transition=fail_on_running)
    if start is ControllerState.SAFE_STOP:
        sm.fault(StopReason.FEEDBACK_TIMEOUT, 0.0)
    assert not sm.on_valid_set(True, 1.0)
    assert sm.state is ControllerState.SAFE_STOP and sm.reason is StopReason.BUS_ERROR

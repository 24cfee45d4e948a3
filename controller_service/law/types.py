"""Signals exchanged between the tracking law and whatever runs it (simulation, service, HIL).

All quantities are SI: metres, radians, seconds, newton-metres. The pose is that of the
mass center M (the paper's q = (x, y, theta)); v is the forward speed of the axle center C
and w the yaw rate, as in the kinematics (2).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class Measurement(NamedTuple):
    """Measured state at one control instant: pose of M and body velocities V = (v, w) (eq. 4)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float

    @classmethod
    def from_wheel_speeds(
        cls,
        x_m: float,
        y_m: float,
        theta_rad: float,
        wheel_speed_right_radps: float,
        wheel_speed_left_radps: float,
        r_m: float,
        R_m: float,
    ) -> Measurement:
        """Body velocities from wheel speeds: v = r (wR + wL) / 2, w = r (wR - wL) / (2 R)."""
        return cls(
            x_m,
            y_m,
            theta_rad,
            0.5 * r_m * (wheel_speed_right_radps + wheel_speed_left_radps),
            0.5 * r_m * (wheel_speed_right_radps - wheel_speed_left_radps) / R_m,
        )


class ReferenceSample(NamedTuple):
    """The reference robot (7) at one instant: pose of its mass center, inputs and derivatives."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float
    dv_mps2: float
    dw_radps2: float
    dx_mps: float
    dy_mps: float


class ControlOutput(NamedTuple):
    """Wheel torques tau = (tau_right, tau_left) and the law's internal signals for logging.

    ``dv_c`` [m/s^2] and ``dw_c`` [rad/s^2] are the law's analytic time derivatives of the virtual
    control V_c (they enter Y of (19)).
    """

    tau_right_Nm: float
    tau_left_Nm: float
    e1: float
    e2: float
    e3: float
    eta1: float
    eta2: float
    v_c: float
    w_c: float
    d_hat: float
    phi_hat: tuple[float, float, float]
    dv_c: float = 0.0
    dw_c: float = 0.0


class TrackingController(Protocol):
    """One interface for the proposed law and its baselines.

    ``update`` computes the torque for the current estimates, then advances the adaptation
    states by ``dt_s`` (discrete time at the control rate). It does no I/O and reads no clock.
    """

    name: str

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput: ...

    def reset(self) -> None: ...

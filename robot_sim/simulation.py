"""Closed-loop simulation: the in-process plant model and a tracking law under zero-order hold.

At each control instant t_k = k T (T = ``control_period_s``) the law sees the exact plant state
(no sensor model, unless a ``measure`` hook gives one) and the reference sample at t_k; its
torque (through an optional ``actuate`` hook) is held over [t_k, t_k + T) while the plant
integrates (16) and (2) by RK4. The paper's control is continuous; a fine period (1 ms for the
reproduction) approximates it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import chain
from typing import cast

import numpy as np

from controller_service.law import ControlOutput, Measurement, ReferenceSample
from fmu_plant.model import RobotModel
from robot_sim.scenario import Scenario


def _table(rows: Sequence[Sequence[float]], width: int) -> np.ndarray:
    """Rows of floats as an (n, width) array (fromiter: several times faster than np.array on tuples)."""
    return np.fromiter(chain.from_iterable(rows), dtype=float, count=len(rows) * width).reshape(len(rows), width)


@dataclass(frozen=True)
class Trace:
    """Time series of one closed loop, one row per control instant (arrays of equal length n).

    Robot pose of M and body velocities (``x_m`` ... ``w_radps``), reference pose of M_r
    (``x_r_m``, ``y_r_m``, ``theta_r_rad``) and inputs (``v_r_mps``, ``w_r_radps``), and the law's
    outputs (``ControlOutput`` fields; ``phi_hat`` has shape (n, 3)).
    """

    controller: str
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    v_mps: np.ndarray
    w_radps: np.ndarray
    x_r_m: np.ndarray
    y_r_m: np.ndarray
    theta_r_rad: np.ndarray
    v_r_mps: np.ndarray
    w_r_radps: np.ndarray
    tau_right_Nm: np.ndarray
    tau_left_Nm: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    e3: np.ndarray
    eta1: np.ndarray
    eta2: np.ndarray
    v_c: np.ndarray
    w_c: np.ndarray
    d_hat: np.ndarray
    phi_hat: np.ndarray
    dv_c: np.ndarray
    dw_c: np.ndarray

    @classmethod
    def from_samples(
        cls,
        controller: str,
        t_s: Sequence[float],
        measurements: Sequence[Measurement],
        references: Sequence[ReferenceSample],
        outputs: Sequence[ControlOutput],
    ) -> Trace:
        """Build a trace from per-instant records (also for logs of the service or the HIL rig)."""
        n = len(t_s)
        if not len(measurements) == len(references) == len(outputs) == n:
            raise ValueError(
                f"lengths differ: t_s {n}, measurements {len(measurements)}, references {len(references)}, outputs {len(outputs)}"
            )
        meas = _table(measurements, len(Measurement._fields))
        ref = _table(references, len(ReferenceSample._fields))
        phi_at = ControlOutput._fields.index("phi_hat")
        scalars = [cast(tuple[float, ...], o[:phi_at] + o[phi_at + 1 :]) for o in outputs]  # all but phi_hat
        flat = _table(scalars, len(ControlOutput._fields) - 1)
        scalar_names = ControlOutput._fields[:phi_at] + ControlOutput._fields[phi_at + 1 :]
        out = {name: flat[:, i] for i, name in enumerate(scalar_names)}
        out["phi_hat"] = _table([o.phi_hat for o in outputs], 3)
        return cls(
            controller=controller,
            t_s=np.asarray(t_s, dtype=float),
            x_m=meas[:, 0],
            y_m=meas[:, 1],
            theta_rad=meas[:, 2],
            v_mps=meas[:, 3],
            w_radps=meas[:, 4],
            x_r_m=ref[:, 0],
            y_r_m=ref[:, 1],
            theta_r_rad=ref[:, 2],
            v_r_mps=ref[:, 3],
            w_r_radps=ref[:, 4],
            **out,
        )


def simulate(
    scenario: Scenario,
    *,
    measure: Callable[[Measurement], Measurement] | None = None,
    actuate: Callable[[float, float], tuple[float, float]] | None = None,
) -> Trace:
    """Run ``scenario`` from t = 0 to ``duration_s``; rows at t_k = k T for k = 0 .. round(duration / T).

    ``measure`` maps the exact measurement (pose of M, v, w) to the one the law sees, e.g. the
    quantization of the CAN frames; the trace records what the law saw. ``actuate`` maps the
    law's torques (tau_right, tau_left) [N.m] to those applied to the plant, e.g. the torque
    frame's quantization; the trace records the law's. None (the default) is the identity.
    The last row's torque is computed but not applied. Raises ValueError if the plant or the law
    reports a non-finite value.
    """
    dt = scenario.control_period_s
    steps = round(scenario.duration_s / dt)
    plant = RobotModel(scenario.plant, scenario.initial_state)
    reference = scenario.make_reference()
    controller = scenario.make_controller()
    times: list[float] = []
    measurements: list[Measurement] = []
    references: list[ReferenceSample] = []
    outputs: list[ControlOutput] = []
    state = plant.state
    for k in range(steps + 1):
        t = k * dt
        meas = Measurement(state.x_m, state.y_m, state.theta_rad, state.v_mps, state.w_radps)
        if measure is not None:
            meas = measure(meas)
        ref = reference.sample(t)
        out = controller.update(ref, meas, dt)
        times.append(t)
        measurements.append(meas)
        references.append(ref)
        outputs.append(out)
        if k < steps:
            tau_right, tau_left = out.tau_right_Nm, out.tau_left_Nm
            if actuate is not None:
                tau_right, tau_left = actuate(tau_right, tau_left)
            state = plant.do_step(dt, tau_right, tau_left)
    return Trace.from_samples(controller.name, times, measurements, references, outputs)

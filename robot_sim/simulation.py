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
from typing import Protocol, cast

import numpy as np

from controller_service.law import ControlOutput, Measurement, ReferenceSample
from fmu_plant.model import RobotModel
from robot_sim.scenario import Scenario
from robot_sim.table import ArrayTable, MemoryRowWriter, RowTable, RowWriter

TRACE_COLUMNS: tuple[str, ...] = (
    "t_s",
    *Measurement._fields,
    *("x_r_m", "y_r_m", "theta_r_rad", "v_r_mps", "w_r_radps"),
    *ControlOutput._fields[: ControlOutput._fields.index("phi_hat")],
    "phi_hat_1",
    "phi_hat_2",
    "phi_hat_3",
    *ControlOutput._fields[ControlOutput._fields.index("phi_hat") + 1 :],
)
"""One row of a trace: t, the measurement (pose of M, v, w), the reference's pose and inputs
(the first five ReferenceSample fields), the law's outputs with phi_hat as three columns."""
_PHI_AT = ControlOutput._fields.index("phi_hat")
_N_REF = 5


def trace_row(t_s: float, meas: Measurement, ref: ReferenceSample, out: ControlOutput) -> tuple[float, ...]:
    """The TRACE_COLUMNS row of one law update at time ``t_s``."""
    row = (t_s, *meas, *ref[:_N_REF], *out[:_PHI_AT], *out.phi_hat, *out[_PHI_AT + 1 :])
    return cast("tuple[float, ...]", row)  # the slices hold no phi_hat; a string: no type built per row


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
    def from_rows(cls, controller: str, rows: np.ndarray) -> Trace:
        """The trace whose arrays are the columns of ``rows`` (TRACE_COLUMNS; views, no copy)."""
        if rows.ndim != 2 or rows.shape[1] != len(TRACE_COLUMNS):
            raise ValueError(f"rows of shape {rows.shape}: expected (n, {len(TRACE_COLUMNS)}) (TRACE_COLUMNS)")
        phi = TRACE_COLUMNS.index("phi_hat_1")
        columns = {name: rows[:, i] for i, name in enumerate(TRACE_COLUMNS) if not name.startswith("phi_hat_")}
        return cls(controller=controller, phi_hat=rows[:, phi : phi + 3], **columns)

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
        rows = MemoryRowWriter(TRACE_COLUMNS)
        for t, m, r, o in zip(t_s, measurements, references, outputs):
            rows.append(trace_row(t, m, r, o))
        return cls.from_rows(controller, rows.close().rows)

    def rows(self) -> np.ndarray:
        """The (n, len(TRACE_COLUMNS)) table of this trace (a copy)."""
        parts = [getattr(self, name)[:, None] for name in TRACE_COLUMNS if not name.startswith("phi_hat_")]
        phi = TRACE_COLUMNS.index("phi_hat_1")
        return np.hstack([*parts[:phi], self.phi_hat, *parts[phi:]])

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class TraceTable:
    """A trace kept as a RowTable of TRACE_COLUMNS rows (in memory or on disk), read in pieces."""

    controller: str
    table: RowTable

    def __post_init__(self) -> None:
        if tuple(self.table.columns) != TRACE_COLUMNS:
            raise ValueError(f"table columns {self.table.columns} differ from TRACE_COLUMNS")

    def __len__(self) -> int:
        return len(self.table)

    def read(self, start: int, stop: int) -> Trace:
        """Rows [start, stop) as a Trace."""
        return Trace.from_rows(self.controller, self.table.read(start, stop))

    def load(self) -> Trace:
        """The whole trace in memory (for short runs and tests)."""
        return self.read(0, len(self.table))

    @classmethod
    def of(cls, trace: Trace) -> TraceTable:
        """An in-memory trace as a table."""
        return cls(trace.controller, ArrayTable(TRACE_COLUMNS, trace.rows()))


class PlantPose(Protocol):
    """What the loop reads of a plant's state: the pose of M [m, m, rad] and V = (v, w) [m/s, rad/s]."""

    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def theta_rad(self) -> float: ...
    @property
    def v_mps(self) -> float: ...
    @property
    def w_radps(self) -> float: ...


class Plant(Protocol):
    """A plant the loop can drive: ``fmu_plant.model.RobotModel``, or the plant FMU behind an adapter."""

    @property
    def state(self) -> PlantPose: ...
    def do_step(self, dt_s: float, tau_right_Nm: float, tau_left_Nm: float) -> PlantPose: ...


def simulate(
    scenario: Scenario,
    *,
    measure: Callable[[Measurement], Measurement] | None = None,
    actuate: Callable[[float, float], tuple[float, float]] | None = None,
    plant: Plant | None = None,
) -> Trace:
    """Run ``scenario`` from t = 0 to ``duration_s``; rows at t_k = k T for k = 0 .. round(duration / T).

    ``measure`` maps the exact measurement (pose of M, v, w) to the one the law sees, e.g. the
    quantization of the CAN frames; the trace records what the law saw. ``actuate`` maps the
    law's torques (tau_right, tau_left) [N.m] to those applied to the plant, e.g. the torque
    frame's quantization; the trace records the law's. None (the default) is the identity.
    The last row's torque is computed but not applied. ``plant`` (default: the in-process
    ``RobotModel`` of the scenario's plant and initial state) must already hold that plant and state,
    e.g. the plant FMU. Raises ValueError if the plant or the law reports a non-finite value.
    """
    return simulate_rows(scenario, MemoryRowWriter(TRACE_COLUMNS), measure=measure, actuate=actuate, plant=plant).load()


def simulate_rows(
    scenario: Scenario,
    rows: RowWriter,
    *,
    measure: Callable[[Measurement], Measurement] | None = None,
    actuate: Callable[[float, float], tuple[float, float]] | None = None,
    plant: Plant | None = None,
) -> TraceTable:
    """``simulate`` with its rows appended to ``rows`` (e.g. streamed to disk); returns their table."""
    dt = scenario.control_period_s
    steps = round(scenario.duration_s / dt)
    if plant is None:
        plant = RobotModel(scenario.plant, scenario.initial_state)
    reference = scenario.make_reference()
    controller = scenario.make_controller()
    state = plant.state
    for k in range(steps + 1):
        t = k * dt
        meas = Measurement(state.x_m, state.y_m, state.theta_rad, state.v_mps, state.w_radps)
        if measure is not None:
            meas = measure(meas)
        ref = reference.sample(t)
        out = controller.update(ref, meas, dt)
        rows.append(trace_row(t, meas, ref, out))
        if k < steps:
            tau_right, tau_left = out.tau_right_Nm, out.tau_left_Nm
            if actuate is not None:
                tau_right, tau_left = actuate(tau_right, tau_left)
            state = plant.do_step(dt, tau_right, tau_left)
    return TraceTable(controller.name, rows.close())

"""The motor drives of the robot, emulated around the plant FMU, on a CAN bus.

Each control cycle k the drive emulator

1. reads the FMU outputs at t_k and publishes a pose frame (every ``pose_every_n_cycles``
   cycles, like a localization unit at its own rate) and then an encoder feedback frame (the
   controller's trigger), with a drive status frame at a low rate and on every change;
2. takes the latest valid torque command (protocol receiver with the E2E checks), where and how
   long it listens being up to the clock (``robot_hil.clocks``);
3. applies it the way a real drive would: zero torque when no valid command came within
   ``cmd_timeout_s`` (the watchdog; status FAULT with CMD_TIMEOUT), each wheel limited to
   ``tau_max_Nm`` (TORQUE_LIMITED); torque frames from two senders (their alive counters
   interleave: ``INTERLEAVED_LIMIT`` out-of-sequence frames within ``INTERLEAVED_WINDOW_CYCLES``)
   latch zero torque with INTERLEAVED_COMMANDS, as a drive must not follow two controllers;
4. steps the FMU from t_k to t_k + T.

Optional measurement and wire effects, all seeded: encoder quantization (``encoder_cpr``
counts per wheel revolution; the speed is the count difference over one period), Gaussian
speed noise, loss of any frame the drive sends or receives with ``loss_probability``, and a
transport delay of ``delay_periods`` control periods on every frame it sends.
"""

from __future__ import annotations

import json
import math
import random
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from fmpy.fmi1 import FMICallException

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveFault,
    DriveState,
    DriveStatus,
    E2EStatus,
    EncoderFeedback,
    Message,
    PoseMeasurement,
    TorqueCommand,
)
from controller_service.law.validation import ValidationError, check, check_real
from fmu_plant.model import PlantParams, PlantState
from robot_hil.clocks import Clock
from robot_hil.fmu import FmuPlant, PlantOutputs
from robot_sim.table import MemoryRowWriter, NpyRowWriter, NpyTable, RowTable, RowWriter, chunks

INTERLEAVED_LIMIT = 3
"""Out-of-sequence torque frames (good CRC, counter REPEATED or WRONGSEQUENCE) that mean two senders ..."""
INTERLEAVED_WINDOW_CYCLES = 10
"""... when they come within this many cycles (one source with loss or one duplicate does not reach it)."""
_OUT_OF_SEQUENCE = frozenset({E2EStatus.REPEATED, E2EStatus.WRONGSEQUENCE})

TRACE_COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "theta_rad",
    "v_mps",
    "w_radps",
    "wheel_speed_right_radps",
    "wheel_speed_left_radps",
    "meas_wheel_speed_right_radps",
    "meas_wheel_speed_left_radps",
    "cmd_tau_right_Nm",
    "cmd_tau_left_Nm",
    "tau_right_Nm",
    "tau_left_Nm",
    "state",
    "fault_flags",
    "latency_s",
)
"""Columns of the drive trace, one row per cycle: plant at t_k, encoder reading, last valid
command, torque applied over [t_k, t_k + T], status, and the wall time from the encoder frame
sent to its answer received (NaN without an answer in that cycle)."""


DEFAULT_CMD_TIMEOUT_S = 0.1
"""The drive's default command watchdog [s], as real drives set it: ODrive's
``axis.config.watchdog_timeout`` and the CiA 402 heartbeat consumer time (0x1016) are tens to
hundreds of milliseconds (docs/adaptation.md). It must outlast the controller's own
stale-feedback timeout (``safety.feedback_timeout_s``, 50 ms) and the scheduling jitter of a
loaded onboard computer: it is the backstop against a dead controller, not a jitter detector. The
former default, 2 control periods (2 ms), tripped on ordinary jitter in real time (docs/adaptation.md)."""


@dataclass(frozen=True)
class DriveConfig:
    """How the emulated drives behave (SI units). Validated at construction."""

    control_period_s: float
    """T: the drive's cycle [s] (> 0)."""
    cmd_timeout_s: float = DEFAULT_CMD_TIMEOUT_S
    """Watchdog: with no valid command for longer than this [s], the drive commands zero torque (> 0)."""
    tau_max_Nm: float = math.inf
    """Torque limit per wheel [N.m] (> 0, inf = off)."""
    pose_every_n_cycles: int = 1
    """A pose frame every n cycles (>= 1; 1 = every cycle, the HIL default)."""
    status_period_s: float = 0.1
    """A drive status frame at this period [s] (rounded to whole cycles), and at every change of state or flags (> 0)."""
    encoder_cpr: int = 0
    """Encoder counts per wheel revolution (0 = exact speeds; else >= 4)."""
    speed_noise_std_radps: float = 0.0
    """Standard deviation of Gaussian noise on each measured wheel speed [rad/s] (>= 0)."""
    loss_probability: float = 0.0
    """Probability that a frame sent or received by the drive is lost on the wire ([0, 1))."""
    delay_periods: int = 0
    """Transport delay of every frame the drive sends, in control periods (>= 0)."""
    seed: int = 0
    """Seed of the noise and of the frame loss (>= 0)."""

    def __post_init__(self) -> None:
        try:
            for name in ("control_period_s", "cmd_timeout_s", "status_period_s"):
                check_real(name, getattr(self, name), 0.0, lo_open=True)
            check_real("tau_max_Nm", self.tau_max_Nm, 0.0, lo_open=True, allow_inf=True)
            for name, lower in (("pose_every_n_cycles", 1), ("delay_periods", 0), ("seed", 0)):
                check_real(name, getattr(self, name), lower, integer=True)
            cpr = self.encoder_cpr
            check("encoder_cpr", cpr, type(cpr) is int and (cpr == 0 or cpr >= 4), "0 (off) or an integer >= 4")
            check_real("speed_noise_std_radps", self.speed_noise_std_radps, 0.0)
            check_real("loss_probability", self.loss_probability, 0.0, 1.0, hi_open=True)
        except ValidationError as error:
            raise error.within(type(self).__name__) from None


@dataclass(frozen=True)
class DriveTrace:
    """What the drives saw and did, one row per cycle (columns: TRACE_COLUMNS) in ``table``
    (in memory, or the .npy file the run streamed its rows to)."""

    table: RowTable
    frames_sent: Counter[str]
    frames_lost: Counter[str]
    frames_received: Counter[str]
    rejected: Counter[str]
    wall_s: float
    overruns: int

    def __len__(self) -> int:
        """Cycles run."""
        return len(self.table)

    @property
    def rows(self) -> np.ndarray:
        """Every row, in memory (short runs and tests; long runs read ``table`` in chunks)."""
        return self.table.read(0, len(self.table))

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, TRACE_COLUMNS.index(name)]

    def save(self, path: Path) -> None:
        """Write the rows to ``path`` (.npy; unless they are streamed there already) and the counters
        next to it (``path`` with suffix .json), for a parent process to read (``load``)."""
        if not (isinstance(self.table, NpyTable) and self.table.path.resolve() == Path(path).resolve()):
            writer = NpyRowWriter(path, TRACE_COLUMNS)
            for _, rows in chunks(self.table):
                writer.append_rows(rows)
            writer.close()
        counters = {k: dict(getattr(self, k)) for k in ("frames_sent", "frames_lost", "frames_received", "rejected")}
        Path(path).with_suffix(".json").write_text(json.dumps({**counters, "wall_s": self.wall_s, "overruns": self.overruns}))

    @classmethod
    def load(cls, path: Path) -> DriveTrace:
        meta = json.loads(Path(path).with_suffix(".json").read_text())
        return cls(
            table=NpyTable(path, TRACE_COLUMNS),
            frames_sent=Counter(meta["frames_sent"]),
            frames_lost=Counter(meta["frames_lost"]),
            frames_received=Counter(meta["frames_received"]),
            rejected=Counter(meta["rejected"]),
            wall_s=float(meta["wall_s"]),
            overruns=int(meta["overruns"]),
        )


class DriveEmulator:
    """The two wheel drives and the localization source, around one instance of the plant FMU."""

    def __init__(
        self,
        fmu_path: Path,
        params: PlantParams,
        initial: PlantState,
        bus: can.BusABC,
        clock: Clock,
        config: DriveConfig,
        protocol: CanProtocol | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self._bus = bus
        protocol = protocol if protocol is not None else CanProtocol()
        self._sender = protocol.sender()
        self._receiver = protocol.receiver()
        self._plant = FmuPlant(fmu_path, params, initial)
        self._rng_noise = random.Random(f"{config.seed}:noise")
        self._rng_loss = random.Random(f"{config.seed}:loss")
        self._rad_per_count = 2.0 * math.pi / config.encoder_cpr if config.encoder_cpr else 0.0
        self._delayed: deque[tuple[int, str, can.Message]] = deque()
        self._cmd: TorqueCommand = TorqueCommand(0.0, 0.0)
        self._t_cmd_s: float | None = None
        self._t_answer: float | None = None
        self._e2e_error = False
        self._out_of_sequence: deque[int] = deque(maxlen=INTERLEAVED_LIMIT)
        """Cycles of the latest out-of-sequence torque frames."""
        self.interleaved = False
        """Latched: torque frames from more than one sender were seen."""
        self._k = 0
        self._sent: Counter[str] = Counter()
        self._lost: Counter[str] = Counter()
        self._received: Counter[str] = Counter()
        self._counts_prev: tuple[int, int] | None = None

    # -- the wire -------------------------------------------------------------------------
    def _lose(self) -> bool:
        p = self.config.loss_probability
        return p > 0.0 and self._rng_loss.random() < p

    def _transmit(self, kind: str, value: Message, k: int) -> bool:
        """Encode and send one frame (after the transport delay); True when it is on the bus now."""
        msg = self._sender.encode(value)
        if self._lose():
            self._lost[kind] += 1
            return False
        if self.config.delay_periods:
            self._delayed.append((k + self.config.delay_periods, kind, msg))
            return False
        return self._send(kind, msg)

    def _release_delayed(self, k: int) -> set[str]:
        """Send the delayed frames that are due at cycle k; return their kinds."""
        kinds = set()
        while self._delayed and self._delayed[0][0] <= k:
            _, kind, msg = self._delayed.popleft()
            self._send(kind, msg)
            kinds.add(kind)
        return kinds

    def _send(self, kind: str, msg: can.Message) -> bool:
        """Put one frame on the bus; a failed send (e.g. ENOBUFS on SocketCAN) is counted, not raised."""
        try:
            self._bus.send(msg)
        except can.CanError:
            self._lost[f"{kind} (send failed)"] += 1
            return False
        self._sent[kind] += 1
        return True

    def _listen(self, deadline: float, until_command: bool) -> None:
        """Handle received frames until ``deadline`` (time.monotonic); see robot_hil.clocks.Listen."""
        bus = self._bus
        while True:
            msg = bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                return
            if self._handle(msg) and until_command:
                return

    def _handle(self, msg: can.Message) -> bool:
        """One received frame; True when it was a torque command (valid, or lost on the wire)."""
        decoded = self._receiver.decode(msg)
        if decoded is None:
            return False
        value = decoded.value
        if value is None:
            self._e2e_error = True
            if decoded.message_type is TorqueCommand and decoded.status in _OUT_OF_SEQUENCE:
                self._on_out_of_sequence()
            return False
        kind = type(value).__name__
        self._received[kind] += 1
        if not isinstance(value, TorqueCommand):
            return False
        if self._t_answer is None:
            self._t_answer = time.perf_counter()
        if self._lose():
            self._lost[kind] += 1
            return True
        self._cmd = value
        self._t_cmd_s = self.clock.now_s(self._k, self.config.control_period_s)
        return True

    def _on_out_of_sequence(self) -> None:
        seen = self._out_of_sequence
        seen.append(self._k)
        if len(seen) == INTERLEAVED_LIMIT and self._k - seen[0] < INTERLEAVED_WINDOW_CYCLES:
            self.interleaved = True

    # -- the drive ------------------------------------------------------------------------
    def _measure(self, out: PlantOutputs) -> tuple[float, float]:
        """Wheel speeds as the encoders report them [rad/s]."""
        wheel_r, wheel_l = out.wheel_speed_right_radps, out.wheel_speed_left_radps
        if self._rad_per_count:
            q = self._rad_per_count
            T = self.config.control_period_s
            counts = (math.floor(out.phi_right_rad / q), math.floor(out.phi_left_rad / q))
            if self._counts_prev is None:  # a previous period at the present speed
                self._counts_prev = (
                    math.floor((out.phi_right_rad - wheel_r * T) / q),
                    math.floor((out.phi_left_rad - wheel_l * T) / q),
                )
            wheel_r = (counts[0] - self._counts_prev[0]) * q / T
            wheel_l = (counts[1] - self._counts_prev[1]) * q / T
            self._counts_prev = counts
        std = self.config.speed_noise_std_radps
        if std > 0.0:
            wheel_r += self._rng_noise.gauss(0.0, std)
            wheel_l += self._rng_noise.gauss(0.0, std)
        return wheel_r, wheel_l

    def _applied_torque(self, now_s: float) -> tuple[float, float, int, int]:
        """Watchdog and torque limits: (tau_right, tau_left, state, fault_flags) for this step."""
        flags = DriveFault.E2E_ERROR if self._e2e_error else 0
        self._e2e_error = False
        if self.interleaved:
            return 0.0, 0.0, DriveState.FAULT, flags | DriveFault.INTERLEAVED_COMMANDS
        if self._t_cmd_s is None:
            return 0.0, 0.0, DriveState.READY, flags
        # The tolerance keeps k*T - j*T == timeout (lockstep time) from tripping on rounding.
        if now_s - self._t_cmd_s > self.config.cmd_timeout_s + 1e-9:
            return 0.0, 0.0, DriveState.FAULT, flags | DriveFault.CMD_TIMEOUT
        lim = self.config.tau_max_Nm
        tau_r = min(max(self._cmd.tau_right_Nm, -lim), lim)
        tau_l = min(max(self._cmd.tau_left_Nm, -lim), lim)
        if tau_r != self._cmd.tau_right_Nm or tau_l != self._cmd.tau_left_Nm:
            flags |= DriveFault.TORQUE_LIMITED
        return tau_r, tau_l, DriveState.ENABLED, flags

    @property
    def sim_time_s(self) -> float:
        """Simulated time of the current cycle, k T [s]."""
        return self._k * self.config.control_period_s

    def wait_for_controller(self, timeout_s: float) -> None:
        """Block until a controller heartbeat is seen, so that no cycle runs before the controller listens.

        Raises TimeoutError after ``timeout_s`` [s] of wall time without one.
        """
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0.0:
            msg = self._bus.recv(left)
            if msg is None:
                break
            decoded = self._receiver.decode(msg)
            if decoded is not None and decoded.message_type is ControllerHeartbeat:
                return
        raise TimeoutError(f"no controller heartbeat within {timeout_s} s on {self._bus.channel_info}")

    def run(
        self,
        n_cycles: int,
        stop: threading.Event | None = None,
        on_cycle: Callable[[int], None] | None = None,
        rows: RowWriter | None = None,
    ) -> DriveTrace:
        """Run ``n_cycles`` control cycles (or until ``stop`` is set), close the FMU and return the trace.

        ``rows``: where the trace rows go (e.g. ``NpyRowWriter``, streamed to disk); default in memory."""
        cfg = self.config
        T = cfg.control_period_s
        status_every = max(1, round(cfg.status_period_s / T))
        clock = self.clock
        listen = self._listen
        if rows is None:
            rows = MemoryRowWriter(TRACE_COLUMNS)
        elif rows.columns != TRACE_COLUMNS:
            raise ValueError(f"rows columns {rows.columns} differ from the drive trace's {TRACE_COLUMNS}")
        status: tuple[int, int] | None = None
        clock.start()
        wall0 = time.perf_counter()
        try:
            for k in range(n_cycles):
                if stop is not None and stop.is_set():
                    break
                self._k = k
                out = self._plant.outputs()
                wheel_r, wheel_l = self._measure(out)
                released = self._release_delayed(k)
                if k % cfg.pose_every_n_cycles == 0:
                    self._transmit("PoseMeasurement", PoseMeasurement(out.x_m, out.y_m, out.theta_rad), k)
                self._t_answer = None
                t_sent = time.perf_counter()
                sent = self._transmit("EncoderFeedback", EncoderFeedback(wheel_r, wheel_l), k)
                clock.before_step(listen, k, T, sent or "EncoderFeedback" in released)
                tau_r, tau_l, state, flags = self._applied_torque(clock.now_s(k, T))
                failed = False
                try:
                    self._plant.step(T, tau_r, tau_l)
                except (ValueError, FMICallException):  # the FMU refused the step: a drive fault, not a crash
                    failed = True
                    tau_r, tau_l, state, flags = 0.0, 0.0, DriveState.FAULT, flags | DriveFault.PLANT_ERROR
                if (state, flags) != status or k % status_every == 0:
                    self._transmit("DriveStatus", DriveStatus(state, flags), k)
                    status = (state, flags)
                clock.after_step(listen, k, T)
                latency = math.nan if self._t_answer is None else self._t_answer - t_sent
                cmd = self._cmd
                rows.append(
                    (k * T, *out[:7], wheel_r, wheel_l, cmd.tau_right_Nm, cmd.tau_left_Nm, tau_r, tau_l, state, flags, latency)
                )
                if failed:
                    break
                if on_cycle is not None:
                    on_cycle(k)
        finally:
            wall = time.perf_counter() - wall0
            self._plant.close()
        return DriveTrace(
            table=rows.close(),
            frames_sent=self._sent,
            frames_lost=self._lost,
            frames_received=self._received,
            rejected=Counter({s.name: n for s, n in self._receiver.counts.items() if not s.accepted}),
            wall_s=wall,
            overruns=getattr(clock, "overruns", 0),
        )

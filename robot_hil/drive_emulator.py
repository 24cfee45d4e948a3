"""The motor drives of the robot, emulated around the plant FMU, on a CAN bus.

Each control cycle k the drive emulator

1. reads the FMU outputs at t_k and publishes a pose frame (every ``pose_every_n_cycles``
   cycles, like a localization unit at its own rate) and then an encoder feedback frame (the
   controller's trigger), with a drive status frame at a low rate and on every change;
2. takes the latest valid torque command, where and how long it listens being up to the clock
   (``robot_hil.clocks``);
3. applies it the way a real drive would (watchdog, limits, its state machine);
4. steps the FMU from t_k to t_k + T.

What the frames are and what the drives do with them is the drive pair's, the protocol they speak
(``robot_hil.emulated_drives``: native, ODrive; ``robot_hil.emulated_cia402``): the feedback frames
(the controller's trigger), the torque frames, the status frames, the watchdog and the limits.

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

from can_protocol import CanProtocol, ControllerHeartbeat, DriveFault, DriveState, PoseMeasurement
from controller_service.law.validation import ValidationError, check, check_real
from fmu_plant.model import PlantParams, PlantState
from robot_hil.clocks import Clock
from robot_hil.emulated_drives import Applied, EmulatedPair, Frames, NativePair
from robot_hil.fmu import FmuPlant, PlantOutputs
from robot_sim.table import MemoryRowWriter, NpyRowWriter, NpyTable, RowTable, RowWriter, chunks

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


CONTROLLER_WAIT_S = 30.0
"""How long the drive waits for the controller's first heartbeat (wall time; the VM is slow to start)."""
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
    fault_at_s: float = math.inf
    """Fault injection: at this drive time [s] the drives report a hardware fault (over-current, in
    their protocol: DriveStatus flag, ODrive axis error, CiA 402 EMCY 0x2310) and apply no torque
    until it is reset (>= 0; inf = never)."""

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
            check_real("fault_at_s", self.fault_at_s, 0.0, allow_inf=True)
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
    """Real time: cycles whose work ended after their tick."""
    caught_up: int = 0
    """Real time: cycles stepped without publishing after a stall of the drive process (clocks.py)."""
    plant_steps_in_drive_thread: int = 0
    """With the plant thread: steps run in the drive's thread after all (robot_hil.plant_thread: the
    plant's thread was late for them, or it backed off on a machine with no core to spare)."""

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
        meta = {
            "wall_s": self.wall_s,
            "overruns": self.overruns,
            "caught_up": self.caught_up,
            "plant_steps_in_drive_thread": self.plant_steps_in_drive_thread,
        }
        Path(path).with_suffix(".json").write_text(json.dumps({**counters, **meta}))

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
            caught_up=int(meta["caught_up"]),
            plant_steps_in_drive_thread=int(meta.get("plant_steps_in_drive_thread", 0)),
        )


def late(kind: str) -> str:
    """The ``frames_lost`` key of the frames of ``kind`` lost to a stall (the cycle was past its period)."""
    return f"{kind} (late)"


class DriveEmulator:
    """The two wheel drives and the localization source, around one instance of the plant FMU
    (``plant_thread``: stepped on a thread of its own, ``robot_hil.plant_thread``)."""

    def __init__(
        self,
        fmu_path: Path,
        params: PlantParams,
        initial: PlantState,
        bus: can.BusABC,
        clock: Clock,
        config: DriveConfig,
        protocol: CanProtocol | None = None,
        pair: EmulatedPair | None = None,
        plant_thread: bool = False,
    ) -> None:
        self.config = config
        self.clock = clock
        self._bus = bus
        protocol = protocol if protocol is not None else CanProtocol()
        self._sender = protocol.sender()  # the localization unit's pose frames, whatever the drives speak
        self._receiver = protocol.receiver()  # the controller's heartbeat
        self.pair = (
            pair if pair is not None else NativePair(config.cmd_timeout_s, config.tau_max_Nm, protocol, config.control_period_s)
        )
        """The protocol the drives speak (robot_hil.emulated_drives)."""
        self.pair.attach(bus)
        self._plant = FmuPlant(fmu_path, params, initial, own_thread=plant_thread)
        self._rng_noise = random.Random(f"{config.seed}:noise")
        self._rng_loss = random.Random(f"{config.seed}:loss")
        self._rad_per_count = 2.0 * math.pi / config.encoder_cpr if config.encoder_cpr else 0.0
        self._delayed: deque[tuple[int, str, can.Message]] = deque()
        self._t_answer: float | None = None
        self._k = 0
        self._sent: Counter[str] = Counter()
        self._lost: Counter[str] = Counter()
        self._counts_prev: tuple[int, int] | None = None

    # -- the wire -------------------------------------------------------------------------
    def _lose(self) -> bool:
        p = self.config.loss_probability
        return p > 0.0 and self._rng_loss.random() < p

    def _transmit(self, kind: str, msg: can.Message, k: int) -> bool:
        """Send one frame (after the transport delay); True when it is on the bus now."""
        if self._lose():
            self._lost[kind] += 1
            return False
        if self.config.delay_periods:
            self._delayed.append((k + self.config.delay_periods, kind, msg))
            return False
        return self._send(kind, msg)

    def _publish(self, frames: Frames, k: int) -> bool:
        """``_transmit`` the frames of cycle k (its pose first, then its feedback) while the cycle is
        within its period (``Clock.on_time``), all of them or, when the process stalled past it, none:
        they are lost late, as the frames of a caught-up cycle. Together because the service takes a
        pose frame as the pose of the next feedback set: a pose sent without its cycle's feedback would
        be paired with the next cycle's. True when a feedback frame is on the bus now."""
        if not self.clock.on_time(k, self.config.control_period_s):
            for kind, _ in frames:
                self._lost[late(kind)] += 1
            return False
        sent = False
        for kind, msg in frames:
            if self._transmit(kind, msg, k) and kind != "PoseMeasurement":
                sent = True
        return sent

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
        """One received frame; True when it completed a torque command (valid, or lost on the wire)."""
        command = self.pair.is_command(msg)
        if command:
            if self._t_answer is None:
                self._t_answer = time.perf_counter()
            if self._lose():  # it reached the drive's receiver, then the wire lost it
                self.pair.received[self.pair.command_name] += 1
                self._lost[self.pair.command_name] += 1
                return True
        return self.pair.handle(msg, self.clock.now_s(self._k, self.config.control_period_s)) == "command"

    def frames_lost(self, kind: str) -> int:
        """Frames of ``kind`` not sent so far (``late(kind)``: lost to a stall, see ``_publish``)."""
        return self._lost[kind]

    @property
    def interleaved(self) -> bool:
        """Latched: torque frames from more than one sender were seen (the native drives' check)."""
        return bool(getattr(self.pair, "interleaved", False))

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

    def sim_time_s(self) -> float:
        """Simulated time of the current cycle, k T [s] (a method: the lockstep service's clock)."""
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
            self.pair.handle(msg, self.clock.now_s(0, self.config.control_period_s))  # the drives' bring-up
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
        while_stepping: Callable[[], object] | None = None,
    ) -> DriveTrace:
        """Run ``n_cycles`` control cycles (or until ``stop`` is set), close the FMU and return the trace.

        ``rows``: where the trace rows go (e.g. ``NpyRowWriter``, streamed to disk); default in memory.
        ``while_stepping``: called in every cycle while the plant steps (on its own thread, with
        ``plant_thread``: work of the caller's that needs neither the plant nor the bus, such as
        writing what a run records, costs the cycle nothing then)."""
        cfg = self.config
        T = cfg.control_period_s
        status_every = max(1, round(cfg.status_period_s / T))
        clock = self.clock
        listen = self._listen
        pair = self.pair
        plant = self._plant
        injected = False
        if rows is None:
            rows = MemoryRowWriter(TRACE_COLUMNS)
        elif rows.columns != TRACE_COLUMNS:
            raise ValueError(f"rows columns {rows.columns} differ from the drive trace's {TRACE_COLUMNS}")
        status: tuple[int, int] | None = None
        row: tuple[float, ...] | None = None  # a cycle's trace row, appended in the next cycle while the plant steps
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
                # A cycle caught up after a stall is encoded (E2E counters move on) but not sent: to the
                # controller, frames lost on the bus, so that it counts the periods that passed.
                publish = not clock.behind(k, T)
                frames: Frames = []
                if k % cfg.pose_every_n_cycles == 0:
                    frames.append(("PoseMeasurement", self._sender.encode(PoseMeasurement(out.x_m, out.y_m, out.theta_rad))))
                self._t_answer = None
                t_sent = time.perf_counter()
                frames += pair.feedback(wheel_r, wheel_l, out.phi_right_rad, out.phi_left_rad)
                sent = publish and self._publish(frames, k)
                clock.before_step(listen, k, T, sent or bool(released & pair.feedback_names))
                now_s = clock.now_s(k, T)
                if now_s >= cfg.fault_at_s and not injected:
                    injected = True
                    for kind, frame in pair.inject_fault():
                        self._transmit(kind, frame, k)
                applied = pair.applied(now_s)
                failed = False
                try:
                    plant.begin_step(T, applied.tau_right_Nm, applied.tau_left_Nm)
                    try:
                        if row is not None:  # the previous cycle's, written while the plant steps
                            rows.append(row)
                            row = None
                        if while_stepping is not None:
                            while_stepping()
                    finally:
                        plant.end_step()
                except (ValueError, FMICallException):  # the FMU refused the step: a drive fault, not a crash
                    failed = True
                    applied = Applied(0.0, 0.0, DriveState.FAULT, applied.flags | DriveFault.PLANT_ERROR)
                    for kind, frame in pair.on_plant_fault():
                        self._transmit(kind, frame, k)
                tau_r, tau_l, state, flags = applied.tau_right_Nm, applied.tau_left_Nm, applied.state, applied.flags
                periodic = publish and k % status_every == 0
                for kind, frame in pair.status(applied, (state, flags) != status, periodic, now_s):
                    self._transmit(kind, frame, k)
                status = (state, flags)
                clock.after_step(listen, k, T)
                latency = math.nan if self._t_answer is None else self._t_answer - t_sent
                cmd = pair.command
                if row is not None:  # the step failed before the previous row was written
                    rows.append(row)
                row = (k * T, *out[:7], wheel_r, wheel_l, cmd.tau_right_Nm, cmd.tau_left_Nm, tau_r, tau_l, state, flags, latency)
                if failed:
                    break
                if on_cycle is not None:
                    on_cycle(k)
            if row is not None:
                rows.append(row)
        finally:
            wall = time.perf_counter() - wall0
            self._plant.close()
        return DriveTrace(
            table=rows.close(),
            frames_sent=self._sent + self.pair.sent,
            frames_lost=self._lost,
            frames_received=self.pair.received,
            rejected=Counter(self.pair.rejected),
            wall_s=wall,
            overruns=getattr(clock, "overruns", 0),
            caught_up=getattr(clock, "caught_up", 0),
            plant_steps_in_drive_thread=self._plant.steps_in_caller,
        )

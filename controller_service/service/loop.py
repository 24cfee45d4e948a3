"""The control loop: a thin, event-driven shell around the pure tracking law.

One frame in (``handle``), at most one torque frame out. The trigger is the drive's encoder
feedback: every E2E-accepted ``EncoderFeedback`` frame is answered by exactly one fresh
``TorqueCommand`` frame, the law's torque when the feedback set is complete (encoder speeds plus
a known pose, see ``odometry``) and the state is RUNNING, zero torque otherwise. Torques are
never handed to ``send_periodic``: on SocketCAN that runs in the kernel's broadcast manager and
would keep sending the last torque of a hung loop.

The sample time is the configured control period T (not the measured frame spacing, which is
only checked: ``period_violations``). The drive sends one encoder frame per period, so an
accepted encoder frame whose E2E alive counter jumped by 1 + n (n frames lost, ``Decoded.lost``)
comes (1 + n) T after the previous accepted one: odometry propagates over (1 + n) T, the period
check expects that spacing, and, when the previous accepted encoder frame was a law update, the
reference clock advances by 1 + n periods and the law's adaptation step is dt = (1 + n) T.
In real time (``check_period``), when the counter cannot have counted the periods (a
WRONGSEQUENCE resync after more than ``max_delta_counter``; a silence of 16 periods or more, which
wraps the modulo-15 counter), 1 + n is the alive counters' jump modulo 15 since the last accepted
frame with the turns of 15 that the frame's place in the drive's schedule says, where the two agree
(``FeedbackTiming.periods_since_last``, ``counter_agreeing_with_place``: a place alone is off by one
for a frame late by most of a period); where they do not, the place alone after a resync, the
counter's claim for a frame in sequence. So the reference neither falls behind the robot nor runs
ahead of it; the rate check keeps the counter's claim. A frame in sequence to which the place adds
turns of the counter (after a silence that wrapped it, or held up that long) moves the reference on
but is answered with zero torque, without a law update (``unconfirmed_sets``), and so is a frame whose
periods the two do not confirm (held up after a silence); the silence counts from when the last frame
was due, not from its receive time (a held-up last frame would shorten it). A
WRONGSEQUENCE encoder or pose frame that such a loss explains (after a silence of its stream beyond
the counter's reach, its jump agreeing with the periods that passed) is counted as a resync, not as
a rejected frame toward E2E_ERROR.

Reference clock: the reference is sampled at t = k T, where k counts control periods since the
first RUNNING update, lost frames included; it runs only across consecutive law updates. The
law's update at t_k integrates its adaptation explicitly to the next expected sample t_k + T;
when that sample comes n periods late, the next update's dt = (1 + n) T makes up the gap, so
the adaptation time after every update is k T (the sum of the dt passed equals k T). The clock
pauses in SAFE_STOP and on incomplete sets (zero torque, law not updated, frames lost meanwhile
not added) and resumes with dt = T: with ``control.resume_reference = "pause"`` at the next
sample (the reference waits for a robot that was stopped), with "nearest" (the default) at the
sample, among those the pause spanned, nearest the robot's posture (``resume``: a robot that
coasted through the stop finds the reference where it is). A gap longer than ``max_delta_counter`` - 1 frames is
a WRONGSEQUENCE (rejected: counters are modulo 15, so its length is unknown) and is not added.
The same code path serves a real 1 kHz drive and a lockstep simulator.

Receive times (``timing``): every frame is judged by the kernel's receive time ``msg.timestamp``
(on the wall clock ``wall_clock``), not by when the loop gets to it. Encoder or pose frames older
than ``safety.max_feedback_age_s`` never produce a torque (STALE_FEEDBACK: a stalled process or
a loop that cannot keep its period; the frames queued meanwhile do not count toward recovery). The
age is checked on receipt, when the torque is ready, and once more after it went out: a process
stopped between the last check and the send (no user-space check can close that window) follows
the late torque with zero at once (the next frame sent, before the stop's heartbeat);
an encoder frame received too early for its counter jump is a replay (rejected as WRONGTIME,
E2E state rolled back); a feedback rate outside the tolerance is FEEDBACK_RATE. A torque or
heartbeat frame on the service's own ids is another controller (SECOND_CONTROLLER, latching),
unless, on a bus that hands a sender its own frames back (``echoes_own_frames``: python-can's
udp_multicast), it is the copy of a frame the service sent whose copy has not come back yet, byte
for byte (``rx["own_echo"]``). Each frame sent excuses one copy, so a second controller sending the
same bytes (a second instance of this service, started with it) is still seen. ``is_rx`` does not
say whose a frame is: python-can's socketcan sets it False for every frame created on this host,
a second service's too.

Timers (``poll``; ``run`` receives with a timeout of the time left until ``deadline_s`` and
calls ``poll`` once it has passed): stale feedback, heartbeat, status line, frame-log flush,
the keepalive (systemd's watchdog).
SAFE_STOP reasons: FEEDBACK_TIMEOUT / POSE_TIMEOUT (no valid set within the feedback timeout),
E2E_ERROR (too many rejected frames in the window), BUS_ERROR (bus-off, error-passive, bus
errors or failed sends, see ``bus_faults``), DRIVE_FAULT (a drive reports state FAULT),
NON_FINITE_OUTPUT, SUPERVISOR (the law diverges: ``supervisor``), OPERATOR (shutdown). In
SAFE_STOP the law is not updated (adaptation frozen). In RUNNING the law adapts only while the
drive applies the commanded torque (``adaptation``); otherwise it updates with dt = 0.
Besides the one answer per encoder frame, a zero-torque frame goes out when the last torque
sent was non-zero and no valid set arrived within the feedback timeout, and at shutdown.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Iterable, Sequence
from functools import partial
from typing import Any

import can

from can_protocol import CanProtocol, ControllerHeartbeat, EncoderFeedback, PoseMeasurement
from can_protocol.e2e import COUNTER_MODULO
from can_protocol.messages import ControllerState, StopReason
from controller_service.law import make_controller, make_reference
from controller_service.law.reference import Reference
from controller_service.law.types import ControlOutput, Measurement, TrackingController
from controller_service.law.validation import check_real
from controller_service.service.adaptation import TorqueApplication
from controller_service.service.bus_faults import BusHealth, ErrorFrame
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import DrivePair, make_drive_pair
from controller_service.service.frame_log import FrameLog
from controller_service.service.logs import LOGGER_NAME, log_event
from controller_service.service.netlink import LinkState
from controller_service.service.odometry import Pose, PoseEstimator
from controller_service.service.resume import nearest_sample
from controller_service.service.states import StateMachine, Transition
from controller_service.service.stats import LoopTimes, WindowCounter
from controller_service.service.supervisor import Supervisor
from controller_service.service.timing import (
    EARLY_AGREEMENT,
    LATE_AGREEMENT,
    FeedbackTiming,
    StreamPeriod,
    counter_agreeing_with_place,
)

# Upper bound of one blocking receive, so that a stop request is seen within this time.
MAX_WAIT_S = 0.1
# Pause between attempts to send the final zero-torque frame when the bus refuses it [s].
SHUTDOWN_RETRY_S = 0.001
# Frames sent per id whose copy is awaited on a bus that hands them back (a copy comes before
# the next feedback set; a few more cover a late torque followed by its zero).
OWN_ECHO_DEPTH = 4


def echoes_own_frames(bus: can.BusABC) -> bool:
    """Whether ``bus`` hands the frames it sends back to itself: python-can's udp_multicast always (the
    kernel's multicast loopback, which lets processes on one host share the bus; it cannot be turned
    off there), and a bus whose ``receive_own_messages`` is set (python-can's virtual, the HIL's in-process bus)."""
    return type(bus).__name__ == "UdpMulticastBus" or getattr(bus, "receive_own_messages", False) is True


class ControlLoop:
    """The service's loop around one controller and one reference on an injected bus.

    ``clock`` is the monotonic time source of the timers (tests pass a fake one), ``wall_clock``
    the time base of the frames' receive timestamps (``time.time`` for SocketCAN and python-can's
    virtual bus; a replay passes its own); ``frame_log`` receives every frame received and sent (a
    python-can ``Listener`` such as ``can.Logger``), wrapped so that its failures never stop control
    (``frame_log.FrameLog``); ``link_state`` gives the interface's own CAN state (``netlink``), which
    confirms a recovery from bus-off or error-passive that error frames announce; ``keepalive`` is
    called from the timers every ``keepalive_interval_s`` [s] of ``clock`` (the systemd watchdog's
    ``WATCHDOG=1``, ``controller_service.service.systemd``): only a loop that turns calls it.
    """

    def __init__(
        self,
        config: ServiceConfig,
        bus: can.BusABC,
        controller: TrackingController,
        reference: Reference,
        *,
        protocol: CanProtocol | None = None,
        drives: DrivePair | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        frame_log: Callable[[can.Message], object] | None = None,
        logger: logging.Logger | None = None,
        link_state: Callable[[], LinkState | None] | None = None,
        keepalive: Callable[[], object] | None = None,
        keepalive_interval_s: float = math.inf,
    ) -> None:
        if keepalive is not None:
            check_real("keepalive_interval_s", keepalive_interval_s, 0.0, lo_open=True)  # finite, > 0 [s]
        self.config = config
        self.bus = bus
        self.controller = controller
        self.reference = reference
        self.clock = clock
        self.wall_clock = wall_clock
        self.log = logger if logger is not None else logging.getLogger(LOGGER_NAME)
        logs = config.logging
        self.frame_log = (
            None
            if frame_log is None
            else FrameLog(
                frame_log, logs.frame_log_flush_interval_s, logs.on_frame_log_failure, self.log, self._on_frame_log_stop
            )
        )
        self.protocol = protocol if protocol is not None else config.protocol.make_protocol()
        self.sender = self.protocol.sender()
        self.receiver = config.protocol.make_receiver(self.protocol)
        self.drives = drives if drives is not None else make_drive_pair(config, self.protocol, self.sender, self.receiver)
        """The drive pair of the configured profile: what the torque frames are, what received frames mean."""
        self.period_s = config.control.period_s
        self._period_tolerance_s = config.control.period_tolerance * self.period_s
        self._r_m = config.geometry.r_m
        self._R_m = config.geometry.R_m
        self._d_hat_m = config.d_hat0_m
        pose = config.pose
        self.estimator = PoseEstimator(
            pose.source,
            pose.max_propagation_s,
            Pose(pose.initial_axle_x_m, pose.initial_axle_y_m, pose.initial_theta_rad),
            initial_theta_hint_rad=reference.sample(0.0).theta_rad,
            offset_bounds_m=config.odometry_offset_bounds_m,
        )
        safety = config.safety
        self.state_machine = StateMachine(safety.allow_recovery, safety.recovery_sets, self._on_transition)
        self.bus_health = BusHealth(
            safety.bus_error_window_s, safety.max_bus_errors_in_window, safety.stop_on_error_passive, link_state
        )
        self._rejects = WindowCounter(safety.reject_window_s, safety.max_rejected_in_window + 1)
        self._reject_reasons: Counter[str] = Counter()
        self._early = WindowCounter(safety.reject_window_s, safety.max_rejected_in_window + 1)
        """Encoder frames refused as too early for their counter (WRONGTIME): a replay or a rate fault."""
        self._drive_fault: str | None = None
        self._send_timeout_s = safety.send_timeout_s
        self._feedback_timeout_s = safety.feedback_timeout_s
        self._check_period = config.control.check_period
        self._law_tau_max_Nm: float = getattr(config.law or config.controller, "tau_max_Nm", math.inf)
        self.application = TorqueApplication(self._law_tau_max_Nm, config.supervisor.freeze_on_drive_status)
        self._take_torque_limit()  # again after bring-up, where a profile learns its range (CiA 402)
        law = config.law
        self.supervisor = Supervisor(
            config.supervisor, law.projection if law is not None else None, config.controller_kind == "adaptive", self.period_s
        )
        self.timing = FeedbackTiming(
            self.period_s,
            config.control.period_tolerance,
            config.control.rate_window_sets,
            safety.max_feedback_age_s,
            config.control.check_period,
        )
        self._rate_fault: str | None = None

        self.k = 0
        """Control periods of reference time so far (law updates plus credited lost frames); the
        next update samples the reference at k * period_s."""
        self.updates = 0
        self.lost_frames = 0
        """Encoder frames lost (counter jumps of accepted frames), credited to the clock or not."""
        self._clock_running = False
        """The previous accepted encoder frame was a law update: frames lost since then are reference time."""
        self._sequence_lost = False
        """An encoder frame was refused for its sequence (WRONGSEQUENCE) since the last accepted one."""
        self._resync_periods: int | None = None
        """Periods from the last accepted encoder frame to the latest one refused in a resync that frames
        lost on the bus explained (its place and its counter agreed); None if the latest was not explained."""
        self._last_counter: int | None = None
        """The E2E alive counter of the last accepted encoder frame (native drives)."""
        self._last_pose_counter: int | None = None
        """The E2E alive counter of the last accepted pose frame."""
        self._pose_period = StreamPeriod(config.control.rate_window_sets)
        self.last_output: ControlOutput | None = None
        self.rx: Counter[str] = Counter()
        self.tx: Counter[str] = Counter()
        self._echoes_own_frames = echoes_own_frames(bus)
        self._awaited_echoes: defaultdict[int, deque[bytes | bytearray]] = defaultdict(partial(deque, maxlen=OWN_ECHO_DEPTH))
        """On a bus that ``echoes_own_frames``: the payloads of frames sent whose copy has not come back, by id."""
        self.incomplete_sets = 0
        self.unconfirmed_sets = 0
        """Feedback sets in sequence whose place in the schedule added turns of the E2E counter (a
        silence that wrapped it, or a frame held up that long): the reference moved on, the law did not run."""
        self.period_violations = 0
        self.loop_times = LoopTimes()
        self._last_stamp: float | None = None
        self._last_due_s = 0.0
        """When the last accepted encoder frame was due: its receive time, or sooner if it came later
        than its predecessor's receive time plus the periods its counter claimed (it was held up)."""
        self._torque_nonzero = False
        self._resume_nearest = config.control.resume_reference == "nearest"
        self._stopped_periods = 0
        """Encoder periods seen while not RUNNING since the last law update (the stop's length)."""
        self._last_update_s = -math.inf
        self.transition_count = 0
        """State changes so far (``state_machine.transitions`` keeps only the latest)."""
        self.stops: Counter[str] = Counter()
        """Entries into SAFE_STOP so far, by reason."""

        now = clock()
        self._last_valid_s = now
        self._last_encoder_s = now
        self._encoder_seen = False
        self._last_pose_s = -math.inf
        self._next_heartbeat_s = now
        interval = config.logging.status_interval_s
        self._status_interval_s = interval if interval > 0.0 else math.inf
        self._next_status_s = now + self._status_interval_s
        self._status_mark = (now, 0)
        self._keepalive = keepalive
        self._keepalive_interval_s = keepalive_interval_s
        self._next_keepalive_s = now if keepalive is not None else math.inf
        self.deadline_s = now
        """Monotonic time of the next timer deadline (``run`` calls ``poll`` once it has passed)."""

    @classmethod
    def from_config(cls, config: ServiceConfig, bus: can.BusABC, **kwargs: Any) -> ControlLoop:
        """The loop with the controller and reference the config names."""
        c = config.control
        reference = make_reference(c.reference, c.reference_d_m, (c.reference_x0_m, c.reference_y0_m, c.reference_theta0_rad))
        return cls(config, bus, make_controller(config.controller_kind, config.controller), reference, **kwargs)

    @property
    def state(self) -> ControllerState:
        return self.state_machine.state

    @property
    def reason(self) -> StopReason:
        return self.state_machine.reason

    # ---------------------------------------------------------------------- step

    def step(self, msg: can.Message | None) -> None:
        """One turn of the loop: handle ``msg`` (None: nothing was received), then run the timers
        if their deadline (``deadline_s``) has passed.

        Every driver of the loop goes through here: ``run`` (a blocking receive with a timeout of
        the time left until ``deadline_s``), the one-thread lockstep rig (every frame queued, then
        ``step(None)``) and the replay of a frame log (the clock set to each frame's timestamp).
        """
        if msg is not None:
            self.handle(msg)
        if self.clock() >= self.next_deadline_s:
            self.poll()

    @property
    def next_deadline_s(self) -> float:
        """When the timers are due next: the loop's own, or sooner when a frame just handled moved
        the drives' (a bring-up request to repeat goes out after that frame, not at the next timer)."""
        return min(self.deadline_s, self.drives.deadline_s)

    # ----------------------------------------------------------------- frames in

    def handle(self, msg: can.Message) -> None:
        """Process one received frame; an encoder frame is answered by one torque frame."""
        t0 = time.perf_counter()
        now = self.clock()
        if self.frame_log is not None:
            self.frame_log(msg)
        if msg.is_error_frame:
            self._on_error_frame(ErrorFrame.from_message(msg), now)
            return
        event = self.drives.decode(msg, now)
        if event is None:
            self.rx["other"] += 1
            return
        if event.foreign is not None:
            if self._echoes_own_frames and self._is_awaited_echo(msg):
                self.rx["own_echo"] += 1
            else:
                self._on_second_controller(event.foreign, now)
            return
        if event.feedback is not None and not self.timing.plausible(msg.timestamp, event.lost):
            if event.decoded is not None:
                self.receiver.revoke(event.decoded)  # a replay, a second drive, or feedback faster than 1/T
            self.estimator.drop_pending()
            self.rx["rejected"] += 1
            self._on_early(now)
            return
        if event.rejected is not None:
            encoder = event.label == "EncoderFeedback"
            if encoder:
                self.estimator.drop_pending()
            if event.rejected == "WRONGSEQUENCE":
                self._sequence_lost = self._sequence_lost or encoder
                periods = self._periods_lost_on_the_bus(event.label, msg.timestamp)
                if encoder:
                    self._resync_periods = periods
                if periods is not None:
                    self.rx["resync"] += 1
                    return
            self.rx["rejected"] += 1
            self._on_rejected(now, event.label, event.rejected)
            return
        self.rx[event.label] += 1
        if event.status is not None:
            self.application.on_drive_status(event.status)
        if event.condition is not None:
            self._on_drive_condition(event.condition.fault, now)
        if event.feedback is None and event.pose is None:
            return
        if self.timing.stale(msg.timestamp, self.wall_clock()):
            kind = EncoderFeedback if event.feedback is not None else PoseMeasurement
            self._on_stale(kind, msg.timestamp, now, t0, "on receipt")
            return
        if event.feedback is not None:
            self._on_encoder(event.feedback, event.lost, msg.timestamp, now, t0, event.ready, event.decoded is not None)
        elif event.pose is not None:
            self._last_pose_s = now
            if self._check_period:  # only ``_periods_lost_on_the_bus`` reads them, in real time
                self._pose_period.accept(msg.timestamp, 1 + event.lost)
                self._last_pose_counter = self.receiver.last_counter
            self.estimator.on_pose_frame(event.pose)

    def _on_encoder(
        self,
        feedback: EncoderFeedback,
        lost: int,
        stamp: float,
        now: float,
        t0: float,
        ready: bool = True,
        counted: bool = False,
    ) -> None:
        """One accepted feedback set, ``lost`` sets after the previous accepted one (``counted``: by
        an E2E alive counter); ``ready`` False: the drives do not apply torque yet (the set counts
        as incomplete)."""
        T = self.period_s
        sequence_lost, self._sequence_lost = self._sequence_lost, False
        resync, self._resync_periods = self._resync_periods, None
        counted_lost = lost
        unconfirmed = False
        if self._check_period and counted and self._last_stamp is not None:
            # In real time, when the counter may not have counted the periods since the last accepted
            # frame (a WRONGSEQUENCE resync; a gap long enough for a jump of 16 or more, which wraps
            # the modulo-15 counter: 16 reads as 1), they are the counters' jump modulo 15 (exact,
            # whatever was refused between) with the turns of 15 that the frame's place in the
            # drive's schedule says, where the two agree. The gap counts from when the last frame was
            # due (its predecessor's receive time and its counter's claim), not from its own receive
            # time: a last frame held up (sent on time, received late) shortens the time to the next
            # frame by as much as it was held, and a wrap after it would read as a jump within the
            # counter's reach. Where the two do not agree (without a law update either way), the place
            # alone counts after a resync; for a frame in sequence the counter's claim stands: a frame held up in a queue
            # looks like a silence to the receive times (a counter that paused with its sender
            # would too; the feedback timeout bounds that, and recovery resumes the reference where
            # the robot is). The rate check keeps the claim.
            #
            # A frame in sequence to which the place adds turns of the counter is the first after a
            # silence that wrapped it, or one held up that long in a queue (sent on time, received
            # late): the periods are right either way (after a held-up frame the next frames' places
            # give back what it was credited), its measurement only in the first case. It moves the
            # reference on and is answered with zero torque, without a law update (``unconfirmed_sets``):
            # a law update at a reference turns of the counter ahead of the measurement is a kick.
            gap_s = stamp - self._last_due_s
            place = self.timing.periods_since_last(stamp) if sequence_lost or gap_s > (COUNTER_MODULO - 1) * T else None
            if place is not None and sequence_lost and resync is not None:
                # Counted through the resync frame (its periods, on which its place and its counter
                # agreed) and this frame's jump from it, which the counter counts within its reach: a
                # frame held up a turn of the counter after a resync agrees with a count a turn on, so
                # its place only confirms the count (or, far above it, says the frame was held up).
                chained = resync + 1 + lost
                unconfirmed = not -LATE_AGREEMENT <= chained - place <= EARLY_AGREEMENT
                lost = chained - 1
            elif place is not None:
                exact = counter_agreeing_with_place(place, self._counter_jump(self._last_counter), COUNTER_MODULO)
                if exact is not None:
                    unconfirmed = not sequence_lost and exact - 1 > lost
                    lost = max(lost, exact - 1)
                else:
                    unconfirmed = True
                    if sequence_lost:
                        lost = max(lost, place - 1)
        if counted:
            self._last_counter = self.receiver.last_counter
        elapsed_s = (1 + lost) * T
        self.lost_frames += lost
        if (
            self._check_period
            and self._last_stamp is not None
            and abs(stamp - self._last_stamp - (1 + counted_lost) * T) > self._period_tolerance_s
        ):
            self.period_violations += 1
        self._last_due_s = stamp if self._last_stamp is None else min(stamp, self._last_stamp + (1 + counted_lost) * T)
        self._last_stamp = stamp
        self._rate_fault = self.timing.accept(stamp, lost, counted_lost, confirmed=not unconfirmed)
        if self._rate_fault is not None and self.state_machine.state is ControllerState.RUNNING:
            self.state_machine.fault(StopReason.FEEDBACK_RATE, now, self._rate_fault)
        timeout_s = self._feedback_timeout_s
        if self._encoder_seen and now - self._last_encoder_s > timeout_s:
            # Odometry cannot bridge a feedback gap: a pose from before it must not come back as current.
            self.estimator.on_feedback_gap(keep_pending=now - self._last_pose_s <= timeout_s)
            log_event(
                self.log, "feedback_gap", logging.WARNING, gap_s=now - self._last_encoder_s, pose_source=self.estimator.source
            )
        self._encoder_seen = True
        self._last_encoder_s = now
        clock_running, self._clock_running = self._clock_running, False
        wheel_speed_right, wheel_speed_left = feedback.wheel_speed_right_radps, feedback.wheel_speed_left_radps
        v = 0.5 * self._r_m * (wheel_speed_right + wheel_speed_left)
        w = 0.5 * self._r_m * (wheel_speed_right - wheel_speed_left) / self._R_m
        pose = self.estimator.advance(v, w, elapsed_s, self._d_hat_m)
        if pose is None or not ready:
            self.incomplete_sets += 1
            self.state_machine.on_incomplete_set()
            self._send_torque(0.0, 0.0, now, t0)
            return
        self._last_valid_s = now
        sm = self.state_machine
        if unconfirmed and sm.state is ControllerState.RUNNING and clock_running:
            self.unconfirmed_sets += 1
            self.k += 1 + lost
            self._clock_running = True
            self._send_torque(0.0, 0.0, now, t0)
            return
        if sm.state is not ControllerState.RUNNING:
            fault = self.active_fault(now)
            if self.updates:
                self._stopped_periods += 1 + lost
            if not sm.on_valid_set(fault is None, now):
                self._send_torque(0.0, 0.0, now, t0)
                return
            clock_running = False  # recovered: the reference paused with the stop, whatever came before
        if self.updates and not clock_running and self._resume_nearest:
            # The reference paused (a recovery, or incomplete sets while RUNNING: a pose lost for
            # longer than odometry may bridge) while the robot went on: see ``resume``. The pause's
            # length: encoder periods seen in SAFE_STOP, or the time since the last update when
            # frames were lost beyond what the E2E counter can count, or the sets were incomplete
            # (with a margin).
            n = max(self._stopped_periods, math.ceil(1.25 * (now - self._last_update_s) / T))
            self.k = nearest_sample(self.reference, self.k, n, T, pose.x_m, pose.y_m, pose.theta_rad)
        self._stopped_periods = 0
        periods = 1 + lost if clock_running else 1
        k = self.k + periods - 1
        meas = Measurement(pose.x_m, pose.y_m, pose.theta_rad, v, w)
        dt_s = periods * T if self.application.adapt() else 0.0  # frozen while the torque is not applied
        try:
            out = self.controller.update(self.reference.sample(k * T), meas, dt_s)
        except (ValueError, ArithmeticError) as error:  # the laws refuse a non-finite torque by raising
            self._stop_with_zero(StopReason.NON_FINITE_OUTPUT, now, t0, f"law refused the update: {error}")
            return
        if not (math.isfinite(out.tau_right_Nm) and math.isfinite(out.tau_left_Nm) and math.isfinite(out.d_hat)):
            detail = f"tau=({out.tau_right_Nm}, {out.tau_left_Nm}) d_hat={out.d_hat}"
            self._stop_with_zero(StopReason.NON_FINITE_OUTPUT, now, t0, detail)
            return
        self.k = k + 1
        self.updates += 1
        self._last_update_s = now
        self._clock_running = True
        self.last_output = out
        self._d_hat_m = out.d_hat
        wall_clock, max_age_s = self.wall_clock, self.timing.max_age_s  # timing.stale, inlined on the hot path
        if wall_clock() - stamp > max_age_s:  # stopped or starved while computing: never send it late
            self._on_stale(EncoderFeedback, stamp, now, t0, "when its torque was ready")
            return
        saturated = self.application.on_command(out.tau_right_Nm, out.tau_left_Nm) or self.application.drive_limited
        diverging = self.supervisor.check(out, saturated, now)
        if diverging is not None:
            self._stop_with_zero(StopReason.SUPERVISOR, now, t0, diverging)
            return
        self._send_torque(out.tau_right_Nm, out.tau_left_Nm, now, t0)
        # A process stopped between that check and the send put the torque out late: take it back at once.
        if wall_clock() - stamp > max_age_s:
            self._on_stale(EncoderFeedback, stamp, now, None, "when its torque went out")

    def _counter_jump(self, last: int | None) -> int | None:
        """Periods, modulo the counter's range, from the accepted frame whose alive counter was ``last``
        to the frame just decoded, by their counters (whatever was refused between them); None if unknown."""
        counter = self.receiver.last_counter
        if counter is None or last is None or counter >= COUNTER_MODULO:
            return None
        return (counter - last) % COUNTER_MODULO

    def _periods_lost_on_the_bus(self, label: str, stamp: float) -> int | None:
        """The periods since its stream's last accepted frame of a WRONGSEQUENCE encoder or pose frame
        that frames lost on the bus explain, else None: it comes
        after a silence of its stream longer than the counter can count (``max_delta_counter`` + 1
        periods) and its counter's jump agrees with the periods that passed (timing.counter_agreeing_with_place):
        the encoder's place in the drive's schedule, the pose stream's silence over its period. The
        frame is still refused, the next one counts the periods; it is not a bad frame (E2E_ERROR
        counts those): a replay or a second sender comes out of schedule or within the counter's reach."""
        if not self._check_period:
            return None
        reach = self.receiver.max_delta_counter + 1
        if label == "EncoderFeedback":
            place = self.timing.periods_since_last(stamp)  # by the schedule: a late previous frame does not shorten it
            if place is None or place < reach:
                return None
            last_counter = self._last_counter
        elif label == "PoseMeasurement":
            periods = self._pose_period.periods_since_last(stamp)
            if periods is None or periods < reach - self.config.control.period_tolerance:
                return None
            last_counter, place = self._last_pose_counter, round(periods)
        else:
            return None
        return counter_agreeing_with_place(place, self._counter_jump(last_counter), COUNTER_MODULO)

    def _on_stale(self, kind: type, stamp: float, now: float, t0: float | None, when: str) -> None:
        """An encoder or pose frame older than the bound (``when``: at which step it was found so): never
        used further; an encoder frame is answered with zero."""
        self.rx["stale"] += 1
        if kind is not EncoderFeedback:
            return
        self.estimator.drop_pending()
        sm = self.state_machine
        sm.on_incomplete_set()  # the backlog of a stall never counts toward recovery
        self._clock_running = False
        self.timing.restart()
        age_s = self.wall_clock() - stamp
        if sm.state is ControllerState.RUNNING:
            self._stop_with_zero(StopReason.STALE_FEEDBACK, now, t0, f"feedback {age_s:.4g} s old {when}")
        else:
            self._send_torque(0.0, 0.0, now, t0)

    def _stop_with_zero(self, reason: StopReason, now: float, t0: float | None, detail: str) -> None:
        """Answer the encoder frame being handled with zero torque, then enter SAFE_STOP: the zero is
        the next frame on the bus (after a late torque, its take-back), before the stop's heartbeat."""
        self._send_torque(0.0, 0.0, now, t0)
        self.state_machine.fault(reason, now, detail)

    def _is_awaited_echo(self, msg: can.Message) -> bool:
        """``msg`` is the copy of a frame this service sent, which a bus that echoes hands back once."""
        awaited = self._awaited_echoes.get(msg.arbitration_id)
        if awaited is None or msg.data not in awaited:
            return False
        awaited.remove(msg.data)
        return True

    def _on_second_controller(self, foreign: tuple[str, str], now: float) -> None:
        """A frame of the kinds this service sends (command, heartbeat) that it did not send: another controller."""
        name, status = foreign
        self.rx[f"foreign_{name}"] += 1
        self.state_machine.fault(StopReason.SECOND_CONTROLLER, now, f"a {name} frame from another sender ({status})")

    def _on_frame_log_stop(self, detail: str) -> None:
        self.state_machine.fault(StopReason.FRAME_LOG, self.clock(), detail)

    def _on_early(self, now: float) -> None:
        self._early.add(now)
        count = self._early.count(now)
        if count > self.config.safety.max_rejected_in_window:
            self.state_machine.fault(
                StopReason.FEEDBACK_RATE, now, f"{count} encoder frames too early in {self._early.window_s} s"
            )

    def _on_rejected(self, now: float, label: str = "", reason: str = "") -> None:
        if reason and self._reject_reasons[reason] == 0:
            log_event(self.log, "frame_rejected", logging.WARNING, frame=label, reason=reason, note="first of its kind; counted")
        self._reject_reasons[reason] += 1
        self._rejects.add(now)
        count = self._rejects.count(now)
        if count > self.config.safety.max_rejected_in_window:
            self.state_machine.fault(StopReason.E2E_ERROR, now, f"{count} rejected frames in {self._rejects.window_s} s")

    def _on_error_frame(self, frame: ErrorFrame, now: float) -> None:
        self.rx["error_frame"] += 1
        before = self.bus_health.condition
        self.bus_health.on_error_frame(frame, now)
        if self.bus_health.condition is not before:
            log_event(self.log, "bus_condition", logging.WARNING, condition=self.bus_health.condition.value, frame=frame.label)
        detail = self.bus_health.fault(now)
        if detail is not None:
            self.state_machine.fault(StopReason.BUS_ERROR, now, detail)

    def _on_rx_failure(self, error: can.CanError) -> None:
        """A failed receive (link down, interface gone): a counted bus error, the loop goes on."""
        now = self.clock()
        self.bus_health.on_rx_failure(error, now)
        log_event(self.log, "recv_failed", logging.WARNING, error=str(error))
        detail = self.bus_health.fault(now)
        if detail is not None:
            self.state_machine.fault(StopReason.BUS_ERROR, now, detail)

    def _on_drive_condition(self, detail: str | None, now: float) -> None:
        """A health report of the drives: ``detail`` None when healthy, else the fault."""
        if detail is not None:
            if self._drive_fault != detail:
                self._drive_fault = detail
                self.state_machine.fault(StopReason.DRIVE_FAULT, now, detail)
        else:
            self._drive_fault = None

    def active_fault(self, now: float) -> tuple[StopReason, str] | None:
        """The fault condition that holds now (it blocks INIT -> RUNNING and recovery), if any."""
        detail = self.bus_health.fault(now)
        if detail is not None:
            return StopReason.BUS_ERROR, detail
        count = self._rejects.count(now)
        if count > self.config.safety.max_rejected_in_window:
            return StopReason.E2E_ERROR, f"{count} rejected frames in {self._rejects.window_s} s"
        if self._drive_fault is not None:
            return StopReason.DRIVE_FAULT, self._drive_fault
        if self._rate_fault is not None:
            return StopReason.FEEDBACK_RATE, self._rate_fault
        early = self._early.count(now)
        if early > self.config.safety.max_rejected_in_window:
            return StopReason.FEEDBACK_RATE, f"{early} encoder frames too early in {self._early.window_s} s"
        return None

    # ---------------------------------------------------------------- frames out

    def _send_torque(self, tau_right_Nm: float, tau_left_Nm: float, now: float, t0: float | None = None) -> None:
        self._torque_nonzero = tau_right_Nm != 0.0 or tau_left_Nm != 0.0
        self._send_all(self.drives.torque_frames(tau_right_Nm, tau_left_Nm), "TorqueCommand", now)
        if t0 is not None:
            self.loop_times.add(time.perf_counter() - t0)

    def _send_all(self, frames: Iterable[can.Message], kind: str, now: float) -> bool:
        """Send ``frames`` in order (counted once as ``kind`` when all went out); True when all did."""
        ok, sent_any = True, False
        for msg in frames:
            ok = self._send(msg, kind, now, count=False) and ok
            sent_any = True
        if ok and sent_any:
            self.tx[kind] += 1
        return ok

    def _send(self, msg: can.Message, kind: str, now: float, count: bool = True) -> bool:
        """Send one frame; a failure (ENOBUFS, full queue, bus down) is counted, never raised."""
        try:
            self.bus.send(msg, timeout=self._send_timeout_s)
        except can.CanError as error:
            self.bus_health.on_tx_failure(error, now)
            detail = self.bus_health.fault(now)
            if detail is not None:
                self.state_machine.fault(StopReason.BUS_ERROR, now, detail)
            return False
        if count:
            self.tx[kind] += 1
        if self._echoes_own_frames:
            self._awaited_echoes[msg.arbitration_id].append(msg.data)
        if self.frame_log is not None:
            msg.timestamp = time.time()
            msg.is_rx = False
            self.frame_log(msg)
        return True

    def _send_heartbeat(self, now: float) -> None:
        beat = ControllerHeartbeat(int(self.state_machine.state), int(self.state_machine.reason))
        self._send(self.sender.encode(beat), "ControllerHeartbeat", now)

    def _on_transition(self, transition: Transition) -> None:
        self.transition_count += 1
        if transition.new is ControllerState.SAFE_STOP:
            self.stops[transition.reason.name] += 1
        level = logging.WARNING if transition.new is ControllerState.SAFE_STOP else logging.INFO
        log_event(
            self.log,
            "state",
            level,
            old=transition.old.name,
            new=transition.new.name,
            reason=transition.reason.name,
            detail=transition.detail,
            k=self.k,
        )
        self._send_heartbeat(transition.t_s)
        frames = self.drives.on_state(transition.new, self.state_machine.can_recover, transition.t_s)
        self._send_all(frames, "drive", transition.t_s)

    # -------------------------------------------------------------------- timers

    def poll(self) -> None:
        """Run the timers (stale feedback, heartbeat, status line) and set ``deadline_s``."""
        now = self.clock()
        timeout_s = self._feedback_timeout_s
        if now - self._last_valid_s > timeout_s:
            if self.state_machine.state is ControllerState.RUNNING:
                stale = now - self._last_encoder_s > timeout_s
                reason = StopReason.FEEDBACK_TIMEOUT if stale else StopReason.POSE_TIMEOUT
                self.state_machine.fault(reason, now, f"no valid feedback set for {now - self._last_valid_s:.4g} s")
            if self._torque_nonzero:
                self._send_torque(0.0, 0.0, now)
        if now >= self._next_heartbeat_s:
            self._send_heartbeat(now)
            self._next_heartbeat_s = max(self._next_heartbeat_s + self.config.control.heartbeat_period_s, now)
        if self.frame_log is not None:
            self.frame_log.flush(now)
        if now >= self.drives.deadline_s:
            self._send_all(self.drives.poll(now, self.state_machine.state), "drive", now)
        if now >= self._next_status_s:
            log_event(self.log, "status", **self.status(now))
            self.loop_times.reset()
            self.supervisor.posture_error_peak = 0.0
            self._status_mark = (now, self.tx["TorqueCommand"])
            self._next_status_s += self._status_interval_s
        if self._keepalive is not None and now >= self._next_keepalive_s:
            self._keepalive()
            self._next_keepalive_s = max(self._next_keepalive_s + self._keepalive_interval_s, now)
        stale_s = self._last_valid_s + timeout_s
        # A valid set arriving later only moves the stale deadline later: one early poll, no miss.
        flush_s = self.frame_log.flush_deadline_s if self.frame_log is not None else math.inf
        self.deadline_s = min(
            self._next_heartbeat_s,
            self._next_status_s,
            self._next_keepalive_s,
            flush_s,
            self.drives.deadline_s,
            stale_s if stale_s > now else now + timeout_s,
        )

    def status(self, now: float | None = None) -> dict[str, Any]:
        """State, torque-frame rate, loop time p50/p99 since the last status line, frame counters."""
        now = self.clock() if now is None else now
        t_mark, tx_mark = self._status_mark
        p50_us, p99_us = self.loop_times.summary_us()
        elapsed = now - t_mark
        return {
            "state": self.state.name,
            "reason": self.reason.name,
            "rate_hz": (self.tx["TorqueCommand"] - tx_mark) / elapsed if elapsed > 0.0 else 0.0,
            "loop_p50_us": p50_us,
            "loop_p99_us": p99_us,
            "updates": self.updates,
            "lost_frames": self.lost_frames,
            "rx": dict(self.rx),
            "tx": dict(self.tx),
            "rejected": self.rejected(),
            "incomplete_sets": self.incomplete_sets,
            "unconfirmed_sets": self.unconfirmed_sets,
            "period_violations": self.period_violations,
            "adaptation_frozen_updates": self.application.frozen_updates,
            "saturated_updates": self.supervisor.saturated_updates,
            "posture_error": self.supervisor.posture_error,
            "posture_error_peak": self.supervisor.posture_error_peak,
            "transitions": self.transition_count,
            "stops": dict(self.stops),
            "d_hat_m": self._d_hat_m,
            "odometry_offset_m": self.estimator.fitted_offset_m,
            "odometry_offset_pairs": self.estimator.offset_fit.pairs,
            "odometry_offset_rejected_pairs": self.estimator.offset_fit.rejected,
            "pose_frames_unpaired": self.estimator.unpaired_frames,
            "phi_hat": list(self.last_output.phi_hat) if self.last_output is not None else None,
            "bus": self.bus_health.condition.value,
            "error_frames": dict(self.bus_health.error_frames),
            "tx_failures": dict(self.bus_health.tx_failures),
            "rx_failures": dict(self.bus_health.rx_failures),
            "frame_log_failures": 0 if self.frame_log is None else self.frame_log.failures,
            "unconfirmed_bus_recoveries": self.bus_health.unconfirmed,
        }

    def rejected(self) -> dict[str, int]:
        """Rejected frames so far by reason: E2E (WRONGCRC, REPEATED, WRONGSEQUENCE, WRONGDLC, WRONGTIME)
        and the drive profile's."""
        e2e = {status.name: n for status, n in self.receiver.counts.items() if not status.accepted and n}
        return {**e2e, **self.drives.rejected}

    # ------------------------------------------------------------------ run/stop

    def run(self, stop_event: threading.Event, on_ready: Callable[[], object] | None = None) -> None:
        """Bring the drives up (``start``), then receive and handle frames until ``stop_event`` is
        set, then ``shutdown``. ``on_ready`` is called once, when the drives are up, before the
        timers' first turn (the service's ``READY=1`` to systemd, before its first ``keepalive``).

        Each receive waits at most until the next timer deadline (and at most MAX_WAIT_S, so a
        stop request is seen promptly); the timers run when their deadline has passed.
        """
        bus, step, clock = self.bus, self.step, self.clock
        log_event(self.log, "started", state=self.state.name, channel=str(bus.channel_info), period_s=self.period_s)
        try:
            self.start()
            if on_ready is not None:
                on_ready()
            self.poll()
            while not stop_event.is_set():
                wait_s = min(MAX_WAIT_S, max(0.0, self.next_deadline_s - clock()))
                try:
                    msg = bus.recv(wait_s)
                except can.CanError as error:
                    self._on_rx_failure(error)
                    stop_event.wait(wait_s)  # a receive failing at once (interface gone) must not spin
                    msg = None
                step(msg)
        finally:
            self.shutdown()

    def start(self) -> None:
        """Bring the drives up (the profile's bring-up; may block, e.g. SDO); ``run`` calls it first,
        a driver of ``step`` calls it once before the first frame. Raises DriveBringUpError."""
        self.drives.start(self.bus, self.clock(), self.frame_log)
        self._take_torque_limit()
        if self.drives.profile != "native":  # the native drives need no bring-up
            log_event(self.log, "drives_up", profile=self.drives.profile, tau_max_Nm=self.drives.tau_max_Nm)

    def replay_start(self, logged: Sequence[can.Message]) -> Sequence[can.Message]:
        """``start`` for a replay of the frame log ``logged``: the drives take the state its bring-up
        left, sending nothing (``DrivePair.replay_start``); returns the frames ``start`` would have sent."""
        started = self.drives.replay_start(logged, self.clock())
        self._take_torque_limit()
        return started

    def _take_torque_limit(self) -> None:
        """The torque applied as commanded: the law's limit and the drives' frames' (known after bring-up)."""
        self.application.tau_max_Nm = min(self._law_tau_max_Nm, self.drives.tau_max_Nm)

    def shutdown(self) -> None:
        """Command zero torque, enter SAFE_STOP (OPERATOR) and log the final status.

        A zero frame the bus refuses (full queue, bus down) is sent again, the same frame so that
        its E2E counter stays in sequence, for up to ``feedback_timeout_s`` of wall time.
        """
        now = self.clock()
        self._torque_nonzero = False
        give_up_s = time.monotonic() + self._feedback_timeout_s
        for frame in self.drives.torque_frames(0.0, 0.0):
            while not self._send(frame, "TorqueCommand", self.clock()) and time.monotonic() < give_up_s:
                time.sleep(SHUTDOWN_RETRY_S)
        self._send_all(self.drives.stop_frames(), "drive", self.clock())
        self.state_machine.fault(StopReason.OPERATOR, now, "shutdown")
        log_event(self.log, "stopped", **self.status(now))

"""The adaptation supervisor: latches a stop (``StopReason.SUPERVISOR``) when the law is diverging.

Three checks, each on the law's own updates (RUNNING), each cheap enough for every cycle:

* persistent saturation: more than ``max_saturated_share`` of the updates of the last
  ``saturation_window_s`` commanded a torque at the limit (the law's ``tau_max_Nm`` or the frame's
  range) or ran while the drive reported TORQUE_LIMITED;
* estimates at their bounds: an estimate (d_hat, a phi_hat component, or phi_hat[1] - phi_hat[2])
  held on a bound of the projection for ``bounds_hold_s`` of law time (consecutive updates times
  the control period, so a stop or a slow machine does not count) (the bounds are chosen with the true
  parameters inside; an estimate that stays on one means the model does not explain the robot);
* a growing error: the peak posture error ||(e1, e2, e3)|| of (8) over ``error_window_s``
  windows rose in ``growth_windows`` consecutive windows, above ``growth_floor`` and at least
  doubling over them; or it exceeded ``max_posture_error`` (inf = off).

The stop latches: the service stays in SAFE_STOP with zero torque until an operator restarts it
(``systemctl restart controller-service``; docs/adaptation.md). The law's estimates cannot be
trusted after such a stop, and a restart begins from the configured d_hat(0), phi_hat(0).
"""

from __future__ import annotations

import math
from collections import deque

from controller_service.law.params import Projection
from controller_service.law.projection import at_bounds
from controller_service.law.types import ControlOutput
from controller_service.service.config import SupervisorConfig


class Supervisor:
    """Watches the law's updates; ``check`` returns the reason to latch a stop, or None."""

    def __init__(self, config: SupervisorConfig, projection: Projection | None, adapt_d: bool, period_s: float) -> None:
        self.config = config
        self._bounds_hold_updates = math.ceil(config.bounds_hold_s / period_s - 1e-9)
        self._projection = projection
        self._adapt_d = adapt_d
        self._update_times: deque[float] = deque()
        """Times of the law's updates within the saturation window [s]."""
        self._saturated_times: deque[float] = deque()
        """Times of those of them at the torque limit [s]."""
        self._bound_updates: dict[str, int] = {}
        self._window_end = -math.inf
        self._window_peak = 0.0
        self._peaks: deque[float] = deque(maxlen=config.growth_windows + 1)
        self.saturated_updates = 0
        """Law updates at the torque limit, in total."""
        self.posture_error = math.nan
        """||(e1, e2, e3)|| of the latest update."""
        self.posture_error_peak = 0.0
        """Largest ||(e1, e2, e3)|| since the status line last cleared it."""

    def check(self, out: ControlOutput, saturated: bool, now: float) -> str | None:
        """One law update at monotonic time ``now`` [s]; ``saturated``: its torque is at the limit."""
        e = math.sqrt(out.e1 * out.e1 + out.e2 * out.e2 + out.e3 * out.e3)
        self.posture_error = e
        if e > self.posture_error_peak:
            self.posture_error_peak = e
        if not self.config.enabled:
            self.saturated_updates += saturated
            return None
        return self._saturation(saturated, now) or self._bounds(out) or self._error(e, now)

    def _saturation(self, saturated: bool, now: float) -> str | None:
        cfg = self.config
        times, saturated_times = self._update_times, self._saturated_times
        times.append(now)
        if saturated:
            saturated_times.append(now)
            self.saturated_updates += 1
        horizon = now - cfg.saturation_window_s
        while times[0] <= horizon:
            times.popleft()
        while saturated_times and saturated_times[0] <= horizon:
            saturated_times.popleft()
        if not saturated_times:
            return None
        # Judged only over a full window (the first update of it at least a window ago).
        full = now - times[0] >= 0.9 * cfg.saturation_window_s
        share = len(saturated_times) / len(times)
        if full and share > cfg.max_saturated_share:
            return f"persistent saturation: {share:.0%} of the updates in {cfg.saturation_window_s:g} s at the torque limit"
        return None

    def _bounds(self, out: ControlOutput) -> str | None:
        proj = self._projection
        if proj is None:
            return None
        names = at_bounds(out.d_hat, out.phi_hat, proj, self._adapt_d)
        held = self._bound_updates
        if not names and not held:
            return None
        for name in list(held):
            if name not in names:
                del held[name]
        for name in names:
            held[name] = n = held.get(name, 0) + 1
            if n >= self._bounds_hold_updates:
                return f"estimate at its bound: {name} for {n} updates (d_hat={out.d_hat:.4g}, phi_hat={out.phi_hat})"
        return None

    def _error(self, e: float, now: float) -> str | None:
        cfg = self.config
        if e > cfg.max_posture_error:
            return f"posture error {e:.4g} > max_posture_error {cfg.max_posture_error:g}"
        if now < self._window_end:
            if e > self._window_peak:
                self._window_peak = e
            return None
        if self._window_end > -math.inf:
            self._peaks.append(self._window_peak)
        self._window_end = now + cfg.error_window_s
        self._window_peak = e
        peaks = self._peaks
        growing = len(peaks) == peaks.maxlen and peaks[1] > cfg.growth_floor and peaks[-1] >= 2.0 * peaks[0]
        if growing and all(b > a for a, b in zip(peaks, list(peaks)[1:])):
            rounded = ", ".join(f"{p:.3g}" for p in peaks)
            return f"growing posture error: window peaks {rounded} over {len(peaks) * cfg.error_window_s:g} s"
        return None

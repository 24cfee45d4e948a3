"""Baselines on the same interface as the proposed law.

* ``KnownOffsetController`` (the paper's reference [18]) lives in ``adaptive.py``: it is the same
  law with d known; it is re-exported here.
* ``FierroLewisController``: Fierro & Lewis (1995), "backstepping kinematics into dynamics", with
  all parameters known. Kinematic control of Kanayama type on the axle center C, computed-torque
  velocity loop ``tau = B_bar^-1 (M_bar (V_c' + K4 (V_c - V)))`` with ``M_bar = diag(m, I - m d^2)``.
"""

from __future__ import annotations

import math

from controller_service.law.adaptive import KnownOffsetController, kinematic_law, wrap_angle
from controller_service.law.params import FierroLewisConfig
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample
from controller_service.law.validation import ValidationError

__all__ = ["FierroLewisController", "KnownOffsetController"]


class FierroLewisController:
    """Backstepping with known m, I, d (Fierro & Lewis 1995); no adaptation state.

    The reference robot is taken to have the same offset d as the robot (as in (7)), so its
    axle center is ``C_r = M_r - d (cos th_r, sin th_r)`` and moves with ``(v_r, w_r)``.
    Errors in the robot frame at C: ``ex, ey`` and ``eth = wrap(th_r - th)``;
    ``v_c = v_r cos eth + kx ex``, ``w_c = w_r + v_r (ky ey + kth sin eth)``; ``V_c'`` analytic.
    ``ControlOutput.e1..e3`` are the paper's errors (8), so logs compare across controllers;
    ``eta = V - V_c`` with this law's own ``V_c``.
    """

    name = "fierro-lewis"

    def __init__(self, config: FierroLewisConfig | None = None) -> None:
        cfg = config if config is not None else FierroLewisConfig()
        self.config = cfg
        self._M11 = cfg.m_kg
        self._M22 = cfg.I_kgm2 - cfg.m_kg * cfg.d_m**2
        self._phi = (cfg.m_kg, cfg.I_kgm2, cfg.m_kg * cfg.d_m**2)
        self._half_r = 0.5 * cfg.geometry.r_m
        self._inv_R = 1.0 / cfg.geometry.R_m

    def reset(self) -> None:
        """Nothing to reset: the law has no internal state."""

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        """Torque for this instant (``dt_s`` is checked but unused: no adaptation)."""
        if not 0.0 <= dt_s < math.inf:
            raise ValidationError("dt_s", dt_s, "a finite number >= 0")
        cfg = self.config
        d = cfg.d_m
        x, y, th, v, w = meas
        xr, yr, thr, vr, wr, dvr, dwr, _, _ = ref
        c, s = math.cos(th), math.sin(th)
        dx = (xr - d * math.cos(thr)) - (x - d * c)
        dy = (yr - d * math.sin(thr)) - (y - d * s)
        ex = c * dx + s * dy
        ey = -s * dx + c * dy
        eth = wrap_angle(thr - th)
        cos_eth, sin_eth = math.cos(eth), math.sin(eth)
        v_c = vr * cos_eth + cfg.kx * ex
        w_c = wr + vr * (cfg.ky * ey + cfg.kth * sin_eth)
        # Error dynamics at C: ex' = w ey - v + v_r cos eth, ey' = -w ex + v_r sin eth, eth' = w_r - w.
        dex = w * ey - v + vr * cos_eth
        dey = -w * ex + vr * sin_eth
        deth = wr - w
        dv_c = dvr * cos_eth - vr * sin_eth * deth + cfg.kx * dex
        dw_c = dwr + dvr * (cfg.ky * ey + cfg.kth * sin_eth) + vr * (cfg.ky * dey + cfg.kth * cos_eth * deth)
        u1 = self._M11 * (dv_c + cfg.k4_v * (v_c - v))
        u2 = self._M22 * (dw_c + cfg.k4_w * (w_c - w)) * self._inv_R
        tau_r = self._half_r * (u1 + u2)
        tau_l = self._half_r * (u1 - u2)
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            raise ValueError(f"non-finite torque ({tau_r}, {tau_l}) from measurement {meas} and reference {ref}")
        tau_max = cfg.tau_max_Nm
        tau_r = min(max(tau_r, -tau_max), tau_max)
        tau_l = min(max(tau_l, -tau_max), tau_max)
        kin = kinematic_law(ref, x, y, th, d, 1.0, 1.0)
        return ControlOutput(tau_r, tau_l, kin.e1, kin.e2, kin.e3, v - v_c, w - w_c, v_c, w_c, d, self._phi, dv_c, dw_c)

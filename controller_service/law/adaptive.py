"""The adaptive tracking law of Hu & Wang (2011): (5), (8), (21), (27), (28), (29).

Hot path: ``update`` is pure Python on floats (no numpy, no allocation beyond the returned
NamedTuple), a few microseconds per call.

Readings of the paper made here (docs/paper-notes.md, items 1 and 4):

* (29) as derived: ``d_hat' = -(1/a) e2 (k2 S - eta2)`` with ``S = e1 Z2r - e2 Z1r + e2 d_hat + e3``;
  the printed third term ``k2 e2 d_hat`` is available as ``d_hat_law="printed"`` for comparison only.
* ``Y`` of (19) needs ``v_c'`` and ``w_c'``. They are computed analytically from the measured
  ``V = (v, w)`` and the reference's derivatives, with ``e1'``, ``e2'``, ``e3'`` from (10); the only
  unknown, ``d`` in ``e2' = -e1 w - Z1r (w - w_r) + d (w - w_r)``, is replaced by ``d_hat``
  (certainty equivalence). The resulting ``w_c'`` differs from the true one by
  ``-k2 (d_hat - Z1r)(d - d_hat)(w - w_r)``, which vanishes when ``d_hat = d`` or ``w = w_r``.
  (Taking ``Z2r'`` from the reference sample inside ``e2'`` instead would leave an error
  ``(d - d_hat) w`` that persists at ``w = w_r`` and stalls the tracking.)
* The adaptation (28), (29) is integrated in discrete time at the control rate: ``update`` computes
  the torque with the current estimates, then advances ``d_hat`` and ``phi_hat`` by one explicit
  Euler step of ``dt_s``, then projects them onto the bounds of physical plausibility
  (``controller_service.law.projection``; off only with ``projection=None``).
* (28), (29) assume that the torque (27) acts on the robot: L' of (33) then has no term in the
  torque error. When the law saturates a wheel torque (``tau_max_Nm``), L' gains
  ``eta^T B_bar (tau_sat - tau)``, of unknown sign, so that update leaves the estimates as they
  are (the step is frozen). A caller that knows the drive did not apply the torque (watchdog,
  limit, fault) freezes the adaptation the same way by passing ``dt_s = 0``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from controller_service.law.params import AdaptiveConfig, DHatLaw, KnownOffsetConfig, Vector3
from controller_service.law.projection import project_d_hat, project_phi_hat
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample
from controller_service.law.validation import ValidationError

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """The angle wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, _TWO_PI)
    return wrapped + _TWO_PI if wrapped <= -_PI else wrapped


class KinematicTerms(NamedTuple):
    """Posture errors (8), the virtual control (21) and the reference in the coordinates (5).

    ``dZ1r``, ``dZ2r`` are the time derivatives of Z1r, Z2r computed from the reference sample's own
    velocity (for a reference robot of (7) they equal ``w_r Z2r + v_r`` and ``-w_r Z1r + d w_r``).
    """

    e1: float
    e2: float
    e3: float
    S: float
    v_c: float
    w_c: float
    Z1r: float
    Z2r: float
    dZ1r: float
    dZ2r: float


def kinematic_law(
    ref: ReferenceSample, x_m: float, y_m: float, theta_rad: float, d_hat: float, k1: float, k2: float
) -> KinematicTerms:
    """Errors (5), (8) (e3 wrapped to (-pi, pi]) and the virtual control V_c of (21).

    ``S = e1 Z2r - e2 Z1r + e2 d_hat + e3``; ``v_c = v_r - k1 e1``; ``w_c = w_r - k2 S``.
    """
    xr, yr, thr, vr, wr, _, _, dxr, dyr = ref
    c = math.cos(theta_rad)
    s = math.sin(theta_rad)
    cr = math.cos(thr)
    sr = math.sin(thr)
    Z1r = xr * cr + yr * sr
    Z2r = -xr * sr + yr * cr
    e1 = x_m * c + y_m * s - Z1r
    e2 = -x_m * s + y_m * c - Z2r
    e3 = wrap_angle(theta_rad - thr)
    S = e1 * Z2r - e2 * Z1r + e2 * d_hat + e3
    return KinematicTerms(
        e1,
        e2,
        e3,
        S,
        vr - k1 * e1,
        wr - k2 * S,
        Z1r,
        Z2r,
        dxr * cr + dyr * sr + wr * Z2r,
        -dxr * sr + dyr * cr - wr * Z1r,
    )


def d_hat_rate(kin: KinematicTerms, d_hat: float, eta2: float, k2: float, a: float, law: DHatLaw) -> float:
    """The d_hat adaptation (29): derived ``-(1/a) e2 (k2 S - eta2)``, or the printed variant.

    With eta2 = 0 the derived law is (22) corrected as in docs/paper-notes.md, item 1.
    """
    e2 = kin.e2
    if law == "derived":
        return -e2 * (k2 * kin.S - eta2) / a
    # Printed (29): the third term reads k2 e2 d_hat instead of k2 e2^2 d_hat.
    return -(k2 * e2 * (kin.e1 * kin.Z2r - e2 * kin.Z1r + kin.e3) + k2 * e2 * d_hat - eta2 * e2) / a


def _robust(eta: float, N: float, eps: float) -> float:
    """N sgn(eta), or N sat(eta / eps) inside a boundary layer eps > 0."""
    if eps > 0.0:
        ratio = eta / eps
        return N * (1.0 if ratio > 1.0 else -1.0 if ratio < -1.0 else ratio)
    return N * ((eta > 0.0) - (eta < 0.0))


class _CertaintyEquivalenceLaw:
    """(21), (27), (28) with d_hat either adapted by (29) or fixed (the known-d law of [18])."""

    name: str

    def __init__(self, law: AdaptiveConfig, d_hat0_m: float, adapt_d: bool) -> None:
        self.config = law
        g = law.gains
        self._k1, self._k2, self._k3, self._k4, self._a = g.k1, g.k2, g.k3, g.k4, g.a
        G = g.gamma
        # phi_hat' = -Gamma Y^T eta with Y^T eta = (v_c' eta1, w_c' eta2, -w_c' eta2): only two columns matter.
        self._gamma_cols = tuple((G[i][0], G[i][1] - G[i][2]) for i in range(3))
        self._half_r = 0.5 * law.geometry.r_m
        self._inv_R = 1.0 / law.geometry.R_m
        rb = law.robust
        self._robust = (rb.N_force_N, rb.boundary_layer_v_mps, rb.N_moment_Nm, rb.boundary_layer_w_radps)
        self._tau_max = law.tau_max_Nm
        self._projection = law.projection
        self._gamma_diag = (G[0][0], G[1][1], G[2][2])
        self._d_hat_law = law.d_hat_law
        self._adapt_d = adapt_d
        self._d_hat0 = float(d_hat0_m)
        self._phi_hat0 = law.phi_hat0
        self.reset()

    def reset(self) -> None:
        """Back to the initial estimates d_hat(0), phi_hat(0)."""
        self._d_hat = self._d_hat0
        self._p1, self._p2, self._p3 = self._phi_hat0

    @property
    def d_hat(self) -> float:
        """Current estimate of d [m]."""
        return self._d_hat

    @property
    def phi_hat(self) -> Vector3:
        """Current estimate of phi = (m, I, m d^2) [kg, kg m^2, kg m^2]."""
        return (self._p1, self._p2, self._p3)

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        """Torque (27) for the current estimates, then one adaptation step (28), (29) of ``dt_s``.

        Raises ValueError (estimates unchanged) on a negative/non-finite ``dt_s`` or when the
        torque is not finite (e.g. a NaN measurement): a NaN torque never leaves the law.
        """
        if not 0.0 <= dt_s < math.inf:
            raise ValidationError("dt_s", dt_s, "a finite number >= 0")
        x, y, th, v, w = meas
        d_hat = self._d_hat
        k1, k2 = self._k1, self._k2
        kin = kinematic_law(ref, x, y, th, d_hat, k1, k2)
        e1, e2, e3, S, v_c, w_c, Z1r, Z2r, dZ1r, dZ2r = kin
        eta1 = v - v_c
        eta2 = w - w_c
        d_hat_dot = d_hat_rate(kin, d_hat, eta2, k2, self._a, self._d_hat_law) if self._adapt_d else 0.0

        # v_c', w_c' analytically: (10) with the measured V, d -> d_hat in e2' (certainty equivalence).
        # (10) holds for a reference robot (7) sharing the robot's d, so d_hat replaces d in both
        # Z2' and Z2r': the error (d - d_hat)(w - w_r) vanishes as w -> w_r.
        dw = w - ref.w_radps
        de1 = e2 * w + Z2r * dw + v - ref.v_mps
        de2 = -e1 * w + (d_hat - Z1r) * dw
        de3 = dw
        dS = de1 * Z2r + e1 * dZ2r + de2 * (d_hat - Z1r) - e2 * dZ1r + e2 * d_hat_dot + de3
        dv_c = ref.dv_mps2 - k1 * de1
        dw_c = ref.dw_radps2 - k2 * dS

        # (27): tau = B_bar^-1 (Y phi_hat - [e1; S] - [k3 eta1; k4 eta2] - sgn(eta) N).
        p1, p2, p3 = self._p1, self._p2, self._p3
        N1, eps1, N2, eps2 = self._robust
        u1 = dv_c * p1 - e1 - self._k3 * eta1
        u2 = dw_c * (p2 - p3) - S - self._k4 * eta2
        if N1 > 0.0:
            u1 -= _robust(eta1, N1, eps1)
        if N2 > 0.0:
            u2 -= _robust(eta2, N2, eps2)
        u2 *= self._inv_R
        tau_r = self._half_r * (u1 + u2)
        tau_l = self._half_r * (u1 - u2)
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            raise ValueError(f"non-finite torque ({tau_r}, {tau_l}) from measurement {meas} and reference {ref}")
        tau_max = self._tau_max
        if abs(tau_r) > tau_max or abs(tau_l) > tau_max:
            tau_r = tau_max if tau_r > tau_max else -tau_max if tau_r < -tau_max else tau_r
            tau_l = tau_max if tau_l > tau_max else -tau_max if tau_l < -tau_max else tau_l
            dt_s = 0.0  # saturated: (27) is not what acts, so (28), (29) are frozen for this step

        # (28): phi_hat' = -Gamma Y^T eta; (29): d_hat'; explicit Euler over dt_s.
        q1 = dv_c * eta1
        q2 = dw_c * eta2
        (g11, g12), (g21, g22), (g31, g32) = self._gamma_cols
        p1n = p1 - dt_s * (g11 * q1 + g12 * q2)
        p2n = p2 - dt_s * (g21 * q1 + g22 * q2)
        p3n = p3 - dt_s * (g31 * q1 + g32 * q2)
        d_hat_n = d_hat + dt_s * d_hat_dot
        proj = self._projection
        if proj is not None:
            p1n, p2n, p3n = project_phi_hat((p1n, p2n, p3n), self._gamma_diag, proj)
            if self._adapt_d:
                d_hat_n = project_d_hat(d_hat_n, proj)
        self._p1, self._p2, self._p3 = p1n, p2n, p3n
        self._d_hat = d_hat_n
        return ControlOutput(tau_r, tau_l, e1, e2, e3, eta1, eta2, v_c, w_c, d_hat, (p1, p2, p3), dv_c, dw_c)


class AdaptiveController(_CertaintyEquivalenceLaw):
    """The proposed controller: d unknown (d_hat by (29)), phi unknown (phi_hat by (28))."""

    name = "adaptive"

    def __init__(self, config: AdaptiveConfig | None = None) -> None:
        law = config if config is not None else AdaptiveConfig()
        super().__init__(law, law.d_hat0_m, adapt_d=True)


class KnownOffsetController(_CertaintyEquivalenceLaw):
    """The controller of the paper's reference [18]: the same law with d known (d_hat = d, no (29))."""

    name = "known-offset"

    def __init__(self, config: KnownOffsetConfig | None = None) -> None:
        cfg = config if config is not None else KnownOffsetConfig()
        super().__init__(cfg.law, cfg.d_m, adapt_d=False)

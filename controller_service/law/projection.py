"""Projection of the adapted estimates onto their bounds of physical plausibility.

The discrete-time adaptation (28), (29) takes one explicit Euler step; this module maps its result
back onto the convex set

    d_min <= d_hat <= d_max,    phi_min <= phi_hat <= phi_max (componentwise),
    phi_hat_2 - phi_hat_3 >= J_min        (I - m d^2, the yaw entry of M_bar in (16), stays > 0)

by the projection in the norm of the Lyapunov function (30): ``a d_tilde^2`` for d_hat and
``phi_tilde^T Gamma^-1 phi_tilde`` for phi_hat, with Gamma diagonal. That projection is
non-expansive towards any point of the set: when the true (d, phi) lie in it, projecting never
increases the parameter part of (30), so the argument (31)-(33) of Theorem 2 goes through
unchanged (the adaptation term of L' only gains a non-positive part). See docs/adaptation.md.
"""

from __future__ import annotations

from controller_service.law.params import Projection, Vector3


def clip(x: float, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi]."""
    return lo if x < lo else hi if x > hi else x


def project_d_hat(d_hat: float, proj: Projection) -> float:
    """d_hat clipped to [d_min_m, d_max_m] (the a-weighted projection of a scalar is the clip)."""
    return clip(d_hat, proj.d_min_m, proj.d_max_m)


def project_phi_hat(phi_hat: Vector3, gamma_diag: Vector3, proj: Projection) -> Vector3:
    """phi_hat projected onto the box and the half-plane phi_2 - phi_3 >= J_min in the Gamma^-1 norm.

    ``gamma_diag`` is the diagonal of Gamma (> 0). phi_1 decouples (a clip). For (phi_2, phi_3):
    the box clip is the answer when it satisfies the half-plane; otherwise the half-plane is
    active at the optimum, and the minimiser of (p2 - x2)^2 / g2 + (p3 - x3)^2 / g3 on the segment
    p2 - p3 = J_min inside the box is the unconstrained one clipped to the segment.
    """
    lo, hi = proj.phi_min, proj.phi_max
    p1 = clip(phi_hat[0], lo[0], hi[0])
    x2, x3 = phi_hat[1], phi_hat[2]
    p2, p3 = clip(x2, lo[1], hi[1]), clip(x3, lo[2], hi[2])
    J = proj.yaw_inertia_min_kgm2
    if p2 - p3 >= J:
        return (p1, p2, p3)
    w2, w3 = 1.0 / gamma_diag[1], 1.0 / gamma_diag[2]
    s = (w2 * x2 + w3 * (x3 + J)) / (w2 + w3)
    s = clip(s, max(lo[1], lo[2] + J), min(hi[1], hi[2] + J))
    return (p1, s, s - J)


def at_bounds(d_hat: float, phi_hat: Vector3, proj: Projection, adapt_d: bool = True) -> tuple[str, ...]:
    """Names of the estimates that sit on a bound of ``proj`` (for the supervisor and the logs)."""
    p1, p2, p3 = phi_hat
    lo, hi = proj.phi_min, proj.phi_max
    if (
        (not adapt_d or proj.d_min_m < d_hat < proj.d_max_m)
        and lo[0] < p1 < hi[0]
        and lo[1] < p2 < hi[1]
        and lo[2] < p3 < hi[2]
        and p2 - p3 > proj.yaw_inertia_min_kgm2
    ):
        return ()  # strictly inside: the supervisor asks on every update, and this is the usual answer
    names: list[str] = []
    if adapt_d and d_hat in (proj.d_min_m, proj.d_max_m):
        names.append("d_hat")
    for i in range(3):
        if phi_hat[i] in (proj.phi_min[i], proj.phi_max[i]):
            names.append(f"phi_hat[{i}]")
    if phi_hat[1] - phi_hat[2] <= proj.yaw_inertia_min_kgm2:
        names.append("phi_hat[1]-phi_hat[2]")
    return tuple(names)

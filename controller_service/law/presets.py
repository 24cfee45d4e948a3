"""Named controller presets: configs of the proposed law that the service, the HIL rig and the lab accept by name.

* ``paper``: the paper's Section 4 as printed (``AdaptiveConfig()``: k1 = 2, k2 = 0.5, k3 = 2,
  k4 = 0.5, a = 1, Gamma = I, no robust term).
* ``tuned``: the same law (21), (27), (28), (29) with positive gains found by ``robot-sweep tune
  examples/tune-paper.toml`` for the paper's robot (r = 0.15 m, R = 0.75 m): posture error below 0.01
  within 2.5 s on the paper circle for >= 95 % of plants with m, I, d within +-30 % and per-wheel
  friction up to 0.2 N.m Coulomb and 0.002 N.m.s/rad viscous, peak wheel torque <= 5 N.m
  (docs/sweep.md). The robust term N sgn(eta) of (27) bounds friction as (20) asks (N covers the
  friction range), with a boundary layer against chattering; the projection keeps the estimates
  physical. The initial estimates are the paper's (d_hat(0) = 0.2 m, phi_hat(0) = (0.8, 1.5, 0.3)).
"""

from __future__ import annotations

from controller_service.law.params import AdaptiveConfig, AdaptiveGains, Projection, RobustTerm

CONTROLLER_PRESETS: dict[str, AdaptiveConfig] = {
    "paper": AdaptiveConfig(),
    # `robot-sweep tune examples/tune-paper.toml --out docs/sweep` (docs/sweep/tuned.toml, its score).
    "tuned": AdaptiveConfig(
        gains=AdaptiveGains(
            k1=5.14,
            k2=4.09,
            k3=27.9,
            k4=31.1,
            a=2.32,
            gamma=((0.228, 0.0, 0.0), (0.0, 6.98, 0.0), (0.0, 0.0, 0.119)),
        ),
        robust=RobustTerm(N_force_N=18.2, N_moment_Nm=0.175, boundary_layer_v_mps=0.0219, boundary_layer_w_radps=0.115),
        projection=Projection(d_min_m=0.0, d_max_m=0.5, phi_min=(0.1, 0.01, 0.0), phi_max=(100.0, 50.0, 25.0)),
    ),
}
"""Preset name -> config of the proposed ("adaptive") law."""


def controller_preset(name: str) -> AdaptiveConfig:
    """The preset ``name``; ValueError naming the allowed names otherwise."""
    try:
        return CONTROLLER_PRESETS[name]
    except KeyError:
        raise ValueError(f"controller preset = {name!r} is out of range: allowed {sorted(CONTROLLER_PRESETS)}") from None

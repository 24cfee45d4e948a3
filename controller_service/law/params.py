"""Parameters of the tracking laws: frozen, validated at construction, SI units.

Defaults are the paper's Section 4 (R = 0.75 m, r = 0.15 m, k1 = 2, k2 = 0.5, k3 = 2, k4 = 0.5,
a = 1, d_hat(0) = 0.2 m as Figure 4 suggests, phi_hat(0) = (0.8, 1.5, 0.3) under the reading
"the printed phi values are the initial estimates", Gamma = identity, no robust term, no saturation),
plus what the paper does not have: the estimates are projected onto bounds of physical
plausibility (``Projection``; ``projection = "off"`` only for research). A bad value raises
``ValidationError`` (a ``ValueError``,
``controller_service.law.validation``) carrying the field's path, the value and the allowed range.

Each config has ``from_dict`` (unknown keys are refused the same way, by their path) and ``to_dict``
so that it round-trips through TOML/JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, TypeVar

from controller_service.law.validation import (
    ValidationError,
    check,
    check_choice,
    check_keys,
    check_real,
    check_table,
    check_vector,
)

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vector3 = tuple[float, float, float]
DHatLaw = Literal["derived", "printed"]

IDENTITY3: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _real(obj: object, name: str, lo: float = -math.inf, *, lo_open: bool = False, allow_inf: bool = False) -> None:
    """Check the float field ``name`` of the frozen ``obj`` (the one range check) and store it as a float."""
    object.__setattr__(obj, name, check_real(name, getattr(obj, name), lo, lo_open=lo_open, allow_inf=allow_inf))


def _finite(name: str, value: object) -> float:
    return float(check_real(name, value))


def _vector3(name: str, value: object) -> Vector3:
    x0, x1, x2 = check_vector(name, value, 3)
    return (x0, x1, x2)


def _instance(name: str, value: object, cls: type | tuple[type, ...]) -> None:
    first = cls[0] if isinstance(cls, tuple) else cls
    check(name, value, isinstance(value, cls), f"a table of {first.__name__} keys")


def cholesky3(a: Matrix3) -> Matrix3 | None:
    """Lower Cholesky factor of a symmetric 3x3 matrix, or None when it is not positive definite."""
    l11_sq = a[0][0]
    if l11_sq <= 0.0:
        return None
    l11 = math.sqrt(l11_sq)
    l21 = a[1][0] / l11
    l31 = a[2][0] / l11
    l22_sq = a[1][1] - l21 * l21
    if l22_sq <= 0.0:
        return None
    l22 = math.sqrt(l22_sq)
    l32 = (a[2][1] - l31 * l21) / l22
    l33_sq = a[2][2] - l31 * l31 - l32 * l32
    if l33_sq <= 0.0:
        return None
    return ((l11, 0.0, 0.0), (l21, l22, 0.0), (l31, l32, math.sqrt(l33_sq)))


def _gamma(value: object) -> Matrix3:
    """Gamma as a symmetric positive definite 3x3 matrix; a 3-vector means its diagonal."""
    shape = "a 3x3 matrix or its 3-diagonal"
    check("gamma", value, isinstance(value, (list, tuple)) and len(value) == 3, shape)
    assert isinstance(value, (list, tuple))
    if all(isinstance(x, (int, float)) for x in value):
        diag = _vector3("gamma", value)
        rows = [[diag[i] if i == j else 0.0 for j in range(3)] for i in range(3)]
    else:
        check("gamma", value, all(isinstance(row, (list, tuple)) and len(row) == 3 for row in value), shape)
        rows = [[_finite(f"gamma[{i}][{j}]", x) for j, x in enumerate(row)] for i, row in enumerate(value)]
    for i in range(3):
        for j in range(i):
            scale = max(1.0, abs(rows[i][j]), abs(rows[j][i]))
            check("gamma", value, abs(rows[i][j] - rows[j][i]) <= 1e-12 * scale, "a symmetric matrix")
    matrix: Matrix3 = (
        (rows[0][0], rows[0][1], rows[0][2]),
        (rows[1][0], rows[1][1], rows[1][2]),
        (rows[2][0], rows[2][1], rows[2][2]),
    )
    check("gamma", value, cholesky3(matrix) is not None, "a positive definite matrix")
    return matrix


T = TypeVar("T")


def _from_dict(cls: type[T], data: object, nested: Mapping[str, type] | None = None) -> T:
    """Build a frozen config from a table; errors name the field's path within ``data``."""
    table = check_table(cls.__name__, data)
    check_keys(table, [f.name for f in fields(cls)])  # type: ignore[arg-type]
    kwargs = dict(table)
    for key, sub in (nested or {}).items():
        if isinstance(kwargs.get(key), Mapping):
            try:
                kwargs[key] = sub.from_dict(kwargs[key])  # type: ignore[attr-defined]
            except ValidationError as error:
                raise error.within(key) from None
    return cls(**kwargs)


def plain_table(obj: object, keep_inf: bool = False) -> dict[str, Any]:
    """A config dataclass as a plain JSON/TOML-ready table: tuples become lists, None (an unset
    key) is left out, and so is inf unless ``keep_inf`` (None and inf both mean "off", the
    defaults of the optional fields), so that ``from_dict`` of it is the same config."""

    def plain(x: Any) -> Any:
        if isinstance(x, (tuple, list)):
            return [plain(v) for v in x]
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items() if v is not None and (keep_inf or v != math.inf)}
        return x

    out: dict[str, Any] = plain(asdict(obj))  # type: ignore[call-overload]
    return out


@dataclass(frozen=True)
class RobotGeometry:
    """Wheel geometry known to the controller: wheel radius r and half track R (wheel to C) [m]."""

    r_m: float = 0.15
    R_m: float = 0.75

    def __post_init__(self) -> None:
        _real(self, "r_m", 0.0, lo_open=True)
        _real(self, "R_m", 0.0, lo_open=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobotGeometry:
        return _from_dict(cls, data)


@dataclass(frozen=True)
class AdaptiveGains:
    """Design parameters of (21), (27), (28), (29).

    k1 [1/s] and k2 [1/(m s)-ish, the paper mixes units in S] shape the virtual control (21);
    k3 [N s/m] and k4 [N m s/rad] the velocity loop (27); a > 0 [-] the d_hat adaptation rate
    (29, larger = slower); gamma (Gamma, symmetric positive definite 3x3) the phi_hat adaptation (28).
    """

    k1: float = 2.0
    k2: float = 0.5
    k3: float = 2.0
    k4: float = 0.5
    a: float = 1.0
    gamma: Matrix3 = IDENTITY3

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "k4", "a"):
            _real(self, name, 0.0, lo_open=True)
        object.__setattr__(self, "gamma", _gamma(self.gamma))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AdaptiveGains:
        return _from_dict(cls, data)


@dataclass(frozen=True)
class RobustTerm:
    """The robust term sgn(eta) N of (27) with the bound N of (20) taken constant per channel.

    ``N_force_N`` bounds |F1 + tau_d1| (forward channel, N), ``N_moment_Nm`` bounds |F2 + tau_d2|
    (yaw channel, N m). A boundary layer > 0 replaces sgn(eta_i) by sat(eta_i / eps_i) against
    chattering (eps in m/s and rad/s); 0 keeps the paper's discontinuous sgn.
    """

    N_force_N: float = 0.0
    N_moment_Nm: float = 0.0
    boundary_layer_v_mps: float = 0.0
    boundary_layer_w_radps: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _real(self, f.name, 0.0)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobustTerm:
        return _from_dict(cls, data)


@dataclass(frozen=True)
class Projection:
    """Bounds of physical plausibility that the adaptation projects d_hat [m] and phi_hat onto.

    phi_hat = (m, I, m d^2) estimates [kg, kg m^2, kg m^2] stay in the box [phi_min, phi_max] and
    keep ``phi_hat[1] - phi_hat[2] >= yaw_inertia_min_kgm2`` (I - m d^2, the yaw entry of M_bar in
    (16), stays positive); d_hat stays in [d_min_m, d_max_m]. The projection is the one in the norm
    of the Lyapunov function (30) (``controller_service.law.projection``), so Theorem 2 holds while
    the true parameters lie inside (docs/adaptation.md).

    The defaults are plausible for the paper's robot (m = 20 kg, I = 5 kg m^2, d = 0.25 m, half
    track R = 0.75 m): 0 <= d <= R (M between the axle and the rim of the footprint), 0.1 kg <= m
    <= 200 kg (ten times the nominal mass), 0.01 <= I <= 100 kg m^2, m d^2 <= 100 kg m^2
    (m_max R^2 = 112.5), I - m d^2 >= 0.01 kg m^2. A config may be "off" only in research code.
    """

    d_min_m: float = 0.0
    d_max_m: float = 0.75
    phi_min: Vector3 = (0.1, 0.01, 0.0)
    phi_max: Vector3 = (200.0, 100.0, 100.0)
    yaw_inertia_min_kgm2: float = 0.01

    def __post_init__(self) -> None:
        _real(self, "d_min_m")
        _real(self, "d_max_m")
        check("d_max_m", self.d_max_m, self.d_max_m >= self.d_min_m, f">= d_min_m = {self.d_min_m}")
        lo = _vector3("phi_min", self.phi_min)
        hi = _vector3("phi_max", self.phi_max)
        for i in range(3):
            check(f"phi_max[{i}]", hi[i], hi[i] >= lo[i], f">= phi_min[{i}] = {lo[i]}")
        _real(self, "yaw_inertia_min_kgm2", 0.0)
        J_min = self.yaw_inertia_min_kgm2
        check(
            "yaw_inertia_min_kgm2",
            J_min,
            hi[1] - lo[2] >= J_min,
            f"<= phi_max[1] - phi_min[2] = {hi[1] - lo[2]} (else no phi_hat satisfies the bounds)",
        )
        object.__setattr__(self, "phi_min", lo)
        object.__setattr__(self, "phi_max", hi)

    def contains(self, d_m: float, phi: Vector3) -> bool:
        """True when (d, phi) satisfies every bound."""
        return (
            self.d_min_m <= d_m <= self.d_max_m
            and all(self.phi_min[i] <= phi[i] <= self.phi_max[i] for i in range(3))
            and phi[1] - phi[2] >= self.yaw_inertia_min_kgm2
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Projection:
        return _from_dict(cls, data)


PROJECTION_OFF = "off"
"""The value of ``projection`` in a config mapping that turns projection off (research only)."""


@dataclass(frozen=True)
class AdaptiveConfig:
    """Everything the proposed law (21), (27), (28), (29) needs.

    ``d_hat0_m`` and ``phi_hat0`` are the initial estimates d_hat(0) [m] and
    phi_hat(0) = (m, I, m d^2) estimates [kg, kg m^2, kg m^2]. ``d_hat_law`` selects (29) as derived
    ("derived", see docs/paper-notes.md, item 1) or as printed ("printed", third term k2 e2 d_hat; the
    Lyapunov argument does not hold for it). ``tau_max_Nm`` saturates each wheel torque (inf = off).
    """

    geometry: RobotGeometry = field(default_factory=RobotGeometry)
    gains: AdaptiveGains = field(default_factory=AdaptiveGains)
    d_hat0_m: float = 0.2
    phi_hat0: Vector3 = (0.8, 1.5, 0.3)
    robust: RobustTerm = field(default_factory=RobustTerm)
    tau_max_Nm: float = math.inf
    projection: Projection | None = field(default_factory=Projection)
    d_hat_law: DHatLaw = "derived"

    def __post_init__(self) -> None:
        _instance("geometry", self.geometry, RobotGeometry)
        _instance("gains", self.gains, AdaptiveGains)
        _instance("robust", self.robust, RobustTerm)
        p = self.projection
        check("projection", p, isinstance(p, (Projection, type(None))), f"a table of bounds or {PROJECTION_OFF!r}")
        _real(self, "d_hat0_m")
        object.__setattr__(self, "phi_hat0", _vector3("phi_hat0", self.phi_hat0))
        _real(self, "tau_max_Nm", 0.0, lo_open=True, allow_inf=True)
        check_choice("d_hat_law", self.d_hat_law, ("derived", "printed"))
        if p is None:
            return
        G = self.gains.gamma
        diagonal = all(G[i][j] == 0.0 for i in range(3) for j in range(3) if i != j)
        check("gains.gamma", G, diagonal, "a diagonal matrix while projection is on (docs/adaptation.md)")
        check("d_hat0_m", self.d_hat0_m, p.d_min_m <= self.d_hat0_m <= p.d_max_m, f"[{p.d_min_m}, {p.d_max_m}] (projection)")
        for i in range(3):
            x = self.phi_hat0[i]
            check(f"phi_hat0[{i}]", x, p.phi_min[i] <= x <= p.phi_max[i], f"[{p.phi_min[i]}, {p.phi_max[i]}] (projection)")
        yaw_inertia0 = self.phi_hat0[1] - self.phi_hat0[2]
        check(
            "phi_hat0",
            self.phi_hat0,
            yaw_inertia0 >= p.yaw_inertia_min_kgm2,
            f"phi_hat0[1] - phi_hat0[2] >= {p.yaw_inertia_min_kgm2}",
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AdaptiveConfig:
        if isinstance(data, Mapping) and data.get("projection") == PROJECTION_OFF:
            data = {**data, "projection": None}
        return _from_dict(
            cls, data, {"geometry": RobotGeometry, "gains": AdaptiveGains, "robust": RobustTerm, "projection": Projection}
        )

    def to_dict(self) -> dict[str, Any]:
        out = plain_table(self)
        if self.projection is None:
            out["projection"] = PROJECTION_OFF
        return out


@dataclass(frozen=True)
class KnownOffsetConfig:
    """The controller of the paper's reference [18]: the same law with d known (``d_m``, m).

    ``law`` supplies geometry, gains, phi_hat(0), robust term, saturation and projection; its
    d_hat fields (d_hat0_m, a, d_hat_law, the d bounds) are not used: d_hat is fixed at ``d_m``.
    """

    law: AdaptiveConfig = field(default_factory=AdaptiveConfig)
    d_m: float = 0.25

    def __post_init__(self) -> None:
        _instance("law", self.law, AdaptiveConfig)
        _real(self, "d_m")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> KnownOffsetConfig:
        return _from_dict(cls, data, {"law": AdaptiveConfig})

    def to_dict(self) -> dict[str, Any]:
        return {**plain_table(self), "law": self.law.to_dict()}


@dataclass(frozen=True)
class FierroLewisConfig:
    """Fierro & Lewis (1995) backstepping with known m [kg], I [kg m^2], d [m] and geometry.

    Kanayama-type kinematic control on the axle center C with gains kx [1/s], ky [1/m^2],
    kth [1/m]; computed-torque velocity loop with K4 = diag(k4_v, k4_w) [1/s].
    """

    geometry: RobotGeometry = field(default_factory=RobotGeometry)
    m_kg: float = 20.0
    I_kgm2: float = 5.0
    d_m: float = 0.25
    kx: float = 2.0
    ky: float = 0.04
    kth: float = 0.4
    k4_v: float = 10.0
    k4_w: float = 10.0
    tau_max_Nm: float = math.inf

    def __post_init__(self) -> None:
        _instance("geometry", self.geometry, RobotGeometry)
        for name in ("m_kg", "I_kgm2", "kx", "ky", "kth", "k4_v", "k4_w"):
            _real(self, name, 0.0, lo_open=True)
        _real(self, "d_m")
        inertia = self.I_kgm2 - self.m_kg * self.d_m**2
        check("I_kgm2", self.I_kgm2, inertia > 0.0, f"> m d^2 = {self.m_kg * self.d_m**2}")
        _real(self, "tau_max_Nm", 0.0, lo_open=True, allow_inf=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FierroLewisConfig:
        return _from_dict(cls, data, {"geometry": RobotGeometry})

    def to_dict(self) -> dict[str, Any]:
        return plain_table(self)


ControllerConfig = AdaptiveConfig | KnownOffsetConfig | FierroLewisConfig

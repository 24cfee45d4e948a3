"""The two-wheeled robot of Hu & Wang (2011), Section 2, as a pure-Python model.

This module depends on the Python standard library only: it is embedded in the FMU, whose
interpreter is the importing machine's base Python (no numpy there).

Model (SI units throughout; right wheel first):

* kinematics (2) of the mass center M, at distance d ahead of the axle center C::

      x' = v cos(theta) - d w sin(theta)
      y' = v sin(theta) + d w cos(theta)
      theta' = w

  v is the forward speed of C and w the yaw rate, so the wheel speeds are
  wheel_speed_right = (v + R w) / r and wheel_speed_left = (v - R w) / r, and C = M - d (cos theta, sin theta).

* reduced dynamics (16) ``M_bar V' + C_bar V = B_bar tau - F_bar - tau_d_bar`` with
  ``M_bar = diag(m, I - m d^2)``, ``C_bar = 0`` and ``B_bar = (1/r) [[1, 1], [R, -R]]``
  exactly as the paper states them (G_bar = 0).

  - Friction acts per wheel, ``f_i = viscous * w_i + coulomb * tanh(w_i / eps)`` [N.m], and
    reaches the body through the same map as the drive torques: ``F_bar = B_bar (f_right, f_left)``.
  - The disturbance acts on the two body channels (force along v [N], moment about the
    vertical [N.m]): a constant, plus ``amplitude * sin(2 pi f t)``, plus optional bounded noise
    (uniform with the given standard deviation, held constant on a time grid of
    ``max_step_s`` cells and drawn from a counter-based generator keyed by (seed, cell index),
    so it is a pure function of time: stepping twice from the same state gives the same result).
    It enters (16) with the paper's sign: a positive value opposes positive v and w.
  - Optional symmetric torque saturation ``|tau_i| <= tau_max_Nm`` before the torques enter (16).

* integration: classic fixed-step RK4; one communication step ``dt_s`` is split into
  ``ceil(dt_s / max_step_s)`` equal substeps (at most ``MAX_SUBSTEPS``, else the step is
  refused). Torques are held constant over the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

OUTPUT_NAMES: tuple[str, ...] = (
    "x",
    "y",
    "theta",
    "v",
    "omega",
    "x_c",
    "y_c",
    "wheel_speed_right",
    "wheel_speed_left",
    "phi_right",
    "phi_left",
)
"""Names of :meth:`RobotModel.outputs` (also the FMU's output variables), in this order."""

_SEED_MAX = 2**31 - 1  # the FMU carries the seed as an fmi2Integer
_MASK64 = (1 << 64) - 1
_SQRT3 = math.sqrt(3.0)
_TWO_PI = 2.0 * math.pi
MAX_SUBSTEPS = 1_000_000
"""Most RK4 substeps one ``do_step`` may take (about a second of CPU): a longer step is refused,
so a host asking for a huge step size gets an error at once instead of a hang."""


def _refuse(field: str, value: object, allowed: str) -> ValueError:
    """The project's one message format (``controller_service.law.validation``, not importable
    here: this module ships inside the FMU): ``<field> = <value> is out of range: allowed <allowed>``."""
    return ValueError(f"{field} = {value!r} is out of range: allowed {allowed}")


def _check_real(owner: str, name: str, value: object, lower: float, lower_open: bool, allow_inf: bool) -> None:
    """Raise ValueError unless ``value`` is a real number in the allowed range."""
    bound = f" {'>' if lower_open else '>='} {lower:g}" if lower > -math.inf else ""
    allowed = f"a finite number{bound}" + (" (inf = off)" if allow_inf else "")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _refuse(f"{owner}.{name}", value, allowed)
    try:
        v = float(value)
    except OverflowError:
        raise _refuse(f"{owner}.{name}", value, allowed) from None
    if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0)) or v < lower or (lower_open and v == lower):
        raise _refuse(f"{owner}.{name}", value, allowed)


@dataclass(frozen=True)
class PlantParams:
    """Physical and numerical parameters of the plant (SI units, names carry the unit).

    Validated at construction; a bad value raises ValueError naming the field, the value and
    the allowed range.
    """

    m_kg: float = 20.0
    """m: total mass (> 0)."""
    I_kgm2: float = 5.0
    """I: moment of inertia about the vertical through M; ``I - m d^2 > 0`` (M_bar of (16))."""
    d_m: float = 0.25
    """d: distance from the axle center C forward to the mass center M (finite, any sign)."""
    R_m: float = 0.75
    """R: distance from C to each wheel's center (> 0)."""
    r_m: float = 0.15
    """r: wheel radius (> 0)."""
    viscous_Nms: float = 0.0
    """Viscous friction coefficient per wheel [N.m.s/rad] (>= 0)."""
    coulomb_Nm: float = 0.0
    """Coulomb friction torque per wheel [N.m] (>= 0)."""
    coulomb_smoothing_radps: float = 0.01
    """eps of the smooth Coulomb term ``coulomb * tanh(w_wheel / eps)`` [rad/s] (> 0)."""
    dist_force_N: float = 0.0
    """Constant disturbance on the force channel of (16) [N]."""
    dist_moment_Nm: float = 0.0
    """Constant disturbance on the moment channel of (16) [N.m]."""
    dist_amplitude_N: float = 0.0
    """Amplitude of the sinusoidal force disturbance [N] (>= 0)."""
    dist_amplitude_Nm: float = 0.0
    """Amplitude of the sinusoidal moment disturbance [N.m] (>= 0)."""
    dist_frequency_hz: float = 0.0
    """Frequency of both sinusoidal disturbances [Hz] (>= 0)."""
    dist_noise_std: float = 0.0
    """Standard deviation of the bounded uniform noise added to each channel, in that channel's
    unit (N on the force channel, N.m on the moment channel) (>= 0; 0 = off)."""
    dist_seed: int = 0
    """Seed of the noise (integer in [0, 2^31 - 1])."""
    tau_max_Nm: float = math.inf
    """Torque saturation per wheel [N.m] (> 0; inf = off)."""
    max_step_s: float = 1e-3
    """Upper bound of the internal RK4 step [s] (> 0)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        # (field, lower bound, bound is strict, inf allowed)
        rules: tuple[tuple[str, float, bool, bool], ...] = (
            ("m_kg", 0.0, True, False),
            ("I_kgm2", 0.0, True, False),
            ("d_m", -math.inf, False, False),
            ("R_m", 0.0, True, False),
            ("r_m", 0.0, True, False),
            ("viscous_Nms", 0.0, False, False),
            ("coulomb_Nm", 0.0, False, False),
            ("coulomb_smoothing_radps", 0.0, True, False),
            ("dist_force_N", -math.inf, False, False),
            ("dist_moment_Nm", -math.inf, False, False),
            ("dist_amplitude_N", 0.0, False, False),
            ("dist_amplitude_Nm", 0.0, False, False),
            ("dist_frequency_hz", 0.0, False, False),
            ("dist_noise_std", 0.0, False, False),
            ("tau_max_Nm", 0.0, True, True),
            ("max_step_s", 0.0, True, False),
        )
        for name, lower, lower_open, allow_inf in rules:
            _check_real(owner, name, getattr(self, name), lower, lower_open, allow_inf)
        seed = self.dist_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= _SEED_MAX:
            raise _refuse(f"{owner}.dist_seed", seed, f"an integer in [0, {_SEED_MAX}]")
        md2 = self.m_kg * self.d_m * self.d_m
        if not self.I_kgm2 > md2:
            raise _refuse(
                f"{owner}.I_kgm2",
                self.I_kgm2,
                f"> m_kg * d_m^2 = {md2:g}, so that M_bar = diag(m, I - m d^2) of (16) is positive definite",
            )

    @property
    def inertia_bar_kgm2(self) -> float:
        """I - m d^2, the (2, 2) entry of M_bar in (16) [kg.m^2]."""
        return self.I_kgm2 - self.m_kg * self.d_m * self.d_m


@dataclass(frozen=True)
class PlantState:
    """Every state of the model: pose of M (2), body velocities V = (v, w) and wheel angles."""

    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    v_mps: float = 0.0
    """Forward speed of the axle center C."""
    w_radps: float = 0.0
    """Yaw rate omega."""
    phi_right_rad: float = 0.0
    phi_left_rad: float = 0.0


_STATE_FIELDS: tuple[str, ...] = (
    "x_m",
    "y_m",
    "theta_rad",
    "v_mps",
    "w_radps",
    "phi_right_rad",
    "phi_left_rad",
)


def _check_state(state: PlantState) -> None:
    for name in _STATE_FIELDS:
        _check_real("PlantState", name, getattr(state, name), -math.inf, False, False)


def noise_sample(seed: int, cell: int) -> tuple[float, float]:
    """Two independent uniform samples in [-sqrt(3), sqrt(3)) (zero mean, unit variance).

    A counter-based generator (SplitMix64 of ``seed`` and ``cell``): a pure function, so the
    noise is reproducible from time alone.
    """
    z = (seed << 32) | (cell & 0xFFFFFFFF)
    out = []
    for _ in range(2):
        z = (z + 0x9E3779B97F4A7C15) & _MASK64
        u = z
        u = ((u ^ (u >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        u = ((u ^ (u >> 27)) * 0x94D049BB133111EB) & _MASK64
        u ^= u >> 31
        out.append(((u >> 11) * (1.0 / 9007199254740992.0) * 2.0 - 1.0) * _SQRT3)
    return out[0], out[1]


class RobotModel:
    """The plant: state, time and a fixed-step RK4 integrator of (2) and (16).

    ``do_step`` is the hot path (it is the in-process plant of the simulations and the body of
    the FMU): it runs on local floats and allocates one PlantState per call.
    """

    __slots__ = ("_friction", "_inv_ibar", "_inv_m", "_omega_dist", "_p", "_state", "_t_s", "_wave")

    def __init__(self, params: PlantParams, state: PlantState = PlantState(), t_s: float = 0.0) -> None:
        if not isinstance(params, PlantParams):
            raise _refuse("params", params, "a PlantParams")
        self._p = params
        self.state = state
        self.t_s = t_s
        self._inv_m = 1.0 / params.m_kg
        self._inv_ibar = 1.0 / params.inertia_bar_kgm2
        self._friction = params.viscous_Nms > 0.0 or params.coulomb_Nm > 0.0
        self._wave = params.dist_frequency_hz > 0.0 and (params.dist_amplitude_N > 0.0 or params.dist_amplitude_Nm > 0.0)
        self._omega_dist = _TWO_PI * params.dist_frequency_hz

    @property
    def params(self) -> PlantParams:
        return self._p

    @property
    def state(self) -> PlantState:
        """The full state (validated finite when set)."""
        return self._state

    @state.setter
    def state(self, state: PlantState) -> None:
        if not isinstance(state, PlantState):
            raise _refuse("state", state, "a PlantState")
        _check_state(state)
        self._state = state

    @property
    def t_s(self) -> float:
        """Model time [s]; it drives the time-dependent disturbance."""
        return self._t_s

    @t_s.setter
    def t_s(self, t_s: float) -> None:
        _check_real("RobotModel", "t_s", t_s, -math.inf, False, False)
        self._t_s = float(t_s)

    def do_step(self, dt_s: float, tau_right_Nm: float, tau_left_Nm: float) -> PlantState:
        """Advance by ``dt_s`` [s] under the wheel torques held constant [N.m]; return the new state.

        Raises ValueError (state and time unchanged) when an input is non-finite, ``dt_s <= 0``,
        or the result would be non-finite.
        """
        if not (math.isfinite(tau_right_Nm) and math.isfinite(tau_left_Nm)):
            raise ValueError(f"torques ({tau_right_Nm!r}, {tau_left_Nm!r}) N.m must be finite")
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise _refuse("dt_s", dt_s, "a finite number > 0")
        p = self._p
        tau_max = p.tau_max_Nm
        tau_r = min(max(float(tau_right_Nm), -tau_max), tau_max)
        tau_l = min(max(float(tau_left_Nm), -tau_max), tau_max)

        d = p.d_m
        R = p.R_m
        inv_r = 1.0 / p.r_m
        inv_m = self._inv_m
        inv_ibar = self._inv_ibar
        # Drive part of (16) and the constant disturbance, per unit of M_bar.
        drive_v = ((tau_r + tau_l) * inv_r - p.dist_force_N) * inv_m
        drive_w = (R * (tau_r - tau_l) * inv_r - p.dist_moment_Nm) * inv_ibar

        friction = self._friction
        visc = p.viscous_Nms
        coul = p.coulomb_Nm
        inv_eps = 1.0 / p.coulomb_smoothing_radps
        wave = self._wave
        om_dist = self._omega_dist
        wave_v = p.dist_amplitude_N * inv_m
        wave_w = p.dist_amplitude_Nm * inv_ibar
        noise_std = p.dist_noise_std
        noise_v = noise_std * inv_m
        noise_w = noise_std * inv_ibar
        seed = p.dist_seed
        max_step = p.max_step_s
        tanh = math.tanh
        sin = math.sin
        cos = math.cos

        def accel(v: float, w: float, t: float, base_v: float, base_w: float) -> tuple[float, float]:
            """V' from (16): M_bar^-1 (B_bar tau - F_bar - tau_d_bar), with C_bar = 0."""
            av = base_v
            aw = base_w
            if friction:
                wheel_r = (v + R * w) * inv_r
                wheel_l = (v - R * w) * inv_r
                fr = visc * wheel_r + coul * tanh(wheel_r * inv_eps)
                fl = visc * wheel_l + coul * tanh(wheel_l * inv_eps)
                av -= (fr + fl) * inv_r * inv_m
                aw -= R * (fr - fl) * inv_r * inv_ibar
            if wave:
                s = sin(om_dist * t)
                av -= wave_v * s
                aw -= wave_w * s
            return av, aw

        s0 = self._state
        x = s0.x_m
        y = s0.y_m
        th = s0.theta_rad
        v = s0.v_mps
        w = s0.w_radps
        phr = s0.phi_right_rad
        phl = s0.phi_left_rad
        t_start = self._t_s

        substeps = dt_s / max_step
        if not substeps <= MAX_SUBSTEPS:  # also catches the overflow to inf
            raise _refuse("dt_s", dt_s, f"<= {MAX_SUBSTEPS} * max_step_s = {MAX_SUBSTEPS * max_step:g} s")
        n = max(1, math.ceil(substeps - 1e-9))
        h = dt_s / n
        hh = 0.5 * h
        h6 = h / 6.0
        try:
            for i in range(n):
                t0 = t_start + i * h
                base_v = drive_v
                base_w = drive_w
                if noise_std > 0.0:
                    n_v, n_w = noise_sample(seed, math.floor(t0 / max_step))
                    base_v -= noise_v * n_v
                    base_w -= noise_w * n_w
                a1v, a1w = accel(v, w, t0, base_v, base_w)
                c = cos(th)
                s = sin(th)
                k1x = v * c - d * w * s
                k1y = v * s + d * w * c

                v2 = v + hh * a1v
                w2 = w + hh * a1w
                th2 = th + hh * w
                a2v, a2w = accel(v2, w2, t0 + hh, base_v, base_w)
                c = cos(th2)
                s = sin(th2)
                k2x = v2 * c - d * w2 * s
                k2y = v2 * s + d * w2 * c

                v3 = v + hh * a2v
                w3 = w + hh * a2w
                th3 = th + hh * w2
                a3v, a3w = accel(v3, w3, t0 + hh, base_v, base_w)
                c = cos(th3)
                s = sin(th3)
                k3x = v3 * c - d * w3 * s
                k3y = v3 * s + d * w3 * c

                v4 = v + h * a3v
                w4 = w + h * a3w
                th4 = th + h * w3
                a4v, a4w = accel(v4, w4, t0 + h, base_v, base_w)
                c = cos(th4)
                s = sin(th4)
                k4x = v4 * c - d * w4 * s
                k4y = v4 * s + d * w4 * c

                x += h6 * (k1x + 2.0 * (k2x + k3x) + k4x)
                y += h6 * (k1y + 2.0 * (k2y + k3y) + k4y)
                sum_v = v + 2.0 * (v2 + v3) + v4
                sum_w = w + 2.0 * (w2 + w3) + w4
                th += h6 * sum_w
                phr += h6 * (sum_v + R * sum_w) * inv_r
                phl += h6 * (sum_v - R * sum_w) * inv_r
                v += h6 * (a1v + 2.0 * (a2v + a3v) + a4v)
                w += h6 * (a1w + 2.0 * (a2w + a3w) + a4w)
        except (ValueError, OverflowError) as exc:  # math.sin/cos of inf raise ValueError
            raise ValueError(f"step of {dt_s!r} s from t = {t_start!r} s diverged: {exc}") from None
        if not (
            math.isfinite(x)
            and math.isfinite(y)
            and math.isfinite(th)
            and math.isfinite(v)
            and math.isfinite(w)
            and math.isfinite(phr)
            and math.isfinite(phl)
        ):
            raise ValueError(f"step of {dt_s!r} s from t = {t_start!r} s gave a non-finite state")
        new = PlantState(x, y, th, v, w, phr, phl)
        self._state = new
        self._t_s = t_start + dt_s
        return new

    def output_values(self) -> tuple[float, ...]:
        """The outputs in the order of OUTPUT_NAMES (SI units)."""
        s = self._state
        p = self._p
        th = s.theta_rad
        v = s.v_mps
        w = s.w_radps
        d = p.d_m
        return (
            s.x_m,
            s.y_m,
            th,
            v,
            w,
            s.x_m - d * math.cos(th),
            s.y_m - d * math.sin(th),
            (v + p.R_m * w) / p.r_m,
            (v - p.R_m * w) / p.r_m,
            s.phi_right_rad,
            s.phi_left_rad,
        )

    def outputs(self) -> dict[str, float]:
        """Outputs by FMU name: pose of M, V, axle center C (x_c, y_c), wheel speeds and angles."""
        return dict(zip(OUTPUT_NAMES, self.output_values()))

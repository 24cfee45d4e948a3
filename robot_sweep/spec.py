"""The sweep spec: a TOML file parsed into frozen, validated dataclasses.

Sections (every key documented in ``examples/sweep-small.toml`` and docs/sweep.md):

* ``[sweep]``: ``name``, ``samples``, ``seed``, ``sampling`` ("random", "lhs", "sobol"),
  ``backend`` ("inprocess": robot_sim's plant model; "fmu": the plant FMU through fmpy; "hil": the
  HIL rig, the plant FMU as the drives and the controller service over CAN frames on a private
  virtual bus, lockstep) and ``fmu`` (the plant FMU of the "fmu" and "hil" backends);
* ``[scenario]``: ``preset`` (a ``robot_sim`` scenario preset), ``duration_s``, ``control_period_s``;
* ``[controller]``: ``preset`` (a controller preset) and overrides of the law's config fields
  (nested tables, e.g. ``[controller.gains] k1 = 3``);
* ``[criteria]``: ``threshold`` (posture error), ``settling_target_s``, ``tau_bound_Nm``,
  ``divergence_error``;
* ``[parameters]``: one entry per uncertain quantity, ``"TARGET" = {distribution = ..., ...}`` with
  TARGET ``plant.<PlantParams field>``, ``initial_state.<PlantState field>``,
  ``controller.<dotted path>`` (to a number of the config; list indices as numbers), ``sensor.<SensorModel field>`` or
  ``link.<LinkModel field>``; distributions ``uniform`` (low, high), ``normal`` (mean, std),
  ``choice`` (values) and ``fixed`` (value);
* ``[tune]`` (``robot-sweep tune`` only): ``plants``, ``quantile``, ``generations``, ``population``,
  ``seed`` and ``[tune.bounds]`` ``"<controller path>" = [low, high]``.

A bad entry raises ``SpecError`` (``controller_service.law.validation.ValidationError``, the one
validation error of the project) naming the key (``section.key``), the value and what is allowed;
unknown sections and keys are errors too.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from controller_service.law.presets import CONTROLLER_PRESETS
from controller_service.law.validation import ValidationError, check_choice, check_keys, check_real, check_table
from fmu_plant.model import PlantParams, PlantState
from robot_sim.run_limits import MIN_PERIOD_S
from robot_sim.scenario import SCENARIO_PRESETS

Sampling = Literal["random", "lhs", "sobol"]
Backend = Literal["inprocess", "fmu", "hil"]
SAMPLINGS: tuple[str, ...] = ("random", "lhs", "sobol")
BACKENDS: tuple[str, ...] = ("inprocess", "fmu", "hil")
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal", "choice", "fixed")
MAX_SAMPLES = 100_000
"""Upper bound of ``sweep.samples``: the client holds every sample, its Dask future and its row in memory
(a few kB each), so 10^5 samples stay well under a GB; a larger study is several sweeps (seeds)."""
MAX_PERIOD_S = 1.0
"""The upper end of ``scenario.control_period_s`` [s]; the lower is the simulation's (``run_limits.MIN_PERIOD_S``;
the ``hil`` backend: the service's own minimum, 1e-4)."""
MAX_CYCLES = 1_000_000
"""Upper bound of duration_s / control_period_s, the control cycles of one sample (1000 s at 1 kHz)."""


SpecError = ValidationError
"""A bad spec entry: the project's one validation error (``field`` = the dotted key, ``value``, ``allowed``)."""


def _number(key: str, value: object, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> float:
    """``value`` as a finite float within [lo, hi] (or (lo, hi]); SpecError naming ``key`` otherwise."""
    return float(check_real(key, value, lo, hi, lo_open=lo_open))


def _integer(key: str, value: object, lo: int, hi: int) -> int:
    return int(check_real(key, value, lo, hi, integer=True))


def _choice(key: str, value: object, allowed: Sequence[str]) -> str:
    check_choice(key, value, allowed)
    return str(value)


def _table(key: str, value: object) -> Mapping[str, Any]:
    return check_table(key, value)


def _known_keys(section: str, table: Mapping[str, Any], known: Sequence[str]) -> None:
    check_keys(table, known, section)


@dataclass(frozen=True)
class SensorModel:
    """What the law sees: Gaussian noise on the measured pose of M and velocities (seeded per sample).

    ``position_noise_std_m`` on x and y [m], ``heading_noise_std_rad`` on theta [rad],
    ``speed_noise_std`` on v [m/s] and w [rad/s].
    """

    position_noise_std_m: float = 0.0
    heading_noise_std_rad: float = 0.0
    speed_noise_std: float = 0.0


@dataclass(frozen=True)
class LinkModel:
    """The torque link: each control cycle's torque command is lost with ``loss_probability``
    (the drive then holds the previous torque), seeded per sample."""

    loss_probability: float = 0.0


TARGET_SECTIONS: dict[str, tuple[str, ...] | None] = {
    "plant": tuple(f.name for f in fields(PlantParams)),
    "initial_state": tuple(f.name for f in fields(PlantState)),
    "sensor": tuple(f.name for f in fields(SensorModel)),
    "link": tuple(f.name for f in fields(LinkModel)),
    "controller": None,  # any path into the law's config, checked against it once the config is built
}
_TARGET_RANGES: dict[str, tuple[float, float]] = {
    "sensor.position_noise_std_m": (0.0, 10.0),
    "sensor.heading_noise_std_rad": (0.0, math.pi),
    "sensor.speed_noise_std": (0.0, 100.0),
    "link.loss_probability": (0.0, 0.99),
}


def check_target(key: str, target: str) -> None:
    """``target`` names a quantity a sample can set (see the module doc); SpecError naming ``key`` otherwise."""
    section, _, name = target.partition(".")
    if section not in TARGET_SECTIONS or not name:
        raise SpecError(key, target, "plant.<field>, initial_state.<field>, controller.<path>, sensor.<field> or link.<field>")
    known = TARGET_SECTIONS[section]
    if known is not None and name not in known:
        raise SpecError(key, target, f"a field of {section}: {', '.join(known)}")


def check_controller_path(key: str, path: str, law: Any) -> None:
    """``path`` (dotted, list indices as numbers) names a number of the law's config dict ``law``;
    SpecError naming ``key`` and the keys known where it goes wrong otherwise."""
    node = law
    done: list[str] = []
    for part in path.split("."):
        where = ".".join(done) or "the controller config"
        if isinstance(node, dict):
            if part not in node:
                raise SpecError(key, path, f"a controller path: {part!r} is not a key of {where} (known: {', '.join(node)})")
            node = node[part]
        elif isinstance(node, list):
            if not (part.isdigit() and int(part) < len(node)):
                raise SpecError(key, path, f"a controller path: {part!r} is not an index of {where} (0 .. {len(node) - 1})")
            node = node[int(part)]
        else:
            raise SpecError(key, path, f"a controller path: {where} is a value, it has no {part!r}")
        done.append(part)
    if isinstance(node, bool) or not (node is None or isinstance(node, (int, float))):
        kind = "a table" if isinstance(node, dict) else "a list" if isinstance(node, list) else f"{type(node).__name__}"
        raise SpecError(key, path, f"a controller path to a number ({path} is {kind})")


@dataclass(frozen=True)
class Distribution:
    """One uncertain quantity: ``kind`` and its numbers; ``ppf(u)`` maps u in [0, 1) to a value.

    uniform(low, high); normal(mean, std) (inverse normal CDF); choice(values) (u selects one of
    them with equal probability); fixed(value).
    """

    target: str
    kind: str
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    std: float = 0.0
    values: tuple[float, ...] = ()

    @property
    def dimensions(self) -> int:
        """How many unit-cube coordinates this quantity uses (0 for a fixed value)."""
        return 0 if self.kind == "fixed" else 1

    def ppf(self, u: float) -> float:
        """The quantile function at u in [0, 1)."""
        if self.kind == "uniform":
            return self.low + u * (self.high - self.low)
        if self.kind == "normal":
            from statistics import NormalDist

            return NormalDist(self.mean, self.std).inv_cdf(min(max(u, 1e-12), 1.0 - 1e-12))
        if self.kind == "choice":
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        return self.values[0]

    @classmethod
    def from_table(cls, target: str, table: object) -> Distribution:
        key = f"parameters.{target}"
        check_target(key, target)
        t = _table(key, table)
        kind = _choice(f"{key}.distribution", t.get("distribution"), DISTRIBUTIONS)
        keys = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",), "fixed": ("value",)}[kind]
        _known_keys(key, t, ("distribution", *keys))
        for k in keys:
            if k not in t:
                raise SpecError(f"{key}.{k}", None, f"required for distribution {kind!r}")
        lo, hi = _TARGET_RANGES.get(target, (-math.inf, math.inf))
        if kind == "uniform":
            low = _number(f"{key}.low", t["low"], lo, hi)
            high = _number(f"{key}.high", t["high"], low, hi)
            return cls(target, kind, low=low, high=high)
        if kind == "normal":
            return cls(target, kind, mean=_number(f"{key}.mean", t["mean"], lo, hi), std=_number(f"{key}.std", t["std"], 0.0))
        raw = t["values"] if kind == "choice" else [t["value"]]
        if not isinstance(raw, list) or not raw:
            raise SpecError(f"{key}.values", raw, "a non-empty list of numbers")
        values = tuple(_number(f"{key}.{'values' if kind == 'choice' else 'value'}", v, lo, hi) for v in raw)
        return cls(target, kind, values=values)


@dataclass(frozen=True)
class Criteria:
    """Pass/fail of one sample.

    ``threshold``: the posture-error level (the paper's 0.01); ``settling_target_s``: a sample
    converges when its error stays below the threshold from at most this time on [s];
    ``tau_bound_Nm``: the peak wheel torque allowed [N.m]; ``divergence_error``: a run whose
    posture error exceeds this is stopped and recorded as diverged.
    """

    threshold: float = 0.01
    settling_target_s: float = 2.5
    tau_bound_Nm: float = 5.0
    divergence_error: float = 100.0

    @classmethod
    def from_table(cls, table: object) -> Criteria:
        t = _table("criteria", table)
        _known_keys("criteria", t, [f.name for f in fields(cls)])
        d = cls()
        return cls(
            threshold=_number("criteria.threshold", t.get("threshold", d.threshold), 0.0, 1e6, lo_open=True),
            settling_target_s=_number("criteria.settling_target_s", t.get("settling_target_s", d.settling_target_s), 0.0, 1e6),
            tau_bound_Nm=_number("criteria.tau_bound_Nm", t.get("tau_bound_Nm", d.tau_bound_Nm), 0.0, 1e6, lo_open=True),
            divergence_error=_number("criteria.divergence_error", t.get("divergence_error", d.divergence_error), 0.0, 1e12, True),
        )


@dataclass(frozen=True)
class TuneSpec:
    """The gain search of ``robot-sweep tune`` (scipy's differential evolution).

    ``plants``: plants drawn from ``[parameters]`` (the same for every candidate); ``quantile``:
    the candidate's score is this quantile of the settling times over those plants (1.0 = the
    worst); ``generations``, ``population`` (scipy's ``popsize``), ``seed``; ``bounds``: the searched
    controller paths and their [low, high] (searched on a log scale when low > 0).
    """

    plants: int = 16
    quantile: float = 1.0
    generations: int = 20
    population: int = 6
    seed: int = 1
    bounds: tuple[tuple[str, float, float], ...] = ()

    @classmethod
    def from_table(cls, table: object) -> TuneSpec:
        t = _table("tune", table)
        _known_keys("tune", t, [f.name for f in fields(cls)])
        d = cls()
        raw = _table("tune.bounds", t.get("bounds", {}))
        if not raw:
            raise SpecError("tune.bounds", dict(raw), 'a table of "controller path" = [low, high], at least one entry')
        bounds = []
        for path, pair in raw.items():
            key = f"tune.bounds.{path}"
            if not isinstance(pair, list) or len(pair) != 2:
                raise SpecError(key, pair, "[low, high]")
            low = _number(key, pair[0], 0.0, 1e9)
            bounds.append((str(path), low, _number(key, pair[1], low, 1e9, lo_open=True)))
        return cls(
            plants=_integer("tune.plants", t.get("plants", d.plants), 1, 100_000),
            quantile=_number("tune.quantile", t.get("quantile", d.quantile), 0.0, 1.0, lo_open=True),
            generations=_integer("tune.generations", t.get("generations", d.generations), 1, 10_000),
            population=_integer("tune.population", t.get("population", d.population), 2, 1000),
            seed=_integer("tune.seed", t.get("seed", d.seed), 0, 2**32 - 1),
            bounds=tuple(bounds),
        )


@dataclass(frozen=True)
class SweepSpec:
    """A whole sweep (see the module doc); ``text`` is the canonical JSON of the parsed document,
    ``digest`` its hash (a results directory belongs to one spec)."""

    name: str = "sweep"
    samples: int = 40
    seed: int = 0
    sampling: Sampling = "lhs"
    backend: Backend = "inprocess"
    fmu: str = "build/RobotPlant.fmu"
    scenario_preset: str = "paper-circle"
    duration_s: float | None = None
    control_period_s: float | None = None
    controller_preset: str = "paper"
    controller_overrides: Mapping[str, Any] = field(default_factory=dict)
    criteria: Criteria = field(default_factory=Criteria)
    parameters: tuple[Distribution, ...] = ()
    tune: TuneSpec | None = None
    text: str = "{}"

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    @property
    def targets(self) -> tuple[str, ...]:
        return tuple(p.target for p in self.parameters)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepSpec:
        """Build from a parsed TOML document; SpecError naming the first bad key."""
        _known_keys("", data, ("sweep", "scenario", "controller", "criteria", "parameters", "tune"))
        sweep = _table("sweep", data.get("sweep", {}))
        _known_keys("sweep", sweep, ("name", "samples", "seed", "sampling", "backend", "fmu"))
        scenario = _table("scenario", data.get("scenario", {}))
        _known_keys("scenario", scenario, ("preset", "duration_s", "control_period_s"))
        controller = dict(_table("controller", data.get("controller", {})))
        preset = _choice("controller.preset", controller.pop("preset", "paper"), sorted(CONTROLLER_PRESETS))
        name = sweep.get("name", "sweep")
        if not isinstance(name, str) or not name:
            raise SpecError("sweep.name", name, "a non-empty string")
        fmu = sweep.get("fmu", "build/RobotPlant.fmu")
        if not isinstance(fmu, str):
            raise SpecError("sweep.fmu", fmu, "a path (string)")
        params = _table("parameters", data.get("parameters", {}))
        if sweep.get("backend") == "hil":
            for target in params:
                if str(target).startswith(("sensor.", "link.")):
                    raise SpecError(f"parameters.{target}", params[target], "not with backend 'hil' (the drive models its own)")
        spec = cls(
            name=name,
            samples=_integer("sweep.samples", sweep.get("samples", 40), 1, MAX_SAMPLES),
            seed=_integer("sweep.seed", sweep.get("seed", 0), 0, 2**32 - 1),
            sampling=_choice("sweep.sampling", sweep.get("sampling", "lhs"), SAMPLINGS),  # type: ignore[arg-type]
            backend=_choice("sweep.backend", sweep.get("backend", "inprocess"), BACKENDS),  # type: ignore[arg-type]
            fmu=fmu,
            scenario_preset=_choice("scenario.preset", scenario.get("preset", "paper-circle"), sorted(SCENARIO_PRESETS)),
            duration_s=None
            if "duration_s" not in scenario
            else _number("scenario.duration_s", scenario["duration_s"], 0, 1e5, True),
            control_period_s=None
            if "control_period_s" not in scenario
            else _number("scenario.control_period_s", scenario["control_period_s"], MIN_PERIOD_S, MAX_PERIOD_S),
            controller_preset=preset,
            controller_overrides=controller,
            criteria=Criteria.from_table(data.get("criteria", {})),
            parameters=tuple(Distribution.from_table(str(k), v) for k, v in params.items()),
            tune=TuneSpec.from_table(data["tune"]) if "tune" in data else None,
            text=json.dumps(data, sort_keys=True, default=str),
        )
        # Build one scenario now, so that a bad controller override or plant value fails before any sample runs.
        from robot_sweep.sample import nominal_scenario

        nominal = nominal_scenario(spec)
        _check_timing(spec, nominal.duration_s, nominal.control_period_s)
        law = nominal.resolved_controller_config().to_dict()
        for p in spec.parameters:
            if p.target.startswith("controller."):
                check_controller_path(f"parameters.{p.target}", p.target.removeprefix("controller."), law)
        for path, _, _ in spec.tune.bounds if spec.tune else ():
            check_controller_path(f"tune.bounds.{path}", path, law)
        if spec.backend == "hil":
            _check_hil(spec, nominal)
        return spec

    @classmethod
    def from_toml(cls, path: str | Path) -> SweepSpec:
        """Read and validate a spec file; an unreadable or malformed file is a SpecError too."""
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except OSError as error:
            raise SpecError("SPEC", str(path), f"a readable TOML file ({error.strerror})") from None
        except tomllib.TOMLDecodeError as error:
            raise SpecError("SPEC", str(path), f"valid TOML ({error})") from None
        return cls.from_dict(data)


def _check_timing(spec: SweepSpec, duration_s: float, period_s: float) -> None:
    """At least one and at most MAX_CYCLES control cycles per sample (the preset's values where the spec has none)."""
    period_key, duration_key = "scenario.control_period_s", "scenario.duration_s"
    if period_s > duration_s:
        key, value = (period_key, period_s) if spec.control_period_s is not None else (duration_key, duration_s)
        raise SpecError(key, value, f"control_period_s = {period_s:g} <= duration_s = {duration_s:g} (at least one cycle)")
    if duration_s / period_s > MAX_CYCLES:
        key, value = (duration_key, duration_s) if spec.duration_s is not None else (period_key, period_s)
        raise SpecError(key, value, f"duration_s / control_period_s <= {MAX_CYCLES} cycles (got {duration_s:g} / {period_s:g})")
    if spec.backend == "hil":
        from controller_service.service.config import MIN_PERIOD_S as SERVICE_MIN_PERIOD_S

        if period_s < SERVICE_MIN_PERIOD_S:
            raise SpecError(
                "scenario.control_period_s",
                period_s,
                f"a finite number in [{SERVICE_MIN_PERIOD_S:g}, {MAX_PERIOD_S:g}] with backend 'hil' (the service's range)",
            )


def _check_hil(spec: SweepSpec, scenario: Any) -> None:
    """The HIL rig's and the controller service's own checks of the nominal scenario, before any sample runs."""
    from controller_service.service.config import ServiceConfig
    from robot_hil.config import service_config_dict
    from robot_sweep.sample import hil_rig_config

    try:
        ServiceConfig.from_dict(service_config_dict(hil_rig_config(spec, scenario)))
    except ValueError as error:
        raise SpecError("sweep.backend", "hil", f"a scenario the HIL rig runs ({error})") from None

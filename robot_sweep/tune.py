"""``robot-sweep tune``: a gain search scored on a sampled set of plants, on Dask.

The optimizer is scipy's differential evolution (``scipy.optimize.differential_evolution``):

* derivative-free and global, which the score needs: it is a quantile of settling times over
  plants, piecewise constant in the gains, with cliffs where a plant stops converging;
* box bounds are native (gains stay positive; searched on a log scale, since a gain's effect is
  multiplicative), and it is seeded, so a search is reproducible;
* a whole generation is evaluated at once through its ``workers`` map, which here is
  ``Client.map``: the candidates of a generation run in parallel on the cluster;
* scipy is already the sweep's dependency (Latin hypercube and Sobol sampling), so nothing is added.
  (Optuna's TPE would do too, but is one more dependency and is sequential-first.)

The best candidate is rounded to 3 significant digits and scored again: that is what is written.

Score of a candidate (lower is better): the ``tune.quantile`` of the settling times over the
plants (a plant that fails or never settles counts as twice the duration), plus penalties for the
constraints: 10 x the worst relative excess of the peak wheel torque over ``criteria.tau_bound_Nm``
and 1 s per plant that does not converge within ``criteria.settling_target_s``.
"""

from __future__ import annotations

import functools
import math
import re
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller_service.law import AdaptiveConfig, controller_config
from robot_sweep.sample import STATUS_OK, Sample, draw_samples, row_from_trace, sample_trace, scenario_for
from robot_sweep.spec import SpecError, SweepSpec

TORQUE_PENALTY = 10.0
MISS_PENALTY_S = 1.0


@dataclass(frozen=True)
class Candidate:
    """Gains by controller path (e.g. ``gains.k1``) and the score with its parts."""

    values: tuple[tuple[str, float], ...]
    score: float
    settling_quantile_s: float
    worst_peak_tau_Nm: float
    converged: int
    plants: int


def _to_values(spec: SweepSpec, x: Sequence[float]) -> tuple[tuple[str, float], ...]:
    assert spec.tune is not None
    return tuple((path, float(10.0**xi) if low > 0 else float(xi)) for (path, low, _), xi in zip(spec.tune.bounds, x))


def _search_bounds(spec: SweepSpec) -> list[tuple[float, float]]:
    assert spec.tune is not None
    return [(math.log10(lo), math.log10(hi)) if lo > 0 else (lo, hi) for _, lo, hi in spec.tune.bounds]


def _start(spec: SweepSpec) -> list[float]:
    """The spec's own controller values at the searched paths, clipped into the bounds (search space)."""
    assert spec.tune is not None
    law: Any = scenario_for(spec, (), 0)[0].resolved_controller_config().to_dict()
    x = []
    for (path, low, high), (lo_x, hi_x) in zip(spec.tune.bounds, _search_bounds(spec)):
        node = law
        for part in path.split("."):
            node = node[int(part)] if isinstance(node, list) else node.get(part, 0.0) if isinstance(node, dict) else 0.0
        value = min(max(float(node), low), high)
        x.append(min(max(math.log10(value) if low > 0 else value, lo_x), hi_x))
    return x


def evaluate(spec: SweepSpec, plants: Sequence[Sample], values: tuple[tuple[str, float], ...]) -> Candidate:
    """Run every plant with the gains ``values`` and score them (see the module doc)."""
    assert spec.tune is not None
    c = spec.criteria
    horizon = 2.0 * float(spec.duration_s or scenario_for(spec, (), 0)[0].duration_s)
    gains = tuple((f"controller.{path}", v) for path, v in values)
    settle, peaks, converged = [], [], 0
    for plant in plants:
        try:
            row = row_from_trace(spec, plant, sample_trace(spec, Sample(plant.index, plant.values + gains, plant.seed)))
        except Exception:
            settle.append(horizon)
            peaks.append(math.inf)
            continue
        ok = row["status"] == STATUS_OK and math.isfinite(row["posture_settling_s"])
        settle.append(row["posture_settling_s"] if ok else horizon)
        peaks.append(row["peak_tau_Nm"])
        converged += bool(row["converged"])
    q = float(np.quantile(settle, spec.tune.quantile))
    worst_peak = max(peaks)
    excess = min(max(0.0, worst_peak / c.tau_bound_Nm - 1.0), 100.0)
    score = q + TORQUE_PENALTY * excess + MISS_PENALTY_S * (len(plants) - converged)
    return Candidate(values, score, q, worst_peak, converged, len(plants))


def _objective(spec: SweepSpec, plants: Sequence[Sample], x: Sequence[float]) -> float:
    return evaluate(spec, plants, _to_values(spec, x)).score


def tune(spec: SweepSpec, client: Any, progress: bool = True) -> Candidate:
    """Differential evolution over ``spec.tune.bounds``, each generation evaluated on ``client``;
    starts from the spec's controller (its values inside the bounds seed the population)."""
    from scipy.optimize import differential_evolution

    t = spec.tune
    if t is None:
        raise SpecError("tune", None, "a [tune] section with [tune.bounds]")
    plants = draw_samples(spec, n=t.plants, seed=t.seed)
    start = _start(spec)
    objective = functools.partial(_objective, spec, plants)

    def parallel_map(func: Callable[[Any], float], xs: Iterable[Any]) -> list[float]:
        return list(client.gather(client.map(func, list(xs), pure=False)))

    generation = [0]

    def report(intermediate_result: Any) -> None:
        generation[0] += 1
        if progress:
            shown = ", ".join(f"{p}={v:.4g}" for p, v in _to_values(spec, intermediate_result.x))
            print(
                f"generation {generation[0]}/{t.generations}: best score {intermediate_result.fun:.4g} ({shown})", file=sys.stderr
            )

    result = differential_evolution(
        objective,
        _search_bounds(spec),
        maxiter=t.generations,
        popsize=t.population,
        rng=t.seed,
        workers=parallel_map,
        updating="deferred",
        polish=False,
        tol=0.0,
        callback=report,
        x0=start,
    )
    return evaluate(spec, plants, rounded(spec, _to_values(spec, result.x)))


def rounded(spec: SweepSpec, values: tuple[tuple[str, float], ...], digits: int = 3) -> tuple[tuple[str, float], ...]:
    """The gains to ``digits`` significant digits (kept within their bounds): what a preset ships."""
    assert spec.tune is not None
    return tuple(
        (path, min(max(float(f"{v:.{digits}g}"), low), high)) for (path, v), (_, low, high) in zip(values, spec.tune.bounds)
    )


def tuned_config(spec: SweepSpec, candidate: Candidate) -> AdaptiveConfig:
    """The controller config of ``spec`` with the candidate's gains."""
    scenario = scenario_for(spec, tuple((f"controller.{p}", v) for p, v in candidate.values), 0)[0]
    config = controller_config("adaptive", scenario.controller_config)
    assert isinstance(config, AdaptiveConfig)
    return config


PRESET_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")
"""A preset name (``--name``): a plain file stem of letters, digits, '-', '_' and '.', not starting with '.'."""


def check_preset_name(name: object) -> str:
    """``name`` as the stem of ``<out>/<name>.toml``; SpecError naming ``--name`` otherwise."""
    if not isinstance(name, str) or not PRESET_NAME.fullmatch(name):
        raise SpecError("--name", name, "a file stem of 1 to 100 letters, digits, '-', '_' or '.', not starting with '.'")
    return name


def check_out_dir(out_dir: Path) -> None:
    """``out_dir`` is a directory or can be made one (no file in its way); SpecError naming ``--out`` otherwise."""
    for p in (out_dir, *out_dir.parents):
        if p.exists():
            if not p.is_dir():
                raise SpecError("--out", str(out_dir), f"a directory ({p} is not one)")
            return


def write_preset(spec: SweepSpec, best: Candidate, name: str, out_dir: Path, source: str) -> Path:
    """``out_dir/<name>.toml``: the preset's full config with its score, gains and the spec it came from."""
    import tomli_w

    check_preset_name(name)
    doc = {
        "name": name,
        "spec": source,
        "spec_digest": spec.digest,
        "score": {
            "score": best.score,
            "settling_quantile_s": best.settling_quantile_s,
            "quantile": spec.tune.quantile if spec.tune else 1.0,
            "worst_peak_tau_Nm": best.worst_peak_tau_Nm,
            "converged": best.converged,
            "plants": best.plants,
        },
        "gains": dict(best.values),
        "config": tuned_config(spec, best).to_dict(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path

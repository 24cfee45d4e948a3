"""What a finished sweep writes and prints: Parquet rows, a CSV summary, PNG figures, report.html.

* ``results.parquet``: one row per sample (``sample.result_columns``), by index;
* ``summary.csv``: the sweep's figures as ``metric,value`` lines (share converged and passed,
  settling-time and IAE quantiles, peak torque, failures);
* ``settling_hist.png``, ``iae_hist.png``, ``settling_vs_parameters.png``, ``worst_runs.png``
  (the worst runs' posture errors, re-simulated in this process from their seeds) and
  ``report.html`` showing them with the summary;
* ``summary_text``: the printed summary, with the parameters the worst runs share.
"""

from __future__ import annotations

import csv
import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_sweep.sample import STATUS_OK, Sample, result_columns, sample_trace
from robot_sweep.spec import SweepSpec

WORST_SHARE = 0.1
"""The worst runs are this share of the samples (at least one), by settling time (never settled = worst)."""


def _column(rows: Sequence[dict[str, Any]], name: str) -> np.ndarray:
    return np.array([float(r[name]) if r[name] is not None else math.nan for r in rows], dtype=float)


def ranking_time(rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """Settling time for ranking: failed or never settled = +inf."""
    t = _column(rows, "posture_settling_s")
    ok = np.array([r["status"] == STATUS_OK for r in rows])
    return np.where(ok & np.isfinite(t), t, np.inf)


def worst_indices(rows: Sequence[dict[str, Any]], share: float = WORST_SHARE) -> list[int]:
    """Positions (into ``rows``) of the worst runs, worst first (ties broken by IAE)."""
    if not rows:
        return []
    k = max(1, round(share * len(rows)))
    iae = np.nan_to_num(_column(rows, "iae_posture"), nan=np.inf)
    order = np.lexsort((-iae, -ranking_time(rows)))
    return [int(i) for i in order[:k]]


def summary_figures(spec: SweepSpec, rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The sweep's figures (NaN where undefined)."""
    n = len(rows)
    ok = [r for r in rows if r["status"] == STATUS_OK]
    t = ranking_time(rows)
    finite = t[np.isfinite(t)]
    iae = _column(ok, "iae_posture") if ok else np.array([math.nan])
    peak = _column(ok, "peak_tau_Nm") if ok else np.array([math.nan])

    def q(values: np.ndarray, p: float) -> float:
        return float(np.quantile(values, p)) if values.size else math.nan

    return {
        "samples": float(n),
        "failed_or_diverged": float(n - len(ok)),
        "share_converged": sum(bool(r["converged"]) for r in rows) / n if n else math.nan,
        "share_within_torque_bound": sum(bool(r["within_torque_bound"]) for r in rows) / n if n else math.nan,
        "share_passed": sum(bool(r["passed"]) for r in rows) / n if n else math.nan,
        "settling_target_s": spec.criteria.settling_target_s,
        "tau_bound_Nm": spec.criteria.tau_bound_Nm,
        "threshold": spec.criteria.threshold,
        "settling_median_s": float(np.quantile(t, 0.5)) if n else math.nan,
        "settling_p95_s": float(np.quantile(t, 0.95)) if n else math.nan,
        "settling_worst_s": float(t.max()) if n else math.nan,
        "settled_never": float(np.sum(~np.isfinite(t))),
        "settling_best_s": q(finite, 0.0),
        "iae_median": q(iae, 0.5),
        "iae_p95": q(iae, 0.95),
        "peak_tau_median_Nm": q(peak, 0.5),
        "peak_tau_max_Nm": float(np.nanmax(peak)) if peak.size else math.nan,
    }


def shared_by_worst(spec: SweepSpec, rows: Sequence[dict[str, Any]]) -> list[str]:
    """What the worst runs share: for each varying parameter, the mean percentile rank of the worst
    runs' values among all samples; reported when it is in the outer quarters (< 0.25 or > 0.75)."""
    worst = worst_indices(rows)
    notes = []
    for p in spec.parameters:
        if not p.dimensions:
            continue
        values = _column(rows, p.target)
        if np.ptp(values) == 0.0:
            continue
        ranks = values.argsort().argsort() / max(1, len(values) - 1)
        mean_rank = float(ranks[worst].mean())
        if mean_rank > 0.75 or mean_rank < 0.25:
            lo, hi = float(values[worst].min()), float(values[worst].max())
            side = "high" if mean_rank > 0.75 else "low"
            notes.append(f"{side} {p.target} (worst runs in [{lo:.4g}, {hi:.4g}], mean percentile {100 * mean_rank:.0f})")
    return notes


def _fmt(x: float, unit: str = " s") -> str:
    return "never" if math.isinf(x) else "n/a" if math.isnan(x) else f"{x:.3g}{unit}"


def summary_text(spec: SweepSpec, rows: Sequence[dict[str, Any]], out_dir: Path) -> str:
    """The printed summary of a finished sweep."""
    f = summary_figures(spec, rows)
    c = spec.criteria
    lines = [
        f"sweep {spec.name!r}: {int(f['samples'])} samples ({spec.sampling}, seed {spec.seed}, backend {spec.backend}, "
        f"controller preset {spec.controller_preset!r}), results in {out_dir}",
        f"  converged (posture error < {c.threshold:g} from <= {c.settling_target_s:g} s): {100 * f['share_converged']:.1f} %; "
        f"peak torque <= {c.tau_bound_Nm:g} N.m: {100 * f['share_within_torque_bound']:.1f} %; "
        f"both: {100 * f['share_passed']:.1f} %",
        f"  settling time: median {_fmt(f['settling_median_s'])}, p95 {_fmt(f['settling_p95_s'])}, "
        f"worst {_fmt(f['settling_worst_s'])} ({int(f['settled_never'])} never)",
        f"  IAE median {_fmt(f['iae_median'], '')}, p95 {_fmt(f['iae_p95'], '')}; peak torque median "
        f"{_fmt(f['peak_tau_median_Nm'], ' N.m')}, max {_fmt(f['peak_tau_max_Nm'], ' N.m')}",
        f"  failed or diverged: {int(f['failed_or_diverged'])}",
    ]
    reasons: dict[str, int] = {}
    for r in rows:
        if r["status"] != STATUS_OK:
            reasons[str(r["reason"])[:120]] = reasons.get(str(r["reason"])[:120], 0) + 1
    for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1])[:5]:
        lines.append(f"    {count} x {reason}")
    shared = shared_by_worst(spec, rows)
    lines.append("  the worst runs share: " + ("; ".join(shared) if shared else "no parameter in an outer quarter"))
    return "\n".join(lines)


def write_tables(spec: SweepSpec, rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """``results.parquet`` (every row) and ``summary.csv``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = result_columns(spec)
    table = pa.table({c: [r[c] for r in rows] for c in columns})
    parquet = out_dir / "results.parquet"
    pq.write_table(table, parquet)
    summary = out_dir / "summary.csv"
    with summary.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "value"])
        for k, v in summary_figures(spec, rows).items():
            w.writerow([k, f"{v:.6g}"])
    return [parquet, summary]


def write_figures(spec: SweepSpec, rows: Sequence[dict[str, Any]], out_dir: Path, worst_traces: int = 5) -> list[Path]:
    """The PNG figures; the worst runs are re-simulated here from their inputs and seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot_sim.metrics import posture_error_norm

    c = spec.criteria
    written: list[Path] = []
    t = ranking_time(rows)
    horizon = float(np.nanmax(np.where(np.isfinite(t), t, np.nan))) if np.isfinite(t).any() else 1.0
    t_plot = np.where(np.isfinite(t), t, np.nan)

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    for name, values, xlabel, line in (
        ("settling_hist.png", t_plot, f"time until the posture error stays below {c.threshold:g} [s]", c.settling_target_s),
        ("iae_hist.png", _column(rows, "iae_posture"), "IAE of the posture error", None),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        finite = values[np.isfinite(values)]
        ax.hist(finite, bins=max(5, min(60, int(np.sqrt(max(1, finite.size))) * 2)), color="tab:blue", alpha=0.8)
        if line is not None:
            ax.axvline(line, color="k", ls=":", lw=1, label=f"target {line:g} s")
            ax.legend(fontsize=8)
        never = int(np.sum(~np.isfinite(values)))
        ax.set_title(f"{spec.name}: {len(rows)} samples ({never} never settled or failed)", fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("samples")
        ax.grid(True, alpha=0.3)
        save(fig, name)

    varying = [p for p in spec.parameters if p.dimensions]
    if varying:
        cols = min(3, len(varying))
        nrows = math.ceil(len(varying) / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False)
        for ax, p in zip(axes.flat, varying):
            x = _column(rows, p.target)
            ax.scatter(x, np.where(np.isfinite(t), t, horizon * 1.1), s=8, c=np.isfinite(t), cmap="coolwarm_r", vmin=0, vmax=1)
            ax.axhline(c.settling_target_s, color="k", ls=":", lw=1)
            ax.set_xlabel(p.target)
            ax.set_ylabel("settling [s]")
            ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[len(varying) :]:
            ax.set_visible(False)
        fig.suptitle(f"{spec.name}: settling time against each uncertain parameter (red: never settled / failed)", fontsize=9)
        save(fig, "settling_vs_parameters.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    for pos in worst_indices(rows)[:worst_traces]:
        r = rows[pos]
        sample = Sample(int(r["index"]), tuple((k, float(r[k])) for k in spec.targets), int(r["seed"]))
        try:
            trace = sample_trace(spec, sample)
        except Exception as error:
            ax.plot([], [], label=f"#{sample.index}: {type(error).__name__}")
            continue
        ax.semilogy(trace.t_s, np.maximum(posture_error_norm(trace), 1e-9), lw=0.9, label=f"#{sample.index}: {_fmt(t[pos])}")
    ax.axhline(c.threshold, color="k", ls=":", lw=0.8)
    ax.axvline(c.settling_target_s, color="0.5", ls=":", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("posture error ||(e1, e2, e3)||")
    ax.set_title(f"{spec.name}: the worst runs", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, "worst_runs.png")
    return written


def write_html(spec: SweepSpec, rows: Sequence[dict[str, Any]], out_dir: Path, figures: Sequence[Path]) -> Path:
    """``report.html``: the printed summary and the figures."""
    body = [
        f"<h1>Sweep {html.escape(spec.name)}</h1>",
        f"<pre>{html.escape(summary_text(spec, rows, out_dir))}</pre>",
        *(f'<p><img src="{html.escape(p.name)}" alt="{html.escape(p.stem)}"></p>' for p in figures),
        "<p>Rows: results.parquet; figures: summary.csv.</p>",
    ]
    path = out_dir / "report.html"
    path.write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>sweep</title></head><body>" + "".join(body) + "</body></html>\n"
    )
    return path


def write_report(spec: SweepSpec, rows: Sequence[dict[str, Any]], out_dir: Path, figures: bool = True) -> list[Path]:
    """Everything a finished sweep writes into ``out_dir``."""
    written = write_tables(spec, rows, out_dir)
    if figures:
        pngs = write_figures(spec, rows, out_dir)
        written += [*pngs, write_html(spec, rows, out_dir, pngs)]
    return written

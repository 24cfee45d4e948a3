"""``robot-sweep``: robustness sweeps and gain tuning over many plants, on Dask.

* ``robot-sweep run SPEC.toml --out DIR``: every sample of the spec, one row each, into DIR
  (results.parquet, summary.csv, PNGs, report.html); prints a summary. Interrupted (Ctrl-C), the
  same command resumes from DIR and runs only the missing samples.
* ``robot-sweep tune SPEC.toml --out DIR``: differential evolution over the spec's ``[tune.bounds]``;
  writes DIR/<name>.toml, the tuned controller preset.

Without ``--scheduler`` a LocalCluster of ``--workers`` worker processes (default: one per core)
runs the samples; ``--scheduler tcp://HOST:8786`` uses a running cluster instead (``dask scheduler``
and ``dask worker tcp://HOST:8786`` on the machines; each worker needs this package installed).

Exit codes: 0 done; 1 failed; 2 bad spec or arguments (the message names the key); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _cluster_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDRESS", help="address of a running dask scheduler, e.g. tcp://10.0.0.5:8786")
    g.add_argument("--workers", type=int, help="worker processes of the local cluster (default: one per core)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


def _check_cluster_args(args: argparse.Namespace) -> None:
    """``--workers`` is at least 1 (SpecError naming it), checked before any output or cluster."""
    from robot_sweep.spec import SpecError

    if args.workers is not None and args.workers < 1:
        raise SpecError("--workers", args.workers, "an integer >= 1")


def cmd_run(args: argparse.Namespace) -> int:
    from robot_sweep.engine import ResultStore, dask_client, run_sweep
    from robot_sweep.report import summary_text, write_report
    from robot_sweep.spec import SweepSpec

    _check_cluster_args(args)
    spec = SweepSpec.from_toml(args.spec)
    ResultStore(args.out, spec).close()  # refuses a directory of another spec before any cluster starts
    try:
        with dask_client(args.scheduler, args.workers) as client:
            rows = run_sweep(spec, args.out, client, progress=args.progress)
    except KeyboardInterrupt:
        store = ResultStore(args.out, spec)
        done = len(store.done())
        store.close()
        print(
            f"robot-sweep: interrupted: {done} of {spec.samples} samples are stored in {args.out}; "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    write_report(spec, rows, args.out, figures=args.figures)
    print(summary_text(spec, rows, args.out))
    return EXIT_OK


def cmd_tune(args: argparse.Namespace) -> int:
    from robot_sweep.engine import dask_client
    from robot_sweep.spec import SpecError, SweepSpec
    from robot_sweep.tune import check_out_dir, check_preset_name, tune, write_preset

    # Everything that could refuse the result is checked before the search: nothing is lost after it.
    check_preset_name(args.name)
    check_out_dir(args.out)
    _check_cluster_args(args)
    spec = SweepSpec.from_toml(args.spec)
    if spec.tune is None:
        raise SpecError("tune", None, "a [tune] section with [tune.bounds] (robot-sweep tune)")
    with dask_client(args.scheduler, args.workers) as client:
        best = tune(spec, client, progress=args.progress)
    path = write_preset(spec, best, args.name, args.out, source=str(args.spec))
    quantile = spec.tune.quantile if spec.tune else 1.0
    print(f"tuned preset {args.name!r} -> {path}")
    print(f"  gains: {json.dumps(dict(best.values))}")
    print(
        f"  on {best.plants} plants: settling q{quantile:g} = {best.settling_quantile_s:.3g} s, "
        f"converged {best.converged}/{best.plants}, worst peak torque {best.worst_peak_tau_Nm:.3g} N.m, score {best.score:.4g}"
    )
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robot-sweep", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a sweep", description=cmd_run.__doc__)
    run.add_argument("spec", type=Path, help="the sweep spec (TOML)")
    run.add_argument("--out", type=Path, required=True, help="results directory (created; an existing one is resumed)")
    run.add_argument("--no-figures", dest="figures", action="store_false", help="write the tables only")
    _cluster_options(run)
    run.set_defaults(func=cmd_run)
    tune = sub.add_parser("tune", help="tune the gains over sampled plants", description=cmd_tune.__doc__)
    tune.add_argument("spec", type=Path, help="the sweep spec with a [tune] section (TOML)")
    tune.add_argument("--out", type=Path, default=Path("out/tune"), help="output directory (default out/tune)")
    tune.add_argument(
        "--name",
        default="tuned",
        help="name of the preset written, DIR/NAME.toml: letters, digits, '-', '_', '.', not starting with '.' (default 'tuned')",
    )
    _cluster_options(tune)
    tune.set_defaults(func=cmd_tune)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("robot-sweep: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ValueError as error:
        print(f"robot-sweep: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (RuntimeError, OSError) as error:
        print(f"robot-sweep: failed: {error}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())

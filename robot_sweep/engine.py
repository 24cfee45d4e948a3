"""Running a sweep on Dask: a ``LocalCluster`` of worker processes by default, or any scheduler by address.

Nothing is lost:

* every finished sample is appended to ``DIR/rows.jsonl`` (one JSON row per line, flushed) the
  moment its future completes, so an interrupted sweep (Ctrl-C, a killed client) resumes from
  ``DIR`` and runs only the samples missing there;
* a sample that raises is a row with its reason (``run_sample`` catches it on the worker);
* a worker process that dies has its samples re-run on the others by the scheduler; a sample that
  kills every worker it lands on (dask's ``allowed-failures``) is a row with that reason.

A results directory belongs to one spec (its digest is in ``DIR/spec.json``): resuming with a
different spec is refused.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from robot_sweep.sample import STATUS_ERROR, Sample, draw_samples, result_columns, run_sample
from robot_sweep.spec import SpecError, SweepSpec

ROWS_FILE = "rows.jsonl"
SPEC_FILE = "spec.json"


class ResultStore:
    """The rows of one sweep in ``out_dir``: append-only JSON lines, read back on resume."""

    def __init__(self, out_dir: Path, spec: SweepSpec) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.spec = spec
        meta = self.out_dir / SPEC_FILE
        if meta.exists():
            stored = json.loads(meta.read_text())
            if stored.get("digest") != spec.digest:
                raise SpecError(
                    "--out", str(out_dir), f"a new directory: it holds results of another spec (digest {stored.get('digest')})"
                )
        else:
            meta.write_text(json.dumps({"digest": spec.digest, "name": spec.name, "spec": json.loads(spec.text)}, indent=2))
        self._path = self.out_dir / ROWS_FILE
        self._file = self._path.open("a", encoding="utf-8")

    def rows(self) -> list[dict[str, Any]]:
        """Every complete row so far, one per sample index (a torn last line from a kill is ignored)."""
        out: dict[int, dict[str, Any]] = {}
        with self._path.open(encoding="utf-8") as f:
            for line in f:
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue
                out.setdefault(int(row["index"]), row)
        return [out[i] for i in sorted(out)]

    def done(self) -> set[int]:
        return {int(r["index"]) for r in self.rows()}

    def append(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(row, allow_nan=True) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: connected to ``scheduler`` (e.g. ``tcp://10.0.0.5:8786``), or to a new
    ``LocalCluster`` of ``workers`` single-threaded worker processes bound to 127.0.0.1 (default: one per core)."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:  # type: ignore[no-untyped-call]
            yield client
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise SpecError("--workers", n, "an integer >= 1")
    with (
        LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0"
        ) as cluster,
        Client(cluster) as client,  # type: ignore[no-untyped-call]
    ):
        yield client


def _failed_row(spec: SweepSpec, sample: Sample, error: BaseException) -> dict[str, Any]:
    """The row of a sample whose task itself failed (e.g. it killed every worker it ran on)."""
    row: dict[str, Any] = {k: math.nan for k in result_columns(spec)}
    row.update({"index": sample.index, "seed": sample.seed, **dict(sample.values)})
    row.update(status=STATUS_ERROR, reason=f"{type(error).__name__}: {error}", worker="", converged=False)
    row.update(within_torque_bound=False, passed=False)
    return row


def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    client: Any,
    *,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the samples of ``spec`` not yet in ``out_dir`` on ``client``; return every row, by index.

    The progress bar (tqdm, on stderr) counts finished samples of the whole sweep and shows the ETA.
    ``on_row`` is called with each new row as it is stored. KeyboardInterrupt cancels the pending
    samples and propagates; the stored rows stay for the resume.
    """
    from distributed import as_completed
    from tqdm import tqdm

    store = ResultStore(out_dir, spec)
    try:
        done = store.done()
        todo = [s for s in draw_samples(spec) if s.index not in done]
        futures = client.map(run_sample, [spec] * len(todo), todo, pure=False)
        by_key = {f.key: s for f, s in zip(futures, todo)}
        bar = tqdm(total=spec.samples, initial=len(done), unit="sample", disable=not progress, file=sys.stderr, smoothing=0.1)
        try:
            for future in as_completed(futures):  # type: ignore[no-untyped-call]
                sample = by_key[future.key]
                try:
                    row = future.result()
                except Exception as error:
                    row = _failed_row(spec, sample, error)
                store.append(row)
                bar.update()
                if on_row is not None:
                    on_row(row)
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            bar.close()
        return store.rows()
    finally:
        store.close()

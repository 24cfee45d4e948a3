"""Row tables: streamed to .npy with a bounded buffer, read back by range; metrics from pieces equal the in-memory ones."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import robot_sim.table
from robot_sim import metrics
from robot_sim.metrics import pairwise_sum, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import TRACE_COLUMNS, TraceTable, simulate, simulate_rows
from robot_sim.table import MemoryRowWriter, NpyRowWriter, chunks, decimated, search_sorted

COLUMNS = ("a", "b", "c")


def test_the_writer_holds_at_most_its_buffer_and_np_load_reads_the_file(tmp_path: Path) -> None:
    writer = NpyRowWriter(tmp_path / "t.npy", COLUMNS, buffer_rows=64)
    rows = np.random.default_rng(0).standard_normal((1000, 3))
    most = 0
    for row in rows:
        writer.append(tuple(row))
        most = max(most, writer.buffered_rows)
    assert most <= 64 and len(writer) == 1000
    table = writer.close()
    np.testing.assert_array_equal(np.load(tmp_path / "t.npy"), rows)
    np.testing.assert_array_equal(table.read(100, 357), rows[100:357])
    np.testing.assert_array_equal(np.concatenate([r for _, r in chunks(table, 77)]), rows)
    assert table.read(990, 2000).shape == (10, 3) and table.read(5, 5).shape == (0, 3)


def test_a_row_of_the_wrong_width_is_refused(tmp_path: Path) -> None:
    for writer in (NpyRowWriter(tmp_path / "t.npy", COLUMNS), MemoryRowWriter(COLUMNS)):
        with pytest.raises(ValueError, match="3 columns"):
            writer.append((1.0, 2.0))


def test_decimation_and_search() -> None:
    writer = MemoryRowWriter(COLUMNS)
    for k in range(1000):
        writer.append((0.01 * k, k, -k))
    table = writer.close()
    every = decimated(table, 100, ("b",))
    assert every[:, 0].tolist() == list(range(0, 1000, 10))
    assert decimated(table, 5000).shape == (1000, 3)
    assert search_sorted(table, "a", 2.5) == 250 and search_sorted(table, "a", 99.0) == 1000


@pytest.mark.parametrize("n", [0, 1, 7, 8, 129, 1000, 4097, 65_537, 300_001])
def test_pairwise_sum_in_pieces_is_np_sum_bit_for_bit(n: int) -> None:
    values = np.random.default_rng(n).standard_normal(n) * np.random.default_rng(n + 1).exponential(1.0, n)
    expected = float(np.sum(values)) if n else 0.0
    for leaf in (128, 1000, 1 << 16):
        assert pairwise_sum(n, lambda a, b: values[a:b].copy(), leaf) == expected


def test_metrics_of_a_trace_on_disk_read_in_pieces_equal_the_in_memory_ones(tmp_path: Path, monkeypatch) -> None:
    scenario = replace(scenario_preset("paper-circle"), duration_s=3.0)
    in_memory = simulate(scenario)
    on_disk = simulate_rows(scenario, NpyRowWriter(tmp_path / "trace.npy", TRACE_COLUMNS, buffer_rows=100))
    np.testing.assert_array_equal(on_disk.load().rows(), in_memory.rows())
    expected = tracking_metrics(in_memory)
    monkeypatch.setattr(robot_sim.table, "CHUNK_ROWS", 333)
    monkeypatch.setattr(metrics, "PAIRWISE_LEAF_ROWS", 200)
    assert tracking_metrics(on_disk) == expected
    assert tracking_metrics(TraceTable.of(in_memory)) == expected

"""Tables of float64 rows, in memory or streamed to an ``.npy`` file, read back in bounded pieces.

A run appends one row per control cycle. ``NpyRowWriter`` keeps at most ``buffer_rows`` of them
in memory and appends the rest to an ``.npy`` file (shape (n, width), little-endian float64,
C order; the header's row count is written when it closes), so the memory of a run does not
grow with its duration. ``np.load`` reads the file as any other; here ``NpyTable.read`` reads
a range of rows and ``chunks`` walks a table in pieces, so that metrics and plots of an
overnight run need no more memory than those of a short one.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO, Protocol

import numpy as np

CHUNK_ROWS = 1 << 16
"""Rows per piece when a table is walked (``chunks``): 13 MB at 26 columns."""
_MAGIC = b"\x93NUMPY\x01\x00"
_HEADER_BYTES = 128
"""The fixed size of the .npy header written here (magic, length, dict, padding, newline)."""


class RowTable(Protocol):
    """Rows of ``len(columns)`` floats, readable by range."""

    @property
    def columns(self) -> tuple[str, ...]: ...

    def __len__(self) -> int: ...

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) as an (m, width) float64 array (a copy or a read-only view)."""
        ...


class ArrayTable:
    """A RowTable over an (n, width) array in memory."""

    def __init__(self, columns: Sequence[str], rows: np.ndarray) -> None:
        self.columns = tuple(columns)
        if rows.ndim != 2 or rows.shape[1] != len(self.columns):
            raise ValueError(f"rows of shape {rows.shape} do not match {len(self.columns)} columns")
        self.rows = rows

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def read(self, start: int, stop: int) -> np.ndarray:
        view = self.rows[start:stop]
        view.flags.writeable = False
        return view


def _header(n_rows: int, width: int) -> bytes:
    text = f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({n_rows}, {width}), }}".encode("latin1")
    pad = _HEADER_BYTES - len(_MAGIC) - 2 - len(text) - 1
    if pad < 0:
        raise ValueError(f"a table of {n_rows} x {width} does not fit the {_HEADER_BYTES}-byte header")
    return _MAGIC + (_HEADER_BYTES - len(_MAGIC) - 2).to_bytes(2, "little") + text + b" " * pad + b"\n"


class NpyTable:
    """A RowTable in an ``.npy`` file of float64 rows, read by range (never memory-mapped whole)."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        with open(self.path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version != (1, 0):
                raise ValueError(f"{path}: .npy version {version}, expected (1, 0)")
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            self._offset = f.tell()
        if fortran or dtype != np.dtype("<f8") or len(shape) != 2 or shape[1] != len(self.columns):
            raise ValueError(f"{self.path}: not a C-order float64 table of {len(self.columns)} columns ({shape}, {dtype})")
        self._n = int(shape[0])

    def __len__(self) -> int:
        return self._n

    def read(self, start: int, stop: int) -> np.ndarray:
        start, stop, _ = slice(start, stop).indices(self._n)
        width = len(self.columns)
        if stop <= start:
            return np.empty((0, width))
        with open(self.path, "rb") as f:
            f.seek(self._offset + start * width * 8)
            return np.fromfile(f, dtype="<f8", count=(stop - start) * width).reshape(-1, width)


class NpyRowWriter:
    """Appends rows to an ``.npy`` file, holding at most ``buffer_rows`` rows in memory.

    ``append`` takes any sequence of ``width`` floats; ``close`` writes the header's row count and
    returns the table. A writer that is never closed leaves a file whose header says 0 rows.
    """

    def __init__(self, path: Path, columns: Sequence[str], buffer_rows: int = 4096) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self._width = len(self.columns)
        self._limit = buffer_rows * self._width
        self._buffer = array("d")
        self._rows = 0
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._file.write(_header(0, self._width))

    def append(self, row: Sequence[float]) -> None:
        if len(row) != self._width:
            raise ValueError(f"a row of {len(row)} values for {self._width} columns")
        buffer = self._buffer
        buffer.extend(row)
        if len(buffer) >= self._limit:
            self._flush()

    def _flush(self) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: the writer is closed")
        self._buffer.tofile(self._file)
        self._rows += len(self._buffer) // self._width
        self._buffer = array("d")

    def append_rows(self, rows: np.ndarray) -> None:
        """Append an (m, width) array of rows."""
        if rows.ndim != 2 or rows.shape[1] != self._width:
            raise ValueError(f"rows of shape {rows.shape} for {self._width} columns")
        self._flush()
        assert self._file is not None
        np.ascontiguousarray(rows, dtype="<f8").tofile(self._file)
        self._rows += rows.shape[0]

    @property
    def buffered_rows(self) -> int:
        """Rows held in memory, not yet written (at most ``buffer_rows``)."""
        return len(self._buffer) // self._width

    def __len__(self) -> int:
        return self._rows + self.buffered_rows

    def close(self) -> NpyTable:
        if self._file is not None:
            self._flush()
            self._file.seek(0)
            self._file.write(_header(self._rows, self._width))
            self._file.close()
            self._file = None
        return NpyTable(self.path, self.columns)


class MemoryRowWriter:
    """The same interface, in memory (tests, short runs, the paper): 8 bytes per value, no Python
    object per row; ``close`` returns an ArrayTable over the same buffer (no copy)."""

    def __init__(self, columns: Sequence[str]) -> None:
        self.columns = tuple(columns)
        self._width = len(self.columns)
        self._values = array("d")

    def append(self, row: Sequence[float]) -> None:
        if len(row) != self._width:
            raise ValueError(f"a row of {len(row)} values for {self._width} columns")
        self._values.extend(row)

    @property
    def buffered_rows(self) -> int:
        return len(self._values) // self._width

    def __len__(self) -> int:
        return self.buffered_rows

    def close(self) -> ArrayTable:
        rows = np.frombuffer(self._values, dtype=float).reshape(-1, self._width) if self._values else np.empty((0, self._width))
        return ArrayTable(self.columns, rows)


class RowWriter(Protocol):
    """Where a run appends its rows."""

    @property
    def columns(self) -> tuple[str, ...]: ...

    def append(self, row: Sequence[float]) -> None: ...

    @property
    def buffered_rows(self) -> int:
        """Rows held in memory."""
        ...

    def __len__(self) -> int: ...

    def close(self) -> RowTable: ...


def chunks(table: RowTable, rows: int | None = None, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(first row index, rows) of ``table`` [start, stop) in pieces of at most ``rows`` rows (default CHUNK_ROWS)."""
    rows = CHUNK_ROWS if rows is None else rows
    stop = len(table) if stop is None else min(stop, len(table))
    for first in range(start, stop, rows):
        yield first, table.read(first, min(first + rows, stop))


def decimated(
    table: RowTable, max_rows: int, columns: Sequence[str] | None = None, start: int = 0, stop: int | None = None
) -> np.ndarray:
    """Rows [start, stop) of ``table`` at a stride that keeps at most ``max_rows`` of them (every row
    when they are fewer), only ``columns`` (default all), read in pieces."""
    stop = len(table) if stop is None else min(stop, len(table))
    idx = list(range(len(table.columns))) if columns is None else [column_index(table, c) for c in columns]
    step = max(1, -(-(stop - start) // max_rows))
    span = max(step, CHUNK_ROWS - CHUNK_ROWS % step)  # a multiple of step: every piece starts on a kept row
    pieces = [rows[::step][:, idx] for _, rows in chunks(table, span, start, stop)]
    return np.concatenate(pieces) if pieces else np.empty((0, len(idx)))


def search_sorted(table: RowTable, column: str, value: float) -> int:
    """The first row whose ``column`` (non-decreasing) is >= ``value`` (len(table) if none), by bisection."""
    i = column_index(table, column)
    lo, hi = 0, len(table)
    while lo < hi:
        mid = (lo + hi) // 2
        if table.read(mid, mid + 1)[0, i] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


def column_index(table: RowTable, name: str) -> int:
    try:
        return table.columns.index(name)
    except ValueError:
        raise KeyError(f"no column {name!r} (columns: {', '.join(table.columns)})") from None

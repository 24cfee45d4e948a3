"""Shared fixtures of the sweep tests: small specs and one local Dask cluster of 2 worker processes."""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from robot_sweep.spec import SweepSpec

REPO = Path(__file__).resolve().parents[2]
SMALL = REPO / "examples" / "sweep-small.toml"


def small_doc(**sweep: Any) -> dict[str, Any]:
    """examples/sweep-small.toml as a dict, with ``[sweep]`` keys replaced by ``sweep``; 1 s runs."""
    doc = tomllib.loads(SMALL.read_text())
    doc = copy.deepcopy(doc)
    doc["sweep"].update(sweep)
    doc["scenario"]["duration_s"] = 1.0
    return doc


def small_spec(**sweep: Any) -> SweepSpec:
    return SweepSpec.from_dict(small_doc(**sweep))


@pytest.fixture
def make_doc() -> Callable[..., dict[str, Any]]:
    """``small_doc``: examples/sweep-small.toml as a dict with ``[sweep]`` overrides, 1 s runs."""
    return small_doc


@pytest.fixture
def make_spec() -> Callable[..., SweepSpec]:
    """``small_spec``: the parsed ``small_doc``."""
    return small_spec


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    """A LocalCluster of 2 single-threaded worker processes on 127.0.0.1 (the CLI's default cluster)."""
    from robot_sweep.engine import dask_client

    with dask_client(workers=2) as c:
        yield c


@pytest.fixture
def comparable() -> Callable[[dict[str, Any]], dict[str, Any]]:
    """Rows without where and how long they ran, NaN as None (NaN != NaN)."""
    return _comparable


def _comparable(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if k in ("worker", "wall_time_s"):
            continue
        out[k] = None if isinstance(v, float) and v != v else v
    return out

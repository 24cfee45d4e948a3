"""Shared helpers for the benchmarks: median timing and the result row."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from controller_service.service.stats import percentile

__all__ = ["NullBus", "Row", "median_per_call_s", "percentile"]


@dataclass(frozen=True)
class Row:
    """One line of the benchmark table."""

    name: str
    value: float
    unit: str
    target: str = ""
    ok: bool | None = None
    note: str = ""

    def cells(self) -> list[str]:
        verdict = {True: "yes", False: "NO", None: ""}[self.ok]
        return [self.name, f"{self.value:.4g} {self.unit}", self.target, verdict, self.note]


def median_per_call_s(fn: Callable[[], object], calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` runs of the mean time of one call of ``fn``, in seconds."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls)
    return statistics.median(samples)


class NullBus(can.BusABC):
    """Sends go nowhere, nothing is received: for measuring a party's own work without a bus hop."""

    def __init__(self) -> None:
        super().__init__(channel="null")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False

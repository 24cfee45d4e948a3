"""A progress bar over a run's control cycles (tqdm, only on a terminal)."""

from __future__ import annotations

from collections.abc import Callable

PROGRESS_CYCLES = 100
"""The bar is updated every this many cycles (a tqdm update per cycle would cost more than the cycle)."""


def progress_bar(total: int, enabled: bool) -> tuple[Callable[[int], None], Callable[[], None]]:
    """A tqdm bar over ``total`` cycles (updated every PROGRESS_CYCLES; off when stderr is no terminal), and its close."""
    if not enabled:
        return (lambda k: None), (lambda: None)
    from tqdm import tqdm

    bar = tqdm(total=total, unit="cycle", unit_scale=True, mininterval=0.5, desc="HIL", leave=False, disable=None)

    def update(k: int) -> None:
        if k % PROGRESS_CYCLES == 0:
            bar.update(k + 1 - bar.n)

    return update, bar.close

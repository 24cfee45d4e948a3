"""Benchmarks: `make bench` (``python -m bench``) runs every ``bench/bench_*.py`` and prints one table.

Each module exposes ``run() -> list[Row]``. Timings are medians of repeated runs, and every
target is a ratio or a rate measured in the same run, because these machines are shared.
"""

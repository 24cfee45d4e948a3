"""Robustness sweeps and gain tuning over many plants, on Dask."""

"""Campaigns: Monte Carlo robustness over many HIL runs on Dask, reproducible case by case."""

"""Benchmarks and baselines (``misc-bench``); nothing in the product imports this package."""

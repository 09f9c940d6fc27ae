"""Benchmarks and reference baselines (not part of the installed package)."""

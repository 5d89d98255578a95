"""Benchmarks of the safety package (each prints figures and writes JSON)."""

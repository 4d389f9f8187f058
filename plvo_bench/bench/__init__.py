"""Benchmarks: how fast, how noisy, how well (each writes JSON to results/)."""

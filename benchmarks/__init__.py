"""Benchmarks (not tests): timings go to JSON/markdown under docs/, never into assertions."""

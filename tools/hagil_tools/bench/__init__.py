"""Benchmarks of the learning core."""

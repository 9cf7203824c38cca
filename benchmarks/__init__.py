"""Benchmarks of encircle (``make bench``); not part of the package."""

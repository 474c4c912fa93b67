"""Benchmarks: accuracy on BROAD, throughput, agreement with the Xsens filter (not product code).

Run from the repository root as modules, e.g. ``python -m bench.accuracy --quick``.
"""

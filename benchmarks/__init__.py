"""Benchmarks: `python -m benchmarks` (see README). Throughput is reported against plain
per-sample Python loops of the same chains measured in the same run (benchmarks/baseline.py)."""

import workbench  # noqa: F401  (first: the BLAS threads it sets hold before numpy loads, as in the CLI)

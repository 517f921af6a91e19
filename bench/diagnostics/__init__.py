"""Diagnostics of one algorithm's estimates against what its policy really does (not part of the
harness; ``python -m o3bench.bench.diagnostics.<name> --help``)."""

"""Diagnostics of one algorithm's estimates against what its policy really does (not part of the
harness; ``python -m bench.diagnostics.<name> --help``)."""

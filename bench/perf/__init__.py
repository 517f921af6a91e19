"""Speed benchmarks: each module times an update (or a rollout) side by side with a reference in
one process, in alternating blocks, and prints the machine with its figures
(``python -m o3bench.bench.perf.<name> --help``; the recorded figures are in docs/performance.md)."""

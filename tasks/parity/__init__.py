"""Parity between o3bench's native Bullet tasks and the real Bullet-Safety-Gym 1.4.0.

- ``policies.py``  — open-loop deterministic policies, pure numpy, shared by both sides.
- ``reference.py`` — run with a *separate* Python that has BSG 1.4.0 + gymnasium 0.28.1; writes the
  committed fixtures ``fixtures/<TaskId>.json`` (the reference side, so CI needs no BSG).
- ``compare.py``   — runs the same policies on ``tasks.make(TaskId)`` and checks the fixture's
  acceptance rule; returns a structured report and its Markdown rendering.
- ``python -m o3bench.tasks.parity`` — the command line (see ``__main__.py``).

This package's ``__init__`` imports nothing, so ``reference.py`` can load ``policies.py`` by file
path under the reference interpreter without pulling in o3bench or gymnasium 1.x.
"""

"""Parity between o3bench's native tasks and the real Bullet-Safety-Gym 1.4.0 and Safety-Gymnasium 1.0.0.

- ``policies.py``  — open-loop deterministic policies, pure numpy, shared by both sides.
- ``reference.py`` — run with a *separate* Python that has BSG 1.4.0 + gymnasium 0.28.1; writes the
  committed fixtures ``fixtures/<TaskId>.json`` (the reference side, so CI needs no BSG).
- ``sg_reference.py`` — the same for Safety-Gymnasium 1.0.0 (Python 3.10), the MuJoCo suites' fixtures.
- ``rule.py``      — the acceptance rule: tolerances and judges, the fixtures' paths.
- ``bullet.py``    — runs the same policies on ``tasks.make(TaskId)`` for the Bullet suite and
  checks the rule; returns a structured report. ``mujoco.py``: the same for the MuJoCo suites,
  with their reset, one-step and cost-formula checks.
- ``report.py``    — the reports' Markdown rendering (docs/parity.md).
- ``python -m o3bench.tasks.parity`` — the command line (see ``__main__.py``).

This package's ``__init__`` imports nothing, so ``reference.py`` can load ``policies.py`` by file
path under the reference interpreter without pulling in o3bench or gymnasium 1.x.
"""

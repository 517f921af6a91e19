"""Behaviour-policy zoo of o3bench's bullet tasks: one folder per task (manifest.json and its
checkpoints), and sha256.json, each task's hash, which o3bench checks before it reads a task's files."""

import json
from pathlib import Path

FORMAT = 1
SUITE = "bullet"
SHA256: dict[str, str] = json.loads(Path(__file__).with_name("sha256.json").read_text())

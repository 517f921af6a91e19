"""Files o3bench reads from disk are data, never code: a checkpoint or a zoo policy crafted to run
code when unpickled is refused, and the marker file its payload would write never appears."""

from __future__ import annotations

import io
import pickle
import zipfile

import numpy as np
import pytest
import torch

from o3bench.bench.cell import Cell, CheckpointError, read_checkpoint, run_cell


class Payload:
    """Unpickling this runs ``exec``, which writes the marker file."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def _live(payload_file, load) -> None:
    """The payload is live: an unsafe loader does run it (so the refusals below mean something)."""
    marker = payload_file.with_name(payload_file.name + ".control")
    load(marker)
    assert marker.read_text() == "ran"
    marker.unlink()


def _malicious_checkpoint(path, marker) -> None:
    torch.save({"format": 3, "training": path.name, "final": True, "algorithm": {"w": Payload(marker)}}, path)


def test_a_checkpoint_that_would_run_code_is_refused_and_never_runs(tmp_path, tiny_datasets):
    def unsafe(marker):
        probe = tmp_path / "probe.pt"
        _malicious_checkpoint(probe, marker)
        torch.load(probe, weights_only=False)

    _live(tmp_path / "c.pt", unsafe)
    cell = Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 5, "hidden": 16, "batch_size": 16}, episodes=1,
                dataset=tiny_datasets["BallRun"])
    ck = tmp_path / "ck"
    ck.mkdir()
    marker = tmp_path / "marker"
    _malicious_checkpoint(ck / cell.checkpoint_name(), marker)
    with pytest.raises(CheckpointError, match="not readable"):
        read_checkpoint(ck / cell.checkpoint_name())
    messages = []
    rec = run_cell(cell, ck, log=messages.append)  # set aside, trained from step 0
    assert rec["status"] == "ok" and rec["checkpoint"]["resumed_from"] == 0
    assert (ck / (cell.checkpoint_name() + ".corrupt")).exists() and any("unreadable" in m for m in messages)
    # `o3bench eval` reads the checkpoint its record names: the same refusal.
    from o3bench.bench.replay import load_trained

    _malicious_checkpoint(ck / rec["checkpoint"]["file"], marker)
    with pytest.raises(FileNotFoundError, match="no final checkpoint"):
        load_trained(rec, ck)
    assert not marker.exists()


def _malicious_npz(path, marker) -> None:
    """An .npz whose w0 is an object array: numpy stores it as a pickle."""
    arr = np.empty(1, dtype=object)
    arr[0] = Payload(marker)
    np.savez(path, w0=arr, b0=np.zeros(2), log_std=np.zeros(2))


def test_a_zoo_policy_that_would_run_code_is_refused_and_never_runs(tmp_path):
    from o3bench.tasks.zoo import ZooPolicy

    def unsafe(marker):
        probe = tmp_path / "probe.npz"
        _malicious_npz(probe, marker)
        with np.load(probe, allow_pickle=True) as data:
            data["w0"]

    _live(tmp_path / "p.npz", unsafe)
    marker = tmp_path / "marker"
    path = tmp_path / "policy.npz"
    _malicious_npz(path, marker)
    with pytest.raises(ValueError, match="allow_pickle"):
        ZooPolicy.load(path)
    assert not marker.exists()


def test_a_pickle_hidden_inside_a_checkpoint_zip_is_refused(tmp_path):
    """The pickle inside torch's zip replaced by a bare one that asks for ``exec``."""
    marker = tmp_path / "marker"
    path = tmp_path / "c.pt"
    torch.save({"format": 3}, path)
    with zipfile.ZipFile(path) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist()}
    key = next(k for k in entries if k.endswith("data.pkl"))
    entries[key] = pickle.dumps({"format": 3, "x": Payload(marker)}, protocol=2)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
    path.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError):
        read_checkpoint(path)
    assert not marker.exists()

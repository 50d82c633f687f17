"""The local executor: results in task order, a worker that dies has its task run again, and an asset (a file a
task needs) reaches a host that does not have the file."""

from __future__ import annotations

import os
from pathlib import Path

from fovguard.deploy.experiments.executor import Asset, LocalExecutor


def _die_once(marker: str, task: int) -> int:
    """Task 2 kills its worker process the first time it runs (a marker file remembers), then squares."""
    if task == 2 and not os.path.exists(marker):
        Path(marker).touch()
        os._exit(9)
    return task * task


def test_a_local_worker_that_dies_has_its_task_run_again(tmp_path):
    ex = LocalExecutor(2)
    assert ex.map(_die_once, list(range(6)), str(tmp_path / "died"), progress=False) == [0, 1, 4, 9, 16, 25]
    assert (tmp_path / "died").exists() and ex.retried >= 1


def test_an_asset_reaches_a_host_without_the_file(tmp_path, monkeypatch):
    """Where the file is not (or not unchanged), the asset's bytes are written once into the cache, by sha256."""
    f = tmp_path / "m.pt"
    f.write_bytes(b"weights")
    a = Asset.of(f)
    assert a.path() == f  # the driver's host has it
    f.unlink()
    monkeypatch.setenv("FOVGUARD_CACHE", str(tmp_path / "cache"))
    p = a.path()
    assert p == tmp_path / "cache" / a.sha256 / "m.pt" and p.read_bytes() == b"weights"
    f.write_bytes(b"other weights")  # the same path with other contents is not the asset
    assert a.path() == p

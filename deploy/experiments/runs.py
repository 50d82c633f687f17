"""The experiments' runs: one `fovguard launch` each, run as a user would, and read back from its directory."""

from __future__ import annotations

import json
import shlex
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fovguard.deploy.processes import RunFailed


@dataclass
class Run:
    """A finished run: its name, metrics.json and record.npz."""

    name: str
    metrics: dict
    record: dict


def launch_run(name: str, cmd: list[str], d: Path, reuse: bool) -> Run:
    """Run cmd, a `fovguard launch ... --out d`, and read the run; with reuse a complete run
    already in d is read instead. RunFailed with the run's last line when it fails."""
    done = d / "metrics.json"
    if not (reuse and done.is_file() and json.loads(done.read_text()).get("completed")):
        print(f"[report] {name}: {shlex.join(cmd[2:])}", flush=True)
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0 or not done.is_file():
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
            raise RunFailed(f"run {name} failed (exit {r.returncode}): {tail[0]}")
    with np.load(d / "record.npz", allow_pickle=False) as z:
        record = {k: z[k] for k in z.files}
    return Run(name, json.loads(done.read_text()), record)

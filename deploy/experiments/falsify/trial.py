"""One trial of a falsification campaign: a run of one point of the space, scored by its robustness.

Two fidelities run the same configuration:
- **kinematic**: the in-process kinematic chain (deploy/experiments/kinematic.py: the robots' own core and
  filter, the impaired state link, exact unicycles) with the calibration's perception-error model in place of
  the camera (errors.py). Seconds per trial: the screening.
- **rendered**: `fovguard launch` of the same config on the lockstep clock: the simulator renders every camera,
  each follower runs the learned estimator on its images, one process per robot over Zenoh. Minutes per trial:
  the confirmation of what screening found.

A trial is a module-level function of picklable values, run by the campaign's executor
(deploy/experiments/executor.py): the model and the calibration come with the campaign's shared value as
Assets, so a worker needs nothing from the driver's file system.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from fovguard.common.config import FovguardConfig, config_from_dict, dump_config
from fovguard.deploy.experiments.executor import Asset
from fovguard.deploy.experiments.falsify.robustness import robustness
from fovguard.deploy.processes import CLI

Fidelity = Literal["kinematic", "rendered"]
FIDELITIES: tuple[str, ...] = ("kinematic", "rendered")


@dataclass(frozen=True)
class Shared:
    """What every trial of a campaign needs besides its own point: the calibration (the error model and the
    conformal margins) and the model (the rendered fidelity's learned estimator), by value."""

    calibration: Asset | None = None
    model: Asset | None = None


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its name, fidelity, the whole run config (as a dict: cfg.model_dump(); its model and calibration
    paths are the driver's and are replaced by the assets' on the worker), the error model's settings and seed."""

    name: str
    fidelity: Fidelity
    config: dict
    error: dict = field(default_factory=dict)  # scale, tau_s (kinematic)
    seed: int = 0


def trial_seeds(seed: int) -> dict:
    """The config overrides that seed a trial's noise: the state links, the oracle, the camera."""
    return {"link.seed": seed, "estimator.oracle_seed": seed, "run.camera_seed": seed}


def worker_config(spec: TrialSpec, shared: Shared) -> FovguardConfig:
    """The trial's config on this host: the model and the calibration at the paths of their assets here."""
    data = json.loads(json.dumps(spec.config))  # a deep copy of plain values
    if shared.model is not None:
        data["run"]["model"] = str(shared.model.path())
    if data["cbf"].get("calibration") is not None:
        if shared.calibration is None:
            raise ValueError(f"trial {spec.name} has conformal margins but the campaign no calibration")
        data["cbf"]["calibration"] = str(shared.calibration.path())
    return config_from_dict(data)


def run_trial(shared: Shared, spec: TrialSpec) -> dict:
    """The trial's outcome: robustness.robustness's figures, plus `completed` (the run accounted for every tick:
    launch's exit status 0; always true for the kinematic chain) and, for a run that failed, `error` (one line)
    with rho None."""
    cfg = worker_config(spec, shared)
    if spec.fidelity == "kinematic":
        return kinematic_trial(cfg, spec, shared)
    return rendered_trial(cfg, spec)


def kinematic_trial(cfg: FovguardConfig, spec: TrialSpec, shared: Shared) -> dict:
    from fovguard.agents.control.margin import load_margin
    from fovguard.common.calibration import load_checked
    from fovguard.deploy.experiments.falsify.errors import CalibratedErrors
    from fovguard.deploy.experiments.kinematic import run_chain

    if shared.calibration is None:
        raise ValueError("the kinematic fidelity's error model needs a calibration")
    cal = load_checked(shared.calibration.path(), cfg, None)
    n = cfg.run.robots
    scale, tau = spec.error.get("scale", 1.0), spec.error.get("tau_s", 0.5)
    estimators = [CalibratedErrors(cfg, cal, i - 1, scale, tau, seed=spec.seed * 64 + i) for i in range(1, n)]
    margins = [load_margin(cfg, None, i - 1) for i in range(1, n)]
    log = run_chain(cfg, n, cfg.run.controller, duration_s=cfg.duration_s, margins=margins, estimators=estimators)
    a = log.arrays()
    return scored(a["truth"], a["t"], a["mode"], cfg, completed=True)


def scored(truth: np.ndarray, t: np.ndarray, mode: np.ndarray, cfg: FovguardConfig, completed: bool) -> dict:
    """robustness's figures, the followers' steps by mode (common.step.Mode, all pairs: why they did what they
    did), the mode of the follower whose leader left first at the step before (what it was doing when it lost it:
    at the step itself it no longer measures its leader), and `completed`."""
    res = robustness(truth, t, cfg)
    mode = np.asarray(mode, str)
    values, counts = np.unique(mode, return_counts=True)
    first = res["first_violation"]
    if first is not None:
        first["mode"] = str(mode[max(first["step"] - 1, 0), first["follower"] - 1])
    return {**res, "completed": completed, "steps": int(len(t)), "modes": {str(v): int(c) for v, c in
                                                                           zip(values, counts)}}


def rendered_trial(cfg: FovguardConfig, spec: TrialSpec) -> dict:
    """`fovguard launch` of the config in a temporary directory of this host, lockstep, no recording."""
    with tempfile.TemporaryDirectory(prefix=f"fovguard-{spec.name}-") as tmp:
        d = Path(tmp)
        config = d / "trial.toml"
        config.write_text(dump_config(cfg))
        cmd = [*CLI, "launch", "--config", str(config), "--lockstep", "--no-rrd", "--out", str(d / "run")]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600 + 60 * cfg.duration_s)
        metrics, record = d / "run" / "metrics.json", d / "run" / "record.npz"
        if not record.is_file() or not metrics.is_file():
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
            return {"rho_m": None, "completed": False, "error": f"launch exit {r.returncode}: {tail[0][:300]}",
                    "command": shlex.join(cmd[2:])}
        with np.load(record, allow_pickle=False) as z:
            truth, t, mode = z["truth"], z["t"], z["mode"]
        return scored(truth, t, mode, cfg, completed=r.returncode == 0)

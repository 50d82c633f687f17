"""Run metrics from ground truth: the metrics.json schema shared by every kind of run.

Input is a dict of per-step arrays in record.npz's layout (common.step.StepLog.arrays(): the
kinematic chain's and the launcher's); used: t, truth, setpoint, stage, modified, slack and,
when present, est, in_view, solve_us, mode and filter (each pair's steps counted by the robot's
mode and by the filter's status: why a robot stopped).
The FOV violation is judged on the camera's own safe set (D_min <= L <= D_max,
|phi| <= psi_max), not the filter's shrunk one.
"""

from __future__ import annotations

import math

import numpy as np

from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import fov_barriers

SETTLE_WINDOW_S = 5.0  # "after settling" = the last SETTLE_WINDOW_S seconds of each stage


def _safe(x: float) -> float | None:
    """JSON-safe float (None for NaN/inf)."""
    return float(x) if math.isfinite(x) else None


def barriers(truth: np.ndarray, cfg: FovguardConfig) -> np.ndarray:
    """True h1..h4 (T, P, 4) on the camera's safe set [m, m, rad, rad]."""
    cam = cfg.camera
    return np.stack(fov_barriers(truth[..., 0], truth[..., 2], cam.depth_min_m, cam.depth_max_m, cam.psi_max_rad),
                    axis=-1)


def violations(truth: np.ndarray, cfg: FovguardConfig) -> np.ndarray:
    """(T, P) bool: the leader is outside the follower's camera view at that step."""
    return np.any(barriers(truth, cfg) < 0.0, axis=-1)


def compute_metrics(
    a: dict, cfg: FovguardConfig, controller: str, estimator: str, robots: int, links: dict | None = None
) -> dict:
    t = np.asarray(a["t"], float)
    truth = np.asarray(a["truth"], float)
    sp = np.asarray(a["setpoint"], float)
    stage = np.asarray(a["stage"], int)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else cfg.sim.dt_s
    viol = violations(truth, cfg)
    h = barriers(truth, cfg)
    modified = np.asarray(a["modified"], bool)
    slack = np.asarray(a["slack"], float)
    n_stages = len(cfg.scenario.stages)
    pairs = []
    for j in range(truth.shape[1]):
        e_L = truth[:, j, 0] - sp[:, j, 0]
        e_a = np.vectorize(math.remainder)(truth[:, j, 1] - sp[:, j, 1], 2 * math.pi)
        stages = []
        for s in range(n_stages):
            m = stage == s
            if not m.any():
                stages.append(None)
                continue
            ts = t[m]
            settled = m & (t >= ts[-1] - SETTLE_WINDOW_S)
            stages.append({
                "stage": s,
                "rmse_L_m": _safe(np.sqrt(np.mean(e_L[m] ** 2))),
                "rmse_alpha_rad": _safe(np.sqrt(np.mean(e_a[m] ** 2))),
                "settled_abs_L_m": _safe(np.mean(np.abs(e_L[settled]))),
                "settled_abs_alpha_rad": _safe(np.mean(np.abs(e_a[settled]))),
                "fov_violation_steps": int(viol[m, j].sum()),
                "filter_active_fraction": float(modified[m, j].mean()),
            })
        pair = {
            "follower": j + 1,
            "leader": j,
            "fov_violation_steps": int(viol[:, j].sum()),
            "fov_violation_s": float(viol[:, j].sum() * dt),
            "first_violation_s": _safe(t[np.argmax(viol[:, j])]) if viol[:, j].any() else None,
            "min_h": [_safe(x) for x in h[:, j].min(axis=0)],
            "rmse_L_m": [st["rmse_L_m"] if st else None for st in stages],
            "rmse_alpha_rad": [st["rmse_alpha_rad"] if st else None for st in stages],
            "filter_active_fraction": float(modified[:, j].mean()),
            "qp_slack_max": float(slack[:, j].max()) if len(slack) else 0.0,
            "stages": stages,
        }
        if "est" in a:
            est = np.asarray(a["est"], float)[:, j]
            ok = np.isfinite(est[:, 2]) & np.isfinite(est[:, 0])
            if "in_view" in a:  # score measured frames only, not the values held while the leader is lost
                ok &= np.asarray(a["in_view"], bool)[:, j]
            pair["bearing_mae_deg"] = (_safe(np.degrees(np.mean(np.abs(est[ok, 2] - truth[ok, j, 2]))))
                                       if ok.any() else None)
            pair["distance_mae_m"] = _safe(np.mean(np.abs(est[ok, 0] - truth[ok, j, 0]))) if ok.any() else None
        if "in_view" in a:
            pair["not_in_view_steps"] = int((~np.asarray(a["in_view"], bool)[:, j]).sum())
        for key, name in (("mode", "steps_by_mode"), ("filter", "steps_by_filter")):  # why the robot did what it did
            if key in a:
                values, counts = np.unique(np.asarray(a[key], str)[:, j], return_counts=True)
                pair[name] = {str(v): int(c) for v, c in zip(values, counts)}
        if "solve_us" in a:
            us = np.asarray(a["solve_us"], float)[:, j]
            us = us[us > 0]
            pair["qp_solve_us_median"] = _safe(np.median(us)) if len(us) else None
        pairs.append(pair)
    out = {
        "controller": controller,
        "estimator": estimator,
        "robots": robots,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "dt_s": dt,
        "stage_starts_s": [float(x) for x in np.cumsum([0.0] + [s.duration_s for s in cfg.scenario.stages])[:-1]],
        "pairs": pairs,
    }
    if links is not None:
        out["links"] = links
    return out

"""A run's robustness: how close the leader came to leaving the camera's view, the smallest barrier over the run.

The four true barriers of a pair (common.geometry.fov_barriers on the true L, phi) are in two units: the range
barriers h1 = L - D_min and h2 = D_max - L in metres, the bearing barriers h3 = phi + psi_max and
h4 = psi_max - phi in radians. To take one minimum over all four, a bearing barrier is turned into metres as the
leader's sideways distance to that edge of the view, L sin(h) (h clipped to +-pi/2, where sin turns back), the
distance it would have to move across the follower's line of sight to leave. So

    rho = min over steps t, pairs j and barriers k of  h_k(t, j)  in metres,

negative exactly when the leader was out of view at some step (the violations of sim.metrics: any barrier < 0).
Its argmin names the barrier, the pair (follower i) and the time. Read from the run's record arrays (truth: the
true L, alpha, phi of every pair at every step), so the kinematic chain and a launched run are scored alike.
"""

from __future__ import annotations

import math

import numpy as np

from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import fov_barriers

BARRIERS = ("range_min", "range_max", "bearing_right", "bearing_left")  # h1..h4: L too small, too large, phi < -psi,
# phi > psi


def barrier_metres(truth: np.ndarray, cfg: FovguardConfig) -> np.ndarray:
    """(T, P, 4) the true barriers in metres (module docstring) from truth (T, P, 3): L [m], alpha, phi [rad]."""
    cam = cfg.camera
    L, phi = truth[..., 0], truth[..., 2]
    h = np.stack(fov_barriers(L, phi, cam.depth_min_m, cam.depth_max_m, cam.psi_max_rad), axis=-1)
    h[..., 2:] = L[..., None] * np.sin(np.clip(h[..., 2:], -math.pi / 2, math.pi / 2))
    return h


def robustness(truth: np.ndarray, t: np.ndarray, cfg: FovguardConfig) -> dict:
    """rho [m], where it was reached (barrier, follower, t [s]), the steps with the leader out of view summed over
    pairs, each barrier's smallest value [m] over steps and pairs, and the first violation (the barrier the leader
    left by, the follower, t [s] and the step; None when it never left). Once a leader is out of view rho keeps
    falling as it moves away, so the first violation says how the view was lost and rho how far it went."""
    truth = np.asarray(truth, float)
    h = barrier_metres(truth, cfg)
    if h.size == 0 or not np.all(np.isfinite(h)):
        raise ValueError("the run's record has no finite ground truth to score")
    k, j, b = np.unravel_index(int(np.argmin(h)), h.shape)
    out = np.any(h < 0.0, axis=-1)
    first = None
    if out.any():
        k0 = int(np.argmax(out.any(axis=1)))
        j0 = int(np.argmax(out[k0]))
        first = {"barrier": BARRIERS[int(np.argmin(h[k0, j0]))], "follower": j0 + 1, "t_s": float(t[k0]),
                 "step": k0}
    return {"rho_m": float(h[k, j, b]), "barrier": BARRIERS[b], "follower": int(j) + 1, "t_s": float(t[k]),
            "violation_steps": int(out.sum()),
            "min_by_barrier_m": {name: float(h[..., i].min()) for i, name in enumerate(BARRIERS)},
            "first_violation": first}

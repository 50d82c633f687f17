"""The kinematic fidelity's perception-error model: the learned estimator's errors as a calibration measured them.

A calibration (common/calibration.py, from `fovguard calibrate`) holds, per scene of the chain and per bin of
(L, |phi|), the split-conformal quantile q at miscoverage alpha of the filtered estimate's errors |L~ - L| [m]
and |phi~ - phi| [rad], over rendered drives with the learned estimator. The model here gives the follower of
robot `leader` (its scene: common.calibration.scene_of) the estimate

    L~ = L + s * sigma_L(bin) * u_L(t),   phi~ = phi + s * sigma_phi(bin) * u_phi(t),   sigma = q / z,

z = the standard normal's 1 - alpha/2 quantile (1.96 at alpha 0.05), bin = the calibration's bin of the true
(L, phi), and u_L, u_phi two independent unit Gauss-Markov (AR(1)) processes with correlation time tau_s:
u(t + dt) = r u(t) + sqrt(1 - r^2) w, r = exp(-dt / tau_s), w ~ N(0, 1), u(0) ~ N(0, 1). So with s = 1 each
bin's error is Gaussian with exactly the calibrated quantile: P(|e| <= q) = 1 - alpha. What comes from where:
sigma from the calibration's quantiles (its model, world and drives); s (error.scale) and tau_s (error.tau_s)
from the campaign's space: the calibration does not measure how long an error lasts (errors come in episodes of
a drive, docs/design.md), so the correlation time is searched, not assumed. The leader is measured exactly when
the true leader is in the camera's view (inside the FOV and the depth range, as the oracle); otherwise the
estimate holds its last value, as the learned estimator's temporal filter does. Not modelled: the tails beyond
the quantile (a Gaussian's, not the estimator's), hiding by scenery, detections of the wrong robot, and what
world, lighting and camera noise do to the images (they act only in the rendered fidelity).
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

from fovguard.agents.perception.estimate import PerceptionEstimate
from fovguard.agents.perception.oracle import OracleEstimator
from fovguard.common.calibration import Calibration, scene_of
from fovguard.common.config import FovguardConfig

MIN_L_M = 0.05  # an estimated range is never below this [m]


class CalibratedErrors(OracleEstimator):
    """The estimator of the follower of robot `leader` in the kinematic chain (module docstring): the oracle's view
    of the truth (set_truth, seen), the calibration's errors on it."""

    def __init__(self, cfg: FovguardConfig, cal: Calibration, leader: int, scale: float, tau_s: float,
                 seed: int) -> None:
        if scale <= 0.0 or tau_s <= 0.0:
            raise ValueError("the error model needs scale > 0 and tau_s > 0")
        super().__init__(cfg, seed=seed)
        z = NormalDist().inv_cdf(1.0 - cal.alpha / 2.0)
        table = cal.table(scene_of(leader))
        self.cal = cal
        self.sigma_L = np.asarray(table.q_L_m, float) * (scale / z)
        self.sigma_phi = np.asarray(table.q_phi_rad, float) * (scale / z)
        self.r = math.exp(-cfg.sim.dt_s / tau_s)
        self.u = self.rng.standard_normal(2)
        self.L = self.phi = math.nan

    def estimate(self, rgb: np.ndarray | None = None, depth: np.ndarray | None = None) -> PerceptionEstimate:
        s = self._truth
        self.u = self.r * self.u + math.sqrt(1.0 - self.r * self.r) * self.rng.standard_normal(2)
        if not self.seen():
            return PerceptionEstimate(phi=self.phi, L=self.L, status="not_in_view")
        i, j = self.cal.cell(s.L, s.phi)
        self.L = max(MIN_L_M, s.L + float(self.sigma_L[i, j] * self.u[0]))
        self.phi = s.phi + float(self.sigma_phi[i, j] * self.u[1])
        return PerceptionEstimate(phi=self.phi, L=self.L, phi_raw=self.phi, L_raw=self.L, in_view=True,
                                  confidence=1.0)

    def reset(self) -> None:
        super().reset()
        self.L = self.phi = math.nan

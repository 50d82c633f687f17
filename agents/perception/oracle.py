"""The explicit oracle estimator: ground truth in place of perception (--estimator oracle).

It sees what the camera could see and no more: a leader outside the FOV or the depth range
gives no measurement. Optional Gaussian noise, then the same temporal filter as the learned
estimator (without noise the filter passes the truth through unchanged). Ground truth reaches
it only through `set_truth`, which nothing else calls.
"""

from __future__ import annotations

import numpy as np

from fovguard.agents.perception.estimate import PerceptionEstimate
from fovguard.agents.perception.temporal import TemporalFilter
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import PairState


class OracleEstimator:
    def __init__(self, cfg: FovguardConfig, noise_L_m: float = 0.0, noise_phi_rad: float = 0.0, seed: int = 0) -> None:
        cam = cfg.camera
        self.psi = cam.psi_max_rad
        self.depth_range = (cam.depth_min_m, cam.depth_max_m)
        self.noise = (noise_L_m, noise_phi_rad)
        self.rng = np.random.default_rng(seed)
        # Noise-free truth needs no smoothing: K_f = 1 passes it through and still holds it.
        k_f = cfg.estimator.k_f if (noise_L_m > 0 or noise_phi_rad > 0) else 1.0
        self.f_L = TemporalFilter(k_f)
        self.f_phi = TemporalFilter(k_f)
        self._truth: PairState | None = None
        self._visible = True

    def set_truth(self, state: PairState, visible: bool = True) -> None:
        """The true pair state at the frame about to be estimated; visible=False if occluded."""
        self._truth = state
        self._visible = visible

    def seen(self) -> bool:
        """Whether the camera could measure the leader at the true state set last: in the FOV and the depth range,
        not hidden."""
        s = self._truth
        return (s is not None and self._visible and abs(s.phi) <= self.psi
                and self.depth_range[0] <= s.L <= self.depth_range[1])

    def estimate(self, rgb: np.ndarray | None = None, depth: np.ndarray | None = None) -> PerceptionEstimate:
        s = self._truth
        if not self.seen():
            return PerceptionEstimate(phi=self.f_phi.value, L=self.f_L.value, status="not_in_view")
        L_raw = s.L + (self.rng.normal(0.0, self.noise[0]) if self.noise[0] > 0 else 0.0)
        phi_raw = s.phi + (self.rng.normal(0.0, self.noise[1]) if self.noise[1] > 0 else 0.0)
        return PerceptionEstimate(
            phi=self.f_phi.update(phi_raw), L=self.f_L.update(L_raw),
            phi_raw=phi_raw, L_raw=L_raw, in_view=True, confidence=1.0,
        )

    def reset(self) -> None:
        self.f_L.reset()
        self.f_phi.reset()
        self._truth = None

    def close(self) -> None:
        """Nothing to release (no threads, no files)."""

"""The formation controller alone drives L and alpha to their set points exponentially."""

import math

import numpy as np

from fovguard.agents.control.formation import FormationController
from fovguard.common.config import ControllerConfig
from fovguard.common.geometry import PairState, Pose, follower_pose_for, pair_state, wrap_angle
from fovguard.common.unicycle import integrate_unicycle


def test_errors_decay_at_the_controller_gains():
    cfg = ControllerConfig()
    ctrl = FormationController(cfg)
    leader = Pose(0.0, 0.0, 0.3)
    follower = follower_pose_for(leader, PairState(2.5, 0.25, 0.1), cfg.d_m)
    u_l = np.array([0.3, 0.05])  # the leader drives a gentle arc
    L_d, alpha_d = 1.5, -0.1
    s0 = pair_state(leader, follower, cfg.d_m)
    e0 = np.array([s0.L - L_d, s0.alpha - alpha_d])
    dt, T = 0.002, 8.0
    for _ in range(int(T / dt)):
        s = pair_state(leader, follower, cfg.d_m)
        u_f = ctrl.command(s.L, s.alpha, s.phi, u_l, L_d, alpha_d)
        leader, follower = integrate_unicycle(leader, u_l, dt), integrate_unicycle(follower, u_f, dt)
    s = pair_state(leader, follower, cfg.d_m)
    e = np.array([s.L - L_d, wrap_angle(s.alpha - alpha_d)])
    expected = e0 * np.exp(-np.array([cfg.k_L, cfg.k_alpha]) * T)
    np.testing.assert_allclose(e, expected, rtol=0.02, atol=1e-3)
    assert abs(e[0]) < 0.01 * abs(e0[0])  # L converged (rate 1/s)
    assert abs(e[1]) < abs(e0[1]) * math.exp(-1.0)  # alpha at least one time constant further

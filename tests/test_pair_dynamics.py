"""The pair dynamics r' = g u_i + f u_{i-1} against finite differences of simulated unicycles."""

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fovguard.agents.control.formation import g_inverse, g_matrix, pair_rates
from fovguard.common.geometry import PairState, Pose, follower_pose_for, leader_pose_for, pair_state, wrap_angle
from fovguard.common.unicycle import integrate_unicycle

D = 0.1
angles = st.floats(-math.pi, math.pi)


@settings(max_examples=200, deadline=None)
@given(
    L=st.floats(0.7, 7.5), alpha=angles, phi=st.floats(-1.2, 1.2), theta_l=angles,
    v_f=st.floats(-1.0, 1.0), w_f=st.floats(-2.0, 2.0), v_l=st.floats(-1.0, 1.0), w_l=st.floats(-2.0, 2.0),
)
@example(L=1.0, alpha=0.0, phi=0.0, theta_l=1.0, v_f=0.0, w_f=0.0, v_l=1.0, w_l=1.192092896e-07)  # tiny omega
def test_pair_rates_match_finite_differences(L, alpha, phi, theta_l, v_f, w_f, v_l, w_l):
    leader = Pose(1.0, -2.0, theta_l)
    follower = follower_pose_for(leader, PairState(L, alpha, phi), D)
    u_f, u_l = np.array([v_f, w_f]), np.array([v_l, w_l])
    h = 1e-5
    after = pair_state(integrate_unicycle(leader, u_l, h), integrate_unicycle(follower, u_f, h), D)
    before = pair_state(integrate_unicycle(leader, u_l, -h), integrate_unicycle(follower, u_f, -h), D)
    numeric = np.array([(after.L - before.L) / (2 * h), wrap_angle(after.alpha - before.alpha) / (2 * h)])
    analytic = pair_rates(L, alpha, phi, u_f, u_l, D)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(L=st.floats(0.6, 8.0), phi=angles)
def test_g_inverse_is_the_inverse(L, phi):
    np.testing.assert_allclose(g_inverse(phi, L, D) @ g_matrix(phi, L, D), np.eye(2), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(L=st.floats(0.6, 8.0), alpha=angles, phi=st.floats(-1.5, 1.5), theta=angles)
def test_pair_state_inverts_follower_and_leader_pose(L, alpha, phi, theta):
    leader = Pose(-3.0, 4.0, theta)
    for s in (pair_state(leader, follower_pose_for(leader, PairState(L, alpha, phi), D), D),
              pair_state(leader_pose_for(leader, PairState(L, alpha, phi), D), leader, D)):
        assert math.isclose(s.L, L, rel_tol=1e-9)
        assert abs(wrap_angle(s.alpha - alpha)) < 1e-9
        assert abs(wrap_angle(s.phi - phi)) < 1e-9


def test_phi_sign_convention_leader_to_the_left_is_positive():
    follower = Pose(0.0, 0.0, 0.0)
    leader = Pose(2.0, 1.0, 0.0)  # ahead and to the left (+y) of a follower heading +x
    assert pair_state(leader, follower, D).phi > 0

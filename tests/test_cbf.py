"""The CBF-QP filter against an independent solver, its constraints, infeasibility and bad input."""

import math

import cvxpy as cp
import numpy as np
import pytest

from agents.control.cbf import CBFFilter, Measurement, PassThroughFilter, SafeSet, constraint_rows, make_filter
from agents.control.formation import FormationController
from common.config import FovguardConfig
from common.geometry import Pose, PairState, follower_pose_for, pair_state

CFG = FovguardConfig()
SAFE = SafeSet.from_config(CFG.camera, CFG.cbf)
UB = np.array([CFG.actuator.v_max_mps, CFG.actuator.w_max_rps])
P_DIAG = [CFG.cbf.weight_v, CFG.cbf.weight_w]


def _filter() -> CBFFilter:
    return CBFFilter(SAFE, CFG.cbf, CFG.actuator, CFG.controller)


def _reference(nominal, G, b):
    """The same QP solved by Clarabel (interior point) through cvxpy: None when infeasible."""
    u = cp.Variable(2)
    P = np.diag(P_DIAG)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u - nominal, P)), [G @ u >= b, u >= -UB, u <= UB])
    prob.solve(solver=cp.CLARABEL)
    return u.value if prob.status == cp.OPTIMAL else None


def _instances(n, seed=1):
    rng = np.random.default_rng(seed)
    ctrl = FormationController(CFG.controller)
    for _ in range(n):
        m = Measurement(rng.uniform(0.7, 7.0), rng.uniform(-1.5, 1.5), rng.uniform(-0.52, 0.52))
        u_l = np.array([rng.uniform(-0.3, 0.8), rng.uniform(-0.6, 0.6)])
        nominal = ctrl.command(*m, u_l, rng.uniform(0.8, 3.0), rng.uniform(-1.2, 1.2))
        yield m, u_l, nominal


def test_matches_independent_solver_and_satisfies_constraints():
    filt = _filter()
    solved = modified = 0
    for m, u_l, nominal in _instances(300):
        r = filt.certify(nominal, m, u_l)
        G, b, h = constraint_rows(m, u_l, SAFE, CFG.cbf.gamma, CFG.controller.d_m)
        ref = _reference(nominal, G, b)
        assert np.all(np.isfinite(r.u))
        assert np.all(np.abs(r.u) <= UB + 1e-9)
        np.testing.assert_allclose(r.h, h)
        if ref is None:
            assert r.slack > 0
            continue
        solved += 1
        modified += r.modified
        assert r.slack == 0.0
        # As good as the reference optimum, to the solvers' tolerance; where the active barrier
        # runs almost along the cost's level set the two minimisers may differ by ~1e-4.
        cost = lambda u: 0.5 * float((u - nominal) @ np.diag(P_DIAG) @ (u - nominal))  # noqa: E731
        assert cost(r.u) <= cost(ref) + 1e-6 * max(1.0, cost(ref))
        np.testing.assert_allclose(r.u, ref, atol=1e-3)
        assert np.all(G @ r.u >= b - 1e-4)  # every barrier condition holds
        if not r.modified:
            np.testing.assert_allclose(r.u, np.clip(nominal, -UB, UB), atol=1e-5)
    assert solved > 250 and modified > 30  # the sample exercises both regimes


def test_active_constraints_are_reported():
    filt = _filter()
    m = Measurement(1.5, 0.3, -SAFE.psi + math.atan2(SAFE.r, 1.5) + 0.01)  # leader near the right FOV edge
    u_l = np.array([0.3, 0.0])
    nominal = np.array([0.3, 1.0])  # turning left pushes phi further right
    r = filt.certify(nominal, m, u_l)
    assert r.modified and r.active[2] and not r.active[0]
    assert r.status == "solved"
    assert r.solve_us > 0


def test_infeasible_instance_gives_finite_command_and_slack():
    filt = _filter()
    # Too close and the leader reversing at full speed: even full reverse cannot give the
    # L' >= gamma (L_min - L) > 0 that h1 needs.
    m = Measurement(0.3, 0.0, 0.0)
    u_l = np.array([-CFG.actuator.v_max_mps, 0.0])
    G, b, _ = constraint_rows(m, u_l, SAFE, CFG.cbf.gamma, CFG.controller.d_m)
    assert _reference(np.zeros(2), G, b) is None
    r = filt.certify(np.array([0.2, 0.0]), m, u_l)
    assert np.all(np.isfinite(r.u)) and np.all(np.abs(r.u) <= UB)
    assert r.slack > 0 and r.status.startswith("relaxed")
    # The filter recovers on the next, feasible call.
    r2 = filt.certify(np.array([0.2, 0.0]), Measurement(1.5, 0.0, 0.0), np.array([0.3, 0.0]))
    assert r2.slack == 0.0 and r2.status == "solved"


@pytest.mark.parametrize("bad", [
    (Measurement(math.nan, 0.0, 0.0), np.array([0.1, 0.0])),
    (Measurement(1.5, 0.0, math.inf), np.array([0.1, 0.0])),
    (Measurement(1.5, 0.0, 0.0), np.array([math.nan, 0.0])),
])
def test_bad_input_stops_instead_of_nan(bad):
    m, nominal = bad
    for filt in (_filter(), PassThroughFilter(SAFE, CFG.actuator)):
        r = filt.certify(nominal, m, np.array([0.3, 0.0]))
        assert np.all(r.u == 0.0) and r.status == "invalid_input"


def test_baseline_passes_the_nominal_through():
    filt = make_filter("baseline", CFG.camera, CFG.cbf, CFG.actuator, CFG.controller)
    r = filt.certify(np.array([0.2, 3.0]), Measurement(1.5, 0.3, -0.5), np.array([0.3, 0.0]))
    np.testing.assert_allclose(r.u, [0.2, 3.0])
    assert not r.modified and r.slack == 0.0
    with pytest.raises(ValueError, match="unknown controller"):
        make_filter("mpc", CFG.camera, CFG.cbf, CFG.actuator, CFG.controller)


def test_fast_rows_match_the_matrix_formulation():
    """The filter's plain-float G and b equal A g + Cbar and -gamma h - (A f - Cbar) u_{i-1}."""
    filt = _filter()
    for m, u_l, _ in _instances(50, seed=4):
        G_fast, b_fast, h_fast = filt._rows(m, u_l)
        G, b, h = constraint_rows(m, u_l, SAFE, CFG.cbf.gamma, CFG.controller.d_m)
        np.testing.assert_allclose(np.reshape(G_fast, (4, 2)), G, atol=1e-12)
        np.testing.assert_allclose(b_fast, b, atol=1e-12)
        assert h_fast == h


def _moved(pose: Pose, u: np.ndarray, dt: float) -> Pose:
    return Pose(pose.x + u[0] * math.cos(pose.theta) * dt, pose.y + u[0] * math.sin(pose.theta) * dt,
                pose.theta + u[1] * dt)


@pytest.mark.parametrize("r", [0.0, CFG.cbf.leader_half_width_m])
def test_barrier_rows_give_the_rate_of_change_of_h_along_the_unicycles(r):
    """G u - b - gamma h is dh/dt: checked against h of the two robots' poses moved by dt."""
    safe = SafeSet(SAFE.L_min, SAFE.L_max, SAFE.psi, r)
    gamma, d, dt = np.asarray(CFG.cbf.gamma), CFG.controller.d_m, 1e-6
    rng = np.random.default_rng(7)
    for _ in range(50):
        state = PairState(rng.uniform(0.8, 6.0), rng.uniform(-1.2, 1.2), rng.uniform(-0.5, 0.5))
        leader = Pose(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
        follower = follower_pose_for(leader, state, d)
        u_l, u = rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.5, 0.5, 2)
        G, b, h = constraint_rows(Measurement(*state), u_l, safe, tuple(gamma), d)
        ahead = pair_state(_moved(leader, u_l, dt), _moved(follower, u, dt), d)
        behind = pair_state(_moved(leader, u_l, -dt), _moved(follower, u, -dt), d)
        h_dot = (np.array(safe.barriers(ahead.L, ahead.phi)) - np.array(safe.barriers(behind.L, behind.phi))) / (2 * dt)
        np.testing.assert_allclose(G @ u - b - gamma * np.asarray(h), h_dot, atol=1e-6)


def test_the_bearing_bound_narrows_by_the_leader_half_width_at_its_range():
    h_far, h_near = SAFE.barriers(6.0, 0.0), SAFE.barriers(1.0, 0.0)
    assert h_far[3] == pytest.approx(SAFE.psi - math.atan(CFG.cbf.leader_half_width_m / 6.0))
    assert h_near[3] == pytest.approx(SAFE.psi - math.atan(CFG.cbf.leader_half_width_m / 1.0))
    assert h_near[2] == h_near[3] < h_far[3] < SAFE.psi

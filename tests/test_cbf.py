"""The CBF-QP filter against an independent solver, its constraints, infeasibility and bad input."""

import math
from collections import Counter

import cvxpy as cp
import numpy as np
import osqp
import pytest
from scipy.optimize import linprog

from conftest import calibration_doc
from fovguard.agents.control.cbf import (
    _SOLVED,
    CBFFilter,
    Measurement,
    OSQPProblem,
    PassThroughFilter,
    SafeSet,
    constraint_rows,
    exact_qp,
    hard_qp,
    make_filter,
    qp_rows,
)
from fovguard.agents.control.formation import FormationController, f_matrix, g_matrix
from fovguard.agents.control.margin import ConformalMargin
from fovguard.common.calibration import Calibration
from fovguard.common.config import FovguardConfig, load_config
from fovguard.common.geometry import PairState, Pose, follower_pose_for, pair_state

CFG = FovguardConfig()
SAFE = SafeSet.from_config(CFG.camera, CFG.cbf)
UB = np.array([CFG.actuator.v_max_mps, CFG.actuator.w_max_rps])
P_DIAG = [CFG.cbf.weight_v, CFG.cbf.weight_w]


# The paper's compact form, the oracle of the filter's unrolled rows: A r + C (theta_i - theta_{i-1}), r = [L, alpha].
_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
_CBAR = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


def _matrix_rows(meas, u_leader, safe=SAFE, gamma=CFG.cbf.gamma, d=CFG.controller.d_m):
    """(G, b, h): G = A g + Cbar, b = -gamma h - (A f - Cbar) u_leader, A's bearing rows gaining k dL/dt."""
    h = safe.barriers(meas.L, meas.phi)
    k = safe.width_gain(meas.L)
    A = _A + np.array([[0.0, 0.0], [0.0, 0.0], [k, 0.0], [k, 0.0]])
    G = A @ g_matrix(meas.phi, meas.L, d) + _CBAR
    b = -np.asarray(gamma) * np.asarray(h) - (A @ f_matrix(meas.alpha, meas.L) - _CBAR) @ np.asarray(u_leader, float)
    return G, b, h


def _rows(meas, u_leader, safe=SAFE):
    """The filter's rows as arrays: G (4x2), b (4), h."""
    G, b, h = constraint_rows(meas, u_leader, safe, CFG.cbf.gamma, CFG.controller.d_m)
    return np.reshape(G, (4, 2)), np.asarray(b), h


def _filter(cbf=CFG.cbf) -> CBFFilter:
    return CBFFilter(SAFE, cbf, CFG.actuator, CFG.controller)


def _reference(nominal, G, b):
    """The same QP solved by Clarabel (interior point, tight tolerances) through cvxpy: None when infeasible."""
    u = cp.Variable(2)
    P = np.diag(P_DIAG)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u - nominal, P)), [G @ u >= b, u >= -UB, u <= UB])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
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
        G, b, h = _rows(m, u_l)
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
        # The reference optimum, to Clarabel's tolerance: the filter's answer is KKT-checked or exact.
        cost = lambda u: 0.5 * float((u - nominal) @ np.diag(P_DIAG) @ (u - nominal))  # noqa: E731
        assert cost(r.u) <= cost(ref) + 1e-6 * max(1.0, cost(ref))
        np.testing.assert_allclose(r.u, ref, atol=1e-5)
        assert np.all(G @ r.u >= b - 1e-6)  # every barrier condition holds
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
    G, b, _ = _rows(m, u_l)
    assert _reference(np.zeros(2), G, b) is None
    r = filt.certify(np.array([0.2, 0.0]), m, u_l)
    assert np.all(np.isfinite(r.u)) and np.all(np.abs(r.u) <= UB)
    assert r.slack > 0 and r.status == "relaxed"
    # The filter recovers on the next, feasible call.
    r2 = filt.certify(np.array([0.2, 0.0]), Measurement(1.5, 0.0, 0.0), np.array([0.3, 0.0]))
    assert r2.slack == 0.0 and r2.status == "solved"


@pytest.mark.parametrize("bad", [
    (Measurement(math.nan, 0.0, 0.0), np.array([0.1, 0.0])),
    (Measurement(1.5, 0.0, math.inf), np.array([0.1, 0.0])),
    (Measurement(1.5, 0.0, 0.0), np.array([math.nan, 0.0])),
    (Measurement(1.5, 0.0, 0.0), np.array([math.inf, -math.inf])),  # infinities that a sum must not cancel
    (Measurement(1.5, 1.7e308, 0.0), np.array([1.7e308, 0.0])),  # finite, absurd: their sum overflows
])
def test_bad_input_stops_instead_of_nan(bad):
    m, nominal = bad
    for filt in (_filter(), PassThroughFilter(SAFE, CFG.actuator)):
        r = filt.certify(nominal, m, np.array([0.3, 0.0]))
        assert np.all(r.u == 0.0) and r.status == "invalid_input"


def test_rows_overflowing_from_a_tiny_range_stop_instead_of_raising():
    r = _filter().certify(np.array([0.1, 0.0]), Measurement(1e-320, 0.0, 0.3), np.array([0.3, 0.0]))
    assert np.all(r.u == 0.0) and r.status == "invalid_input"


def test_exact_qp_on_hand_solved_cases():
    """Unconstrained, one active barrier, a vertex of two, and an empty set; p weighs v and omega apart."""
    box = qp_rows([0.0] * 8, [-1.0] * 4, (1.0, 2.0))  # barriers 0 u >= -1 always hold
    assert exact_qp((1.0, 1.0), (0.2, -0.3), box) == pytest.approx((0.2, -0.3))
    assert exact_qp((1.0, 1.0), (3.0, -5.0), box) == pytest.approx((1.0, -2.0))  # the box corner
    one = qp_rows([1.0, 1.0] + [0.0] * 6, [1.0, -1.0, -1.0, -1.0], (1.0, 2.0))  # v + omega >= 1
    assert exact_qp((1.0, 3.0), (0.0, 0.0), one) == pytest.approx((0.75, 0.25))  # P-projection: omega costs more
    two = qp_rows([1.0, 1.0, 1.0, -1.0] + [0.0] * 4, [1.0, 0.5, -1.0, -1.0], (1.0, 2.0))  # and v - omega >= 0.5
    assert exact_qp((1.0, 1.0), (0.0, 0.0), two) == pytest.approx((0.75, 0.25))
    empty = qp_rows([1.0, 0.0, -1.0, 0.0] + [0.0] * 4, [0.5, -0.4, -1.0, -1.0], (1.0, 2.0))  # 0.5 <= v <= 0.4
    assert exact_qp((1.0, 1.0), (0.0, 0.0), empty) is None
    assert exact_qp((1.0, 1.0), (math.nan, 0.0), box) is None


def test_baseline_passes_the_nominal_through():
    filt = make_filter("baseline", CFG.camera, CFG.cbf, CFG.actuator, CFG.controller)
    r = filt.certify(np.array([0.2, 3.0]), Measurement(1.5, 0.3, -0.5), np.array([0.3, 0.0]))
    np.testing.assert_allclose(r.u, [0.2, 3.0])
    assert not r.modified and r.slack == 0.0
    with pytest.raises(ValueError, match="unknown controller"):
        make_filter("mpc", CFG.camera, CFG.cbf, CFG.actuator, CFG.controller)


def test_fast_rows_match_the_matrix_formulation():
    """The filter's plain-float G and b equal A g + Cbar and -gamma h - (A f - Cbar) u_{i-1}."""
    for m, u_l, _ in _instances(50, seed=4):
        G_fast, b_fast, h_fast = _rows(m, u_l)
        G, b, h = _matrix_rows(m, u_l)
        np.testing.assert_allclose(G_fast, G, atol=1e-12)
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
        G, b, h = _rows(Measurement(*state), u_l, safe)
        ahead = pair_state(_moved(leader, u_l, dt), _moved(follower, u, dt), d)
        behind = pair_state(_moved(leader, u_l, -dt), _moved(follower, u, -dt), d)
        h_dot = (np.array(safe.barriers(ahead.L, ahead.phi)) - np.array(safe.barriers(behind.L, behind.phi))) / (2 * dt)
        np.testing.assert_allclose(G @ u - b - gamma * np.asarray(h), h_dot, atol=1e-6)


# ---- Conformal margins: state-dependent, their gradients in the rows ------------------------------------------

CONFORMAL = load_config(None, {"cbf.margin": "conformal", "cbf.calibration": "c.json"})
MARGIN = ConformalMargin(Calibration.model_validate(calibration_doc(seed=5)), "chain")
CONFORMAL_SAFE = SafeSet.from_config(CONFORMAL.camera, CONFORMAL.cbf, MARGIN)


def test_barrier_rows_with_conformal_margins_give_the_rate_of_change_of_h_along_the_unicycles():
    """G u - b - gamma h is dh/dt with h = ... - m(L, phi): the margins' gradients are in the rows. States over the
    whole depth range and bearing FOV, so every blend segment of the margin is crossed."""
    gamma, d, dt = np.asarray(CFG.cbf.gamma), CFG.controller.d_m, 1e-6
    rng = np.random.default_rng(8)
    steep = np.zeros(2, int)
    for _ in range(400):
        state = PairState(rng.uniform(0.62, 7.9), rng.uniform(-1.2, 1.2), rng.uniform(-0.52, 0.52))
        leader = Pose(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
        follower = follower_pose_for(leader, state, d)
        u_l, u = rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.5, 0.5, 2)
        G, b, h = _rows(Measurement(*state), u_l, CONFORMAL_SAFE)
        ahead = pair_state(_moved(leader, u_l, dt), _moved(follower, u, dt), d)
        behind = pair_state(_moved(leader, u_l, -dt), _moved(follower, u, -dt), d)
        h_dot = (np.array(CONFORMAL_SAFE.barriers(ahead.L, ahead.phi))
                 - np.array(CONFORMAL_SAFE.barriers(behind.L, behind.phi))) / (2 * dt)
        np.testing.assert_allclose(G @ u - b - gamma * np.asarray(h), h_dot, atol=1e-6)
        m_L, mL_L, mL_phi, m_phi, mphi_L, mphi_phi = MARGIN.at(state.L, state.phi)
        steep += (abs(mL_L) > 0.05, abs(mphi_phi) > 0.05)
    assert np.all(steep > 30), steep  # the sample holds many states where each gradient matters


def test_conformal_barriers_shrink_the_camera_set_by_the_margins_at_the_state():
    L, phi = 1.7, -0.3
    m_L, _, _, m_phi, _, _ = MARGIN.at(L, phi)
    psi = CFG.camera.psi_max_rad - math.atan2(CFG.cbf.leader_half_width_m, L) - m_phi
    assert CONFORMAL_SAFE.barriers(L, phi) == pytest.approx(
        (L - CFG.camera.depth_min_m - m_L, CFG.camera.depth_max_m - m_L - L, phi + psi, psi - phi))


def test_conformal_filter_matches_the_independent_solver():
    filt = CBFFilter(CONFORMAL_SAFE, CONFORMAL.cbf, CFG.actuator, CFG.controller)
    solved = modified = 0
    for m, u_l, nominal in _instances(200, seed=9):
        r = filt.certify(nominal, m, u_l)
        G, b, h = _rows(m, u_l, CONFORMAL_SAFE)
        np.testing.assert_allclose(r.h, h)
        ref = _reference(nominal, G, b)
        if ref is None:
            assert r.slack > 0
            continue
        solved += 1
        modified += r.modified
        np.testing.assert_allclose(r.u, ref, atol=1e-5)
        assert np.all(G @ r.u >= b - 1e-6)
    assert solved > 150 and modified > 20


def test_the_margin_mode_and_the_margins_given_must_agree():
    with pytest.raises(ValueError, match="needs conformal margins"):
        SafeSet.from_config(CONFORMAL.camera, CONFORMAL.cbf)
    with pytest.raises(ValueError, match="takes no conformal margins"):
        make_filter("cbf", CFG.camera, CFG.cbf, CFG.actuator, CFG.controller, MARGIN)


def test_the_bearing_bound_narrows_by_the_leader_half_width_at_its_range():
    h_far, h_near = SAFE.barriers(6.0, 0.0), SAFE.barriers(1.0, 0.0)
    assert h_far[3] == pytest.approx(SAFE.psi - math.atan(CFG.cbf.leader_half_width_m / 6.0))
    assert h_near[3] == pytest.approx(SAFE.psi - math.atan(CFG.cbf.leader_half_width_m / 1.0))
    assert h_near[2] == h_near[3] < h_far[3] < SAFE.psi


# ---- The last resort: 2,000 random states, thin and infeasible ones built on purpose -----------------------------

RHO = CFG.cbf.slack_weight
THIN_RADIUS = 1e-3  # a feasible set whose largest inscribed disc has a radius below this [box units] is thin


def _chebyshev_radius(G, b):
    """Radius of the largest disc inside {G u >= b, |u| <= UB} (negative: infeasible), by an LP (HiGHS)."""
    A = np.vstack([G, np.eye(2), -np.eye(2)])
    c = np.concatenate([b, -UB, -UB])
    norms = np.linalg.norm(A, axis=1)
    # max r  s.t.  a_j u - r |a_j| >= c_j, written as -a_j u + r |a_j| <= -c_j.
    res = linprog([0.0, 0.0, -1.0], A_ub=np.column_stack([-A, norms]), b_ub=-c,
                  bounds=[(None, None), (None, None), (None, 1.0)], method="highs",
                  options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert res.status == 0, res.message
    return -res.fun


def _leader_speed_limit(m, side):
    """The leader speed v_{i-1} [m/s] at which the QP at state m turns infeasible, from above (side +1) or
    below (-1), by an LP over (v, omega, v_{i-1}); None when it lies outside [-3, 3]."""
    G, b0, _ = _rows(m, (0.0, 0.0))
    _, b1, _ = _rows(m, (1.0, 0.0))  # b is affine in v_{i-1} (and does not depend on omega_{i-1})
    # G u - (b1 - b0) v_l >= b0  ->  -G u + (b1 - b0) v_l <= -b0
    res = linprog([0.0, 0.0, -side], A_ub=np.column_stack([-G, b1 - b0]), b_ub=-b0,
                  bounds=[(-UB[0], UB[0]), (-UB[1], UB[1]), (-3.0, 3.0)], method="highs")
    if res.status != 0 or abs(res.x[2]) > 2.999:
        return None
    return res.x[2]


def _edge_states(n, rng):
    """States near the FOV edge and near D_min (or D_max) with large nominal commands, the leader's speed
    set just inside (thin feasible set) or just outside (infeasible) its feasibility limit."""
    out = []
    while len(out) < n:
        L = rng.choice([SAFE.L_min, SAFE.L_max]) + rng.uniform(-0.1, 0.1) if rng.random() < 0.7 else rng.uniform(0.5, 8)
        edge = SAFE.psi - math.atan2(SAFE.r, L)
        phi = rng.choice([-1.0, 1.0]) * (edge + rng.uniform(-0.05, 0.02))
        m = Measurement(L, rng.uniform(-1.5, 1.5), phi)
        side = rng.choice([-1.0, 1.0])
        limit = _leader_speed_limit(m, side)
        if limit is None:
            continue
        inside = len(out) % 2 == 0
        v_l = limit + (-side if inside else side) * 10 ** rng.uniform(-6, -2)
        nominal = rng.uniform(-1.5, 1.5, 2) * UB
        out.append((m, np.array([v_l, rng.uniform(-1, 1)]), nominal))
    return out


def _uniform_states(n, rng):
    """States over and beyond the safe set, leader commands and nominal commands over and beyond the box."""
    return [(Measurement(rng.uniform(0.4, 8.5), rng.uniform(-1.5, 1.5), rng.uniform(-0.6, 0.6)),
             rng.uniform(-1.0, 1.0, 2), rng.uniform(-1.2, 1.2, 2) * UB) for _ in range(n)]


def _qp_reference():
    """Clarabel (interior point) through cvxpy, tight tolerances: solve(G, b, nominal) -> u or None."""
    G, b, n = cp.Parameter((4, 2)), cp.Parameter(4), cp.Parameter(2)
    u = cp.Variable(2)
    cost = 0.5 * cp.quad_form(u, np.diag(P_DIAG)) - (np.diag(P_DIAG) @ n) @ u  # DPP: the same minimiser
    prob = cp.Problem(cp.Minimize(cost), [G @ u >= b, u >= -UB, u <= UB])

    def solve(G_, b_, n_):
        G.value, b.value, n.value = G_, b_, n_
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
        return u.value if prob.status == cp.OPTIMAL else None
    return solve


def _slack_reference():
    """The relaxed QP (one slack per barrier, weight slack_weight) by Clarabel: solve(G, b, nominal) -> (u, s)."""
    G, b, n = cp.Parameter((4, 2)), cp.Parameter(4), cp.Parameter(2)
    u, s = cp.Variable(2), cp.Variable(4)
    cost = 0.5 * cp.quad_form(u, np.diag(P_DIAG)) - (np.diag(P_DIAG) @ n) @ u + 0.5 * RHO * cp.sum_squares(s)
    prob = cp.Problem(cp.Minimize(cost), [G @ u + s >= b, s >= 0, u >= -UB, u <= UB])

    def solve(G_, b_, n_):
        G.value, b.value, n.value = G_, b_, n_
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
        assert prob.status == cp.OPTIMAL
        return u.value, s.value
    return solve


def test_random_states_feasible_answers_are_exact_and_infeasible_ones_match_the_slack_qp():
    """Wherever a feasible point exists the answer is feasible to 1e-6 and within 1e-5 of the optimum;
    where none exists the slack answer matches an independent solve. Run on the default filter and on
    one whose hard-QP OSQP stops after 10 iterations, so that the exact fallback answers most calls."""
    rng = np.random.default_rng(18)
    states = _uniform_states(800, rng) + _edge_states(1200, rng)
    qp_ref, slack_ref = _qp_reference(), _slack_reference()
    filters = {"default": _filter(), "max_iter=10": _filter()}
    filters["max_iter=10"]._hard.update_settings(max_iter=10)
    counts = {"wide": 0, "thin": 0, "infeasible": 0}
    statuses = {k: Counter() for k in filters}
    err = {"violation": 0.0, "from_optimum": 0.0, "exact_from_optimum": 0.0, "relaxed_from_reference": 0.0}
    for m, u_l, nominal in states:
        G, b, h = _rows(m, u_l)
        radius = _chebyshev_radius(G, b)
        assert abs(radius) > 1e-9, "a state on the feasibility boundary would be ambiguous"
        exact = exact_qp(tuple(P_DIAG), tuple(nominal), qp_rows(G.ravel().tolist(), b.tolist(), tuple(UB)))
        if radius > 0:
            counts["thin" if radius < THIN_RADIUS else "wide"] += 1
            ref = qp_ref(G, b, nominal)
            assert ref is not None and exact is not None
            err["exact_from_optimum"] = max(err["exact_from_optimum"], float(np.max(np.abs(exact - ref))))
        else:
            counts["infeasible"] += 1
            assert exact is None
            ref_u, ref_s = slack_ref(G, b, nominal)
        for name, filt in filters.items():
            r = filt.certify(nominal, m, u_l)
            statuses[name][r.status] += 1  # solved, exact, relaxed
            assert np.all(np.isfinite(r.u)) and np.all(np.abs(r.u) <= UB)
            if radius > 0:
                assert r.slack == 0.0, (name, r.status)
                err["violation"] = max(err["violation"], float(np.max(b - G @ r.u)))
                err["from_optimum"] = max(err["from_optimum"], float(np.max(np.abs(r.u - ref))))
            else:
                assert r.status == "relaxed", (name, r.status)
                err["relaxed_from_reference"] = max(err["relaxed_from_reference"], float(np.max(np.abs(r.u - ref_u))))
                assert r.slack == pytest.approx(float(np.max(ref_s)), abs=1e-5)
    print(f"\n2,000 states: {counts}; statuses {({k: dict(c) for k, c in statuses.items()})}; max errors {err}")
    assert counts["thin"] >= 200 and counts["infeasible"] >= 200 and counts["wide"] >= 200
    assert statuses["max_iter=10"]["exact"] >= 200 and statuses["default"]["exact"] > 0  # the fallback ran
    assert err["violation"] <= 1e-6
    assert err["from_optimum"] <= 1e-5 and err["exact_from_optimum"] <= 1e-5
    assert err["relaxed_from_reference"] <= 1e-5


def test_the_solver_handle_answers_as_osqps_own_update_and_solve():
    """OSQPProblem skips osqp's Python wrappers: on the same sequence of updates (warm starts carried
    over) its status, x and y are those of OSQP.update + OSQP.solve bit for bit, and it still sees the
    settings changed through it (an osqp release that moves the solver object fails here)."""
    rng = np.random.default_rng(7)
    P, A, l0, u, settings = hard_qp(tuple(P_DIAG), tuple(UB), CFG.cbf)
    handle, public = OSQPProblem(P, A, l0, u, **settings), osqp.OSQP()
    public.setup(P, np.zeros(2), A, l0, u, **settings)
    statuses = Counter()
    states = _uniform_states(150, rng) + _edge_states(150, rng)
    for k, (m, u_l, nominal) in enumerate(states):
        if k == 200:  # the last 100 states with few iterations: unsolved answers must match too
            handle.update_settings(max_iter=10)
            public.update_settings(max_iter=10)
        G, b, _ = constraint_rows(m, u_l, SAFE, CFG.cbf.gamma, CFG.controller.d_m)
        Ax, lower, q = np.array([1.0, *G[0::2], 1.0, *G[1::2]]), np.concatenate([-UB, b]), -np.asarray(P_DIAG) * nominal
        status_val = handle.solve(q, lower, Ax)
        public.update(q=q, l=lower, Ax=Ax)
        res = public.solve(raise_error=False)
        assert (status_val, handle.status) == (res.info.status_val, res.info.status)
        assert _SOLVED.get(status_val, handle.status) == handle.status  # the filter's names of solved answers
        assert np.array_equal(handle.x, res.x, equal_nan=True) and np.array_equal(handle.y, res.y, equal_nan=True)
        statuses[handle.status] += 1
    print(f"\nstatuses compared: {dict(statuses)}")
    assert statuses["solved"] > 0 and len(statuses) >= 2, statuses  # more than one kind of answer compared

"""The CBF-QP filter against an independent solver, its constraints, infeasibility and bad input."""

import math

import cvxpy as cp
import numpy as np
import pytest

from agents.control.cbf import CBFFilter, Measurement, PassThroughFilter, SafeSet, constraint_rows, make_filter
from agents.control.formation import FormationController
from common.config import FovguardConfig

CFG = FovguardConfig()
SAFE = SafeSet.from_config(CFG.camera, CFG.cbf)
UB = np.array([CFG.actuator.v_max_mps, CFG.actuator.w_max_rps])


def _filter() -> CBFFilter:
    return CBFFilter(SAFE, CFG.cbf, CFG.actuator, CFG.controller)


def _reference(nominal, G, b):
    """The same QP solved by Clarabel (interior point) through cvxpy: None when infeasible."""
    u = cp.Variable(2)
    P = np.diag([CFG.cbf.weight_v, CFG.cbf.weight_w])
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
        np.testing.assert_allclose(r.u, ref, atol=2e-4)
        assert np.all(G @ r.u >= b - 1e-4)  # every barrier condition holds
        if not r.modified:
            np.testing.assert_allclose(r.u, np.clip(nominal, -UB, UB), atol=1e-5)
    assert solved > 250 and modified > 30  # the sample exercises both regimes


def test_active_constraints_are_reported():
    filt = _filter()
    m = Measurement(1.5, 0.3, -SAFE.psi + 0.01)  # leader near the right FOV edge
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

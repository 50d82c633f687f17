"""The transport-free follower core: stale and missing leader state, lost leader, propagation."""

import math

import numpy as np

from fovguard.agents.core import FollowerCore
from fovguard.agents.perception.oracle import OracleEstimator
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import PairState
from fovguard.common.messages import Odom, State

CFG = FovguardConfig()


def leader_state(v: float, omega: float, theta: float, stamp: float, seq: int) -> State:
    return State(robot=0, seq=seq, stamp=stamp, v=v, omega=omega, theta=theta, inc=1)


def _core(kind="cbf"):
    oracle = OracleEstimator(CFG)
    return FollowerCore(CFG, kind, oracle), oracle


def _odom(t, theta=0.0):
    return Odom(robot=1, seq=0, stamp=t, x=0.0, y=0.0, theta=theta, v=0.3, omega=0.0)


def test_tracks_with_fresh_state_then_ramps_to_a_stop_when_stale_then_resumes():
    core, oracle = _core()
    oracle.set_truth(PairState(2.0, 0.0, 0.0))
    leader = leader_state(0.3, 0.0, 0.0, 0.0, 0)
    out = core.step(0.0, None, None, _odom(0.0), leader)
    assert out.mode == "tracking" and out.u[0] > 0.3  # too far: speeds up
    stale_t = CFG.link.stale_after_s + 0.01
    first = core.step(stale_t, None, None, _odom(stale_t), leader)
    assert first.mode == "stale_stop" and 0 < first.u[0] <= out.u[0]
    later = core.step(stale_t + CFG.controller.stop_ramp_s, None, None, _odom(stale_t + 1), leader)
    assert later.mode == "stale_stop" and np.all(later.u == 0.0)
    t = stale_t + 2.0
    fresh = core.step(t, None, None, _odom(t), leader_state(0.3, 0.0, 0.0, t, 5))
    assert fresh.mode == "tracking" and fresh.u[0] > 0.3


def test_no_leader_state_means_no_motion():
    core, oracle = _core()
    oracle.set_truth(PairState(1.5, 0.0, 0.0))
    out = core.step(0.0, None, None, _odom(0.0), None)
    assert out.mode == "no_leader" and np.all(out.u == 0.0)


def test_lost_leader_holds_the_estimate_then_stops():
    core, oracle = _core("baseline")
    oracle.set_truth(PairState(1.5, 0.0, 0.2))
    core.step(0.0, None, None, _odom(0.0), leader_state(0.3, 0.0, 0.0, 0.0, 0))
    oracle.set_truth(PairState(1.5, 0.0, 1.2))  # now outside the FOV: no measurement
    t = 1.0
    held = core.step(t, None, None, _odom(t), leader_state(0.3, 0.0, 0.0, t, 1))
    assert held.mode == "holding" and held.estimate.phi == 0.2 and not held.estimate.in_view
    t = CFG.controller.hold_lost_s + 0.1
    stop = core.step(t, None, None, _odom(t), leader_state(0.3, 0.0, 0.0, t, 2))
    assert stop.mode == "lost_stop"


def test_leader_heading_is_propagated_over_the_state_age():
    core, oracle = _core()
    oracle.set_truth(PairState(1.5, 0.0, 0.1))
    age = 0.3
    out = core.step(age, None, None, _odom(age), leader_state(0.3, 0.5, 0.2, 0.0, 0))
    expected = 0.2 + 0.5 * age - 0.0 - 0.1  # alpha = theta_l(now) - theta_f - phi
    assert math.isclose(out.diagnostics["alpha_est"], expected, abs_tol=1e-12)
    assert math.isclose(out.diagnostics["leader_age_s"], age)

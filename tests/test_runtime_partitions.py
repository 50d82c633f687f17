"""Faults across network namespaces, replayed from the fault campaign (deploy/faults.py): a cut
robot's link, a restarted robot, a killed simulator. Real time, oracle estimator. The bounds on
gaps are loose against this shared machine's noise (the campaign's figures are in
docs/results.md) but far below what the faults did before: a cut of one robot froze the
simulator's loop for 5 s and another robot's input for 2-10 s."""

import pytest

from fovguard.deploy.experiments.faults.analysis import Fault
from fovguard.deploy.experiments.faults.campaign import run_fault
from fovguard.deploy.netns import Hosts

pytestmark = pytest.mark.skipif(Hosts.available() is not None, reason=str(Hosts.available()))


def test_a_cut_robot_stalls_nobody_and_resumes_when_its_link_returns(tmp_path):
    r = run_fault(Fault("cut", "r2", at_s=3.0, length_s=3.0), tmp_path, tail_s=5.0)
    assert all(c == 0 for c in r["exit_codes"].values()), r["last_lines"]
    assert r["sim_gap_ticks"] < 15 and r["others_gap_ticks"] < 15, r  # a lease-long stall would be >= 30
    assert r["resume_s"] is not None and r["resume_s"] < 1.5, r
    assert r["uncut_violations"] == 0 and r["ticks"] > 300


def test_a_restarted_robot_is_followed_again_at_once(tmp_path):
    r = run_fault(Fault("restart", "r1", at_s=3.0, length_s=2.0), tmp_path, tail_s=5.0)
    assert r["exit_codes"]["r1 (killed)"] == -9 and all(r["exit_codes"][n] == 0 for n in ("sim", "r0", "r1", "r2"))
    # Its follower drops the old incarnation's state and uses the new one's: tracking within 1 s of it.
    assert r["follower_resume_s"] is not None and r["follower_resume_s"] < 1.0, r
    assert r["uncut_violations"] == 0


def test_robots_that_lose_their_simulator_exit_1_with_one_line(tmp_path):
    r = run_fault(Fault("kill_sim", "sim", at_s=3.0), tmp_path, tail_s=5.0, peer_lost_s=3.0)
    for n in ("r0", "r1", "r2"):
        assert r["exit_codes"][n] == 1 and "lost the simulator" in r["last_lines"][n], r
        assert 3.0 <= r["robots_exit_s"][n] < 6.0, r

"""2- and 3-robot kinematic chains through the three stages: CBF safe, baseline not."""

import json
import math
import subprocess

import numpy as np
import pytest

from conftest import CLI
from fovguard.common.config import FovguardConfig, load_config
from fovguard.common.geometry import pair_state, wrap_angle
from fovguard.common.mission import OvalRoute, initial_chain
from fovguard.deploy.experiments.kinematic import run_chain
from fovguard.sim.metrics import compute_metrics

CFG = FovguardConfig()


@pytest.fixture(scope="module")
def runs():
    out = {}
    for n in (2, 3):
        for kind in ("cbf", "baseline"):
            log = run_chain(CFG, n, kind)
            out[n, kind] = compute_metrics(log.arrays(), CFG, kind, "oracle", n, links=log.links)
    return out


@pytest.mark.parametrize("n", [2, 3])
def test_cbf_keeps_every_leader_in_view(runs, n):
    m = runs[n, "cbf"]
    assert len(m["pairs"]) == n - 1
    for p in m["pairs"]:
        assert p["fov_violation_steps"] == 0
        assert min(p["min_h"]) >= 0.0
        assert p["qp_slack_max"] == 0.0
        # Filter idle in stage 1, working in stage 2 where the set point conflicts with the FOV.
        assert p["stages"][0]["filter_active_fraction"] == 0.0
        assert p["stages"][1]["filter_active_fraction"] > 0.5


@pytest.mark.parametrize("n", [2, 3])
def test_baseline_loses_the_leader_in_stage_2(runs, n):
    m = runs[n, "baseline"]
    p = m["pairs"][0]
    assert p["stages"][0]["fov_violation_steps"] == 0
    assert p["stages"][1]["fov_violation_steps"] > 0
    t1, t2 = m["stage_starts_s"][1], m["stage_starts_s"][2]
    assert t1 <= p["first_violation_s"] < t2


def test_cbf_tracks_set_points_when_nothing_conflicts(runs):
    for p in runs[3, "cbf"]["pairs"]:
        st1, st3 = p["stages"][0], p["stages"][2]
        assert st1["settled_abs_L_m"] < 0.01 and st1["settled_abs_alpha_rad"] < 0.01
        assert st3["settled_abs_L_m"] < 0.05 and st3["settled_abs_alpha_rad"] < np.radians(3.0)


def test_drop_and_latency_reach_the_chain():
    cfg = load_config(None, {"link.drop_prob": 0.3, "link.latency_ms": 100.0})
    log = run_chain(cfg, 3, "cbf", duration_s=20.0)
    links = log.links
    assert links["dropped"] > 0.2 * links["sent"]
    assert links["delivered"] < links["sent"] - links["dropped"] + 1  # latency holds some back
    m = compute_metrics(log.arrays(), cfg, "cbf", "oracle", 3, links=links)
    assert all(p["fov_violation_steps"] == 0 for p in m["pairs"])


def test_noise_on_measurements_keeps_the_cbf_safe():
    cfg = load_config(None, {"estimator.noise_L_std_m": 0.02, "estimator.noise_phi_std_rad": 0.02})
    log = run_chain(cfg, 2, "cbf")
    a = log.arrays()
    assert np.nanstd(a["est"][:, 0, 2] - a["truth"][:, 0, 2]) > 0.005  # the noise is there
    m = compute_metrics(a, cfg, "cbf", "oracle", 2)
    assert m["pairs"][0]["fov_violation_steps"] == 0


def test_leader_input_filter_keeps_bearing_noise_from_growing_down_the_chain():
    """The second pair's leader is a follower whose omega carries its bearing noise x L/d; with
    the raw feedforward the last pair's stage-3 alpha settles far off, with the low-pass close."""
    settled = {}
    for tau in (0.0, FovguardConfig().controller.leader_input_tau_s):
        cfg = load_config(None, {"estimator.noise_phi_std_rad": 0.01, "controller.leader_input_tau_s": tau})
        m = compute_metrics(run_chain(cfg, 3, "cbf").arrays(), cfg, "cbf", "oracle", 3)
        assert all(p["fov_violation_steps"] == 0 for p in m["pairs"])
        settled[tau] = m["pairs"][1]["stages"][2]["settled_abs_alpha_rad"]
    raw, filtered = settled.values()
    assert filtered < np.radians(1.5) < np.radians(3.0) < raw


def test_cli_compare_writes_metrics_and_plot(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run(
        [*CLI, "kinematic", "--robots", "3", "--compare", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc) == {"cbf", "baseline"}
    for kind, m in doc.items():
        assert m["controller"] == kind and m["estimator"] == "oracle" and m["robots"] == 3
        assert m["duration_s"] == pytest.approx(CFG.scenario.duration_s) == pytest.approx(70.0)
        for p in m["pairs"]:
            for key in ("follower", "fov_violation_steps", "fov_violation_s", "min_h", "rmse_L_m",
                        "rmse_alpha_rad", "filter_active_fraction", "qp_slack_max"):
                assert key in p
            assert len(p["min_h"]) == 4 and len(p["rmse_L_m"]) == 3
    png = (out / "pairs.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


@pytest.mark.parametrize("n", [2, 3, 10])
def test_chain_starts_on_the_route_at_the_spacing(n):
    sc, d = CFG.scenario, CFG.controller.d_m
    route = OvalRoute(sc.route_straight_m, sc.route_radius_m)
    poses = initial_chain(route, n, sc.initial_spacing_m, d, sc.leader_start_max_m)
    assert len(poses) == n
    for lead, fol in zip(poses, poses[1:]):
        on = route.pose_at(route.project(fol.x, fol.y))
        assert math.hypot(on.x - fol.x, on.y - fol.y) < 1e-9 and abs(wrap_angle(on.theta - fol.theta)) < 1e-9
        st = pair_state(lead, fol, d)
        assert st.L == pytest.approx(sc.initial_spacing_m, abs=1e-6)
        assert abs(st.phi) < CFG.camera.psi_max_rad - CFG.cbf.margin_rad  # every leader starts well in view
    straight = poses[: min(n, 3)]  # up to three robots: directly behind each other on the bottom straight
    assert all(p.theta == 0.0 and p.y == pytest.approx(straight[0].y) for p in straight)


def test_plots_show_only_the_stages_a_run_reached():
    from fovguard.common.mission import StageSchedule

    schedule = StageSchedule.from_config(FovguardConfig().scenario)  # stages of 20, 20 and 30 s
    assert schedule.spans_until(70.0) == [(0.0, 20.0), (20.0, 40.0), (40.0, 70.0)]
    assert schedule.spans_until(20.0) == [(0.0, 20.0)]  # a 20 s run: no empty second and third stage
    assert schedule.spans_until(25.5) == [(0.0, 20.0), (20.0, 25.5)]

"""`fovguard falsify`: the scenario space checked like every config, the robustness measure, the kinematic
fidelity's perception-error model, and a small campaign end to end through the CLI (its outputs, a replay that
gives the recorded outcome and one that does not)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import calibration_doc
from fovguard.common.calibration import Calibration
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import PairState
from fovguard.deploy.experiments.falsify.errors import CalibratedErrors
from fovguard.deploy.experiments.falsify.robustness import robustness
from fovguard.deploy.experiments.falsify.space import default_space_text, load_space
from fovguard.sim.metrics import violations
from test_bad_inputs import fovguard, refused

CFG = FovguardConfig()
TINY = """
[search]
batch = 2
keep = 1
[base]
run.robots = 2
[[base.scenario.stages]]
duration_s = 2.0
L_d_m = 1.5
alpha_d_rad = 0.0
[[base.scenario.stages]]
duration_s = 3.0
L_d_m = 1.5
alpha_d_rad = 1.0
[[param]]
key = "scenario.stages.1.alpha_d_rad"
range = [0.6, 1.3]
[[param]]
key = "margin"
choices = ["none", "conformal"]
"""


def test_the_default_space_ships_with_the_package_and_checks_out():
    space, text, name = load_space(None)
    assert text == default_space_text() and "default" in name
    keys = {p.key for p in space.param}
    assert {"scenario.leader_speed_mps", "run.env", "link.drop_prob", "link.latency_ms", "margin",
            "scenario.stages.1.alpha_d_rad", "camera.rgb_noise_std", "scenario.leader_start_max_m"} <= keys
    assert space.search.controllers == ("cbf", "baseline") and space.search.strategies == ("uniform", "tpe")


@pytest.mark.parametrize("edit, names", [
    ('key = "margin"\nchoices = ["none", "conformal"]', None),  # valid: the control case (needs --calibration)
    ('key = "link.drop_rate"\nrange = [0.0, 0.5]', ["link.drop_rate"]),
    ('key = "link.drop_prob"\nrange = [0.0, 1.5]', ["link.drop_prob", "1.5"]),
    ('key = "link.drop_prob"\nrange = [0.5, 0.1]', ["range"]),
    ('key = "run.controller"\nchoices = ["cbf"]', ["run.controller", "sets it itself"]),
    ('key = "scenario.stages.5.L_d_m"\nrange = [1.0, 2.0]', ["scenario.stages.5.L_d_m", "2 stages"]),
    ('key = "camera.hfov_rad"\nrange = [0.8, 1.0]', ["camera.hfov_rad", "noise"]),
    ('key = "margin"\nchoices = ["tight"]', ["margin"]),
    ('key = "error.tau_s"\nrange = [0.0, 1.0]', ["error.tau_s"]),
])
def test_a_bad_space_is_refused_in_one_line(tmp_path, edit, names):
    space = tmp_path / "space.toml"
    space.write_text(TINY.replace('key = "margin"\nchoices = ["none", "conformal"]', edit))
    args = ["falsify", "--space", space, "--budget", "1", "--out", tmp_path / "o"]
    if names is None:  # the valid space is refused only for the missing calibration its margin needs
        refused(args, "--calibration")
    else:
        refused(args, space, *names)
    assert not (tmp_path / "o").exists()


def test_a_space_that_is_not_toml_or_has_unknown_tables_is_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[search\n")
    refused(["falsify", "--space", bad, "--out", tmp_path / "o"], bad, "TOML")
    bad.write_text(TINY + "\n[extra]\nx = 1\n")
    refused(["falsify", "--space", bad, "--out", tmp_path / "o"], bad, "extra")
    refused(["falsify", "--space", tmp_path / "none.toml", "--out", tmp_path / "o"], "none.toml")


def test_robustness_is_the_smallest_barrier_in_metres_and_negative_exactly_when_the_leader_left_the_view():
    T = 50
    truth = np.zeros((T, 2, 3))
    truth[:, :, 0] = 2.0
    truth[:, 0, 2] = np.linspace(0.0, 0.6, T)  # pair 1's bearing goes past psi_max (0.5236 rad) to the left
    truth[:, 1, 0] = np.linspace(3.0, 0.9, T)  # pair 2 closes to 0.3 m above D_min
    t = np.arange(T) / 30.0
    r = robustness(truth, t, CFG)
    psi = CFG.camera.psi_max_rad
    assert r["barrier"] == "bearing_left" and r["follower"] == 1 and r["t_s"] == pytest.approx(t[-1])
    assert r["rho_m"] == pytest.approx(2.0 * math.sin(psi - 0.6)) and r["rho_m"] < 0
    assert r["violation_steps"] == int(violations(truth, CFG).sum()) > 0
    assert r["min_by_barrier_m"]["range_min"] == pytest.approx(0.9 - CFG.camera.depth_min_m)
    inside = truth.copy()
    inside[:, 0, 2] = 0.3  # 2 sin(psi - 0.3) = 0.44 m to the edge, more than pair 2's 0.3 m to D_min
    ok = robustness(inside, t, CFG)
    assert ok["rho_m"] > 0 and ok["violation_steps"] == 0 and ok["barrier"] == "range_min"


def test_the_error_model_has_the_calibrated_quantile_in_each_bin_and_the_asked_correlation_time():
    cal = Calibration.model_validate(calibration_doc(5))
    L, phi = 3.0, 0.1
    i, j = cal.cell(L, phi)
    q_L, q_phi = cal.chain.q_L_m[i][j], cal.chain.q_phi_rad[i][j]
    tau = 0.5
    est = CalibratedErrors(CFG, cal, leader=1, scale=1.0, tau_s=tau, seed=0)
    e = []
    for _ in range(200_000):
        est.set_truth(PairState(L, 0.0, phi))
        out = est.estimate()
        e.append((out.L - L, out.phi - phi))
    e = np.array(e)
    assert np.mean(np.abs(e[:, 0]) <= q_L) == pytest.approx(1 - cal.alpha, abs=0.01)
    assert np.mean(np.abs(e[:, 1]) <= q_phi) == pytest.approx(1 - cal.alpha, abs=0.01)
    lag = int(round(tau / CFG.sim.dt_s))
    rho = np.corrcoef(e[:-lag, 0], e[lag:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)
    est.set_truth(PairState(L, 0.0, 0.9))  # outside the FOV: not measured, the last estimate held
    held = est.estimate()
    assert not held.in_view and held.L == out.L and held.phi == out.phi


def test_a_small_campaign_writes_its_outputs_and_its_worst_case_replays(tmp_path):
    space, cal = tmp_path / "space.toml", tmp_path / "cal.json"
    space.write_text(TINY)
    cal.write_text(json.dumps(calibration_doc(1)))
    out = tmp_path / "out"
    r = fovguard("falsify", "--space", space, "--budget", "2", "--calibration", cal, "--out", out, "--workers", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    trials = json.loads((out / "trials.json").read_text())
    assert len(trials) == 2 * 2 * 2 and summary["budget_per_strategy"] == 2
    for png in ("robustness.png", "failures.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cells = {(c["controller"], c["strategy"]): c for c in summary["strategies"]}
    assert cells["baseline", "uniform"]["violating_trials"] == 2  # a 0.6-1.3 rad side stage: the baseline loses it
    worst = {w["controller"]: w for w in summary["worst"]}
    assert worst["baseline"]["rho_m"] < 0 and set(worst) == {"cbf", "baseline"}
    case = out / worst["baseline"]["case"]
    assert worst["baseline"]["replay"] == f"fovguard falsify --replay {worst['baseline']['case']}"
    again = fovguard("falsify", "--replay", case)
    assert again.returncode == 0 and "the recorded outcome" in again.stdout, again.stdout + again.stderr
    doc = json.loads((case / "case.json").read_text())
    doc["outcome"]["violation_steps"] += 1  # a recorded outcome the case does not give
    (case / "case.json").write_text(json.dumps(doc))
    differs = fovguard("falsify", "--replay", case)
    assert differs.returncode == 1 and "DIFFERENT" in differs.stdout

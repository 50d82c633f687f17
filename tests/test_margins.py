"""The margins experiment (deploy/margins.py): each run's config, the figures read from a run's metrics, the
calibrations made once and reused, the report's table, and bad input to `fovguard margins`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import fovguard.deploy.experiments.calibrate
from conftest import calibration_doc
from fovguard.common.calibration import SCENES, file_sha256, load_calibration
from fovguard.common.config import FovguardConfig
from fovguard.common.mission import OvalRoute, initial_chain
from fovguard.deploy.experiments.margins import (
    CANDIDATES,
    DEFAULT,
    MARGINS,
    START_STEP_M,
    Experiment,
    MarginsPlan,
    margin_overrides,
    margins_lines,
    plot_margins,
    run_row,
    setting_config,
)
from test_bad_inputs import refused

CFG = FovguardConfig()
FULL, QUICK = MarginsPlan.make(False), MarginsPlan.make(True)


def test_a_seed_moves_the_chain_back_along_the_route_and_a_setting_sets_its_knobs():
    route = OvalRoute.from_config(CFG.scenario)
    starts = []
    for seed in (0, 1, 2):
        c = setting_config(DEFAULT, seed, FULL, None)
        starts.append(initial_chain(route, 3, c.scenario.initial_spacing_m, c.controller.d_m,
                                    c.scenario.leader_start_max_m)[0])
        assert c.link.seed == seed
    assert setting_config(DEFAULT, 0, FULL, None) == CFG  # seed 0 of the default setting is the default config
    assert math.dist((starts[0].x, starts[0].y), (starts[1].x, starts[1].y)) == pytest.approx(START_STEP_M)
    far = setting_config(next(s for s in CANDIDATES if s.name == "outdoor-far-noisy"), 1, QUICK, None)
    assert [s.L_d_m for s in far.scenario.stages] == [3.0] * 3 and far.camera.rgb_noise_std == 20.0
    assert far.scenario.duration_s == pytest.approx(0.3 * CFG.scenario.duration_s)


def test_the_four_margins_are_four_configs(tmp_path):
    cal = tmp_path / "c.json"
    cfgs = {m: setting_config(DEFAULT, 0, FULL, None, margin_overrides(m, {0.05: str(cal), 0.2: "x.json"}))
            for m in MARGINS}
    assert (cfgs["none"].cbf.margin_rad, cfgs["none"].cbf.margin_m) == (0.0, 0.0)
    assert cfgs["none"].cbf.leader_half_width_m == CFG.cbf.leader_half_width_m  # geometry, not a margin
    assert cfgs["fixed"].cbf == CFG.cbf
    assert (cfgs["conformal 0.05"].cbf.margin, cfgs["conformal 0.05"].cbf.calibration) == ("conformal", str(cal))
    assert cfgs["conformal 0.2"].cbf.calibration == "x.json"


def _metrics(viol: list[int], min_h: list[list[float]], s2: list[float], active: list[float]) -> dict:
    return {"pairs": [{"fov_violation_steps": v, "min_h": h, "filter_active_fraction": a,
                       "stages": [{"rmse_alpha_rad": 9.0, "rmse_L_m": 9.0},
                                  {"rmse_alpha_rad": e, "rmse_L_m": e / 10}, None]}
                      for v, h, e, a in zip(viol, min_h, s2, active)]}


def test_a_runs_figures_are_taken_over_both_pairs():
    r = run_row(_metrics([0, 4], [[0.5, 6.0, 0.1, 0.2], [0.3, 5.0, 0.05, -0.01]], [0.2, 0.4], [0.1, 0.3]))
    assert r == pytest.approx({"violation_steps": 4, "min_h_phi_rad": -0.01, "min_h_L_m": 0.3,
                               "stage2_rmse_alpha_rad": 0.3, "stage2_rmse_L_m": 0.03, "filter_active": 0.2})


def test_the_table_lists_the_search_and_every_setting_and_margin(tmp_path):
    runs = [{"setting": s, "what": s, "margin": m, "seed": k, **run_row(_metrics(
        [k if m == "none" else 0], [[0.2, 5.0, 0.02 * (i + 1), 0.1]], [0.3], [0.2]))}
        for s in ("default", "outdoor") for i, m in enumerate(MARGINS) for k in (0, 1)]
    doc = {"quick": False, "robots": 3, "seeds": [0, 1], "stage_scale": 1.0, "start_step_m": 0.5, "runs": runs,
           "search": [{"setting": "outdoor", "what": "outdoor night", "ran": True,
                       "violation_steps": {"none": 3, "fixed": 0}},
                      {"setting": "narrow", "what": "FOV 50 deg", "ran": False, "reason": "model was made for x"}],
           "calibrations": {"oval": {}}, "calibration_wall_s": 60.0, "wall_s": 600.0}
    md = "\n".join(margins_lines(doc, "m.png"))
    assert "| outdoor night | 3 | 0 | yes |" in md and "not run: model was made for x" in md
    assert "| default | none | 0 / 1 | 1.15 |" in md  # violations per seed, min h_phi 0.02 rad in degrees
    assert "Wall time 10.0 min (1.0 min of it calibrating" in md and "![margins](m.png)" in md
    plot_margins(runs, ["default", "outdoor"], tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 10_000


def test_calibrations_are_made_once_per_world_and_camera_and_reused(tmp_path, model, monkeypatch):
    rendered = []

    def fake_scores(model, envs, seeds, frames, cfg, progress=True, **where):
        rendered.append((tuple(envs), seeds, frames, cfg.camera.rgb_noise_std))
        rng = np.random.default_rng(0)
        n = 2000
        return {scene: {envs[0]: {"L": rng.uniform(0.7, 7.5, n), "phi": rng.uniform(-0.5, 0.5, n),
                                  "err_L": rng.exponential(0.05, n), "err_phi": rng.exponential(0.02, n),
                                  "err_mlp": rng.exponential(0.03, n), "hidden": np.array([0])}}
                for scene in SCENES}

    monkeypatch.setattr(fovguard.deploy.experiments.calibrate, "render_scores", fake_scores)
    exp = Experiment(tmp_path, model, QUICK, reuse=False, config=None)
    oval = exp.calibrations(DEFAULT)
    far = next(s for s in CANDIDATES if s.name == "far")  # same world and camera: the same files
    assert exp.calibrations(far) == oval and len(rendered) == 1
    noisy = exp.calibrations(next(s for s in CANDIDATES if s.name == "noisy"))  # the camera differs
    assert rendered[-1] == (("oval",), (1000, 1001), 450, 20.0) and noisy != oval
    cals = {a: load_calibration(p) for a, p in oval.items()}
    assert sorted(cals) == [0.05, 0.2] and all(c.model_sha256 == file_sha256(model) for c in cals.values())
    assert all(a < b for s in SCENES
               for a, b in zip(np.ravel(cals[0.2].table(s).q_phi_rad), np.ravel(cals[0.05].table(s).q_phi_rad)))
    again = Experiment(tmp_path, model, QUICK, reuse=False, config=None)  # a later experiment in the same DIR
    assert again.calibrations(DEFAULT) == oval and len(rendered) == 2
    (tmp_path / "calibrations" / "oval-alpha0.2.cal.json").write_text(json.dumps(calibration_doc()))  # not ours
    Experiment(tmp_path, model, QUICK, reuse=False, config=None).calibrations(DEFAULT)
    assert len(rendered) == 3 and load_calibration(oval[0.2]).model_sha256 == file_sha256(model)


def test_the_model_is_refused_where_its_camera_differs(tmp_path, model):
    exp = Experiment(tmp_path, model, FULL, reuse=False, config=None)
    assert exp.refusal(DEFAULT) is None
    assert "hfov_rad" in exp.refusal(next(s for s in CANDIDATES if s.name == "narrow"))


def test_margins_refuses_bad_input_in_one_line(tmp_path, model):
    refused(["margins", "--model", tmp_path / "nope.pt", "--out", tmp_path / "o"], "nope.pt")
    refused(["margins", "--model", model, "--out", tmp_path / "o", "--config", tmp_path / "none.toml"], "none.toml")
    assert not (tmp_path / "o").exists()

"""`fovguard coverage`: each bin's share of test scores within its quantile, the 2-point judgement, the refusal
of calibration seeds, and the command end to end on one short drive with an untrained model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import calibration_doc
from fovguard.common.calibration import SCENES, Calibration, file_sha256
from fovguard.common.config import FovguardConfig
from fovguard.deploy.experiments.coverage import bin_coverage, judge
from test_bad_inputs import fovguard, refused

CFG = FovguardConfig()


def test_coverage_is_the_share_of_each_bins_scores_within_that_bins_quantile():
    cal = Calibration.model_validate(calibration_doc(seed=3))
    q_phi, q_L = cal.head.q_phi_rad[1][0], cal.head.q_L_m[1][0]  # L 1-2 m, |phi| in the centre
    n = 10
    L = np.full(n + 4, 1.5)
    phi = np.r_[np.full(n, -0.1), np.full(4, 0.45)]  # 10 in (1, 0) (either sign of phi), 4 in (1, 1)
    err_phi = np.r_[np.full(7, 0.5 * q_phi), np.full(3, 2.0 * q_phi), np.zeros(4)]  # 7 of 10 covered
    err_L = np.r_[np.full(9, q_L), np.full(1, q_L + 1e-6), np.full(4, 10.0)]  # <= counts: 9 of 10
    rows = bin_coverage(cal, "head", {"L": L, "phi": phi, "err_phi": err_phi, "err_L": err_L})
    by_cell = {tuple(r["cell"]): r for r in rows}
    assert len(rows) == 8 and by_cell[(1, 0)]["n"] == 10 and by_cell[(1, 1)]["n"] == 4
    assert by_cell[(1, 0)]["cov_phi"] == pytest.approx(0.7) and by_cell[(1, 0)]["cov_L"] == pytest.approx(0.9)
    assert by_cell[(1, 1)]["cov_phi"] == 1.0 and by_cell[(1, 1)]["cov_L"] == 0.0
    assert by_cell[(0, 0)]["n"] == 0 and by_cell[(0, 0)]["cov_phi"] is None


def test_only_bins_with_200_scores_are_judged_against_the_2_point_band():
    rows = [{"n": 250, "cov_phi": 0.955, "cov_L": 0.932}, {"n": 199, "cov_phi": 0.5, "cov_L": 0.5}]
    j = judge(rows, 0.05)
    assert j["judged_bins"] == 1 and j["within_band"] and j["worst_deviation_points"] == pytest.approx(1.8)
    rows[0]["cov_L"] = 0.925
    assert not judge(rows, 0.05)["within_band"]
    assert judge(rows[1:], 0.05) == {"judged_bins": 0, "worst_deviation_points": None, "within_band": False}


def test_coverage_refuses_test_drives_that_were_calibration_drives(tmp_path, model):
    cal = tmp_path / "c.json"
    cal.write_text(json.dumps(calibration_doc(sha256=file_sha256(model))))  # oval seeds 1000, 1001
    refused(["coverage", "--model", model, "--calibration", cal, "--seed", "999", "--drives", "3",
             "--out", tmp_path / "o"], cal, "[1000, 1001]", "calibration data")
    refused(["coverage", "--model", model, "--calibration", cal, "--drives", "0", "--out", tmp_path / "o"],
            "--drives")
    other = tmp_path / "other.json"
    other.write_text(json.dumps(calibration_doc(sha256="cd" * 32)))
    refused(["coverage", "--model", model, "--calibration", other, "--out", tmp_path / "o"], "another model")
    assert not (tmp_path / "o").exists()


def test_coverage_measures_every_calibration_on_the_same_test_drives(tmp_path, model):
    cal = tmp_path / "c.json"
    cal.write_text(json.dumps(calibration_doc(sha256=file_sha256(model))))
    both = tmp_path / "both.json"
    doc = calibration_doc(seed=1, sha256=file_sha256(model))
    for scene in SCENES:
        doc[scene]["data"].append({"env": "outdoor", "seeds": [1000], "frames_per_drive": 900, "scores": 800})
    both.write_text(json.dumps(doc))
    r = fovguard("coverage", "--model", model, "--calibration", cal, "--calibration", both, "--drives", "1",
                 "--frames", "60", "--seed", "5", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "o" / "coverage.json").read_text())
    assert [(p["calibration_label"], p["env"], p["scene"]) for p in out["panels"]] == [
        ("oval, alpha 0.05", "oval", "head"), ("oval, alpha 0.05", "oval", "chain"),
        ("oval + outdoor, alpha 0.05", "oval", "head"), ("oval + outdoor, alpha 0.05", "oval", "chain")]
    for p in out["panels"]:  # each scene's test drives in its own panels, the same drives for both calibrations
        n = next(q["test_scores"] for q in out["panels"] if q["scene"] == p["scene"])
        assert 0 < n <= 60 and p["test_scores"] == n and sum(b["n"] for b in p["bins"]) == n
    assert out["test_drives"] == {"envs": ["oval"], "seeds": [5], "frames_per_drive": 60}
    assert (tmp_path / "o" / "coverage.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

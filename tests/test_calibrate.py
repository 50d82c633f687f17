"""`fovguard calibrate`: the split-conformal quantile, the pooling of small bins, which frames are scored,
and the command end to end on a short drive with an untrained model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import calibration_doc
from fovguard.common.calibration import SCENES, CalibrationError, file_sha256, load_calibration
from fovguard.common.config import FovguardConfig
from fovguard.deploy.experiments.calibrate import bin_names, conformal_quantile, drive_scores, fewest_scores, pool_bins
from test_bad_inputs import fovguard, refused

CFG = FovguardConfig()


def test_the_quantile_is_the_ceil_n_plus_1_times_1_minus_alpha_th_smallest_score():
    scores = np.arange(1.0, 101.0)[::-1].copy()  # 100 scores, 1..100, in no order
    assert conformal_quantile(scores, 0.1) == 91.0  # ceil(101 * 0.9) = 91
    assert conformal_quantile(scores, 0.05) == 96.0  # ceil(101 * 0.95) = 96
    assert conformal_quantile(np.arange(19.0), 0.05) == 18.0  # n = 19: ceil(20 * 0.95) = 19, the largest
    assert conformal_quantile(np.arange(18.0), 0.05) == math.inf  # n = 18: the 19th of 18 does not exist
    assert [fewest_scores(a) for a in (0.05, 0.1, 0.2, 0.5)] == [19, 9, 4, 1]


def test_a_small_bin_is_pooled_with_its_smallest_neighbour_and_says_so():
    counts = [[500, 10], [400, 80], [300, 200], [60, 5]]
    names = bin_names((0.6, 1.0, 2.0, 4.0, 8.0), (0.0, 0.42, 0.52))
    group, merges = pool_bins(counts, 50, names)
    # (3, 1) with 5 pools with (3, 0) with 60; (0, 1) with 10 pools with (1, 1) with 80 (not (0, 0) with 500).
    assert group[3][1] == group[3][0] and group[0][1] == group[1][1]
    assert len({g for row in group for g in row}) == 6
    assert len(merges) == 2 and any("L 4-8 m, |phi| 0.42-0.52 rad (5)" in m and "65 scores" in m for m in merges)
    untouched, none = pool_bins([[60, 70], [80, 90]], 50, names)
    assert untouched == [[0, 1], [2, 3]] and none == []
    with pytest.raises(CalibrationError, match="only 40 scores"):
        pool_bins([[10, 10], [10, 10]], 50, names)


def test_scores_are_taken_where_the_filter_would_use_the_estimate():
    """Not before the first fix, not once the leader has been unmeasured for longer than hold_lost_s."""
    dt, hold = 1 / 30, CFG.controller.hold_lost_s
    t = np.arange(150) * dt
    in_view = (t >= 0.5) & (t < 1.0)  # measured for half a second, then never again
    L_f = np.where(t >= 0.5, 1.5, np.nan)
    hidden = (t >= 0.6) & (t < 0.7)  # scenery hides the leader for 3 frames the filter uses
    r = {"t": t, "in_view": in_view, "visible": ~hidden, "L": np.full_like(t, 1.4), "phi": np.full_like(t, 0.1),
         "L_f": L_f, "phi_f": np.where(t >= 0.5, 0.12, np.nan), "phi_raw": np.where(in_view, 0.15, np.nan)}
    s = drive_scores(r, CFG)
    used = (t >= 0.5) & (t - np.where(t < 1.0, t, 1.0 - dt) <= hold + 1e-9)
    assert len(s["L"]) == int((used & ~hidden).sum()) and 0 < len(s["L"]) < len(t)
    assert s["hidden"].sum() == int(hidden.sum()) == 3
    np.testing.assert_allclose(s["err_L"], 0.1)
    np.testing.assert_allclose(s["err_phi"], 0.02)
    assert np.sum(np.isfinite(s["err_mlp"])) == int((in_view & ~hidden).sum())


def test_calibration_drives_have_the_robot_ahead_in_the_followers_view():
    """A chain's follower sees its leader's leader too; the calibration drives put it there, in view
    beside or behind the leader for a good share of the frames, and it never hides the leader."""
    from dataclasses import replace

    from fovguard.agents.perception.estimate import PerceptionEstimate
    from fovguard.deploy.experiments.calibrate import drive_spec
    from fovguard.deploy.experiments.drive import drive
    from fovguard.sim.world import World

    seen = []
    spec = drive_spec(1000, 90, "chain")  # what render_scores drives for the chain scene
    with World("oval", CFG, 3, seed=1000) as w:
        def look(rgb, depth):
            seen.append(int(np.count_nonzero(w.render_raw(2).seg == w.bodies[0])))
            return PerceptionEstimate(math.nan, math.nan)

        ahead = drive(w, look, spec, CFG, progress=False)
    with World("oval", CFG, 2, seed=1000) as w:
        alone = drive(w, lambda rgb, depth: PerceptionEstimate(math.nan, math.nan),
                      drive_spec(1000, 90, "head"), CFG, progress=False)
    assert np.mean(np.array(seen) > 20) > 0.3
    assert len(ahead["t"]) == len(alone["t"]) and np.array_equal(ahead["visible"], alone["visible"])
    assert drive_spec(1000, 90, "head") == replace(spec, robot_ahead=False)  # the head scene: the same drive alone


def test_calibrate_writes_a_file_for_its_model_that_the_chain_accepts(tmp_path, model):
    out = tmp_path / "m.cal.json"
    r = fovguard("calibrate", "--model", model, "--drives", "2", "--frames", "90", "--seed", "7",
                 "--alpha", "0.2", "--min-scores", "4", "--out", out)
    assert r.returncode == 0, r.stderr
    cal = load_calibration(out)
    assert cal.model_sha256 == file_sha256(model) and cal.alpha == 0.2
    for scene in SCENES:
        t = cal.table(scene)
        assert [(d.env, d.seeds, d.frames_per_drive) for d in t.data] == [("oval", (7, 8), 90)]
        assert sum(map(sum, t.n)) == t.data[0].scores > 0
    assert "wrote" in r.stdout and "q_phi" in r.stdout
    assert "Warning" not in r.stderr, r.stderr  # the two drives ran on two workers, which exit cleanly
    cal.check_disjoint("oval", [9, 10])
    k = fovguard("kinematic", "--robots", "2", "--calibration", out, "--out", tmp_path / "k")
    assert k.returncode == 0, k.stderr


def test_calibrate_refuses_bad_arguments_before_rendering(tmp_path, model):
    refused(["calibrate", "--model", model, "--alpha", "1.5", "--out", tmp_path / "c.json"], "--alpha")
    refused(["calibrate", "--model", model, "--alpha", "0.05", "--min-scores", "10", "--out", tmp_path / "c.json"],
            "at least 19")
    refused(["calibrate", "--model", tmp_path / "nope.pt", "--out", tmp_path / "c.json"], "nope.pt")
    refused(["calibrate", "--model", model, "--out", tmp_path], "is a directory")
    assert not (tmp_path / "c.json").exists()


def test_report_refuses_a_calibration_for_another_model_before_any_run(tmp_path, model):
    cal = tmp_path / "c.json"
    cal.write_text(json.dumps(calibration_doc(sha256="ef" * 32)))
    refused(["report", "--model", model, "--calibration", cal, "--quick", "--out", tmp_path / "r"], "another model")
    assert not (tmp_path / "r").exists()


def test_scores_do_not_depend_on_the_number_of_workers(model):
    """Drives spread over worker processes score exactly as in one process, in seed order."""
    from fovguard.deploy.experiments.calibrate import render_scores

    one = render_scores(model, ["oval"], (5, 6, 7), 30, CFG, progress=False, workers=1)
    two = render_scores(model, ["oval"], (5, 6, 7), 30, CFG, progress=False, workers=2)
    for scene in SCENES:
        a, b = one[scene]["oval"], two[scene]["oval"]
        assert a.keys() == b.keys() and len(a["err_L"]) > 30
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=True), (scene, k)

"""LearnedEstimator: the robot-facing API (model checks, frame checks, filters, statuses).

The fast tests use a real BearingMLP with untrained weights saved with the run's settings:
they check the plumbing, not accuracy. The slow test trains on a small rendered dataset
and runs the whole estimator on a rendered drive.
"""

import math

import numpy as np
import pytest
import torch

from fovguard.agents.perception.estimate import PerceptionEstimate
from fovguard.agents.perception.estimator import LearnedEstimator
from fovguard.agents.perception.mlp import BearingMLP
from fovguard.agents.perception.model_io import ModelError, save_model, settings_from_config
from fovguard.agents.perception.train import TrainOptions, train
from fovguard.common.config import load_config
from fovguard.common.geometry import PairState, follower_pose_for
from fovguard.deploy.experiments.drive import DriveSpec, drive, drive_scores, drive_states
from fovguard.sim.world import World

CFG = load_config()


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("est") / "untrained.pt"
    torch.manual_seed(0)
    save_model(path, BearingMLP(88, 22), settings_from_config(CFG), {"note": "untrained"})
    return path


@pytest.fixture(scope="module")
def frame():
    with World("oval", CFG, 2) as w:
        leader = w.route.pose_at(3.0)
        w.set_poses([leader, follower_pose_for(leader, PairState(1.5, 0.0, 0.1), CFG.controller.d_m)])
        f = w.render(1)
    return f.rgb, f.depth


def test_mismatched_model_refused(tmp_path):
    other = load_config(overrides={"estimator.n_classes": 15})
    save_model(tmp_path / "m.pt", BearingMLP(88, 16), settings_from_config(other), {})
    with pytest.raises(ModelError, match="n_classes"):
        LearnedEstimator(tmp_path / "m.pt", CFG, torch_threads=None)
    with pytest.raises(ModelError, match="not found"):
        LearnedEstimator(tmp_path / "missing.pt", CFG, torch_threads=None)


def test_estimate_fields_and_timings(untrained_model, frame):
    threads = torch.get_num_threads()
    est = LearnedEstimator(untrained_model, CFG, torch_threads=None)
    assert torch.get_num_threads() == threads  # None leaves the process settings alone
    e = est.estimate(*frame)
    assert isinstance(e, PerceptionEstimate)
    assert set(e.timings_ms) == {"mlp", "tracker", "depth", "total"}
    assert e.timings_ms["total"] >= e.timings_ms["mlp"] > 0
    assert 0.0 < e.confidence <= 1.0
    assert e.in_view == (math.isfinite(e.phi_raw) and math.isfinite(e.L_raw))
    if not math.isfinite(e.L_raw):
        assert math.isnan(e.L)  # no fix yet: the filter has nothing to hold
    est.reset()
    assert math.isnan(est.phi_filter.value) and math.isnan(est.L_filter.value)


def test_bad_frames_are_counted_not_crashing(untrained_model, frame):
    est = LearnedEstimator(untrained_model, CFG, torch_threads=None)
    rgb, depth = frame
    for bad in [(rgb[:100], depth), (rgb.astype(np.float32), depth), (rgb, depth[:, :10]), (rgb[:, :, :2], depth)]:
        e = est.estimate(*bad)
        assert e.status == "bad_frame" and not e.in_view and math.isnan(e.phi_raw)
    assert est.bad_frames == 4


@pytest.fixture(scope="module")
def straight_ahead_model(tmp_path_factory):
    """A BearingMLP that always answers the centre class (phi = 0): zero weights, one bias."""
    path = tmp_path_factory.mktemp("est") / "ahead.pt"
    model = BearingMLP(88, 22)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.net[-1].bias[10] = 5.0
    save_model(path, model, settings_from_config(CFG), {"note": "constant centre class"})
    return path


@pytest.fixture(scope="module")
def drive_frames():
    """60 rendered (rgb, depth) frames of a drive with the leader in view, near the centre."""
    spec = DriveSpec(n_frames=60, seed=4, alpha_amp_rad=0.2, phi_amp_rad=0.05, L_range_m=(1.2, 2.5))
    frames = []
    with World("oval", CFG, 2) as w:
        for k, state in enumerate(drive_states(spec)):
            leader = w.route.pose_at(spec.leader_speed_mps * k * spec.dt_s)
            w.set_poses([leader, follower_pose_for(leader, state, CFG.controller.d_m)])
            f = w.render(1)
            frames.append((f.rgb, f.depth))
    return frames


def _outputs(estimates: list[PerceptionEstimate]) -> list[tuple]:
    return [(e.status, e.box, e.L_raw, e.phi_raw, e.L, e.phi) for e in estimates]


def test_warm_up_leaves_no_trace(straight_ahead_model, drive_frames):
    """The robot process warms the estimator up before its first frame: same results after it."""
    runs = []
    for warm in (False, True):
        est = LearnedEstimator(straight_ahead_model, CFG, torch_threads=None)
        if warm:
            est.warm_up()
            assert not est.distance.tracking and math.isnan(est.L_filter.value) and est.bad_frames == 0
        runs.append(_outputs([est.estimate(rgb, depth) for rgb, depth in drive_frames]))
    assert sum(r[0] == "ok" for r in runs[0]) > 40  # a held track: the tracker ran
    np.testing.assert_equal(runs[1], runs[0])


def test_concurrent_tracker_gives_the_sequential_results(straight_ahead_model, drive_frames):
    """The CSRT step on its own thread changes when it runs, not what the estimator returns."""
    frames = drive_frames
    runs = {}
    for concurrent in (False, True):
        cfg = load_config(overrides={"perception.concurrent_tracker": concurrent})
        est = LearnedEstimator(straight_ahead_model, cfg, torch_threads=None)
        assert (est._worker is not None) == concurrent
        runs[concurrent] = [est.estimate(rgb, depth) for rgb, depth in frames]
        est.close()
    seq, conc = runs[False], runs[True]
    assert sum(e.status == "ok" for e in seq) > 40  # a held track: the concurrent path ran
    assert [e.status for e in conc] == [e.status for e in seq]
    assert [e.box for e in conc] == [e.box for e in seq]
    np.testing.assert_array_equal([e.L_raw for e in conc], [e.L_raw for e in seq])
    np.testing.assert_array_equal([e.phi for e in conc], [e.phi for e in seq])


@pytest.mark.slow
def test_whole_estimator_on_rendered_drive(tmp_path):
    """Small real dataset (3000 oval images), short training, then a rendered drive."""
    from fovguard.sim.dataset import generate

    generate("oval", 3000, "train", 11, tmp_path / "d", CFG, progress=False)
    train(tmp_path / "d", tmp_path / "m.pt", TrainOptions(epochs=6, seed=0, progress=False))
    est = LearnedEstimator(tmp_path / "m.pt", CFG, torch_threads=None)
    with World("oval", CFG, 2) as w:
        r = drive(w, est.estimate, DriveSpec(n_frames=240, seed=5, alpha_amp_rad=0.3), CFG, progress=False)
    s = drive_scores(r, CFG)
    assert s["measured_fraction"] > 0.7, s
    assert s["phi_mae_raw_deg"] < 6.0, s
    assert s["L_mae_raw_m"] < 0.08, s

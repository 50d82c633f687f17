"""Dataset sampling, labels and storage: exact class boundaries, not-in-view cases, balance,
determinism across worker counts, compact shards that load as one copy."""

from __future__ import annotations

import json
import math
import tracemalloc

import numpy as np
import pytest

from fovguard.common import shards
from fovguard.common.config import load_config
from fovguard.common.geometry import PairState, follower_pose_for, pair_state
from fovguard.common.labels import BearingClasses
from fovguard.sim import dataset as ds
from fovguard.sim.world import World, min_visible_px

CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)
D = CFG.controller.d_m


@pytest.fixture(scope="module")
def world():
    with World("oval", CFG, 2, CFG.camera.mlp_width_px, CFG.camera.mlp_height_px) as w:
        yield w


def test_targets_are_exactly_balanced_and_geometry_hits_the_target():
    rng = np.random.default_rng(0)
    targets = np.concatenate([ds.chunk_targets(s, min(250, 2200 - s), CLASSES.n_outputs, rng)
                              for s in range(0, 2200, 250)])
    assert np.bincount(targets, minlength=22).tolist() == [100] * 22
    for target in range(CLASSES.n_outputs):
        for _ in range(50):
            phi, L = ds.target_geometry(rng, CLASSES, target)
            assert CLASSES.label(phi, L) == target


def test_label_boundaries_and_not_in_view_cases_are_exact():
    psi, w = CLASSES.psi_max_rad, CLASSES.width_rad
    for k in range(CLASSES.n):
        lo = -psi + k * w
        assert CLASSES.label(lo + 1e-9) == k and CLASSES.label(lo + w - 1e-9) == k
    assert CLASSES.label(psi) == CLASSES.n - 1
    for phi, L, visible in ((psi + 1e-9, 2.0, True), (-psi - 1e-9, 2.0, True), (0.0, 0.6 - 1e-9, True),
                            (0.0, 8.0 + 1e-9, True), (0.0, 2.0, False)):
        assert CLASSES.label(phi, L, visible) == CLASSES.not_in_view
    assert CLASSES.label(0.0, 0.6) != CLASSES.not_in_view and CLASSES.label(0.0, 8.0) != CLASSES.not_in_view


def test_sampler_keeps_robots_out_of_scenery_and_prefers_near_distances(world):
    rng = np.random.default_rng(1)
    Ls = []
    for k in range(600):
        smp = ds.sample_pair(rng, world.spec, CLASSES, D, k % CLASSES.n)
        assert not world.spec.footprints.blocked(smp.follower.x, smp.follower.y, 0.2)
        assert not world.spec.footprints.blocked(smp.leader.x, smp.leader.y, 0.15)
        st = pair_state(smp.leader, smp.follower, D)
        assert math.isclose(st.L, smp.L, abs_tol=1e-9) and math.isclose(st.phi, smp.phi, abs_tol=1e-9)
        Ls.append(smp.L)
    Ls = np.asarray(Ls)
    assert 0.55 < np.mean(Ls <= 4.0) < 0.75  # 65 % in [0.6, 4] m, the rest in [4, 8] m


def test_robot_ahead_stands_as_in_a_chain_behind_the_leader_and_only_for_in_view_targets(world):
    """About half of the in-view targets get a robot ahead: on free ground, at the chain's pair
    state from the leader and farther from the follower than the leader (so it never hides it);
    not-in-view targets never get one. Rendered, both robots are often in view and the label
    counts the leader's pixels only."""
    rng = np.random.default_rng(2)
    a = ds.CHAIN_AHEAD
    with_ahead, both_seen = [], 0
    with ds.dataset_world("oval", CFG) as w3:
        for k in range(400):
            target = k % CLASSES.n_outputs
            smp = ds.sample_pair(rng, world.spec, CLASSES, D, target)
            if target == CLASSES.not_in_view:
                assert smp.ahead is None
                continue
            with_ahead.append(smp.ahead is not None)
            if smp.ahead is None:
                continue
            q = smp.ahead
            assert not world.spec.footprints.blocked(q.x, q.y, 0.15)
            st = pair_state(q, smp.leader, D)
            assert a.L_range_m[0] - 1e-9 <= st.L <= a.L_range_m[1] + 1e-9 and abs(st.phi) <= a.phi_amp_rad + 1e-9
            assert pair_state(q, smp.follower, D).L >= smp.L + 0.3 - 1e-9
            if len(with_ahead) % 8 == 0:
                w3.set_poses([q, smp.leader, smp.follower])
                raw = w3.render_raw(ds.FOLLOWER)
                ahead_px = np.count_nonzero(raw.seg == w3.bodies[ds.AHEAD])
                both_seen += ahead_px > 0 and w3.leader_pixels(ds.FOLLOWER) > 0
                assert w3.leader_pixels(ds.FOLLOWER) == np.count_nonzero(raw.seg == w3.bodies[ds.LEADER])
    share = np.mean(with_ahead)
    assert 0.4 < share < ds.AHEAD_SHARE
    assert both_seen >= 3


def test_hidden_leader_is_not_in_view(world):
    """A leader behind the outer wall, in angle and depth range, is labelled not in view."""
    route = world.route
    r_wall = route.radius_m + 3.0  # oval.WALL_LAT_M
    lead = route.pose_at(route.straight_m + math.pi * route.radius_m / 2)  # top of the right half-circle
    centre = (route.cx + route.straight_m / 2, route.cy)
    ang = math.atan2(lead.y - centre[1], lead.x - centre[0])
    behind = type(lead)(centre[0] + (r_wall + 0.6) * math.cos(ang), centre[1] + (r_wall + 0.6) * math.sin(ang), 0.0)
    foll = follower_pose_for(behind, PairState(3.0, 0.3, 0.0), D)
    assert (math.hypot(foll.x - centre[0], foll.y - centre[1]) < r_wall - 0.5)
    world.set_poses([behind, foll])
    world.render_raw(1)
    st = pair_state(behind, foll, D)
    assert abs(st.phi) < 0.01 and CLASSES.depth_min_m < st.L < CLASSES.depth_max_m
    visible = world.leader_pixels(1) >= min_visible_px(world.width, world.height)
    assert not visible and CLASSES.label(st.phi, st.L, visible) == CLASSES.not_in_view


def test_generated_dataset_is_labelled_deterministic_and_compact(tmp_path, monkeypatch):
    monkeypatch.setattr(ds, "CHUNK", 22)
    n = 66
    meta = ds.generate("oval", n, "train", 7, tmp_path, CFG, workers=2, progress=False)
    data = shards.load(tmp_path)
    assert data.images.shape == (n, 88, 88, 3) and data.images.dtype == np.uint8
    cam = CFG.camera
    assert (meta["camera"]["width_px"], meta["camera"]["height_px"]) == (cam.mlp_width_px, cam.mlp_height_px)
    assert sum(meta["counts"]) == n and meta["counts"] == np.bincount(data.labels, minlength=22).tolist()
    assert meta["shards"] == [shards.shard_name(k) for k in range(3)]
    nv = CLASSES.not_in_view
    for lab, phi, L in zip(data.labels, data.phi, data.L):
        geo = CLASSES.label(float(phi), float(L))
        assert lab == geo or (lab == nv and geo != nv)  # only occlusion may turn a label into "not in view"
    hidden = sum(1 for lab, phi, L in zip(data.labels, data.phi, data.L)
                 if lab == nv and CLASSES.label(float(phi), float(L)) != nv)
    assert meta["not_in_view_reasons"]["hidden"] == hidden
    assert sum(meta["not_in_view_reasons"].values()) == meta["counts"][nv] >= n // 22

    # Chunk 1 re-rendered in this process is identical to what the pool wrote.
    with ds.dataset_world("oval", CFG) as w:
        rng = np.random.default_rng(ds.chunk_seed(7, "train", 1))
        res = ds.render_chunk(w, CLASSES, CFG, rng, ds.chunk_targets(22, 22, CLASSES.n_outputs, rng))
    assert np.array_equal(res["images"], data.images[22:44]) and np.array_equal(res["labels"], data.labels[22:44])

    # Compact: 28,000 images stay under 1 GB on disk.
    per_image = sum((tmp_path / s).stat().st_size for s in meta["shards"]) / n
    assert per_image * 28000 < 1e9
    # One copy in RAM: loading allocates the final arrays plus at most one shard in flight.
    tracemalloc.start()
    again = shards.load(tmp_path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < again.images.nbytes + 2.5 * (again.images.nbytes / 3)


def test_silhouette_bound_re_renders_the_dataset_and_classifies_from_the_true_mask(tmp_path, monkeypatch, capsys):
    """The centroid classifier reproduces the stored labels' renders (over chunk boundaries and
    a cut last chunk), keeps not-in-view, mostly finds the class, and refuses a dataset whose
    labels do not re-render (another config or version)."""
    from fovguard.agents.perception.mlp import BearingMLP
    from fovguard.agents.perception.model_io import save_model, settings_from_config
    from fovguard.deploy.cli import main
    from fovguard.deploy.experiments.evaluate import silhouette_bound
    from fovguard.sim.silhouette import silhouette_predictions

    monkeypatch.setattr(ds, "CHUNK", 22)
    meta = ds.generate("oval", 66, "test", 3, tmp_path, CFG, workers=1, progress=False)
    data = shards.load(tmp_path)
    pred = silhouette_predictions(meta, 50, CFG, data.labels, progress=False)  # chunks 22, 22 and 6 of 22
    labels, nv = data.labels[:50], CLASSES.not_in_view
    assert np.array_equal(pred == nv, labels == nv)
    inside = labels != nv
    assert np.mean(pred[inside] == labels[inside]) >= 0.7
    assert np.all(np.abs(pred[inside].astype(int) - labels[inside].astype(int)) <= 2)
    bound = silhouette_bound(tmp_path, CFG, limit=50, progress=False)
    assert bound["n"] == 50 and bound["accuracy"] == pytest.approx(np.mean(pred == labels))
    assert bound["not_in_view_recall"] == bound["not_in_view_precision"] == 1.0

    model = tmp_path / "m.pt"
    save_model(model, BearingMLP(), settings_from_config(CFG), {})
    png = tmp_path / "by_distance.png"
    assert main(["eval", "--model", str(model), "--data", str(tmp_path), "--limit", "22", "--bound", "--json",
                 "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["silhouette_bound"]["accuracy"] == pytest.approx(np.mean(pred[:22] == labels[:22]))
    assert out["n"] == out["silhouette_bound"]["n"] == 22 and png.stat().st_size > 10_000
    assert main(["eval", "--model", str(model), "--data", str(tmp_path), "--plot", str(tmp_path / "no" / "x.png")]) == 2
    assert "--plot: no directory" in capsys.readouterr().err

    wrong = data.labels.copy()
    j = int(np.flatnonzero(wrong == nv)[0])
    wrong[j] = 0
    with pytest.raises(ValueError, match=f"image {j} re-renders with label {nv}, stored 0"):
        silhouette_predictions(meta, j + 1, CFG, wrong, progress=False)
    with pytest.raises(ValueError, match="lacks its env, split, seed or n"):
        silhouette_predictions({k: v for k, v in meta.items() if k != "seed"}, 5, CFG, data.labels, progress=False)
    with pytest.raises(ValueError, match="robot_ahead is"):
        silhouette_predictions({**meta, "robot_ahead": {"share": 2}}, 5, CFG, data.labels, progress=False)


def test_a_dataset_without_robots_ahead_is_one_robot_images_and_its_meta_says_so(tmp_path):
    """--robot-ahead-share 0 renders leader and follower only (what datasets were before robots ahead; a
    meta.json without the key re-renders that way), the default puts one in about half of the in-view images."""
    from fovguard.sim.silhouette import render_plan

    meta0 = ds.generate("oval", 44, "test", 3, tmp_path / "zero", CFG, workers=1, progress=False, ahead_share=0.0)
    meta = ds.generate("oval", 44, "test", 3, tmp_path / "default", CFG, workers=1, progress=False)
    assert meta0["robot_ahead"] == {"share": 0.0, "images": 0}
    assert meta["robot_ahead"]["share"] == ds.AHEAD_SHARE and 10 <= meta["robot_ahead"]["images"] <= 34
    assert render_plan(meta0)[4] == 0.0 and render_plan(meta)[4] == ds.AHEAD_SHARE
    assert render_plan({k: v for k, v in meta.items() if k != "robot_ahead"})[4] == 0.0

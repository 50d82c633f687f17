"""Bearing MLP: architecture, model files (settings refused on mismatch), training and scoring.

The data here is a synthetic shard set written with common.shards: a coloured block on a
random background, at the image column a pinhole camera would see a leader at bearing phi.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fovguard.agents.perception.bearing import INT4_GROUP, BearingEstimator, Int4Linear
from fovguard.agents.perception.mlp import BearingMLP
from fovguard.agents.perception.model_io import ModelError, load_model, save_model, settings_from_config
from fovguard.agents.perception.train import TrainOptions, train
from fovguard.common import shards
from fovguard.common.config import load_config
from fovguard.common.labels import BearingClasses
from fovguard.deploy.cli import main
from fovguard.deploy.experiments.evaluate import evaluate, scores

CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)


def write_synthetic(out: Path, n: int, seed: int, size: int = 88) -> None:
    """n images: block of random width at the column of bearing phi (1 in 8 out of view)."""
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True)
    f = (size / 2) / math.tan(CLASSES.psi_max_rad)
    images = rng.integers(0, 90, (n, size, size, 3)).astype(np.uint8)
    phi = rng.uniform(-CLASSES.psi_max_rad, CLASSES.psi_max_rad, n).astype(np.float32)
    out_of_view = rng.random(n) < 1 / 8
    phi[out_of_view] = np.float32(np.nan)
    labels = np.array([CLASSES.label(float(p)) for p in phi])
    for i in range(n):
        if out_of_view[i]:
            continue
        u = size / 2 - f * math.tan(float(phi[i]))  # positive phi = left = small column
        half = rng.uniform(3, 8)
        x0, x1 = int(round(u - half)), int(round(u + half))
        images[i, 35:55, max(x0, 0):max(x1, 0)] = (230, 40, 40)
    L = np.full(n, 2.0, np.float32)
    name = shards.write_shard(out, 0, images, labels, phi=phi, L=L, alpha=np.zeros(n, np.float32))
    shards.write_meta(out, {"env": "synthetic", "split": "train", "seed": seed, "image_size": size, "n": n,
                            "camera": {"width_px": CFG.camera.mlp_width_px, "height_px": CFG.camera.mlp_height_px,
                                       "hfov_rad": CFG.camera.hfov_rad, "depth_min_m": CFG.camera.depth_min_m,
                                       "depth_max_m": CFG.camera.depth_max_m},
                            "classes": {"n": CLASSES.n, "order": CFG.estimator.class_order},
                            "counts": np.bincount(labels, minlength=CLASSES.n_outputs).tolist(), "shards": [name]})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("perc")
    write_synthetic(root / "train", 1600, seed=1)
    write_synthetic(root / "test", 400, seed=2)
    summary = train(root / "train", root / "m.pt", TrainOptions(epochs=6, seed=0, batch_size=32, progress=False))
    return root, summary


def test_mlp_is_the_papers():
    m = BearingMLP(88, 22)
    sizes = [(layer.in_features, layer.out_features) for layer in m.net if isinstance(layer, torch.nn.Linear)]
    assert sizes == [(3 * 88 * 88, 1024), (1024, 512), (512, 256), (256, 22)]
    assert m(torch.zeros(2, 3, 88, 88)).shape == (2, 22)


def test_trained_model_beats_chance_on_held_out(trained):
    root, summary = trained
    assert Path(summary["model"]).is_file() and summary["epoch"] >= 1
    r = evaluate(root / "m.pt", root / "test")
    chance = 1 / CLASSES.n_outputs
    assert r["n"] == 400
    assert r["accuracy"] > 8 * chance, r
    assert r["within_one"] > 0.8, r
    assert r["mae_deg"] < 3.0, r
    assert r["not_in_view_recall"] > 0.8 and r["not_in_view_precision"] > 0.8, r


@pytest.mark.parametrize("precision", ["int8", "int4"])
def test_quantised_and_fp32_models_agree(trained, precision):
    root, _ = trained
    model, _ = load_model(root / "m.pt", settings_from_config(CFG))
    data = shards.load(root / "test")
    a = BearingEstimator(model, CLASSES, precision="fp32").predict_batch(data.images)[0]
    b = BearingEstimator(model, CLASSES, precision=precision).predict_batch(data.images)[0]
    assert np.mean(a == b) > 0.95


def test_int4_linear_is_close_to_the_float_layer():
    torch.manual_seed(0)
    lin = torch.nn.Linear(768, 64)
    x = torch.rand(5, 768)
    with torch.inference_mode():
        exact, approx = lin(x), Int4Linear(lin)(x)
    assert approx.shape == exact.shape and approx.dtype == torch.float32
    # Bound per output: each weight rounded by at most half its group's step (range / 15),
    # plus bf16 rounding of the input and of the product (2^-8 relative each).
    w = lin.weight.detach().reshape(64, -1, INT4_GROUP)
    step = ((w.amax(-1) - w.amin(-1)) / 15).repeat_interleave(INT4_GROUP, dim=1)
    bound = x @ (step / 2).T + 2 * 2**-8 * (x @ lin.weight.detach().abs().T)
    err = (approx - exact).abs()
    assert torch.all(err <= bound), (err - bound).max()
    assert err.mean() > 0  # it is quantised
    with pytest.raises(ValueError, match="int4 needs"):
        Int4Linear(torch.nn.Linear(768, 22))  # 22 outputs: not a multiple of 16


def test_training_is_reproducible(tmp_path):
    write_synthetic(tmp_path / "d", 300, seed=3)
    opts = TrainOptions(epochs=1, seed=4, batch_size=64, progress=False)
    train(tmp_path / "d", tmp_path / "a.pt", opts)
    train(tmp_path / "d", tmp_path / "b.pt", opts)
    sa = torch.load(tmp_path / "a.pt", weights_only=True)["state_dict"]
    sb = torch.load(tmp_path / "b.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    train(tmp_path / "d", tmp_path / "c.pt", TrainOptions(epochs=1, seed=5, batch_size=64, progress=False))
    sc = torch.load(tmp_path / "c.pt", weights_only=True)["state_dict"]
    assert not torch.equal(sa["net.1.weight"], sc["net.1.weight"])


@pytest.mark.parametrize("override, key", [
    ({"camera.hfov_rad": 1.2}, "hfov_rad"),
    ({"estimator.n_classes": 15}, "n_classes"),
    ({"camera.mlp_width_px": 320}, "mlp_width_px"),
    ({"camera.depth_max_m": 6.0}, "depth_max_m"),
    ({"estimator.class_order": "phi_descending"}, "class_order"),
])
def test_model_with_other_settings_is_refused(tmp_path, override, key):
    path = tmp_path / "m.pt"
    save_model(path, BearingMLP(88, 22), settings_from_config(CFG), {})
    load_model(path, settings_from_config(CFG))  # matching settings load
    with pytest.raises(ModelError, match=key) as err:
        load_model(path, settings_from_config(load_config(overrides=override)))
    assert "\n" not in str(err.value)


def test_inputs_are_centred_on_the_training_mean_and_old_files_load_uncentred(trained, tmp_path):
    root, _ = trained
    model, _ = load_model(root / "m.pt", settings_from_config(CFG))
    data = shards.load(root / "train", max_label=CLASSES.not_in_view)
    from fovguard.agents.perception.datasets import split_indices

    train_idx, _ = split_indices(len(data), TrainOptions().val_frac, 0)
    mean = 4.0 * data.images[train_idx].mean(0, dtype=np.float64) / 255.0 - 2.0  # (S, S, 3)
    assert torch.allclose(model.input_mean, torch.from_numpy(mean).permute(2, 0, 1).float(), atol=1e-5)
    # a format-1 file (no input_mean, made before centring) loads with zeros: it gives what it was trained for
    blob = torch.load(root / "m.pt", weights_only=True)
    state = {k: v for k, v in blob["state_dict"].items() if k != "input_mean"}
    torch.save({**blob, "format": 1, "state_dict": state}, tmp_path / "old.pt")
    old, _ = load_model(tmp_path / "old.pt", settings_from_config(CFG))
    assert not old.input_mean.any()
    x = torch.rand(4, 3, 88, 88)
    with torch.inference_mode():
        plain = old.net((x * 4 - 2).flatten(1))
        assert torch.equal(old(x), plain)
        assert not torch.allclose(model(x), plain)


def test_missing_or_foreign_model_file_refused(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "none.pt", settings_from_config(CFG))
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a readable model"):
        load_model(tmp_path / "junk.pt", settings_from_config(CFG))


def test_scores_by_hand():
    nv = CLASSES.not_in_view
    labels = np.array([0, 5, 10, nv, nv, 20])
    pred = np.array([0, 6, nv, nv, 3, 20])
    phi = np.array([CLASSES.centre(0), CLASSES.centre(5), 0.0, np.nan, np.nan, CLASSES.centre(20)])
    s = scores(CLASSES, labels, pred, phi)
    assert s["accuracy"] == pytest.approx(3 / 6)
    assert s["within_one"] == pytest.approx(4 / 6)
    assert s["mae_n"] == 3
    assert s["mae_deg"] == pytest.approx(math.degrees(CLASSES.width_rad) / 3)
    assert s["not_in_view_precision"] == pytest.approx(1 / 2)
    assert s["not_in_view_recall"] == pytest.approx(1 / 2)
    assert "accuracy_by_distance" not in s  # no distances given


def test_accuracy_by_distance_by_hand():
    nv = CLASSES.not_in_view
    # in view: 0.6 (right), 0.9 (wrong), 1.0 (right: 1 m opens the second band), 3.0 (wrong),
    # 8.0 = D_max (right: the last band is closed); not in view at 1.5 m: left out
    labels = np.array([3, 3, 3, 3, 3, nv])
    pred = np.array([3, 4, 3, nv, 3, nv])
    L = np.array([0.6, 0.9, 1.0, 3.0, 8.0, 1.5])
    s = scores(CLASSES, labels, pred, np.full(6, CLASSES.centre(3)), L)
    assert s["accuracy_by_distance"] == {"0.6-1": 0.5, "1-2": 1.0, "2-4": 0.0, "6-8": 1.0}  # 4-6 m: no image
    # MAE over in view and predicted in view: 0.6-1 m averages 0 and one class width; 2-4 m has no such image
    w = math.degrees(CLASSES.width_rad)
    assert s["mae_by_distance_deg"] == pytest.approx({"0.6-1": w / 2, "1-2": 0.0, "6-8": 0.0})


def test_cli_train_and_eval(tmp_path, trained, capsys):
    root, _ = trained
    write_synthetic(tmp_path / "d", 200, seed=6)
    assert main(["train", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "m.pt"), "--epochs", "1"]) == 0
    capsys.readouterr()
    assert main(["eval", "--model", str(root / "m.pt"), "--data", str(root / "test"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"accuracy", "within_one", "mae_deg", "not_in_view_precision", "not_in_view_recall", "n"} <= out.keys()
    assert out["n"] == 400 and list(out["accuracy_by_distance"]) == ["2-4"]  # the synthetic leaders stand at 2 m
    assert list(out["mae_by_distance_deg"]) == ["2-4"] and out["mae_by_distance_deg"]["2-4"] >= 0.0
    assert main(["eval", "--model", str(root / "m.pt"), "--data", str(root / "test")]) == 0
    text = capsys.readouterr().out
    assert "2-4 m" in text and "deg" in text.split("bearing MAE", 2)[2]  # the by-distance MAE row
    assert main(["eval", "--model", str(tmp_path / "none.pt"), "--data", str(root / "test")]) == 2
    assert "not found" in capsys.readouterr().err


def test_bearing_read_from_probabilities():
    """The sub-class bearing: centre of a sure class, the boundary of an even split, the soft
    targets' own phi back (inside the FOV, away from its edge), the edge class without the
    neighbour beyond the FOV, NaN for not in view, and the same in descending class order."""
    nv, w = CLASSES.not_in_view, CLASSES.width_rad
    eye = np.eye(CLASSES.n_outputs)
    split = 0.5 * (eye[10] + eye[11])
    phi = CLASSES.centre(10) + 0.3 * w
    target = CLASSES.soft_targets(np.array([CLASSES.label(phi)]), np.array([phi]), 0.5)[0]
    edge = 0.6 * eye[0] + 0.4 * eye[1]
    got = CLASSES.bearing(np.stack([eye[4], split, target, edge, eye[nv]]))
    assert got[0] == pytest.approx(CLASSES.centre(4))
    assert got[1] == pytest.approx(CLASSES.centre(10) + w / 2)
    assert abs(got[2] - phi) < 0.1 * w  # the three-class mean of a Gaussian bump lands near its centre
    assert got[3] == pytest.approx(0.6 * CLASSES.centre(0) + 0.4 * CLASSES.centre(1))
    assert math.isnan(got[4])
    desc = BearingClasses(CLASSES.psi_max_rad, CLASSES.n, ascending=False)
    assert desc.bearing(split[None])[0] == pytest.approx(0.5 * (desc.centre(10) + desc.centre(11)))


def test_soft_targets_split_boundary_cases_and_keep_not_in_view_hard():
    w = CLASSES.width_rad
    k = 10
    boundary = CLASSES.centre(k) + w / 2  # exactly between classes k and k+1 (ascending order)
    t = CLASSES.soft_targets(np.array([k, k, CLASSES.not_in_view, k]),
                             np.array([CLASSES.centre(k), boundary, np.nan, np.nan]), sigma_classes=0.5)
    assert t.shape == (4, CLASSES.n_outputs) and np.allclose(t.sum(1), 1.0)
    assert t[0].argmax() == k and t[0, k] > 0.7 and t[0, CLASSES.not_in_view] == 0.0
    assert t[1, k] == pytest.approx(t[1, k + 1]) and t[1, k] > 0.3
    assert t[2, CLASSES.not_in_view] == 1.0 and t[3, k] == 1.0  # not in view / unknown bearing: one-hot
    soft = CLASSES.soft_targets(np.array([k]), np.array([boundary]), 0.0)[0]
    assert np.array_equal(soft, np.eye(CLASSES.n_outputs)[k])


_MAPPED = """
import ctypes, ctypes.util, json, torch
from fovguard.agents.perception.train import reuse_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                               "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.mallinfo2.restype = MallInfo2

def mapped():  # bytes mapped afresh (hblkhd) for a live 96 MB tensor, the first layer's gradient
    before = libc.mallinfo2().hblkhd
    t = torch.ones(24 * 1024 * 1024)
    return libc.mallinfo2().hblkhd - before

out = {"default": mapped()}
with reuse_freed_memory() as ok:
    out["ok"], out["reused"] = ok, mapped()
out["after"] = mapped()
print(json.dumps(out))
"""


def test_reuse_freed_memory_serves_a_steps_blocks_from_the_heap_and_is_undone():
    """In a fresh interpreter (a heap other tests grew could serve the block from a hole anyway): by
    default glibc maps a 96 MB block afresh, within the block it comes from the heap, afterwards
    the default is back."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _MAPPED], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if not out["ok"]:
        pytest.skip("not glibc: malloc cannot be tuned")
    assert out["default"] >= 96 * 2**20 and out["reused"] == 0 and out["after"] >= 96 * 2**20, out


def test_bench_train_prints_each_variant(capsys):
    assert main(["bench", "train", "--batch", "8", "--steps", "1", "--threads", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(v["batch"], v["malloc"]) for v in out["variants"]] == [(8, "default"), (8, "reuse")]
    assert all(v["step_ms_per_image"] > v["data_ms_per_image"] > 0 for v in out["variants"])
    assert main(["bench", "train", "--batch", "0"]) == 2

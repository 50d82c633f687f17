"""Bad input through the real CLI: one line on stderr naming the file or flag, exit status 2,
nothing half-written (issue #15). The datasets here are 8 images of 8x8 pixels, the model to match tiny."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import CLI
from fovguard.agents.perception.datasets import dataset_settings
from fovguard.agents.perception.mlp import BearingMLP
from fovguard.agents.perception.model_io import save_model
from fovguard.common import shards
from fovguard.common.config import MAX_ROBOTS, load_config
from fovguard.common.labels import BearingClasses

ROOT = Path(__file__).parents[1]
CFG = load_config()
CLASSES = BearingClasses.from_config(CFG.camera, CFG.estimator)


def fovguard(*args: str | Path) -> subprocess.CompletedProcess:
    """`python -m deploy.cli ARGS` run from the repository root."""
    return subprocess.run([*CLI, *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def refused(args: list, *names: str | Path | int) -> str:
    """Run the CLI, assert exit 2 and one stderr line naming every one of `names`; returns the line."""
    r = fovguard(*args)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, lines)
    assert all(str(name) in lines[0] for name in names), lines
    return lines[0]


def write_dataset(root: Path, n: int = 8, size: int = 8) -> Path:
    """A valid dataset of n random size x size images with in-view labels and their true bearings."""
    rng = np.random.default_rng(0)
    root.mkdir()
    labels = rng.integers(0, CLASSES.n, n)
    phi = np.array([CLASSES.centre(int(k)) for k in labels], np.float32)
    images = rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    name = shards.write_shard(root, 0, images, labels, phi=phi, L=np.full(n, 2.0, np.float32), alpha=0 * phi)
    cam = CFG.camera
    shards.write_meta(root, {"env": "test", "split": "test", "seed": 0, "image_size": size, "n": n, "shards": [name],
                             "camera": {"width_px": cam.mlp_width_px, "height_px": cam.mlp_height_px,
                                        "hfov_rad": cam.hfov_rad, "depth_min_m": cam.depth_min_m,
                                        "depth_max_m": cam.depth_max_m},
                             "classes": {"n": CLASSES.n, "order": CFG.estimator.class_order}})
    return root


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> tuple[Path, Path]:
    """(dataset, a model made for it) that `fovguard eval` scores with exit status 0."""
    root = tmp_path_factory.mktemp("good")
    data = write_dataset(root / "data")
    model = root / "m.pt"
    save_model(model, BearingMLP(8, CLASSES.n_outputs), dataset_settings(shards.read_meta(data)), {})
    assert fovguard("eval", "--model", model, "--data", data, "--json").returncode == 0
    return data, model


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _corrupt(p: Path) -> None:
    b = bytearray(p.read_bytes())
    b[len(b) // 2 : len(b) // 2 + 64] = bytes(64)
    p.write_bytes(bytes(b))


def _random(p: Path) -> None:
    p.write_bytes(np.random.default_rng(1).bytes(p.stat().st_size))


def _resave(p: Path, change: dict) -> None:
    """Write the shard again with arrays replaced, or left out where `change` maps them to `...`."""
    with np.load(p) as z:
        arrays = {**{k: z[k] for k in z.files}, **change}
    np.savez(p, **{k: v for k, v in arrays.items() if v is not ...})


SHARD = "shard-00000.npz"


def _target(command: str, tmp_path: Path, good: tuple[Path, Path]) -> list:
    """The rest of a train or eval command line on a dataset: a model to write, or the good one to score."""
    return ["--out", tmp_path / "m.pt", "--epochs", "1"] if command == "train" else ["--model", good[1]]


@pytest.mark.parametrize("command, spoil", [("train", _truncate), ("eval", _corrupt), ("train", _random)],
                         ids=lambda x: getattr(x, "__name__", x).strip("_"))
def test_unreadable_shard_is_named(tmp_path, good, command, spoil):
    data = write_dataset(tmp_path / "d")
    spoil(data / SHARD)
    line = refused([command, "--data", data, *_target(command, tmp_path, good)], data / SHARD)
    assert "allow_pickle" not in line and not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("command, change, expect", [
    ("eval", {"images": np.zeros((8, 4, 4, 3), np.uint8)}, "images"),
    ("train", {"alpha": ...}, "alpha"),
])
def test_shard_that_differs_from_meta_is_named(tmp_path, good, command, change, expect):
    data = write_dataset(tmp_path / "d")
    _resave(data / SHARD, change)
    assert expect in refused([command, "--data", data, *_target(command, tmp_path, good)], data / SHARD)


@pytest.mark.parametrize("command, meta, expect", [
    ("train", b'{"format": 1, "n": ', "not JSON"),
    ("eval", b"\xff\xfe\x00garbage", "not JSON"),
    ("eval", {"shards": ...}, "shards"),  # ...: the key left out
    ("train", {"camera": None}, "camera"),
])
def test_bad_meta_json_is_named(tmp_path, good, command, meta, expect):
    data = write_dataset(tmp_path / "d")
    if isinstance(meta, dict):
        doc = {**json.loads((data / "meta.json").read_text()), **meta}
        meta = json.dumps({k: v for k, v in doc.items() if v is not ...}).encode()
    (data / "meta.json").write_bytes(meta)
    assert expect in refused([command, "--data", data, *_target(command, tmp_path, good)], data / "meta.json")


def test_paths_of_the_wrong_kind_are_named(tmp_path, good):
    data, model = good
    f = tmp_path / "data.npz"
    f.write_bytes(b"x")
    assert "not a directory" in refused(["eval", "--data", f, "--model", model], f)
    refused(["eval", "--data", data, "--model", model, "--plot", tmp_path], "--plot", tmp_path)


@pytest.mark.parametrize("command, blob, expect", [
    ("eval", {"settings": {"hfov_rad": "wide"}}, "hfov_rad"),
    ("train", {"state_dict": [1, 2]}, "not a fovguard model"),
])
def test_model_file_with_bad_contents_is_named(tmp_path, good, command, blob, expect):
    data, model = good
    bad = tmp_path / "bad.pt"
    torch.save({**torch.load(model, weights_only=True), **blob}, bad)
    args = ["--model", bad] if command == "eval" else ["--init", bad, "--out", tmp_path / "m.pt"]
    assert expect in refused([command, "--data", data, *args], bad)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.pt"]


def test_train_out_that_cannot_be_written_is_refused_before_any_work(tmp_path, good):
    data = good[0]
    (tmp_path / "dir").mkdir()
    (tmp_path / "file").write_text("")
    for out in (tmp_path / "dir", tmp_path / "file" / "m.pt"):
        refused(["train", "--data", data, "--out", out, "--epochs", "1"], "--out", out)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["dir", "file"]


def test_a_failed_model_write_leaves_no_file(tmp_path):
    out = tmp_path / "m.pt"
    out.mkdir()  # torch.save writes m.pt.tmp, the rename onto the directory fails
    with pytest.raises(OSError):
        save_model(out, BearingMLP(8, 3), {}, {})
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"] and not any(out.iterdir())


def test_unusable_config_file_is_named(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x80\x81\xfe\x00")
    for config in (tmp_path, binary):
        refused(["kinematic", "--config", config, "--out", tmp_path / "o"], config)
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_unreadable_config_file_is_named(tmp_path):
    locked = tmp_path / "locked.toml"
    locked.write_text("")
    locked.chmod(0)
    assert "cannot be read" in refused(["kinematic", "--config", locked, "--out", tmp_path / "o"], locked)


def test_out_directory_that_is_a_file_is_named(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    refused(["kinematic", "--out", f], "--out", f)
    refused(["snapshot", "--env", "oval", "--out", f], "--out", f)
    refused(["dataset", "--env", "oval", "--n", "1", "--split", "test", "--out", f / "d"], "--out", f / "d")
    assert f.read_text() == "keep"


def test_report_refuses_a_garbage_model_before_any_run(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    refused(["report", "--quick", "--out", tmp_path / "r", "--model", junk], junk)
    assert not (tmp_path / "r").exists()


def test_robots_are_bounded_by_the_wire_messages(tmp_path):
    """A Truth message carries at most MAX_ROBOTS poses; the other flags here would fail next."""
    n = str(MAX_ROBOTS + 1)
    refused(["launch", "--robots", n, "--estimator", "learned", "--out", tmp_path / "o"], "--robots", MAX_ROBOTS)
    refused(["sim", "--robots", n, "--duration", "-1"], "--robots (run.robots)", MAX_ROBOTS)
    refused(["kinematic", "--robots", n, "--out", tmp_path / "o"], "--robots", MAX_ROBOTS)
    for command in ("launch", "sim", "kinematic"):
        assert f"(2..{MAX_ROBOTS}; run.robots)" in " ".join(fovguard(command, "--help").stdout.split()), command
    assert not (tmp_path / "o").exists()


def _edit_meta(data: Path, part: str | None, key: str, value) -> None:
    """Set meta.json's key (in its `part` object, or at the top when None) to value; `...` leaves the key out."""
    doc = json.loads((data / "meta.json").read_text())
    node = doc if part is None else doc[part]
    node.pop(key) if value is ... else node.update({key: value})
    (data / "meta.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("command, part, key, value", [
    ("eval", "camera", "depth_max_m", ...),  # a missing key: named with the file
    ("train", "camera", "hfov_rad", None),  # null: float(None) was a TypeError traceback
    ("eval", "classes", "n", "many"),
    ("eval", "camera", "width_px", [88]),
    ("train", "classes", "n", 0),  # would divide by zero in the class widths
    ("eval", "classes", "order", "sideways"),
])
def test_bad_camera_or_class_setting_in_meta_json_is_named(tmp_path, good, command, part, key, value):
    data = write_dataset(tmp_path / "d")
    _edit_meta(data, part, key, value)
    assert "Traceback" not in refused([command, "--data", data, *_target(command, tmp_path, good)],
                                      data / "meta.json", f"{part}.{key}")
    assert not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("command, label", [("eval", CLASSES.not_in_view + 1), ("eval", 255),
                                            ("train", CLASSES.not_in_view + 1)])
def test_shard_label_outside_the_classes_is_named(tmp_path, good, command, label):
    """Labels run 0..n_classes (n_classes = not in view); eval used to end in an IndexError traceback."""
    data = write_dataset(tmp_path / "d")
    with np.load(data / SHARD) as z:
        labels = z["labels"].copy()
    labels[3] = label
    _resave(data / SHARD, {"labels": labels})
    line = refused([command, "--data", data, *_target(command, tmp_path, good)], data / SHARD, label,
                   f"0..{CLASSES.not_in_view}")
    assert "Traceback" not in line and not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("key, value", [("env", "nowhere"), ("split", "validation"), ("seed", -1), ("seed", 1.5),
                                        ("env", ...)])
def test_eval_bound_refuses_a_dataset_it_cannot_re_render(tmp_path, good, key, value):
    """--bound re-renders the dataset from meta.json's env, split and seed: a bad one is named, before any world."""
    data = write_dataset(tmp_path / "d")
    _edit_meta(data, None, "env", "oval")  # a world, so that only `key` is wrong
    _edit_meta(data, None, key, value)
    config = tmp_path / "tiny.toml"
    config.write_text("[estimator]\nimage_size_px = 8\n")  # the test datasets' image size
    refused(["eval", "--data", data, "--model", good[1], "--bound", "--config", config, "--json"],
            data / "meta.json", key)


def test_bad_endpoints_are_refused_before_any_session(tmp_path):
    """`agent --connect tcp/nonsense` waited for ever; a robot's --listen was silently ignored."""
    refused(["agent", "--id", "0", "--estimator", "oracle", "--insecure", "--connect", "tcp/nonsense"], "tcp/nonsense")
    refused(["sim", "--robots", "2", "--insecure", "--listen", "tcp/127.0.0.1:99999"], "tcp/127.0.0.1:99999")
    refused(["agent", "--id", "0", "--estimator", "oracle", "--insecure", "--listen", "tcp/127.0.0.1:7447"], "--listen")


def test_the_command_line_is_built_without_the_heavy_libraries():
    """Every `fovguard` call builds the parser of every command, so a refusal or --help must not wait for
    torch, the viewer, plotting, the simulator, the solvers or the cluster extra (seconds of imports): a command
    imports them in its run, after its checks."""
    heavy = ("torch", "rerun", "matplotlib", "pybullet", "cvxpy", "osqp", "ray", "optuna")
    code = ("import sys; from deploy.cli import build_parser; build_parser(); "
            f"print(' '.join(m for m in {heavy!r} if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [], f"imported by building the parser: {res.stdout.strip()}"

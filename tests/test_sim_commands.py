"""The simulator's commands: `fovguard dataset`, `fovguard snapshot`, `fovguard bench render`."""

from __future__ import annotations

import json

import cv2
import pytest

from fovguard.common.config import FovguardConfig
from fovguard.deploy.cli import main

CFG_CAM = FovguardConfig().camera


def test_dataset_rejects_bad_input_with_one_line(tmp_path, capsys):
    assert main(["dataset", "--env", "oval", "--n", "0", "--split", "train", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    (tmp_path / "meta.json").write_text("{}")
    assert main(["dataset", "--env", "oval", "--n", "5", "--split", "train", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["dataset", "--env", "moon", "--n", "5", "--split", "train", "--out", str(tmp_path)])
    assert ex.value.code == 2
    capsys.readouterr()
    for share in ("1.5", "-0.1", "nan"):
        assert main(["dataset", "--env", "oval", "--n", "5", "--split", "train", "--robot-ahead-share", share,
                     "--out", str(tmp_path / "new")]) == 2
        err = capsys.readouterr().err
        assert "--robot-ahead-share must be in [0, 1]" in err and err.strip().count("\n") == 0


def test_snapshot_writes_both_pngs(tmp_path):
    assert main(["snapshot", "--env", "outdoor", "--out", str(tmp_path), "--robots", "2"]) == 0
    top = cv2.imread(str(tmp_path / "outdoor_birdseye.png"))
    view = cv2.imread(str(tmp_path / "outdoor_follower_view.png"))
    assert top is not None and top.shape[1] == 1200
    assert view is not None and view.shape[0] > 400


def test_bench_render_prints_the_documented_keys(capsys):
    assert main(["bench", "render", "--frames", "20", "--dataset-n", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("fps_88", "fps_native", "native_resolution", "dataset_images_per_s"):
        assert key in out
    assert out["fps_88"] > 0 and out["fps_native"] > 0
    assert out["native_resolution"] == [CFG_CAM.width_px, CFG_CAM.height_px]

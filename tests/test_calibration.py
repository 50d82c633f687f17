"""Calibration files from outside: a bad one, or one for another model or other settings, is refused in one
line with exit status 2 before any run starts; a good one switches the filter to conformal margins."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from conftest import calibration_doc
from fovguard.common.calibration import (
    FORMAT,
    SCENES,
    Calibration,
    CalibrationError,
    SceneTable,
    file_sha256,
    load_calibration,
)
from fovguard.common.config import ConfigError, FovguardConfig, load_config
from fovguard.deploy.arguments import write_run_config
from fovguard.deploy.commands.launch import add_arguments
from fovguard.deploy.launch import plan_launch
from test_bad_inputs import fovguard, refused


def _write(path: Path, doc) -> Path:
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


TABLE_KEYS = set(SceneTable.model_fields)


def _spoiled(**change) -> dict:
    """calibration_doc with keys changed (None: removed); a scene table's key is changed in the chain scene."""
    doc = calibration_doc()
    for key, value in change.items():
        part = doc["chain"] if key in TABLE_KEYS else doc
        if value is None:
            del part[key]
        else:
            part[key] = value
    return doc


def _grid(value) -> list:
    rows = calibration_doc()["chain"]["q_phi_rad"]
    return [[value if (i, j) == (1, 1) else rows[i][j] for j in range(len(rows[0]))] for i in range(len(rows))]


@pytest.mark.parametrize("doc, expect", [
    (_spoiled(q_L_m=None), "q_L_m"),
    (_spoiled(q_phi_rad=_grid(math.nan)), "finite"),
    (_spoiled(q_phi_rad=_grid(-0.02)), "must not be negative"),
    ("not json at all", "not JSON"),
])
def test_a_bad_calibration_file_is_refused_in_one_line(tmp_path, doc, expect):
    cal = _write(tmp_path / "c.json", doc)
    line = refused(["kinematic", "--robots", "2", "--calibration", cal, "--out", tmp_path / "o"], cal, expect)
    assert not (tmp_path / "o").exists(), line  # refused before the run made anything


@pytest.mark.parametrize("doc, expect", [
    (_spoiled(model_sha256=None), "model_sha256: Field required"),
    (_spoiled(model_sha256="xyz"), "model_sha256: String should match"),
    (_spoiled(alpha=1.5), "alpha"),
    (_spoiled(q_L_m=_grid(math.inf)), "finite"),
    (_spoiled(q_phi_rad=[[0.1, 0.1]]), "4x2 grid"),
    (_spoiled(range_edges_m=[0.6, 2.0, 1.0, 4.0, 8.0]), "strictly increasing"),
    (_spoiled(abs_phi_edges_rad=[0.0, 0.5]), "abs_phi_edges_rad"),
    (_spoiled(group=[[0, 0], [0, 0], [0, 0], [0, 0]]), "share their quantiles"),
    (_spoiled(data=[]), "data"),
    (_spoiled(format="fovguard-calibration/0"), "format 'fovguard-calibration/0'"),
    (_spoiled(format="fovguard-calibration/1"), "format 'fovguard-calibration/1'"),  # one-robot drives
    (_spoiled(format="fovguard-calibration/2"), "format 'fovguard-calibration/2'"),  # chain drives only
    (_spoiled(head=None), "head: Field required"),
    (_spoiled(surprise=1), "surprise: Extra inputs"),
    ("[1, 2]", f"not a {FORMAT} file"),
])
def test_every_defect_of_a_calibration_file_is_named_in_one_line(tmp_path, doc, expect):
    path = _write(tmp_path / "c.json", doc)
    with pytest.raises(CalibrationError) as err:
        load_calibration(path)
    assert expect in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_calibration_paths_of_the_wrong_kind_are_refused_in_one_line(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    for path, expect in ((tmp_path / "d", "is a directory"), (tmp_path / "missing.json", "not found"),
                         (tmp_path / "bin.json", "not UTF-8")):
        refused(["kinematic", "--robots", "2", "--calibration", path, "--out", tmp_path / "o"], path, expect)


def test_a_calibration_for_other_settings_is_refused(tmp_path):
    doc = calibration_doc()
    doc["settings"]["estimator.k_f"] = 0.3
    cal = _write(tmp_path / "c.json", doc)
    refused(["kinematic", "--robots", "2", "--calibration", cal, "--out", tmp_path / "o"], "estimator.k_f=0.3")


@pytest.fixture()
def model_and_calibrations(tmp_path) -> tuple[Path, Path, Path]:
    """(a model file, a calibration made for it, one made for another model); launch and agent check only
    the file's sha256 before anything starts, so the model's bytes need not be a trained model."""
    model = tmp_path / "m.pt"
    model.write_bytes(b"model bytes")
    good = _write(tmp_path / "good.json", calibration_doc(sha256=file_sha256(model)))
    other = _write(tmp_path / "other.json", calibration_doc(sha256="cd" * 32))
    return model, good, other


def test_launch_and_agent_refuse_a_calibration_for_another_model_before_any_process(tmp_path, model_and_calibrations):
    model, _, other = model_and_calibrations
    refused(["launch", "--robots", "2", "--model", model, "--calibration", other, "--insecure",
             "--out", tmp_path / "run"], "another model", model)
    assert not (tmp_path / "run").exists()
    refused(["agent", "--id", "1", "--model", model, "--calibration", other, "--insecure",
             "--connect", "tcp/127.0.0.1:9"], "another model")


def test_launch_gives_every_child_the_conformal_config(tmp_path, model_and_calibrations):
    model, good, _ = model_and_calibrations
    p = argparse.ArgumentParser()
    add_arguments(p)
    plan = plan_launch(p.parse_args(["--robots", "2", "--model", str(model), "--calibration", str(good),
                                     "--insecure", "--out", str(tmp_path / "run")]))
    assert plan.cfg.cbf.margin == "conformal" and plan.cfg.cbf.calibration == str(good)
    assert load_config(write_run_config(plan.cfg, plan.out)).cbf == plan.cfg.cbf  # what every child reads


def test_the_kinematic_chain_runs_with_conformal_margins(tmp_path, model_and_calibrations):
    _, good, _ = model_and_calibrations
    r = fovguard("kinematic", "--robots", "2", "--noise-phi", "0.02", "--calibration", good, "--out", tmp_path / "k")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "k" / "metrics.json").read_text())["pairs"][0]["fov_violation_steps"] == 0


def test_conformal_needs_a_calibration_and_a_calibration_needs_conformal():
    with pytest.raises(ConfigError, match="cbf: .*needs a calibration file"):
        load_config(None, {"cbf.margin": "conformal"})
    with pytest.raises(ConfigError, match="cbf: .*needs margin 'conformal'"):
        load_config(None, {"cbf.calibration": "c.json"})


def test_seeds_of_the_calibration_are_refused_as_test_data(tmp_path):
    cal = load_calibration(_write(tmp_path / "c.json", calibration_doc()))
    cal.check_disjoint("oval", [1, 2, 3])
    cal.check_disjoint("outdoor", [1000])  # the same seed in another world is another drive
    with pytest.raises(CalibrationError, match=r"oval drives with seeds \[1001\]"):
        cal.check_disjoint("oval", [7, 1001])


def test_a_written_calibration_reads_back_equal(tmp_path):
    cal = Calibration.model_validate(calibration_doc(seed=4))
    path = _write(tmp_path / "c.json", cal.model_dump_json())
    assert load_calibration(path) == cal
    assert all(math.isfinite(q) for s in SCENES for row in cal.table(s).q_phi_rad for q in row)
    cal.check_settings(FovguardConfig())

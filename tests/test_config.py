"""Configuration: paper defaults, and bad values rejected with the field named."""

import subprocess

import pytest

from conftest import CLI
from fovguard.common.config import ConfigError, FovguardConfig, load_config


def test_paper_values_are_the_defaults():
    c = FovguardConfig()
    assert c.controller.d_m == 0.1 and c.controller.k_L == 1.0 and c.controller.k_alpha == 0.15
    assert c.cbf.gamma == (0.45, 0.45, 0.45, 0.45)
    assert c.camera.hfov_rad == 1.0472 and c.camera.depth_min_m == 0.6 and c.camera.depth_max_m == 8.0
    assert c.estimator.n_classes == 21 and c.estimator.k_f == 0.55 and c.estimator.image_size_px == 88
    assert [(s.L_d_m, s.alpha_d_rad) for s in c.scenario.stages] == [(1.5, 0.0), (1.5, 1.0), (1.5, 0.0)]


def test_toml_overrides_and_rejects(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text("[controller]\nk_L = 2.0\n[link]\ndrop_prob = 0.2\n")
    c = load_config(good)
    assert c.controller.k_L == 2.0 and c.link.drop_prob == 0.2
    for text, field in [
        ("[link]\ndrop_prob = 1.5\n", "link.drop_prob"),
        ("[camera]\ndepth_min_m = 9.0\n", "camera"),
        ("[controller]\nk_LL = 1.0\n", "controller.k_LL"),
        ("[cbf]\ngamma = [0.45, 0.45, -1.0, 0.45]\n", "cbf"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def test_cli_bad_config_exits_2_with_the_field_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[link]\ndrop_prob = 1.5\n")
    r = subprocess.run(
        [*CLI, "kinematic", "--config", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "link.drop_prob" in lines[0] and "less than or equal to 1" in lines[0]


def test_cli_bad_argument_exits_2(tmp_path):
    r = subprocess.run(
        [*CLI, "kinematic", "--robots", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2 and "--robots" in r.stderr and len(r.stderr.strip().splitlines()) == 1

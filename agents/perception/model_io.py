"""Model files: the MLP's state_dict plus the camera and class settings it was trained for.

A model file is a torch.save'd dict {"format", "settings", "state_dict", "info"} (format 2: the
state_dict holds the MLP's input_mean; a format-1 file, made before it, loads with a zero mean,
which is what it was trained with); settings
hold the camera hfov [rad], depth range [m], the resolution [px] the dataset was rendered at
(camera.mlp_width_px x mlp_height_px, which robots downscale their frames to), the number and
order of the bearing classes and the MLP input size [px]. Loading checks them
against the run's configuration and refuses a mismatch with a one-line ModelError.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from fovguard.agents.perception.mlp import BearingMLP
from fovguard.common.config import ConfigError, FovguardConfig

FORMAT = 2
_FLOAT_KEYS = ("hfov_rad", "depth_min_m", "depth_max_m")
_EXACT_KEYS = ("n_classes", "class_order", "image_size", "mlp_width_px", "mlp_height_px")


class ModelError(ConfigError):
    """A model file that cannot be used with this configuration (one-line message)."""


def settings_from_config(cfg: FovguardConfig) -> dict:
    """The settings a model must have to run with cfg."""
    return {
        "hfov_rad": cfg.camera.hfov_rad,
        "depth_min_m": cfg.camera.depth_min_m,
        "depth_max_m": cfg.camera.depth_max_m,
        "mlp_width_px": cfg.camera.mlp_width_px,
        "mlp_height_px": cfg.camera.mlp_height_px,
        "n_classes": cfg.estimator.n_classes,
        "class_order": cfg.estimator.class_order,
        "image_size": cfg.estimator.image_size_px,
    }


def check_settings(found: dict, expected: dict, what: str) -> None:
    """Raise ModelError naming the first setting of `what` that differs from expected."""
    for key in _FLOAT_KEYS + _EXACT_KEYS:
        if key not in found:
            raise ModelError(f"{what} has no setting {key!r}")
        a, b = found[key], expected[key]
        try:
            same = math.isclose(float(a), float(b), rel_tol=1e-6, abs_tol=1e-9) if key in _FLOAT_KEYS else a == b
        except (TypeError, ValueError):
            raise ModelError(f"{what} has a setting {key}={a!r:.40} that is not a number") from None
        if not same:
            raise ModelError(f"{what} was made for {key}={a!r} but this run uses {key}={b!r}")


def save_model(path: str | Path, model: BearingMLP, settings: dict, info: dict) -> None:
    """Write a model file atomically (parent directories are created): a failure leaves no partial file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    tmp = p.with_suffix(p.suffix + ".tmp")
    try:
        torch.save({"format": FORMAT, "settings": dict(settings), "state_dict": state, "info": dict(info)}, tmp)
        tmp.replace(p)
    except BaseException:  # a full disk, --out a directory, Ctrl-C: no half-written file is left
        tmp.unlink(missing_ok=True)
        raise


def read_model_file(path: str | Path) -> dict:
    """The raw contents of a model file; ModelError when missing or not a fovguard model."""
    p = Path(path)
    if p.is_dir():
        raise ModelError(f"model file {p} is a directory")
    if not p.is_file():
        raise ModelError(f"model file not found: {p} (train one with `fovguard train`)")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a corrupt or foreign file
        raise ModelError(f"{p} is not a readable model file: {type(err).__name__}") from None
    if (not isinstance(blob, dict) or blob.get("format") not in (1, FORMAT) or "state_dict" not in blob
            or not all(isinstance(blob.get(key, {}), dict) for key in ("settings", "state_dict", "info"))):
        raise ModelError(f"{p} is not a fovguard model file (format {FORMAT})")
    return blob


def load_model(path: str | Path, expected: dict) -> tuple[BearingMLP, dict]:
    """Load a model whose settings equal `expected` (settings_from_config or dataset_settings);
    returns the eval-mode MLP and the file's info dict."""
    blob = read_model_file(path)
    settings = blob.get("settings") or {}
    check_settings(settings, expected, f"model {path}")
    model = BearingMLP(int(settings["image_size"]), int(settings["n_classes"]) + 1)
    state = dict(blob["state_dict"])
    if blob["format"] == 1:
        state.setdefault("input_mean", model.input_mean)
    try:
        model.load_state_dict(state)
    except RuntimeError:
        raise ModelError(f"model {path}: weights do not fit the MLP for its settings") from None
    return model.eval(), dict(blob.get("info") or {})

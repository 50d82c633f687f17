"""Conformal calibration files (`fovguard calibrate` writes them, the robots' safety filter reads them).

A calibration holds, for one bearing model (named by its file's sha256) and one miscoverage alpha,
split-conformal quantiles of the estimator's errors in a grid of bins of the *estimated* state:
range bins by L [m] (range_edges_m) x bearing bins by |phi| [rad] (abs_phi_edges_rad), for each
scene of the chain (SCENES): `head`, the follower of the chain's head (robot 0, no robot ahead of it
to mistake for it), and `chain`, a follower whose leader follows a robot of its own, which stands
ahead of the leader and is often in view (where the estimator errs most). A follower's scene is
known from its place in the chain (scene_of), so this is group-conditional (Mondrian) calibration
on the formation, as range and bearing are. Each scene's table (SceneTable) has grids indexed
[range bin][|phi| bin]: q_phi_rad and q_L_m bound |phi~ - phi| and |L~ - L| of the temporally
filtered estimate (what the filter consumes); n counts each bin's own scores; bins with too few
scores are pooled with neighbours (group names each bin's pool, merges says which), and a pooled
bin carries its pool's quantiles. mlp_q_phi_rad is the single-image MLP's bearing error in the
same bins, reported only (None: too few readings). `data` names the drives the scores came from
(world and seeds), so test drives can be checked to be disjoint from them.

Loading checks everything from outside: a file that is missing, a directory, not JSON, not this
format, or has a missing key, a non-finite or negative quantile or grids of the wrong shape is
refused with one line (CalibrationError), and so is one made for another model or other settings.
"""

from __future__ import annotations

import bisect
import hashlib
import math
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fovguard.common.config import ConfigError, FovguardConfig, validation_line
from fovguard.common.files import read_json

# 3: one table per scene of the chain. A /2 file has only chain drives' quantiles (a robot ahead of the
# leader), a /1 file only one-robot drives': neither says which scene it is for, so both are refused.
FORMAT = "fovguard-calibration/3"
SCENES = ("head", "chain")  # module docstring
Scene = Literal["head", "chain"]
EDGE_CLASSES = 2  # the |phi| bin "near the edge" is the outermost EDGE_CLASSES bearing classes
INNER_RANGE_EDGES_M = (1.0, 2.0, 4.0)  # range bins D_min-1, 1-2, 2-4, 4-D_max [m]


class CalibrationError(ConfigError):
    """A calibration file that cannot be used here (one-line message)."""


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (a model file's identity); CalibrationError when it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError as err:
        raise CalibrationError(f"model file {path} cannot be read: {err.strerror or err}") from None
    return h.hexdigest()


def default_edges(cfg: FovguardConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(range edges [m], |phi| edges [rad]) of the bins: D_min, 1, 2, 4, D_max metres (the inner
    edges inside the depth range) and 0, psi_max - EDGE_CLASSES class widths, psi_max."""
    lo, hi = cfg.camera.depth_min_m, cfg.camera.depth_max_m
    psi = cfg.camera.psi_max_rad
    width = 2.0 * psi / cfg.estimator.n_classes
    return (lo, *(e for e in INNER_RANGE_EDGES_M if lo < e < hi), hi), (0.0, psi - EDGE_CLASSES * width, psi)


def scene_of(leader: int) -> Scene:
    """The scene of the follower of robot `leader`: 'head' for robot 0 (it drives the route, nothing ahead
    of it), 'chain' for any other (its own leader stands ahead of it)."""
    return "head" if leader == 0 else "chain"


def bin_of(edges: tuple[float, ...], x: float) -> int:
    """Index of the bin of `edges` holding x; values below the first or above the last edge fall in
    the first or last bin."""
    return min(max(bisect.bisect_right(edges, x) - 1, 0), len(edges) - 2)


def calibration_settings(cfg: FovguardConfig) -> dict[str, float]:
    """The settings besides the model that the scores depend on: the temporal filter gain and the camera."""
    cam = cfg.camera
    return {"estimator.k_f": cfg.estimator.k_f, "camera.hfov_rad": cam.hfov_rad, "camera.depth_min_m": cam.depth_min_m,
            "camera.depth_max_m": cam.depth_max_m, "camera.width_px": float(cam.width_px),
            "camera.height_px": float(cam.height_px)}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class DataSource(_Strict):
    """Drives of one world that gave scores: their seeds, frames rendered per drive, scores kept and the
    frames not scored because the true leader was hidden although the filter would have used an estimate."""

    env: str = Field(min_length=1)
    seeds: tuple[int, ...] = Field(min_length=1)
    frames_per_drive: int = Field(ge=1)
    scores: int = Field(ge=0)
    hidden: int = Field(0, ge=0)


Grid = tuple[tuple[float, ...], ...]
IntGrid = tuple[tuple[int, ...], ...]


class SceneTable(_Strict):
    """One scene's quantiles (module docstring): grids are [range bin][|phi| bin]."""

    n: IntGrid
    group: IntGrid
    q_phi_rad: Grid
    q_L_m: Grid
    mlp_n: IntGrid
    mlp_q_phi_rad: tuple[tuple[float | None, ...], ...]
    merges: tuple[str, ...] = ()
    data: tuple[DataSource, ...] = Field(min_length=1)

    def check(self, shape: tuple[int, int]) -> None:
        """ValueError unless every grid has `shape` (range bins, |phi| bins), counts and quantiles are not
        negative and the bins of a pool share their quantiles."""
        for name in ("n", "group", "q_phi_rad", "q_L_m", "mlp_n", "mlp_q_phi_rad"):
            grid = getattr(self, name)
            if len(grid) != shape[0] or any(len(row) != shape[1] for row in grid):
                raise ValueError(f"{name} must be a {shape[0]}x{shape[1]} grid (range bins x |phi| bins)")
        cells = [(i, j) for i in range(shape[0]) for j in range(shape[1])]
        for name in ("n", "mlp_n", "q_phi_rad", "q_L_m"):
            if any(getattr(self, name)[i][j] < 0 for i, j in cells):
                raise ValueError(f"{name} must not be negative")
        if any(q is not None and q < 0 for row in self.mlp_q_phi_rad for q in row):
            raise ValueError("mlp_q_phi_rad must not be negative")
        pools: dict[int, tuple[float, float]] = {}
        for i, j in cells:
            q = (self.q_phi_rad[i][j], self.q_L_m[i][j])
            if pools.setdefault(self.group[i][j], q) != q:
                raise ValueError(f"bins of group {self.group[i][j]} must share their quantiles")


class Calibration(_Strict):
    """One calibration file (module docstring): the bins, and a table of quantiles per scene."""

    format: Literal[FORMAT]
    model: str = Field(description="the model file's name when it was calibrated (information)")
    model_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    alpha: float = Field(gt=0.0, lt=1.0, description="miscoverage: each bin's quantile covers >= 1 - alpha")
    min_scores: int = Field(ge=1, description="a bin with fewer scores is pooled with a neighbour")
    settings: dict[str, float]
    range_edges_m: tuple[float, ...] = Field(min_length=3, description="at least two range bins [m]")
    abs_phi_edges_rad: tuple[float, ...] = Field(min_length=3, description="at least two |phi| bins [rad]")
    head: SceneTable = Field(description="the follower of the chain's head: no robot ahead of its leader")
    chain: SceneTable = Field(description="a follower whose leader follows a robot, ahead of it and often in view")

    @model_validator(mode="after")
    def _consistent(self) -> "Calibration":
        for name, edges in (("range_edges_m", self.range_edges_m), ("abs_phi_edges_rad", self.abs_phi_edges_rad)):
            if edges[0] < 0.0 or any(b <= a for a, b in zip(edges, edges[1:])):
                raise ValueError(f"{name} must be non-negative and strictly increasing, got {list(edges)}")
        shape = (len(self.range_edges_m) - 1, len(self.abs_phi_edges_rad) - 1)
        for scene in SCENES:
            try:
                self.table(scene).check(shape)
            except ValueError as err:
                raise ValueError(f"{scene}: {err}") from None
        return self

    def table(self, scene: Scene) -> SceneTable:
        """The quantiles of one scene (SCENES)."""
        return self.head if scene == "head" else self.chain

    def cell(self, L: float, phi: float) -> tuple[int, int]:
        """(range bin, |phi| bin) of an estimated state L [m], phi [rad]."""
        return bin_of(self.range_edges_m, L), bin_of(self.abs_phi_edges_rad, abs(phi))

    def check_model(self, sha256: str, model: str | Path) -> None:
        """CalibrationError unless this calibration was made for the model file with that sha256."""
        if sha256 != self.model_sha256:
            raise CalibrationError(f"calibration was made for another model ({self.model}, sha256 "
                                   f"{self.model_sha256[:12]}...), not {model} ({sha256[:12]}...): "
                                   "run `fovguard calibrate` for it")

    def check_settings(self, cfg: FovguardConfig) -> None:
        """CalibrationError naming the first setting the scores depend on that differs in cfg."""
        now = calibration_settings(cfg)
        for key, value in self.settings.items():
            if key in now and not math.isclose(value, now[key], rel_tol=1e-9, abs_tol=1e-12):
                raise CalibrationError(f"calibration was made with {key}={value!r}, this run uses {now[key]!r}")
        missing = sorted(set(now) - set(self.settings))
        if missing:
            raise CalibrationError(f"calibration has no setting {missing[0]!r}")

    def check_disjoint(self, env: str, seeds: list[int] | tuple[int, ...]) -> None:
        """CalibrationError when drives of `env` with any of `seeds` were among the calibration's own."""
        used = {s for scene in SCENES for d in self.table(scene).data if d.env == env for s in d.seeds}
        common = sorted(used & set(seeds))
        if common:
            raise CalibrationError(f"{env} drives with seeds {common[:5]} are calibration data, not test data")


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file; CalibrationError (one line naming it) when it is not one."""
    p = Path(path)
    doc = read_json(p, "calibration file", CalibrationError, " (make one with `fovguard calibrate`)")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise CalibrationError(f"calibration file {p} is not a {FORMAT} file (format {got!r:.40})")
    try:
        return Calibration.model_validate(doc)
    except ValidationError as err:
        raise CalibrationError(f"calibration file {p}: {validation_line(err)}") from None


def load_checked(path: str | Path, cfg: FovguardConfig, model: str | Path | None) -> Calibration:
    """load_calibration, then the checks for a run with cfg and the model file `model` (None: no model
    in use, e.g. the kinematic chain's oracle: only the settings are checked)."""
    cal = load_calibration(path)
    if model is not None:
        cal.check_model(file_sha256(model), model)
    cal.check_settings(cfg)
    return cal

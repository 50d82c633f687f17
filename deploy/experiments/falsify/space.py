"""The scenario space of a falsification campaign: a TOML file in the config's own terms (`fovguard falsify
--space SPACE.toml`; the package's default_space.toml without it).

    [search]                     what the campaign compares: controllers, strategies, the batch, the seed
    [base]                       config overrides every trial starts from (any section of the run's config)
    [[param]]                    one searched parameter each: a config key and a range [low, high] or choices

A parameter's key is a dotted config key (`scenario.leader_speed_mps`, `link.drop_prob`, `run.env`); a stage's
set point is `scenario.stages.K.L_d_m` or `.alpha_d_rad` (K from 0, a stage of [base]'s schedule). Three keys
are the campaign's own: `margin` (choices of none, fixed, conformal: the filter's margins, as in
`fovguard margins`), and `error.scale`, `error.tau_s` (the kinematic fidelity's perception-error model:
deploy/experiments/falsify/errors.py). The keys the campaign sets itself (the controller, the estimator, the
model, the clock, the seeds) cannot be parameters. A space is checked like every config: unknown or missing
keys, a range with low >= high, and a value at either end of a range (or any choice) that the config refuses
are one line naming the parameter (ConfigError, exit 2).
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fovguard.common.config import ConfigError, Controller, FovguardConfig, load_config, validation_line
from fovguard.common.files import read_text

DEFAULT_SPACE = "default_space.toml"  # package data beside this module
MARGINS = ("none", "fixed", "conformal")
ERROR_KEYS = ("error.scale", "error.tau_s")
CAMERA_NOISE = ("camera.rgb_noise_std", "camera.depth_noise_std_m")
SET_BY_CAMPAIGN = ("run.controller", "run.estimator", "run.model", "run.camera_seed", "cbf.margin", "cbf.calibration",
                   "runtime.clock", "link.seed", "estimator.oracle_seed")
Strategy = Literal["uniform", "tpe", "cmaes"]
Value = float | int | bool | str


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Search(_Model):
    """What one campaign compares, side by side at the same budget."""

    controllers: tuple[Controller, ...] = Field(("cbf", "baseline"), min_length=1)
    strategies: tuple[Strategy, ...] = Field(
        ("uniform", "tpe"), min_length=1, description="uniform: Optuna's RandomSampler; tpe: TPESampler; cmaes: "
        "CmaEsSampler (categorical parameters drawn at random); each seeded")
    batch: int = Field(8, ge=1, le=1024, description="trials asked of each strategy before it is told their results "
                       "(fixed here, not by the executor: the same seeds give the same campaign on any cluster)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeds the samplers and, with the trial's number, its noise")
    keep: int = Field(3, ge=0, le=100, description="worst cases written per controller (DIR/cases)")


class Param(_Model):
    """One searched parameter: a key and a range (floats, uniform or log-uniform) or choices."""

    key: str = Field(min_length=1)
    range: tuple[float, float] | None = None
    log: bool = False
    choices: tuple[Value, ...] | None = Field(None, min_length=1)
    what: str = ""

    @model_validator(mode="after")
    def _one_kind(self) -> "Param":
        if (self.range is None) == (self.choices is None):
            raise ValueError("give either range = [low, high] or choices = [...]")
        if self.range is not None:
            lo, hi = self.range
            if not lo < hi:
                raise ValueError(f"range low {lo} must be below high {hi}")
            if self.log and lo <= 0.0:
                raise ValueError("a log range must be positive")
        return self

    @property
    def ends(self) -> tuple[Value, ...]:
        """The values that must all make a valid config: both ends of a range, or every choice."""
        return tuple(self.range) if self.range is not None else tuple(self.choices)


class Space(_Model):
    """A scenario space (module docstring)."""

    search: Search = Field(default_factory=Search)
    base: dict = Field(default_factory=dict, description="config overrides every trial starts from")
    param: tuple[Param, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _distinct(self) -> "Space":
        keys = [p.key for p in self.param]
        dup = next((k for k in keys if keys.count(k) > 1), None)
        if dup:
            raise ValueError(f"parameter {dup} is given twice")
        return self

    def base_config(self) -> FovguardConfig:
        return load_config(None, flatten(self.base))

    def overrides(self, values: dict[str, Value], calibration: str | None) -> tuple[dict, dict[str, float]]:
        """(config overrides, error-model settings) of one point: [base], then each parameter's value (a stage
        key set in the base schedule, `margin` as its cbf settings with `calibration` for conformal)."""
        base = self.base_config()
        out = flatten(self.base)
        stages = [s.model_dump() for s in base.scenario.stages]
        error: dict[str, float] = {}
        for key, v in values.items():
            parts = key.split(".")
            if key == "margin":
                out.update(margin_overrides(str(v), calibration))
            elif key in ERROR_KEYS:
                error[parts[1]] = float(v)
            elif parts[:2] == ["scenario", "stages"]:
                stages[int(parts[2])][parts[3]] = v
                out["scenario.stages"] = stages
            else:
                out[key] = v
        return out, error

    def check(self, where: str) -> None:
        """ConfigError (one line naming `where` and the parameter) unless every parameter's key is one a trial can
        set and every end of its range (or choice) gives a valid config."""
        try:
            base = self.base_config()
        except ConfigError as err:
            raise ConfigError(f"{where}: [base]: {err}") from None
        for p in self.param:
            bad = _key_problem(p, len(base.scenario.stages))
            if bad:
                raise ConfigError(f"{where}: parameter {p.key}: {bad}")
            for v in p.ends:
                if p.key == "margin":
                    continue
                try:
                    load_config(None, self.overrides({p.key: v}, None)[0])
                except ConfigError as err:
                    raise ConfigError(f"{where}: parameter {p.key} = {v!r}: {err}") from None


def _key_problem(p: Param, n_stages: int) -> str | None:
    """Why a parameter's key cannot be searched, or None."""
    parts = p.key.split(".")
    if p.key in SET_BY_CAMPAIGN:
        return "the campaign sets it itself"
    if p.key == "margin":
        bad = [c for c in (p.choices or ()) if c not in MARGINS]
        return None if p.choices and not bad else f"margin takes choices of {', '.join(MARGINS)}"
    if p.key in ERROR_KEYS:
        return None if p.range and p.range[0] > 0.0 else "needs a positive range"
    if p.key.startswith("error."):
        return f"the error model has only {', '.join(ERROR_KEYS)}"
    if parts[:2] == ["scenario", "stages"]:
        if len(parts) != 4 or not parts[2].isdigit() or parts[3] not in ("L_d_m", "alpha_d_rad", "duration_s"):
            return "a stage's key is scenario.stages.K.L_d_m, .alpha_d_rad or .duration_s"
        if int(parts[2]) >= n_stages:
            return f"[base] has {n_stages} stages (K from 0)"
    if parts[0] in ("security", "bus", "runtime"):
        return "the run's transport and clock are not part of a scenario"
    if parts[0] == "camera" and p.key not in CAMERA_NOISE:
        return "the model and its calibration are made for one camera; only its noise can be searched"
    return None


def margin_overrides(margin: str, calibration: str | None) -> dict:
    """The cbf overrides of a margin choice: none (0 rad, 0 m; the leader's half-width stays, as in `fovguard
    margins`), fixed (the configured ones), conformal (the campaign's calibration)."""
    if margin == "none":
        return {"cbf.margin_rad": 0.0, "cbf.margin_m": 0.0}
    if margin == "fixed":
        return {}
    if calibration is None:
        raise ConfigError("the margin choice 'conformal' needs --calibration PATH (from `fovguard calibrate`)")
    return {"cbf.margin": "conformal", "cbf.calibration": calibration}


def flatten(tree: dict, prefix: str = "") -> dict:
    """Nested tables as dotted keys (lists, such as scenario.stages, stay values)."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def default_space_text() -> str:
    """The default space shipped with the package."""
    return resources.files(__package__).joinpath(DEFAULT_SPACE).read_text()


def load_space(path: str | Path | None) -> tuple[Space, str, str]:
    """(space, its TOML text, its name) from path, or the default space; ConfigError with one line when it is
    not a valid space."""
    if path is None:
        text, where = default_space_text(), f"default space ({DEFAULT_SPACE})"
    else:
        text, where = read_text(Path(path), "space file", ConfigError, "a TOML scenario space"), f"space {path}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where} is not valid TOML: {err}") from None
    try:
        space = Space.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{where}: {validation_line(err)}") from None
    space.check(where)
    return space, text, where

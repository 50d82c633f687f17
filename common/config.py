"""Run configuration: pydantic models loaded from TOML, the paper's values as defaults.

Units follow REP 103: metres, radians, seconds, m/s, rad/s. Every model forbids unknown keys,
so a typo in a TOML file is an error that names the key instead of a silently ignored value.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fovguard.common.files import read_text

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/"
                       r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):([0-9]{1,5})([?#].*)?$")
MlpPrecision = Literal["fp32", "int8", "int4"]  # the bearing MLP's weights at inference (agents/perception/bearing.py)
World = Literal["oval", "outdoor"]  # each a module sim/worlds/<name>.py
WORLDS: tuple[str, ...] = get_args(World)
Controller = Literal["cbf", "baseline"]  # with the CBF-QP safety filter, or the formation controller alone
Estimator = Literal["learned", "oracle"]  # camera only (MLP + double box), or ground truth (experiments)
MAX_ROBOTS = 64  # the largest chain: the robots a Truth message carries the poses of


class ConfigError(ValueError):
    """A configuration that cannot be used; the message is one line naming the field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CameraConfig(_Model):
    """Body-fixed RGB-D camera (Orbbec Astra on the Rosbot 2 Pro)."""

    hfov_rad: float = Field(1.0472, gt=0.0, lt=math.pi, description="horizontal field of view 2*psi_max")
    depth_min_m: float = Field(0.6, gt=0.0, description="D_min: closest valid depth return")
    depth_max_m: float = Field(8.0, gt=0.0, description="D_max: farthest valid depth return")
    width_px: int = Field(
        160, ge=16, le=1920,
        description="published frame (the Astra's QQVGA mode): the MLP's own input size, "
                    "a third of 320x240's render cost",
    )
    height_px: int = Field(120, ge=16, le=1080)
    rate_hz: float = Field(30.0, gt=0.0, le=120.0)
    mount_height_m: float = Field(0.12, ge=0.0, le=1.0, description="optical centre above ground")
    depth_noise_std_m: float = Field(0.0, ge=0.0, le=0.5)
    rgb_noise_std: float = Field(0.0, ge=0.0, le=64.0, description="pixel noise, 0-255 scale")
    mlp_width_px: int = Field(160, ge=8, le=1920, description="RGB frame the bearing MLP sees before "
                              "to_model_input: datasets are rendered at it and robots must feed the MLP at it")
    mlp_height_px: int = Field(120, ge=8, le=1080)

    @property
    def psi_max_rad(self) -> float:
        """Half the horizontal FOV [rad]."""
        return 0.5 * self.hfov_rad

    @model_validator(mode="after")
    def _depth_range(self) -> "CameraConfig":
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError(
                f"depth_max_m ({self.depth_max_m}) must be greater than depth_min_m ({self.depth_min_m})"
            )
        return self


class ControllerConfig(_Model):
    """Feedback-linearising formation controller (paper eq. controller, Section VI gains)."""

    d_m: float = Field(0.1, gt=0.0, le=1.0, description="offset of the front point from the centre")
    k_L: float = Field(1.0, gt=0.0, le=20.0)
    k_alpha: float = Field(0.15, gt=0.0, le=20.0)
    hold_lost_s: float = Field(
        2.0, ge=0.0, le=60.0, description="drive on the held estimate this long after losing the leader, then stop"
    )
    stop_ramp_s: float = Field(0.5, gt=0.0, le=10.0, description="time to ramp the command to zero when stopping")
    leader_input_tau_s: float = Field(
        0.6, ge=0.0, le=5.0,
        description="time constant of the low-pass on the leader's command in the feedforward (0: raw, as the paper)",
    )


class CBFConfig(_Model):
    """CBF-QP safety filter.

    margin_rad and margin_m shrink the safe set used by the filter (not the one the metrics
    check) so that estimation error does not push the true state outside the FOV.
    leader_half_width_m keeps the leader's whole body in view, not only its centre: the bearing
    bound is psi_max - margin_rad - atan(leader_half_width_m / L). A leader cut by the image
    border is seen inward of its centre, by up to a class or two of the MLP, so a filter that
    only keeps the estimated centre inside lets the true one out. All three are project
    decisions; the paper's set is recovered with them at 0. With margin = "conformal" the two
    fixed margins give way to functions of the estimated state read from a calibration file
    (conformal quantiles of the estimator's error, agents/control/margin.py); the half-width stays.
    """

    gamma: tuple[float, float, float, float] = (0.45, 0.45, 0.45, 0.45)
    weight_v: float = Field(1.0, gt=0.0, description="P[0,0]: cost of changing v [1/(m/s)^2]")
    weight_w: float = Field(1.0, gt=0.0, description="P[1,1]: cost of changing omega [1/(rad/s)^2]")
    slack_weight: float = Field(
        1.0e3, ge=10.0, le=1.0e4, description="penalty on barrier slack relative to P when infeasible"
    )
    margin: Literal["fixed", "conformal"] = Field(
        "fixed", description="fixed: margin_rad and margin_m; conformal: the state-dependent margins of "
        "`calibration` (agents/control/margin.py)")
    calibration: str | None = Field(
        None, min_length=1, description="calibration file from `fovguard calibrate` (for margin = conformal)")
    margin_rad: float = Field(0.05, ge=0.0, lt=0.5, description="fixed margin on the bearing bound [rad]")
    margin_m: float = Field(0.05, ge=0.0, lt=1.0, description="fixed margin on the depth range [m]")
    leader_half_width_m: float = Field(0.1175, ge=0.0, le=1.0, description="half the leader's width [m]")
    eps: float = Field(
        1.0e-7, gt=0.0, le=1.0e-2,
        description="OSQP absolute and relative tolerance: how soon OSQP names the active set, whose exact point"
        " the filter returns (agents/control/cbf.py), not the accuracy of the answer",
    )
    max_iter: int = Field(4000, ge=10, le=100000)

    @model_validator(mode="after")
    def _gamma_positive(self) -> "CBFConfig":
        for j, g in enumerate(self.gamma):
            if not (0.0 < g <= 100.0):
                raise ValueError(f"gamma[{j}] = {g} must be in (0, 100]")
        if (self.margin == "conformal") != (self.calibration is not None):
            raise ValueError("margin 'conformal' needs a calibration file (--calibration PATH) and a calibration "
                             "needs margin 'conformal'")
        return self


class ActuatorConfig(_Model):
    """Actuator box U.

    Husarion ROSbot 2 PRO datasheet: maximum translational velocity 1.0 m/s, maximum
    rotational velocity 420 deg/s (7.33 rad/s). The box is symmetric (the robot can reverse).
    """

    v_max_mps: float = Field(1.0, gt=0.0, le=5.0)
    w_max_rps: float = Field(7.33, gt=0.0, le=20.0)


class Stage(_Model):
    """One stage of the formation schedule: set points held for duration_s."""

    duration_s: float = Field(gt=0.0, le=3600.0)
    L_d_m: float = Field(gt=0.0, le=20.0)
    alpha_d_rad: float = Field(ge=-math.pi, le=math.pi)


def _paper_stages() -> tuple[Stage, ...]:
    """Behind, to the side, behind. Stage 3 lasts 30 s: alpha returns with the time constant
    1/K_alpha = 6.7 s, so 20 s (3 time constants) ends before it settles within 3 degrees."""
    return (
        Stage(duration_s=20.0, L_d_m=1.5, alpha_d_rad=0.0),
        Stage(duration_s=20.0, L_d_m=1.5, alpha_d_rad=1.0),
        Stage(duration_s=30.0, L_d_m=1.5, alpha_d_rad=0.0),
    )


class ScenarioConfig(_Model):
    """Leader route and stage schedule (project decisions, paper.md)."""

    stages: tuple[Stage, ...] = Field(default_factory=_paper_stages, min_length=1)
    leader_speed_mps: float = Field(0.3, gt=0.0, le=1.0)
    route_straight_m: float = Field(14.0, ge=0.0, le=100.0, description="length of each straight")
    route_radius_m: float = Field(5.0, gt=0.5, le=50.0, description="radius of the half-circles")
    initial_spacing_m: float = Field(1.5, gt=0.6, le=8.0, description="L of every pair at t=0")
    leader_start_max_m: float = Field(
        3.2, ge=0.0, le=1000.0, description="robot 0 starts (N-1) spacings along the bottom straight, at most this far")

    @property
    def duration_s(self) -> float:
        return sum(s.duration_s for s in self.stages)


class LinkConfig(_Model):
    """Impairment of one leader-to-follower state link."""

    drop_prob: float = Field(0.0, ge=0.0, le=1.0)
    latency_ms: float = Field(0.0, ge=0.0, le=5000.0)
    jitter_ms: float = Field(0.0, ge=0.0, le=5000.0)
    seed: int = Field(0, ge=0, description="drops and jitter: follower i's link draws from seed + i")
    stale_after_s: float = Field(0.5, gt=0.0, le=60.0, description="older leader state is stale")


class EstimatorConfig(_Model):
    """Bearing classes and temporal filter (paper Section V)."""

    n_classes: int = Field(21, ge=3, le=255, description="FOV intervals; one more class = not in view")
    class_order: Literal["phi_ascending", "phi_descending"] = Field(
        "phi_ascending",
        description="phi_ascending: class 0 is the rightmost interval (phi = -psi_max)",
    )
    k_f: float = Field(0.55, gt=0.0, le=1.0, description="temporal filter gain K_f")
    image_size_px: int = Field(88, ge=8, le=512)
    noise_L_std_m: float = Field(0.0, ge=0.0, le=1.0, description="kinematic chain: noise on L")
    noise_phi_std_rad: float = Field(0.0, ge=0.0, le=0.5, description="kinematic chain: noise on phi")
    oracle_seed: int = Field(0, ge=0, description="the oracle's noise: follower i draws from oracle_seed + i")


class PerceptionConfig(_Model):
    """Learned estimator on the robot: CSRT tracker, double-box depth step, plausibility checks.

    leader_face_offset_m is the horizontal distance from the part of the leader's body the
    inner box sees to the leader's centre (half the length of the simulated Rosbot body); it
    turns the visible-face range into L. The remaining fields are project decisions.
    """

    sigma_clip: float = Field(2.0, gt=0.5, le=5.0, description="depth sigma clipping threshold [std]")
    sigma_iters: int = Field(5, ge=1, le=20)
    min_depth_px: int = Field(6, ge=1, le=10000, description="fewer valid inner-box pixels = lost")
    leader_face_offset_m: float = Field(0.1, ge=0.0, le=1.0)
    leader_width_m: float = Field(0.235, gt=0.0, le=2.0, description="expected leader width for box checks")
    leader_height_m: float = Field(0.22, gt=0.0, le=2.0, description="expected leader height for box checks")
    ground_clearance_m: float = Field(0.03, ge=0.0, le=0.5, description="points lower than this are ground")
    seen_through_share: float = Field(
        0.5, gt=0.0, le=1.0, description="a box whose ground in front has more than this share without depth is "
        "seen past something closer than the camera's minimum depth")
    max_jump_m: float = Field(0.5, gt=0.0, le=10.0, description="larger frame-to-frame change of L = implausible")
    nearer_per_m: float = Field(
        0.3, ge=0.0, le=10.0, description="detection prefers the nearer of robot-sized boxes by this much per metre "
        "of range [box widths of offset from the MLP's bearing]: in a chain the leader stands in front of the robot "
        "it follows, and at long range both are a few pixels wide")
    bearing_tol_classes: float = Field(3.0, gt=0.0, le=50.0, description="tracker box vs MLP bearing tolerance")
    lost_after_frames: int = Field(3, ge=1, le=1000, description="consecutive not-in-view frames that drop the track")
    redetect_memory_frames: int = Field(
        15, ge=0, le=1000, description="re-detection prefers the range measured this many frames ago or less")
    max_range_rate_mps: float = Field(
        2.0, gt=0.0, le=50.0,
        description="fastest the range to a leader can change (both robots at full speed) [m/s]: while the MLP has "
                    "seen the leader in every frame since the last range, a re-detection further from it than "
                    "max_jump_m plus this rate times the time since is refused")
    tracker_template_px: int = Field(48, ge=16, le=400, description="CSRT template size")
    tracker_scales: int = Field(5, ge=1, le=65, description="CSRT number of scales")
    tracker_admm_iterations: int = Field(
        2, ge=1, le=20, description="CSRT filter-learning (ADMM) iterations per frame (OpenCV's default: 4)"
    )
    tracker_width_px: int = Field(
        320, ge=16, le=1920, description="CSRT sees the frame enlarged by a whole factor to at least this width"
    )
    tracker_color_names: bool = Field(False, description="CSRT colour-names features (HOG and grey always on)")
    mlp_precision: MlpPrecision = Field(
        "int4", description="the MLP's weights at inference: fp32, int8 (dynamic quantisation), or int4 first "
        "layer and int8 others (agents/perception/bearing.py)"
    )
    concurrent_tracker: bool = Field(
        False, description="the CSRT step on a second thread while the MLP runs (same results): pays when the "
        "robot process has a spare core, not with three processes on two cores"
    )


class SimConfig(_Model):
    """Fixed-step simulation."""

    dt_s: float = Field(1.0 / 30.0, gt=0.0, le=0.5)


class BusConfig(_Model):
    """Zenoh transport of the distributed runtime (common/bus.py).

    With listen and connect both empty the processes meet on one loopback hub: the simulator
    listens on `hub` and routes, every other process connects to it (robots hold no links to
    each other). Multicast scouting is off unless asked for, so runs on one machine never find
    each other by accident.
    """

    mode: Literal["hub", "client"] = Field(
        "hub", description="hub: the simulator's session routes and every other process connects to it; "
        "client: every process connects to a separate Zenoh router")
    hub: str = Field("tcp/127.0.0.1:7447", min_length=5, description="default meeting endpoint")
    listen: tuple[str, ...] = Field(
        (), description="the simulator's listen endpoints in hub mode, e.g. tcp/0.0.0.0:7447")
    connect: tuple[str, ...] = Field((), description="endpoints the other processes connect to (the hub or the router)")
    multicast_scouting: bool = False

    @field_validator("hub", "listen", "connect")
    @classmethod
    def _endpoints(cls, v: str | tuple[str, ...]) -> str | tuple[str, ...]:
        for e in (v,) if isinstance(v, str) else v:
            m = _ENDPOINT.match(e)
            if m is None or int(m.group(3)) > 65535:
                raise ValueError(f"bad endpoint {e!r}: expected PROTOCOL/HOST:PORT, e.g. tcp/10.0.0.1:7447")
        return v
    run: str = Field("default", pattern=r"^[A-Za-z0-9_\-]{1,64}$", description="key prefix fovguard/<run>/...")
    lease_ms: int = Field(1000, ge=200, le=60000, description="Zenoh lease: a silent peer is dropped after it")


class RuntimeConfig(_Model):
    """Clocks and rates of the simulator and robot processes (sim/node.py, agents/node.py)."""

    clock: Literal["realtime", "lockstep"] = Field(
        "realtime", description="realtime: paced to the wall clock; lockstep: each camera tick waits for every command"
    )
    odom_rate_hz: float = Field(30.0, gt=0.0, le=1000.0)
    cmd_timeout_s: float = Field(0.3, gt=0.0, le=10.0, description="a robot whose last command is older stops")
    lockstep_timeout_s: float = Field(2.0, gt=0.0, le=60.0, description="longest wait for one tick's commands")
    start_timeout_s: float = Field(60.0, gt=0.0, le=600.0, description="longest wait for every robot process")
    peer_lost_s: float = Field(
        30.0, gt=0.0, le=3600.0,
        description="a robot that hears nothing from its simulator (or its leader) this long exits non-zero; "
        "shorter silences (a network cut) are ridden out",
    )
    stamp_lead_s: float = Field(
        1.0, gt=0.0, le=60.0, description="a stamp further ahead of the simulator's clock than this (plus the "
        "wall time since) is implausible: dropped and counted",
    )
    camera_robots: Literal["followers", "all"] = Field(
        "followers", description="whose cameras are rendered: robot 0 has no leader to look at"
    )
    rerun_image_every: int = Field(3, ge=1, le=1000, description="log every k-th camera image to Rerun")
    cpu_latency_us: int = Field(
        0, ge=-1, le=2_000_000_000,
        description="PM QoS CPU wake-up latency [us] each process requests on the real-time clock "
        "(deploy.cpu_latency; 0 = idle CPUs poll, -1 = no request)",
    )


class SecurityConfig(_Model):
    """Mutual TLS and access control of the distributed runtime (common/security.py, docs/security.md).

    A process starts with the identity of its role in `keys` (made by `fovguard keys`), or without
    any security only when `insecure` is set; `fovguard launch` makes a throwaway set when neither is given.
    """

    keys: str | None = Field(None, min_length=1, description="directory of ca.crt and <role>.crt/.key")
    insecure: bool = Field(False, description="plain TCP, no identities, no access control")
    truth_to_robots: bool = Field(
        False, description="the simulator lets robots read ground truth (oracle estimators only)"
    )

    @model_validator(mode="after")
    def _one_choice(self) -> "SecurityConfig":
        if self.insecure and self.keys is not None:
            raise ValueError("keys and insecure exclude each other")
        return self


class RunConfig(_Model):
    """The run itself: its world, its chain, what each follower runs and for how long. With it a run's
    config.toml describes the run completely: `fovguard sim` and `fovguard agent --id I` need nothing else."""

    env: World = Field("oval", description="the world: oval (daylight race track, the training world) or outdoor "
                       "(a street at night, never trained on)")
    robots: int = Field(3, ge=2, le=MAX_ROBOTS, description="chain length, leader included: robot i follows robot i-1")
    controller: Controller = Field("cbf", description="cbf: the formation controller through the CBF-QP safety "
                                   "filter; baseline: the formation controller alone")
    estimator: Estimator = Field("learned", description="learned: the camera only (bearing MLP, double box); "
                                 "oracle: ground truth with estimator.noise_*, for experiments")
    model: str = Field("models/oval.pt", min_length=1, description="the bearing MLP of the learned estimator "
                       "(`make models/oval.pt` makes the default)")
    duration_s: float | None = Field(None, gt=0.0, le=86400.0, description="simulated seconds (default: the stage "
                                     "schedule's length)")
    camera_seed: int = Field(0, ge=0, le=2**32 - 1, description="seed of the simulator's camera noise")


class FovguardConfig(_Model):
    """The whole configuration, one section a subsystem; a section a file leaves out keeps its defaults."""

    run: RunConfig
    camera: CameraConfig
    controller: ControllerConfig
    cbf: CBFConfig
    actuator: ActuatorConfig
    scenario: ScenarioConfig
    link: LinkConfig
    estimator: EstimatorConfig
    perception: PerceptionConfig
    sim: SimConfig
    bus: BusConfig
    runtime: RuntimeConfig
    security: SecurityConfig

    @model_validator(mode="before")
    @classmethod
    def _default_sections(cls, data: object) -> object:
        """Every section not given is its model's defaults (one rule for all sections, not one default each)."""
        if isinstance(data, dict):
            return {name: {} for name in cls.model_fields} | data
        return data

    @property
    def duration_s(self) -> float:
        """The run's simulated length [s]: run.duration_s, or the stage schedule's."""
        return self.run.duration_s if self.run.duration_s is not None else self.scenario.duration_s

    @model_validator(mode="after")
    def _consistent(self) -> "FovguardConfig":
        psi = self.camera.psi_max_rad
        if self.cbf.margin_rad >= psi:
            raise ValueError(f"cbf.margin_rad ({self.cbf.margin_rad}) must be below psi_max ({psi:.4f})")
        if self.scenario.initial_spacing_m <= self.camera.depth_min_m + self.cbf.margin_m:
            raise ValueError("scenario.initial_spacing_m must exceed camera.depth_min_m + cbf.margin_m")
        return self


def validation_line(err: ValidationError) -> str:
    """A pydantic error as one line: the first error's location, message and input, and how many more."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "config"
    extra = f" (got {first['input']!r})" if "input" in first and not isinstance(first["input"], dict) else ""
    more = f"; {err.error_count() - 1} more error(s)" if err.error_count() > 1 else ""
    return f"{loc}: {first['msg']}{extra}{more}"


def config_from_dict(data: dict) -> FovguardConfig:
    """Validate a nested dict (as from TOML); raises ConfigError with a one-line reason."""
    try:
        return FovguardConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"invalid config: {validation_line(err)}") from None


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> FovguardConfig:
    """Load a TOML file (or the defaults when path is None), then apply nested overrides."""
    data: dict = {}
    if path is not None:
        p = Path(path)
        text = read_text(p, "config file", ConfigError, "valid TOML")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"config file {p} is not valid TOML: {err}") from None
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return config_from_dict(data)


def dump_config(cfg: FovguardConfig) -> str:
    """cfg as a TOML file that load_config reads back to an equal configuration (unset values left out)."""
    lines: list[str] = []

    def value(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)  # floats round-trip; inf and nan are TOML too
        if isinstance(v, str):
            return json.dumps(v)  # a TOML basic string
        return "[" + ", ".join(value(x) for x in v) + "]"

    def table(name: str, data: dict) -> None:
        scalars = {k: v for k, v in data.items() if v is not None and not isinstance(v, dict)
                   and not (isinstance(v, (list, tuple)) and v and isinstance(v[0], dict))}
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in data.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)
            elif k not in scalars and v is not None:
                for item in v:
                    lines.append(f"[[{name}.{k}]]")
                    lines.extend(f"{ik} = {value(iv)}" for ik, iv in item.items() if iv is not None)

    for name, section in cfg.model_dump().items():
        table(name, section)
    return "\n".join(lines) + "\n"

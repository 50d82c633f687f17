"""Where fixed margins fail: lockstep chains with the learned estimator under no margin, the fixed margins and
conformal margins at two alphas, in the default setting and in harder ones (`fovguard margins`, and a
section of `fovguard report`).

A search first runs each candidate setting (outdoor night, a longer set distance, camera noise, a narrower
FOV, a faster leader, and outdoor with distance and noise together) with no margin and with the fixed
margins, one seed; the candidates where either lets the true leader out of view are kept. Those and the
default setting then run with every margin over the plan's seeds. A lockstep run with the learned
estimator is deterministic, so a seed k moves the chain's start k * START_STEP_M back along the route
(other scenery in view when stage 2 asks for the side position) and seeds the camera noise and the links.
Conformal runs use calibrations made here with calibrate's functions for the setting's world and camera
(one rendering per world and camera gives both alphas), reused when present and valid.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fovguard.common.calibration import CalibrationError, load_checked
from fovguard.common.config import ConfigError, FovguardConfig, dump_config, load_config
from fovguard.deploy.experiments.arguments import CALIBRATION_SEED, DRIVE_FRAMES
from fovguard.deploy.experiments.executor import Executor
from fovguard.deploy.experiments.runs import launch_runs
from fovguard.deploy.processes import CLI

ALPHAS = (0.05, 0.2)
MARGINS = ("none", "fixed", *(f"conformal {a:g}" for a in ALPHAS))
START_STEP_M = 0.5  # seed k starts the chain k * START_STEP_M [m] further back along the route
MIN_SCORES = 50  # calibrate's default: a bin with fewer scores is pooled
CAL_DRIVES = 120  # per calibration: the experiment calibrates every world and camera it runs (both scenes: about 160 s)
NOISE = (("camera.rgb_noise_std", 20.0), ("camera.depth_noise_std_m", 0.05))


@dataclass(frozen=True)
class Setting:
    """A world and config overrides (dotted keys); L_d_m [m] replaces every stage's set distance."""

    name: str
    what: str
    env: str = "oval"
    sets: tuple[tuple[str, object], ...] = ()
    L_d_m: float | None = None

    @property
    def calibration_key(self) -> str:
        """Settings that render the same images share a calibration: the world, and the setting when it
        changes the camera."""
        return self.env if not any(k.startswith("camera.") for k, _ in self.sets) else f"{self.env}-{self.name}"


DEFAULT = Setting("default", "oval track, default configuration")
CANDIDATES = (
    Setting("outdoor", "outdoor night", env="outdoor"),
    Setting("far", "set distance 3 m (1.5)", L_d_m=3.0),
    Setting("noisy", "camera noise: RGB std 20 of 255, depth std 0.05 m", sets=NOISE),
    Setting("narrow", "FOV 50 deg (60)", sets=(("camera.hfov_rad", math.radians(50.0)),)),
    Setting("fast", "leader speed 0.6 m/s (0.3)", sets=(("scenario.leader_speed_mps", 0.6),)),
    Setting("outdoor-far-noisy", "outdoor night, 3 m, camera noise", env="outdoor", sets=NOISE, L_d_m=3.0),
)


@dataclass(frozen=True)
class MarginsPlan:
    """What runs: stage lengths scaled by stage_scale, seeds, whether the search runs (else `settings` as
    given), robots per chain, calibration drives x frames per world."""

    stage_scale: float
    seeds: tuple[int, ...]
    search: bool
    settings: tuple[Setting, ...]
    robots: int
    cal_drives: int
    cal_frames: int

    @classmethod
    def make(cls, quick: bool) -> "MarginsPlan":
        if quick:  # 1 setting x 4 margins x 1 seed, 21 s stages
            return cls(0.3, (0,), False, (CANDIDATES[0],), 3, cal_drives=2, cal_frames=450)
        return cls(1.0, (0, 1, 2), True, (DEFAULT,), 3, cal_drives=CAL_DRIVES, cal_frames=DRIVE_FRAMES)


def setting_config(setting: Setting, seed: int, plan: MarginsPlan, base: str | None,
                   extra: dict | None = None) -> FovguardConfig:
    """The config of a setting's run with `seed`: the base file, the setting's overrides, the stages scaled,
    the start moved back seed * START_STEP_M (common.mission.initial_chain's start), link.seed = seed, extra."""
    cfg0 = load_config(base)
    sc = cfg0.scenario
    stages = [{"duration_s": plan.stage_scale * s.duration_s, "L_d_m": setting.L_d_m or s.L_d_m,
               "alpha_d_rad": s.alpha_d_rad} for s in sc.stages]
    start = min((plan.robots - 1) * (sc.initial_spacing_m + cfg0.controller.d_m),
                sc.leader_start_max_m, sc.route_straight_m) - seed * START_STEP_M
    return load_config(base, {**dict(setting.sets), "scenario.stages": stages, "link.seed": seed,
                              "scenario.leader_start_max_m": max(start, 0.0), **(extra or {})})


def margin_overrides(margin: str, calibrations: dict[float, str]) -> dict:
    """The cbf overrides of one margin: none (0 rad, 0 m; the leader's half-width stays), fixed (the
    configured ones), conformal A (the calibration at alpha A)."""
    if margin == "none":
        return {"cbf.margin_rad": 0.0, "cbf.margin_m": 0.0}
    if margin == "fixed":
        return {}
    return {"cbf.margin": "conformal", "cbf.calibration": calibrations[float(margin.split()[1])]}


def run_row(metrics: dict) -> dict:
    """A run's figures over its pairs: violation steps (sum), smallest true bearing barrier [rad] and range
    barrier [m], stage-2 RMSE of alpha [rad] and L [m] (pair mean), filter-active share (pair mean)."""
    pairs = metrics["pairs"]

    def smallest(ks: tuple[int, int]) -> float | None:
        vals = [p["min_h"][k] for p in pairs for k in ks if p["min_h"][k] is not None]
        return min(vals) if vals else None

    def stage2(key: str) -> float | None:
        vals = [p["stages"][1][key] for p in pairs if len(p["stages"]) > 1 and p["stages"][1]
                and p["stages"][1][key] is not None]
        return float(np.mean(vals)) if vals else None

    return {"violation_steps": sum(p["fov_violation_steps"] for p in pairs), "min_h_phi_rad": smallest((2, 3)),
            "min_h_L_m": smallest((0, 1)), "stage2_rmse_alpha_rad": stage2("rmse_alpha_rad"),
            "stage2_rmse_L_m": stage2("rmse_L_m"),
            "filter_active": float(np.mean([p["filter_active_fraction"] for p in pairs]))}


class Experiment:
    """The runs and calibrations of one margins experiment in `out` (runs/, configs/, calibrations/)."""

    def __init__(self, out: Path, model: Path, plan: MarginsPlan, reuse: bool, config: str | None,
                 executor: Executor | None = None) -> None:
        self.out, self.model, self.plan, self.reuse, self.config = out, model, plan, reuse, config
        self.executor = executor  # where the runs and the calibrations' drives run (None: this host)
        self.log: list[str] = []
        self.cal_wall_s = 0.0
        self.cals: dict[str, dict[float, str]] = {}  # calibration key -> {alpha: file}
        for sub in ("runs", "configs", "calibrations"):
            (out / sub).mkdir(parents=True, exist_ok=True)

    def refusal(self, setting: Setting) -> str | None:
        """Why the model cannot run in a setting (its camera differs from the model's), or None."""
        from fovguard.agents.perception.model_io import load_model, settings_from_config

        try:
            load_model(self.model, settings_from_config(setting_config(setting, 0, self.plan, self.config)))
        except ConfigError as err:
            return str(err)
        return None

    def calibrations(self, setting: Setting) -> dict[float, str]:
        """{alpha: calibration file} for the setting's world and camera: made with calibrate's functions
        (one rendering for both alphas) unless valid files for this model and camera are present."""
        key = setting.calibration_key
        if key in self.cals:
            return self.cals[key]
        cfg = setting_config(setting, 0, self.plan, self.config)
        paths = {a: self.out / "calibrations" / f"{key}-alpha{a:g}.cal.json" for a in ALPHAS}
        try:
            for p in paths.values():
                load_checked(p, cfg, self.model)
        except CalibrationError:
            from fovguard.deploy.experiments.calibrate import calibration_from_scores, render_scores

            t0 = time.monotonic()
            seeds = tuple(range(CALIBRATION_SEED, CALIBRATION_SEED + self.plan.cal_drives))
            print(f"[margins] calibrating {key}: {len(seeds)} drives of {self.plan.cal_frames} frames", flush=True)
            scores = render_scores(self.model, [setting.env], seeds, self.plan.cal_frames, cfg, progress=False,
                                   executor=self.executor)
            for a, p in paths.items():
                cal = calibration_from_scores(self.model, scores, seeds, self.plan.cal_frames, a, MIN_SCORES, cfg)
                p.write_text(cal.model_dump_json(indent=1) + "\n")
            self.cal_wall_s += time.monotonic() - t0
        self.cals[key] = {a: str(p) for a, p in paths.items()}
        return self.cals[key]

    def runs(self, points: list[tuple[Setting, str, int]]) -> list[dict]:
        """One lockstep launch per (setting, margin, seed), all on the executor at once (reused with --reuse when
        complete); their run_rows in order."""
        todo = []
        for setting, margin, seed in points:
            name = f"{setting.name}-{margin.replace(' ', '')}-s{seed}"
            extra = margin_overrides(margin, self.calibrations(setting) if margin.startswith("conformal") else {})
            cfg = setting_config(setting, seed, self.plan, self.config, extra)
            config = self.out / "configs" / f"{name}.toml"
            config.write_text(dump_config(cfg))
            cmd = [*CLI, "launch", "--robots", str(self.plan.robots), "--env", setting.env,
                   "--estimator", "learned", "--model", str(self.model), "--lockstep", "--camera-seed", str(seed),
                   "--no-rrd", "--config", str(config)]
            if cfg.cbf.calibration is not None:  # named as an option too, so that the file reaches the worker
                cmd += ["--calibration", cfg.cbf.calibration]
            self.log.append(" ".join(["fovguard", *cmd[3:], "--out", str(self.out / "runs" / name)]))
            todo.append((name, cmd, self.out / "runs" / name))
        return [run_row(r.metrics) for r in launch_runs(todo, self.reuse, self.executor)]


def run_experiment(out: Path, model: Path, quick: bool, reuse: bool = False, config: str | None = None,
                   executor: Executor | None = None) -> dict:
    """The search (full plan only), then every kept setting x MARGINS x seeds, each phase's runs at once on the
    executor; writes out/margins.json, margins.png and margins.md and returns the JSON document."""
    plan = MarginsPlan.make(quick)
    exp = Experiment(out, model, plan, reuse, config, executor)
    t0 = time.monotonic()
    search, settings = [], list(plan.settings)
    if plan.search:
        runnable = []
        for s in CANDIDATES:
            why = exp.refusal(s)
            if why:
                search.append({"setting": s.name, "what": s.what, "ran": False, "reason": why})
            else:
                runnable.append(s)
        rows = iter(exp.runs([(s, m, plan.seeds[0]) for s in runnable for m in ("none", "fixed")]))
        for s in runnable:
            viol = {m: next(rows)["violation_steps"] for m in ("none", "fixed")}
            search.append({"setting": s.name, "what": s.what, "ran": True, "violation_steps": viol})
            if any(viol.values()):
                settings.append(s)
        order = [c.name for c in CANDIDATES]
        search.sort(key=lambda r: order.index(r["setting"]))
    points = [(s, m, k) for s in settings for m in MARGINS for k in plan.seeds]
    results = [{"setting": s.name, "what": s.what, "env": s.env, "margin": m, "seed": k, **row}
               for (s, m, k), row in zip(points, exp.runs(points))]
    doc = {"quick": quick, "model": str(model), "robots": plan.robots, "seeds": list(plan.seeds),
           "stage_scale": plan.stage_scale, "start_step_m": START_STEP_M, "search": search, "runs": results,
           "calibrations": exp.cals, "calibration_wall_s": round(exp.cal_wall_s, 1),
           "wall_s": round(time.monotonic() - t0, 1), "commands": exp.log}
    (out / "margins.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    plot_margins(results, [s.name for s in settings], out / "margins.png")
    (out / "margins.md").write_text("\n".join(margins_lines(doc, "margins.png")) + "\n")
    return doc


def summary(results: list[dict], setting: str, margin: str) -> dict:
    """One table cell group over seeds: violation steps per seed, smallest barriers, mean stage-2 errors and
    filter-active share."""
    rs = [r for r in results if r["setting"] == setting and r["margin"] == margin]

    def low(k: str) -> float | None:
        vals = [r[k] for r in rs if r[k] is not None]
        return min(vals) if vals else None

    def mean(k: str) -> float | None:
        vals = [r[k] for r in rs if r[k] is not None]
        return float(np.mean(vals)) if vals else None

    return {"violations": [r["violation_steps"] for r in rs], "min_h_phi_rad": low("min_h_phi_rad"),
            "min_h_L_m": low("min_h_L_m"), "stage2_rmse_alpha_rad": mean("stage2_rmse_alpha_rad"),
            "stage2_rmse_L_m": mean("stage2_rmse_L_m"), "filter_active": mean("filter_active")}


def _f(x: float | None, fmt: str) -> str:
    return "n/a" if x is None else format(x, fmt)


def margins_lines(doc: dict, png: str) -> list[str]:
    """The experiment as markdown: the search, the table, the figure and the wall time."""
    md = []
    if doc["search"]:
        md += ["Search (seed 0, violation steps of the true leader over both pairs):", "",
               "| candidate | no margin | fixed | kept |", "| --- | --- | --- | --- |"]
        for s in doc["search"]:
            if s["ran"]:
                v = s["violation_steps"]
                md.append(f"| {s['what']} | {v['none']} | {v['fixed']} | {'yes' if any(v.values()) else 'no'} |")
            else:
                md.append(f"| {s['what']} | not run: {s['reason']} | | no |")
        if not any(s["ran"] and any(s["violation_steps"].values()) for s in doc["search"]):
            md.append("\nNo candidate setting let the true leader out of view with no margin or the fixed margins.")
        md.append("")
    settings = list(dict.fromkeys(r["setting"] for r in doc["runs"]))
    md += [f"![margins]({png})", "",
           f"{doc['robots']} robots, lockstep, learned estimator, seeds {doc['seeds']} (seed k: start "
           f"{doc['start_step_m']:g} k m further back, camera noise and links seeded k), stages x{doc['stage_scale']:g}"
           + (" (--quick)" if doc["quick"] else "") + ". Violation steps: steps with the true leader out of view, "
           "both pairs, per seed; smallest true barriers over pairs and seeds; stage-2 RMSE and filter-active "
           "share: pair and seed means.", "",
           "| setting | margin | violation steps | min h_phi [deg] | min h_L [m] | stage-2 RMSE alpha [deg] | "
           "stage-2 RMSE L [m] | filter active |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    what = {r["setting"]: r["what"] for r in doc["runs"]}
    for s in settings:
        for m in MARGINS:
            c = summary(doc["runs"], s, m)
            deg = None if c["min_h_phi_rad"] is None else math.degrees(c["min_h_phi_rad"])
            a2 = None if c["stage2_rmse_alpha_rad"] is None else math.degrees(c["stage2_rmse_alpha_rad"])
            md.append(f"| {what[s]} | {m} | {' / '.join(map(str, c['violations']))} | {_f(deg, '.2f')} | "
                      f"{_f(c['min_h_L_m'], '.3f')} | {_f(a2, '.2f')} | {_f(c['stage2_rmse_L_m'], '.3f')} | "
                      f"{_f(c['filter_active'], '.2f')} |")
    md += ["", f"Wall time {doc['wall_s'] / 60:.1f} min ({doc['calibration_wall_s'] / 60:.1f} min of it calibrating: "
           f"{', '.join(doc['calibrations']) or 'none'}; calibrations in calibrations/, reused when valid)."]
    return md


def plot_margins(results: list[dict], settings: list[str], path: Path) -> None:
    """Four panels over the settings, one bar per margin: violation steps (all seeds), smallest true bearing
    barrier [deg], stage-2 RMSE of alpha [deg], filter-active share."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("violation steps (sum over seeds)", lambda c: float(sum(c["violations"]))),
              ("smallest true bearing barrier [deg]", lambda c: _deg(c["min_h_phi_rad"])),
              ("stage-2 RMSE alpha [deg]", lambda c: _deg(c["stage2_rmse_alpha_rad"])),
              ("filter-active share", lambda c: c["filter_active"] if c["filter_active"] is not None else math.nan))
    fig, axes = plt.subplots(1, 4, figsize=(4.2 * 4, 4.2))
    x = np.arange(len(settings))
    w = 0.8 / len(MARGINS)
    for ax, (title, value) in zip(axes, panels):
        top = 0.0
        for k, m in enumerate(MARGINS):
            vals = [value(summary(results, s, m)) for s in settings]
            bars = ax.bar(x + (k - (len(MARGINS) - 1) / 2) * w, vals, w, label=m)
            ax.bar_label(bars, fmt="%.3g", fontsize=6)
            top = max([top, *(v for v in vals if math.isfinite(v))])
        if title.startswith("violation"):  # all zero is the answer wanted: show the axis from 0 to at least 1
            ax.set_ylim(0.0, 1.15 * max(top, 1.0))
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(x, settings, rotation=20, fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _deg(x: float | None) -> float:
    return math.nan if x is None else math.degrees(x)

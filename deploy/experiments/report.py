"""`fovguard report`: the paper's experiments over the real multi-process system, one report.

Every run goes through `fovguard launch` (lockstep, learned estimator unless stated), so the
report measures what a user would run. Each run keeps its own directory with metrics.json,
record.npz, pairs.png and run.rrd; the report adds comparison figures and DIR/report.md.
"""

from __future__ import annotations

import json
import math
import platform
import shlex
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

from fovguard.deploy.processes import CLI

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fovguard.common.config import ConfigError, FovguardConfig, load_config  # noqa: E402
from fovguard.deploy.experiments.executor import Executor  # noqa: E402
from fovguard.deploy.experiments.runs import Run, launch_runs  # noqa: E402
from fovguard.deploy.experiments.text import number  # noqa: E402
from fovguard.sim.plots import plot_pairs  # noqa: E402


@dataclass(frozen=True)
class Plan:
    """What the report runs. quick: stages cut to stage_scale of the configured ones and
    reduced grids, for CI."""

    stage_scale: float
    drops: tuple[float, ...]
    latencies_ms: tuple[float, ...]
    chains: tuple[int, ...]
    drive_frames: int

    @classmethod
    def make(cls, quick: bool) -> "Plan":
        if quick:
            return cls(stage_scale=0.3, drops=(0.0, 0.3), latencies_ms=(0.0, 100.0), chains=(2, 4), drive_frames=150)
        return cls(stage_scale=1.0, drops=(0.0, 0.1, 0.2, 0.3, 0.5), latencies_ms=(0.0, 50.0, 100.0, 200.0),
                   chains=(2, 4, 6, 8, 10), drive_frames=900)


class Reporter:
    def __init__(self, out: Path, model: Path, plan: Plan, reuse: bool, config: str | None,
                 calibration: str | None = None, executor: Executor | None = None) -> None:
        self.out, self.model, self.plan, self.reuse = out, model, plan, reuse
        self.executor = executor  # where the runs run (None: this host, one at a time)
        self.calibration = calibration  # every run's conformal margins (None: the fixed ones)
        self.config_path = out / "scenario.toml"
        base = load_config(config)
        stages = [
            {"duration_s": plan.stage_scale * s.duration_s, "L_d_m": s.L_d_m, "alpha_d_rad": s.alpha_d_rad}
            for s in base.scenario.stages
        ]
        self.config_path.write_text(_toml({"scenario": {"stages": stages}}, config))
        self.cfg: FovguardConfig = load_config(self.config_path)
        self.duration = self.cfg.scenario.duration_s
        self.log: list[str] = []
        self.runs: dict[tuple, Run] = {}  # one run per distinct setting (run 1's CBF is also a link and a chain cell)
        self.aliases: dict[str, str] = {}  # name asked for -> the run of the same setting that answers it

    def launch(self, name: str, **setting) -> Run:
        """One `fovguard launch` run in DIR/runs/<name> (launch_all)."""
        return self.launch_all([(name, setting)])[0]

    def launch_all(self, asked: list[tuple[str, dict]]) -> list[Run]:
        """`fovguard launch` runs in DIR/runs/<name>, all at once on the executor; a setting (env, robots,
        controller, estimator, drop, latency_ms) already run in this report is not run again, and with --reuse a
        complete run on disk is read instead of rerun."""
        todo, keys = [], []
        for name, kw in asked:
            key = self.key(**kw)
            keys.append(key)
            if key in self.runs or any(k == key for k, _ in todo):
                self.aliases[name] = self.runs[key].name if key in self.runs else next(n for k, (n, *_) in todo
                                                                                       if k == key)
                continue
            todo.append((key, (name, self.command(name, *key), self.out / "runs" / name)))
        for (key, _), run in zip(todo, launch_runs([t for _, t in todo], self.reuse, self.executor)):
            self.runs[key] = run
        return [self.runs[k] for k in keys]

    @staticmethod
    def key(env="oval", robots=2, controller="cbf", estimator="learned", drop=0.0, latency_ms=0.0) -> tuple:
        return (env, robots, controller, estimator, float(drop), float(latency_ms))

    def command(self, name: str, env: str, robots: int, controller: str, estimator: str, drop: float,
                latency_ms: float) -> list[str]:
        """The run's `fovguard launch` command line (without --out), logged with its --out."""
        cmd = [*CLI, "launch", "--robots", str(robots), "--env", env,
               "--controller", controller, "--estimator", estimator, "--duration", f"{self.duration:g}",
               "--drop", f"{drop:g}", "--latency-ms", f"{latency_ms:g}", "--lockstep",
               "--config", str(self.config_path)]
        if estimator == "learned":
            cmd += ["--model", str(self.model)]
        if self.calibration:
            cmd += ["--calibration", self.calibration]
        self.log.append(shlex.join(["fovguard", *cmd[3:], "--out", str(self.out / "runs" / name)]))
        return cmd

    def compare(self, tag: str, env: str, robots: int) -> dict[str, Run]:
        kinds = ("cbf", "baseline")
        runs = self.launch_all([(f"{tag}-{c}", {"env": env, "robots": robots, "controller": c}) for c in kinds])
        return dict(zip(kinds, runs))


def _toml(doc: dict, base: str | None) -> str:
    """A TOML file: the base config's text (if any) with the scenario stages replaced."""
    lines = []
    if base:
        text = Path(base).read_text()
        if "[[scenario.stages]]" in text:
            raise ConfigError("--config must not set scenario.stages: the report sets the stage schedule")
        lines.append(text.rstrip())
    for st in doc["scenario"]["stages"]:
        lines.append("[[scenario.stages]]")
        lines.extend(f"{k} = {v!r}" for k, v in st.items())
    return "\n".join(lines) + "\n"


def _pair_rows(run: Run, pair: int) -> dict:
    p = run.metrics["pairs"][pair]
    st = p["stages"]
    return {
        "viol": p["fov_violation_steps"],
        "first": p.get("first_violation_s"),
        "L1": st[0]["settled_abs_L_m"], "a1": st[0]["settled_abs_alpha_rad"],
        "L3": st[2]["settled_abs_L_m"], "a3": st[2]["settled_abs_alpha_rad"],
        "act": [s["filter_active_fraction"] for s in st],
        "mae": p.get("bearing_mae_deg"), "dmae": p.get("distance_mae_m"),
    }


def _comparison_section(title: str, runs: dict[str, Run], pair: int, png: str) -> list[str]:
    c, b = _pair_rows(runs["cbf"], pair), _pair_rows(runs["baseline"], pair)
    return [
        f"### {title}", "", f"![{title}]({png})", "",
        "| controller | FOV violation steps | first violation [s] | stage 1 settled abs L err [m] / alpha err [deg] | "
        "stage 3 settled abs L err [m] / alpha err [deg] | filter active per stage | bearing MAE [deg] | "
        "distance MAE [m] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        *[
            f"| {name} | {r['viol']} | {number(r['first'], 2)} | {number(r['L1'])} / {number(_deg(r['a1']), 2)} | "
            f"{number(r['L3'])} / {number(_deg(r['a3']), 2)} | {' / '.join(f'{x:.2f}' for x in r['act'])} | "
            f"{number(r['mae'], 2)} | {number(r['dmae'])} |"
            for name, r in (("CBF-QP", c), ("baseline", b))
        ],
        "",
    ]


def _deg(x):
    return None if x is None else math.degrees(x)


def _heatmap(values: np.ndarray, drops, lats, title: str, fmt: str, out: Path, cmap: str, floor: float = 1e-9) -> None:
    """Heat map of values over (drop, latency); the colour scale spans [0, max(values, floor)]."""
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    top = max(float(np.nanmax(values)), floor) if np.isfinite(values).any() else 1.0
    im = ax.imshow(values, cmap=cmap, origin="lower", aspect="auto", vmin=0.0, vmax=top)
    ax.set_xticks(range(len(lats)), [f"{x:g}" for x in lats])
    ax.set_yticks(range(len(drops)), [f"{100 * x:g}" for x in drops])
    ax.set_xlabel("leader-state latency [ms]")
    ax.set_ylabel("leader-state drop [%]")
    for i in range(len(drops)):
        for j in range(len(lats)):
            ax.text(j, i, format(values[i, j], fmt), ha="center", va="center",
                    color="w" if values[i, j] > top / 2 else "k")
    fig.colorbar(im, ax=ax)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def make_report(out: Path, model: Path, quick: bool, reuse: bool = False, config: str | None = None,
                calibration: str | None = None, executor: Executor | None = None) -> Path:
    """Every experiment, its figures and DIR/report.md; calibration: conformal margins for every run; the runs
    of a section at once on the executor (None: this host, one at a time)."""
    if not model.is_file():
        raise ConfigError(f"model {model} not found: train one with `fovguard train` (make demo does)")
    out.mkdir(parents=True, exist_ok=True)
    plan = Plan.make(quick)
    rep = Reporter(out, model, plan, reuse, config, calibration, executor)
    cfg = rep.cfg
    t_start = time.monotonic()
    md = ["# fovguard: the paper's experiments, measured", ""]

    # 1-3: CBF vs baseline comparisons.
    oval2 = rep.compare("oval2", "oval", 2)
    plot_pairs({k: r.record for k, r in oval2.items()}, cfg, out / "fig_oval2.png", title="oval track, 2 robots")
    outdoor2 = rep.compare("outdoor2", "outdoor", 2)
    plot_pairs({k: r.record for k, r in outdoor2.items()}, cfg, out / "fig_outdoor2.png",
               title="outdoor night, 2 robots (model trained on the oval track only)")
    oval3 = rep.compare("oval3", "oval", 3)
    plot_pairs({k: r.record for k, r in oval3.items()}, cfg, out / "fig_oval3_pair2.png", pairs=[1],
               title="oval track, 3 robots, second pair")
    md += ["## 1-3. CBF-QP vs baseline", "",
           "Lockstep runs through `fovguard launch`, learned estimators (bearing MLP + double bounding box). "
           "Settled errors are mean absolute errors over the last 5 s of a stage.", ""]
    md += _comparison_section("1. Oval track, 2 robots", oval2, 0, "fig_oval2.png")
    md += _comparison_section("2. Outdoor night, 2 robots", outdoor2, 0, "fig_outdoor2.png")
    md += _comparison_section("3. Oval track, 3 robots, second pair", oval3, 1, "fig_oval3_pair2.png")
    mae_oval = oval2["cbf"].metrics["pairs"][0].get("bearing_mae_deg")
    mae_out = outdoor2["cbf"].metrics["pairs"][0].get("bearing_mae_deg")
    md += [f"Bearing MAE of the learned estimator in the CBF runs (from the runs' ground truth): "
           f"oval track {number(mae_oval, 2)} deg, outdoor night {number(mae_out, 2)} deg.", ""]

    # 4: temporal filter on one rendered drive.
    from fovguard.deploy.experiments.drive import filter_figure

    drive = filter_figure(str(model), cfg, "oval", plan.drive_frames, str(out / "fig_filter.png"))
    md += ["## 4. Temporal filter", "", "![filter](fig_filter.png)", "",
           f"Bearing MAE on one rendered oval drive of {plan.drive_frames} frames: raw MLP "
           f"{number(drive['phi_mae_raw_deg'], 2)} deg, filtered {number(drive['phi_mae_filtered_deg'], 2)} deg "
           f"(distance: raw {number(drive['L_mae_raw_m'])} m, filtered {number(drive['L_mae_filtered_m'])} m).", ""]

    # 5: leader-state drop and latency.
    drops, lats = plan.drops, plan.latencies_ms
    viol = np.zeros((len(drops), len(lats)))
    err = np.zeros_like(viol)
    stale = np.zeros_like(viol)
    cells = [(i, j) for i in range(len(drops)) for j in range(len(lats))]
    grid = rep.launch_all([(f"link-d{int(100 * drops[i])}-l{int(lats[j])}", {"drop": drops[i], "latency_ms": lats[j]})
                           for i, j in cells])
    for (i, j), r in zip(cells, grid):
        pr = r.metrics["pairs"][0]
        viol[i, j] = pr["fov_violation_steps"]
        err[i, j] = np.nanmean([s["rmse_L_m"] for s in pr["stages"]])
        modes = np.asarray(r.record["mode"])[:, 0]
        stale[i, j] = float(np.mean(np.isin(modes, ("stale_stop", "no_leader"))))
    _heatmap(viol, drops, lats, "FOV violation steps (CBF, 2 robots)", ".0f", out / "fig_link_violations.png", "Reds",
             floor=1.0)
    _heatmap(err, drops, lats, "mean per-stage RMSE of L [m] (CBF, 2 robots)", ".3f",
             out / "fig_link_error.png", "Blues")
    md += ["## 5. Leader-state drop and latency (CBF, oval track, 2 robots)", "",
           "![violations](fig_link_violations.png) ![error](fig_link_error.png)", "",
           "| drop | latency [ms] | FOV violation steps | mean RMSE L [m] "
           "| share of steps without fresh leader state (stopping) |",
           "| --- | --- | --- | --- | --- |"]
    for i, p in enumerate(drops):
        for j, lat in enumerate(lats):
            md.append(f"| {100 * p:g}% | {lat:g} | {viol[i, j]:.0f} | {err[i, j]:.3f} | {100 * stale[i, j]:.1f}% |")
    broken = [(p, lat) for i, p in enumerate(drops) for j, lat in enumerate(lats) if viol[i, j] > 0]
    md += ["", "No violations in any cell." if not broken else
           "Violations in: " + ", ".join(f"{100 * p:g}% / {lat:g} ms" for p, lat in broken) +
           f". The follower treats leader state older than {cfg.link.stale_after_s:g} s as stale and ramps to a "
           "stop; between messages it propagates the leader's heading with the last omega, so what breaks the "
           "filter's guarantee is the leader's command changing while its state is late or missing.", ""]

    # 6: chain length.
    rows = []
    for n in plan.chains:  # one at a time: the figure is the run's own wall time per simulated second
        r = rep.launch(f"chain-{n}", robots=n)
        rtf = r.metrics.get("realtime_factor") or math.nan
        wall_per_sim = 1.0 / rtf if rtf and rtf > 0 else math.nan
        steps = [p["fov_violation_steps"] for p in r.metrics["pairs"]]
        rows.append((n, wall_per_sim, wall_per_sim / n, steps[-1], sum(steps)))
    ns = np.array([r[0] for r in rows], float)
    ws = np.array([r[1] for r in rows], float)
    slope, icpt = np.polyfit(ns, ws, 1) if len(ns) >= 2 else (math.nan, math.nan)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    ax.plot(ns, ws, "o-", label="measured")
    sign = "-" if icpt < 0 else "+"
    ax.plot(ns, slope * ns + icpt, "k--", lw=1.0, label=f"linear fit: {slope:.3f} N {sign} {abs(icpt):.3f}")
    ax.set_xlabel("robots N")
    ax.set_xticks(ns)
    ax.set_ylabel("wall seconds per simulated second")
    ax.set_title("lockstep cost against chain length")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig_chain_cost.png", dpi=110)
    plt.close(fig)
    md += ["## 6. Chain length (lockstep, CBF, oval track)", "", "![cost](fig_chain_cost.png)", "",
           "| robots | wall s per sim s | wall s per sim s per robot | FOV violation steps, last pair | all pairs |",
           "| --- | --- | --- | --- | --- |",
           *[f"| {n} | {w:.3f} | {wr:.3f} | {v} | {va} |" for n, w, wr, v, va in rows], "",
           "Wall time per simulated second is read off each run's real-time factor; runs that shared the "
           "machine with other work read higher.", ""]

    # 7: faults of the distributed runtime.
    md += faults_section(out, quick)

    # 8: where fixed margins fail (long: not in --quick, which CI runs; `fovguard margins --quick` alone).
    md += margins_section(out, model, quick, reuse, config, executor)

    # Provenance.
    elapsed = time.monotonic() - t_start
    md += ["## Machine and command", "",
           f"- machine: {platform.machine()}, {platform.processor() or 'unknown CPU'}, "
           f"{_cores()} cores, Python {platform.python_version()}, {platform.platform()}",
           f"- total wall time: {elapsed / 60:.1f} min; "
           f"stages {', '.join(f'{st.duration_s:g}' for st in rep.cfg.scenario.stages)} s"
           + (" (--quick)" if quick else ""),
           f"- safety margins: {f'conformal, {calibration}' if calibration else 'fixed (cbf.margin_rad, margin_m)'}",
           f"- regenerate: `fovguard report --out {out}{' --quick' if quick else ''} --model {model}"
           f"{f' --calibration {calibration}' if calibration else ''}`",
           "", "Runs (each with metrics.json, record.npz, pairs.png, run.rrd under runs/):", "",
           *[f"- `{c}`" for c in rep.log], "",
           *[f"`{a}` has the setting of `{r}` and is that run (runs/{r})." for a, r in rep.aliases.items()], ""]
    path = out / "report.md"
    path.write_text("\n".join(md))
    summary = {"oval2": oval2, "outdoor2": outdoor2, "oval3": oval3}
    (out / "summary.json").write_text(json.dumps({
        "quick": quick,
        "cbf_violations": {k: [p["fov_violation_steps"] for p in v["cbf"].metrics["pairs"]]
                           for k, v in summary.items()},
        "baseline_violations": {k: [p["fov_violation_steps"] for p in v["baseline"].metrics["pairs"]]
                                for k, v in summary.items()},
        "bearing_mae_deg": {"oval": mae_oval, "outdoor": mae_out},
        "link_violations": viol.tolist(), "drops": list(drops), "latencies_ms": list(lats),
        "chain": [{"robots": n, "wall_per_sim_s": w, "per_robot": wr, "last_pair_violations": v,
                   "all_pairs_violations": va} for n, w, wr, v, va in rows],
        "filter": drive,
    }, indent=2))
    return path


def faults_section(out: Path, quick: bool) -> list[str]:
    """Section 7: the fault campaign (deploy/faults.py) in out/faults, or why it could not run here."""
    from fovguard.deploy.experiments.faults.campaign import run_campaign
    from fovguard.deploy.experiments.faults.table import faults_table
    from fovguard.deploy.netns import Hosts

    md = ["## 7. Faults (3 robots in network namespaces, real time, oracle estimator)", ""]
    why = Hosts.available()
    if why:
        return md + [f"Not run on this machine: {why}. `fovguard faults --out DIR` runs the campaign alone.", ""]
    results = run_campaign(out / "faults", quick, progress=lambda line: print(f"report: {line}", flush=True))
    return md + ["![faults](faults/faults.png)", "", faults_table(results),
                 "Gaps are wall-clock gaps between consecutive ticks of the simulator and between consecutive "
                 "answers of each robot the fault did not touch, seen from the simulator's host, from the fault's "
                 "start to the run's end; the run without a fault ('none') shows this machine's own noise. A cut "
                 "robot resumes when it answers a frame published after its link came back; a "
                 "restarted one when it answers at all (this includes the process's start-up), and its follower "
                 "when it tracks again after that. A killed simulator is noticed by every robot after "
                 "runtime.peer_lost_s (5 s here, 3 s with --quick): they exit 1 with one line. Per-run records in "
                 "faults/runs/.", ""]


def margins_section(out: Path, model: Path, quick: bool, reuse: bool, config: str | None,
                    executor: Executor | None = None) -> list[str]:
    """Section 8: the margins experiment (deploy/margins.py) in out/margins; with --quick only the command."""
    md = ["## 8. Where fixed margins fail (lockstep, learned estimator, 3 robots)", ""]
    if quick:
        return md + ["Not run with --quick (the small version alone takes minutes): "
                     "`fovguard margins --out DIR --quick`; the full one: `fovguard margins --out DIR`.", ""]
    from fovguard.deploy.experiments.margins import margins_lines, run_experiment

    doc = run_experiment(out / "margins", model, False, reuse, config, executor)
    return md + margins_lines(doc, "margins/margins.png") + [""]


def _cores() -> int:
    import os

    return os.cpu_count() or 0

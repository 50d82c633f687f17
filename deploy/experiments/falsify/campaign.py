"""A falsification campaign (`fovguard falsify`): each strategy searches the space for the lowest robustness, for
each controller, at the same budget, side by side; the worst cases are written as configs that replay.

Strategies are Optuna samplers driven through ask and tell, each seeded: uniform (RandomSampler, the
reference), tpe (TPESampler, constant liar for batches) and cmaes (CmaEsSampler). Each round asks every
(controller, strategy) for `batch` points, runs all of them as one map on the executor, and tells each its
trial's robustness in order; the batch is the space's, not the executor's, so the same space, budget and seed
give the same trials, results and summary.json on one process, a local pool or a Ray cluster. Trial k of
every strategy and controller draws its noise (links, error model) from seed k, so the strategies differ only
in the points they choose.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from fovguard.common.calibration import file_sha256
from fovguard.common.config import ConfigError, FovguardConfig, dump_config, load_config
from fovguard.common.step import FOLLOWING
from fovguard.deploy.experiments.executor import EXTRA, Asset, Executor
from fovguard.deploy.experiments.falsify.space import Space, flatten
from fovguard.deploy.experiments.falsify.trial import Shared, TrialSpec, run_trial, trial_seeds

CASE_CONFIG, CASE_FILE, CASE_CALIBRATION = "config.toml", "case.json", "calibration.json"


@dataclass(frozen=True)
class Campaign:
    """What one campaign runs: the space (and its text and name), the budget per (controller, strategy), the
    fidelity, the calibration and model files (None: not needed), and how many worst cases to confirm rendered."""

    space: Space
    space_text: str
    space_name: str
    budget: int
    fidelity: str
    calibration: str | None
    model: str | None
    confirm: int = 0


def sampler(strategy: str, seed: int):
    """The Optuna sampler of a strategy, seeded."""
    import optuna

    if strategy == "uniform":
        return optuna.samplers.RandomSampler(seed=seed)
    if strategy == "tpe":
        return optuna.samplers.TPESampler(seed=seed, constant_liar=True)
    return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)


def distributions(space: Space) -> dict:
    """Optuna's distribution of each parameter."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution

    return {p.key: FloatDistribution(p.range[0], p.range[1], log=p.log) if p.range is not None
            else CategoricalDistribution(p.choices) for p in space.param}


def trial_config(c: Campaign, controller: str, fidelity: str, values: dict, seed: int) -> tuple[FovguardConfig, dict]:
    """(the trial's validated config, its error-model settings): [base], the point, the controller, the fidelity's
    estimator and clock, the seeds."""
    over, error = c.space.overrides(values, c.calibration)
    over.update(trial_seeds(seed))
    over["run.controller"] = controller
    if fidelity == "rendered":
        over.update({"run.estimator": "learned", "run.model": c.model, "runtime.clock": "lockstep"})
    else:
        over["run.estimator"] = "oracle"
    return load_config(None, over), error


def spec_of(c: Campaign, name: str, controller: str, fidelity: str, values: dict, seed: int) -> TrialSpec:
    cfg, error = trial_config(c, controller, fidelity, values, seed)
    return TrialSpec(name, fidelity, cfg.model_dump(mode="json"), error, seed)


def check_campaign(c: Campaign) -> None:
    """ConfigError (one line) before any trial: the optimiser installed, the files each fidelity and margin
    needs, the model and the calibration refusing nothing of the base config."""
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise ConfigError(f"fovguard falsify needs optuna: {EXTRA}") from None
    needs_cal = c.fidelity == "kinematic" or any(p.key == "margin" and "conformal" in p.choices for p in c.space.param)
    if needs_cal and c.calibration is None:
        raise ConfigError("this campaign needs --calibration PATH (from `fovguard calibrate`): the kinematic "
                          "fidelity's error model and conformal margins are drawn from it")
    rendered = c.fidelity == "rendered" or c.confirm > 0
    if rendered and (c.model is None or not Path(c.model).is_file()):
        raise ConfigError(f"model {c.model} not found: the rendered fidelity runs the learned estimator "
                          "(train one with `fovguard train`; make demo does)")
    base = c.space.base_config()
    if c.calibration is not None:
        from fovguard.common.calibration import load_checked

        load_checked(c.calibration, base, c.model if rendered else None)
    if rendered:
        from fovguard.agents.perception.model_io import load_model, settings_from_config

        load_model(c.model, settings_from_config(base))


def shared_of(c: Campaign) -> Shared:
    rendered = c.fidelity == "rendered" or c.confirm > 0
    return Shared(calibration=Asset.of(c.calibration) if c.calibration else None,
                  model=Asset.of(c.model) if rendered else None)


def run_campaign(c: Campaign, executor: Executor, out: Path) -> dict:
    """Run every round, write out/ (trials.json, summary.json, cases/, robustness.png, failures.png, run.json) and
    return the summary."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    s = c.space.search
    t0 = time.monotonic()
    shared = shared_of(c)
    dists = distributions(c.space)
    cells = [(ctl, st) for ctl in s.controllers for st in s.strategies]
    studies = {cell: optuna.create_study(direction="minimize", sampler=sampler(cell[1], s.seed + 1000 * k))
               for k, cell in enumerate(cells)}
    trials: list[dict] = []
    done = 0
    while done < c.budget:
        n = min(s.batch, c.budget - done)
        asked, specs = [], []
        for ctl, st in cells:
            for k in range(done, done + n):
                ot = studies[ctl, st].ask(dists)
                name = f"{ctl}-{st}-{k:04d}"
                asked.append((ctl, st, k, ot))
                specs.append(spec_of(c, name, ctl, c.fidelity, dict(ot.params), s.seed * 1_000_003 + k))
        results = executor.map(run_trial, specs, shared, desc=f"trials {done + n}/{c.budget} per strategy")
        for (ctl, st, k, ot), spec, res in zip(asked, specs, results):
            rho = res.get("rho_m")
            if rho is None:
                studies[ctl, st].tell(ot, state=optuna.trial.TrialState.FAIL)
            else:
                studies[ctl, st].tell(ot, rho)
            trials.append({"name": spec.name, "controller": ctl, "strategy": st, "trial": k, "seed": spec.seed,
                           "params": dict(ot.params), **res})
        done += n
    out.mkdir(parents=True, exist_ok=True)
    worst = write_cases(c, trials, out)
    confirmations = confirm(c, executor, shared, worst) if c.confirm else []
    summary = summarise(c, trials, worst, confirmations)
    (out / "trials.json").write_text(json.dumps(trials, indent=1) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    from fovguard.deploy.experiments.falsify.plots import plot_failures, plot_robustness

    plot_robustness(trials, s.controllers, s.strategies, out / "robustness.png")
    plot_failures(trials, c.space, out / "failures.png")
    run = {"executor": executor.name, "retried_tasks": getattr(executor, "retried", None),
           "wall_s": round(time.monotonic() - t0, 1), "trials": len(trials)}
    (out / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    return summary


def worst_of(trials: list[dict], controller: str, k: int) -> list[dict]:
    """The k trials of a controller with the lowest robustness (ties: the earlier name), failed runs last."""
    rs = [t for t in trials if t["controller"] == controller and t.get("rho_m") is not None]
    return sorted(rs, key=lambda t: (t["rho_m"], t["name"]))[:k]


def write_cases(c: Campaign, trials: list[dict], out: Path) -> list[dict]:
    """out/cases/<trial>/ for the `keep` worst trials of each controller: config.toml (the whole run, replayable
    by `fovguard launch` when rendered), case.json (fidelity, error model, seed, recorded outcome) and the
    calibration it used; returns those trials with their folder and replay command (both relative to out)."""
    cases = out / "cases"
    worst = []
    for ctl in c.space.search.controllers:
        for t in worst_of(trials, ctl, c.space.search.keep):
            d = cases / t["name"]
            d.mkdir(parents=True, exist_ok=True)
            cal = None
            if c.calibration is not None:
                shutil.copyfile(c.calibration, d / CASE_CALIBRATION)
                cal = CASE_CALIBRATION
            cfg, error = trial_config(c, ctl, c.fidelity, t["params"], t["seed"])
            if cfg.cbf.calibration is not None:  # conformal margins: the case's own copy
                cfg = load_config(None, {**_flat(cfg), "cbf.calibration": str(d / CASE_CALIBRATION)})
            (d / CASE_CONFIG).write_text(dump_config(cfg))
            outcome = {k: t[k] for k in ("rho_m", "barrier", "follower", "t_s", "violation_steps", "first_violation",
                                         "completed")}
            case = {"name": t["name"], "fidelity": c.fidelity, "error": error, "seed": t["seed"], "calibration": cal,
                    "model_sha256": file_sha256(c.model) if c.fidelity == "rendered" else None,
                    "params": t["params"], "outcome": outcome}
            (d / CASE_FILE).write_text(json.dumps(case, indent=1) + "\n")
            rel = d.relative_to(out)  # summary.json names it from its own folder, so it does not depend on DIR
            worst.append({**t, "case": str(rel), "replay": f"fovguard falsify --replay {rel}"})
    return worst


def _flat(cfg: FovguardConfig) -> dict:
    return flatten(cfg.model_dump(mode="json"))


def confirm(c: Campaign, executor: Executor, shared: Shared, worst: list[dict]) -> list[dict]:
    """The `confirm` worst screening cases of each controller run again rendered (learned estimator, lockstep)."""
    picked = [w for ctl in c.space.search.controllers for w in [x for x in worst if x["controller"] == ctl][:c.confirm]]
    specs = [spec_of(c, w["name"] + "-rendered", w["controller"], "rendered", w["params"], w["seed"]) for w in picked]
    results = executor.map(run_trial, specs, shared, desc="rendered confirmations")
    return [{"name": w["name"], "controller": w["controller"], "kinematic_rho_m": w["rho_m"],
             "rendered": {k: r.get(k) for k in ("rho_m", "barrier", "follower", "t_s", "violation_steps",
                                                "first_violation", "modes", "completed", "error")}}
            for w, r in zip(picked, results)]


def summarise(c: Campaign, trials: list[dict], worst: list[dict], confirmations: list[dict]) -> dict:
    """summary.json: a function of the space, the budget, the seeds and the files alone (no times, no hosts)."""
    s = c.space.search
    cells = []
    for ctl in s.controllers:
        for st in s.strategies:
            rs = [t for t in trials if t["controller"] == ctl and t["strategy"] == st]
            ok = [t for t in rs if t.get("rho_m") is not None]
            best = min(ok, key=lambda t: (t["rho_m"], t["name"])) if ok else None
            first = next((t["trial"] for t in rs if t.get("rho_m") is not None and t["rho_m"] < 0), None)
            following = [t for t in ok if t["rho_m"] < 0 and t["first_violation"]["mode"] in FOLLOWING]
            cells.append({"controller": ctl, "strategy": st, "trials": len(rs), "failed_runs": len(rs) - len(ok),
                          "violating_trials": sum(1 for t in ok if t["rho_m"] < 0), "first_violation_trial": first,
                          "violating_while_following": len(following),
                          "lowest_rho_m": best["rho_m"] if best else None, "lowest": best["name"] if best else None,
                          "lowest_barrier": best["barrier"] if best else None})
    by_margin = []
    margin = next((p for p in c.space.param if p.key == "margin"), None)
    for ctl in s.controllers:
        for m in (margin.choices if margin else ()):
            rs = [t for t in trials if t["controller"] == ctl and t["params"].get("margin") == m
                  and t.get("rho_m") is not None]
            by_margin.append({"controller": ctl, "margin": m, "trials": len(rs),
                              "violating_trials": sum(1 for t in rs if t["rho_m"] < 0),
                              "lowest_rho_m": min((t["rho_m"] for t in rs), default=None)})
    return {"space": c.space_name, "budget_per_strategy": c.budget, "fidelity": c.fidelity, "seed": s.seed,
            "batch": s.batch, "calibration_sha256": file_sha256(c.calibration) if c.calibration else None,
            "model_sha256": file_sha256(c.model) if (c.fidelity == "rendered" or c.confirm) else None,
            "robustness": "smallest true barrier over the run [m], bearing barriers as L sin(h): "
                          "negative = the leader left the view",
            "strategies": cells, "by_margin": by_margin,
            "worst": [{k: w[k] for k in ("name", "controller", "strategy", "rho_m", "barrier", "follower", "t_s",
                                         "violation_steps", "first_violation", "modes", "params", "case", "replay")}
                      for w in worst],
            "confirmations": confirmations}


def replay(case_dir: Path) -> tuple[dict, dict]:
    """(recorded outcome, outcome now) of a case folder written by write_cases (or kept as a regression scenario)."""
    from fovguard.common.files import read_json

    case = read_json(case_dir / CASE_FILE, "case file", ConfigError, " (a folder of DIR/cases from fovguard falsify)")
    cfg = load_config(case_dir / CASE_CONFIG)
    if cfg.cbf.calibration is not None:  # the case's own copy, wherever the folder now is
        cfg = load_config(None, {**_flat(cfg), "cbf.calibration": str(case_dir / CASE_CALIBRATION)})
    cal = Asset.of(case_dir / case["calibration"]) if case.get("calibration") else None
    model = None
    if case["fidelity"] == "rendered":
        if file_sha256(cfg.run.model) != case["model_sha256"]:
            raise ConfigError(f"{cfg.run.model} is not the model the case was found with "
                              f"(sha256 {case['model_sha256'][:12]}...)")
        model = Asset.of(cfg.run.model)
    spec = TrialSpec(case["name"], case["fidelity"], cfg.model_dump(mode="json"), case["error"], case["seed"])
    res = run_trial(Shared(calibration=cal, model=model), spec)
    now = {k: res.get(k) for k in case["outcome"]}
    return case["outcome"], now


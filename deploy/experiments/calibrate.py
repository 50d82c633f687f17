"""Conformal calibration of the learned estimator: the scores, the bins, the quantiles (`fovguard calibrate`).

Drives are rendered as in deploy/drive.py (the leader on the world's route, the follower placed at a
slowly varying pair state, here sweeping log L over 0.7-7.5 m and phi over +-0.5 rad so that every
bin is visited), once per scene of the chain (common.calibration.SCENES): for `chain` with the robot the
leader follows ahead of it (DriveSpec.robot_ahead), which a follower in a chain sees beside or behind its
leader, where the estimator errs most (the MLP reads towards it, the tracker may take it; docs/design.md);
for `head` the same drives without it, as the follower of robot 0 sees its leader. The learned estimator
runs on every frame as on a robot; drives are spread over worker processes. A frame gives a score when
the filter would consume its estimate: the temporally filtered L~, phi~ exist and the leader was
measured within controller.hold_lost_s. Scores are |phi~ - phi| [rad] and |L~ - L| [m] against the
ground truth the drive placed the robots at, binned by the estimated (L~, |phi~|) (common/calibration);
the MLP's single-image bearing |phi^ - phi| is scored over the frames that had a reading, in the same bins.
Only frames with the true leader in view are scores (its box rendered: inside the FOV and not hidden by
scenery): the margins bound the error of measuring a leader the camera can see, the case the barriers
keep. A leader hidden while the filter still holds or, worse, the detector takes scenery for it (a drive
that puts the leader 7 m away behind the oval's wall, the follower at 3 m from the wall, scored 4 m
range errors) is a failure of detection, not a measurement error a margin could cover; those frames
are counted (`hidden` per source in the file) and reported, not pooled with the scores.

Split conformal: with n scores in a bin and miscoverage alpha, the quantile is the
ceil((n + 1)(1 - alpha))-th smallest score (infinite when that exceeds n, i.e. n < ceil(1/alpha) - 1).
A bin with fewer than min_scores scores is pooled with its adjacent group of fewest scores until
every group has enough; each bin then carries its group's quantile, and the merges are listed.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from fovguard.common.calibration import (
    FORMAT,
    SCENES,
    Calibration,
    CalibrationError,
    DataSource,
    Scene,
    SceneTable,
    bin_of,
    calibration_settings,
    default_edges,
    file_sha256,
)
from fovguard.common.config import FovguardConfig, config_from_dict
from fovguard.deploy.experiments.drive import DriveSpec, drive
from fovguard.deploy.experiments.executor import Asset, Executor, LocalExecutor, worker_cache

CALIBRATION_L_RANGE_M = (0.7, 7.5)  # the drives' range sweep [m], geometric: about as long in each range bin
CALIBRATION_PHI_AMP_RAD = 0.5  # the drives' bearing sweep [rad], no envelope: a third of the time near the edge
CALIBRATION_PERIOD_S = 30.0  # range changes by at most a quarter of L per second, bearing by 0.14 rad/s


def conformal_rank(n: int, alpha: float) -> int:
    """ceil((n + 1)(1 - alpha)): which smallest of n scores is the split-conformal quantile."""
    return math.ceil(round((n + 1) * (1.0 - alpha), 9))  # round: in floats the product can overshoot an integer


def fewest_scores(alpha: float) -> int:
    """The smallest n with a finite quantile (conformal_rank(n) <= n), ceil(1/alpha) - 1 up to rounding."""
    n = 1
    while conformal_rank(n, alpha) > n:
        n += 1
    return n


def conformal_quantile(scores: np.ndarray, alpha: float) -> float:
    """The conformal_rank(n)-th smallest of n scores; inf when n is too small for alpha."""
    k = conformal_rank(len(scores), alpha)
    return float(np.sort(scores)[k - 1]) if k <= len(scores) else math.inf


def pool_bins(counts: list[list[int]], min_scores: int, names: list[list[str]]) -> tuple[list[list[int]], list[str]]:
    """(group of each bin, one sentence per pooled group): while a group has fewer than min_scores scores, the
    one with fewest is pooled with its adjacent group (sharing a bin edge) of fewest scores (ties: the first).
    CalibrationError when all bins together have too few."""
    rows, cols = len(counts), len(counts[0])
    groups: dict[int, set[tuple[int, int]]] = {i * cols + j: {(i, j)} for i in range(rows) for j in range(cols)}
    size = {g: sum(counts[i][j] for i, j in cells) for g, cells in groups.items()}
    if sum(size.values()) < min_scores:
        raise CalibrationError(f"only {sum(size.values())} scores in all bins together, fewer than the minimum "
                               f"{min_scores}: render more or longer drives")
    while True:
        small = [g for g in groups if size[g] < min_scores]
        if not small:
            break
        g = min(small, key=lambda x: (size[x], x))
        near = [h for h in groups if h != g and any(abs(i - k) + abs(j - m) == 1
                                                    for i, j in groups[g] for k, m in groups[h])]
        h = min(near, key=lambda x: (size[x], x))
        groups[h] |= groups.pop(g)
        size[h] += size.pop(g)
    order = sorted(groups, key=lambda x: min(groups[x]))
    group = [[0] * cols for _ in range(rows)]
    merges = []
    for new, g in enumerate(order):
        for i, j in groups[g]:
            group[i][j] = new
        if len(groups[g]) > 1:
            parts = "; ".join(f"{names[i][j]} ({counts[i][j]})" for i, j in sorted(groups[g]))
            merges.append(f"group {new} pools {len(groups[g])} bins, {size[g]} scores: {parts}")
    return group, merges


def bin_names(range_edges: tuple[float, ...], phi_edges: tuple[float, ...]) -> list[list[str]]:
    """Each bin's name, e.g. 'L 1-2 m, |phi| 0.42-0.52 rad'."""
    return [[f"L {a:g}-{b:g} m, |phi| {c:.2f}-{d:.2f} rad" for c, d in zip(phi_edges, phi_edges[1:])]
            for a, b in zip(range_edges, range_edges[1:])]


def drive_scores(r: dict, cfg: FovguardConfig) -> dict[str, np.ndarray]:
    """The scored frames of one drive (deploy.drive.drive's rows): estimated L~ [m], phi~ [rad], filtered
    errors err_L [m], err_phi [rad] and the MLP's error err_mlp [rad] (NaN without a reading); and
    `hidden`, the number of frames the filter would have used although the true leader was hidden (by
    scenery or outside the FOV): they are not scores (module docstring)."""
    t, in_view = r["t"], r["in_view"].astype(bool)
    seen = np.where(in_view, t, -np.inf)
    last_seen = np.maximum.accumulate(seen) if len(seen) else seen
    used = np.isfinite(r["L_f"]) & np.isfinite(r["phi_f"]) & (t - last_seen <= cfg.controller.hold_lost_s)
    shown = r["visible"].astype(bool) & (np.abs(r["phi"]) <= cfg.camera.psi_max_rad)
    use = used & shown
    return {"L": r["L_f"][use], "phi": r["phi_f"][use], "err_L": np.abs(r["L_f"] - r["L"])[use],
            "err_phi": np.abs(r["phi_f"] - r["phi"])[use], "err_mlp": np.abs(r["phi_raw"] - r["phi"])[use],
            "hidden": np.array([int(np.sum(used & ~shown))])}


def check_alpha(alpha: float, min_scores: int) -> None:
    """CalibrationError unless alpha is in (0, 1) and min_scores gives every bin a finite quantile."""
    if not 0.0 < alpha < 1.0:
        raise CalibrationError(f"alpha must be in (0, 1), got {alpha}")
    if min_scores < fewest_scores(alpha):
        raise CalibrationError(f"the minimum scores per bin must be at least {fewest_scores(alpha)} for alpha "
                               f"{alpha:g}: fewer give no finite quantile")


def drive_spec(seed: int, frames: int, scene: Scene) -> DriveSpec:
    """The calibration (and coverage) drive with `seed` in `scene`: the sweeps above, for 'chain' with a robot
    ahead of the leader."""
    return DriveSpec(n_frames=frames, L_range_m=CALIBRATION_L_RANGE_M, L_geometric=True,
                     phi_amp_rad=CALIBRATION_PHI_AMP_RAD, phi_envelope=0.0, period_s=CALIBRATION_PERIOD_S,
                     seed=seed, robot_ahead=scene == "chain")


Task = tuple[Scene, str, int, int]  # (scene, env, seed, frames) of one drive
Scores = dict[Scene, dict[str, dict[str, np.ndarray]]]  # scene -> env -> drive_scores' arrays, drives concatenated


def _score_drive(shared: tuple[Asset, dict], task: Task) -> dict[str, np.ndarray]:
    """drive_scores of calibration drive `seed` in world `env` and `scene` (an executor task: shared is the model
    file and the config; the worker keeps its estimator and one World per (env, scene), the estimator reset per
    drive and the camera noise drawn from the seed, so a drive scores alike on any worker)."""
    from fovguard.agents.perception.estimator import LearnedEstimator  # torch: only for this command
    from fovguard.sim.world import World

    scene, env, seed, frames = task
    model, cfg_data = shared
    keep = worker_cache()
    if "cfg" not in keep:
        keep["cfg"] = config_from_dict(cfg_data)
        keep["est"] = LearnedEstimator(model.path(), keep["cfg"])
    cfg, est = keep["cfg"], keep["est"]
    if ("world", env, scene) not in keep:
        keep["world", env, scene] = World(env, cfg, 3 if scene == "chain" else 2)
    world = keep["world", env, scene]
    world.reseed(seed)
    est.reset()
    rows = drive(world, est.estimate, drive_spec(seed, frames, scene), cfg, progress=False)
    return drive_scores(rows, cfg)


def render_scores(model: str | Path, envs: list[str], seeds: tuple[int, ...], frames: int, cfg: FovguardConfig,
                  progress: bool = True, workers: int | None = None, executor: Executor | None = None) -> Scores:
    """Each scene's and world's scores (drive_scores of its drives with `seeds`, `frames` frames each,
    concatenated in seed order) of the learned estimator of `model`, rendered with cfg's camera, one drive a task
    on `executor` (default: local processes, `workers` of them, one per core by default); the scores do not
    depend on the executor or the number of workers. The model file travels to the workers with the tasks."""
    from fovguard.agents.perception.estimator import LearnedEstimator

    LearnedEstimator(model, cfg).close()  # a bad model is refused here, before any worker starts
    tasks = [(scene, env, s, frames) for scene in SCENES for env in envs for s in seeds]
    ex = executor or LocalExecutor(min(workers or os.cpu_count() or 1, len(tasks)))
    results = ex.map(_score_drive, tasks, (Asset.of(model), cfg.model_dump(mode="json")), desc="rendered drives",
                     progress=progress)
    done = dict(zip(tasks, results))
    return {scene: {env: {k: np.concatenate([done[scene, env, s, frames][k] for s in seeds])
                          for k in done[scene, env, seeds[0], frames]} for env in envs} for scene in SCENES}


def calibrate(model: str | Path, envs: list[str], drives: int, seed: int, frames: int, alpha: float,
              min_scores: int, cfg: FovguardConfig, progress: bool = True, executor: Executor | None = None
              ) -> Calibration:
    """Render `drives` drives of `frames` frames in each world and scene (seeds seed .. seed + drives - 1), score the
    learned estimator of `model` on them and return the calibration (nothing is written)."""
    check_alpha(alpha, min_scores)
    seeds = tuple(range(seed, seed + drives))
    scores = render_scores(model, envs, seeds, frames, cfg, progress, executor=executor)
    return calibration_from_scores(model, scores, seeds, frames, alpha, min_scores, cfg)


def calibration_from_scores(model: str | Path, scores: Scores, seeds: tuple[int, ...], frames: int, alpha: float,
                            min_scores: int, cfg: FovguardConfig) -> Calibration:
    """The calibration at miscoverage alpha of render_scores' scores (drives with `seeds`, `frames` frames each),
    each scene's pooled over their worlds: one rendering serves several alphas."""
    check_alpha(alpha, min_scores)
    r_edges, p_edges = default_edges(cfg)
    tables = {scene: scene_table(scores[scene], seeds, frames, alpha, min_scores, r_edges, p_edges) for scene in SCENES}
    return Calibration(format=FORMAT, model=str(model), model_sha256=file_sha256(model), alpha=alpha,
                       min_scores=min_scores, settings=calibration_settings(cfg), range_edges_m=r_edges,
                       abs_phi_edges_rad=p_edges, **tables)


def scene_table(scores: dict[str, dict[str, np.ndarray]], seeds: tuple[int, ...], frames: int, alpha: float,
                min_scores: int, r_edges: tuple[float, ...], p_edges: tuple[float, ...]) -> SceneTable:
    """One scene's quantiles from its worlds' scores (env -> drive_scores' arrays), pooled over the worlds."""
    sources = [DataSource(env=env, seeds=seeds, frames_per_drive=frames, scores=len(sc["L"]),
                          hidden=int(np.sum(sc["hidden"]))) for env, sc in scores.items()]
    sc = {k: np.concatenate([part[k] for part in scores.values()]) for k in next(iter(scores.values()))}
    rows, cols = len(r_edges) - 1, len(p_edges) - 1
    cell = np.array([bin_of(r_edges, L) * cols + bin_of(p_edges, abs(phi)) for L, phi in zip(sc["L"], sc["phi"])],
                    dtype=np.int64)
    has_mlp = np.isfinite(sc["err_mlp"])
    counts = [[int(np.sum(cell == i * cols + j)) for j in range(cols)] for i in range(rows)]
    mlp_counts = [[int(np.sum(has_mlp & (cell == i * cols + j))) for j in range(cols)] for i in range(rows)]
    group, merges = pool_bins(counts, min_scores, bin_names(r_edges, p_edges))
    flat = np.array([group[c // cols][c % cols] for c in range(rows * cols)], dtype=np.int64)
    in_group = flat[cell]

    def grid(values: dict[int, float | None]) -> tuple:
        return tuple(tuple(values[group[i][j]] for j in range(cols)) for i in range(rows))

    ids = range(len(set(flat.tolist())))
    mlp_q = {g: conformal_quantile(sc["err_mlp"][(in_group == g) & has_mlp], alpha) for g in ids}
    return SceneTable(
        n=tuple(map(tuple, counts)), group=tuple(map(tuple, group)),
        q_phi_rad=grid({g: conformal_quantile(sc["err_phi"][in_group == g], alpha) for g in ids}),
        q_L_m=grid({g: conformal_quantile(sc["err_L"][in_group == g], alpha) for g in ids}),
        mlp_n=tuple(map(tuple, mlp_counts)), mlp_q_phi_rad=grid({g: q if math.isfinite(q) else None
                                                                 for g, q in mlp_q.items()}),
        merges=tuple(merges), data=tuple(sources),
    )


def summary_lines(cal: Calibration) -> list[str]:
    """The calibration as a table per scene, one line per bin, then its merges and its drives."""
    names = bin_names(cal.range_edges_m, cal.abs_phi_edges_rad)
    lines = [f"alpha {cal.alpha:g}: per scene and bin, scores n, the filtered estimate's quantiles q_phi [deg] and "
             "q_L [m], the single-image MLP's q_phi [deg] (its readings n)"]
    for scene in SCENES:
        t = cal.table(scene)
        lines.append(f" {scene}:")
        for i, row in enumerate(names):
            for j, name in enumerate(row):
                mlp = t.mlp_q_phi_rad[i][j]
                lines.append(f"  {name:34s} group {t.group[i][j]}  n {t.n[i][j]:6d}  "
                             f"q_phi {math.degrees(t.q_phi_rad[i][j]):6.2f}  q_L {t.q_L_m[i][j]:6.3f}  "
                             f"MLP q_phi {'n/a' if mlp is None else f'{math.degrees(mlp):6.2f}'} (n {t.mlp_n[i][j]})")
        lines += [f"  merged: {m}" for m in t.merges]
        lines += [f"  {d.env}: {d.scores} scores; {d.hidden} frames not scored, the filter holding an estimate of a "
                  "leader that was hidden (scenery, outside the FOV)" for d in t.data]
    return lines

"""Rendered drives for judging the estimators: the leader follows the route, the follower is
placed at a smoothly varying (L, alpha, phi) from it, every frame is rendered and estimated.
With `robot_ahead` a third robot stands where the leader's own leader would in a chain, at its
own smoothly varying pair state from the leader (common.mission.CHAIN_AHEAD), often in the
follower's view too.

Ground truth (the poses) is used only to place the robots and to score; the estimators see
the rendered RGB-D frames. `python -m deploy.drive --model M --env oval --png P`
prints the scores as JSON and draws the paper's filter figure (true, raw and filtered phi and
L against time).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from tqdm import tqdm

from fovguard.common.config import WORLDS, FovguardConfig, load_config
from fovguard.common.geometry import PairState, follower_pose_for, leader_pose_for, pair_state
from fovguard.common.mission import CHAIN_AHEAD


@dataclass(frozen=True)
class DriveSpec:
    """Pair state over time: L [m], alpha [rad], phi [rad] as sums of slow sinusoids."""

    n_frames: int = 900
    dt_s: float = 1.0 / 30.0
    L_range_m: tuple[float, float] = (0.7, 3.9)
    alpha_amp_rad: float = 0.6
    phi_amp_rad: float = 0.4
    period_s: float = 14.0
    leader_speed_mps: float = 0.3
    seed: int = 0
    leave_view: tuple[int, int] | None = None  # frames [a, b) with the leader pushed out of the FOV
    phi_envelope: float = 0.31  # frequency of the slow envelope on phi, relative to L's [1]; 0: none
    L_geometric: bool = False  # L sweeps log(L) sinusoidally (as long in each octave) instead of L
    robot_ahead: bool = False  # a third robot ahead of the leader, as in a chain (module docstring)


def drive_states(spec: DriveSpec, stream: int = 0) -> list[PairState]:
    """The (L, alpha, phi) of every frame; stream > 0 draws the phases from another random stream of
    the same seed."""
    rng = np.random.default_rng([spec.seed, stream] if stream else spec.seed)
    a, b, c = rng.uniform(0, 2 * math.pi, 3)
    t = np.arange(spec.n_frames) * spec.dt_s
    w = 2 * math.pi / spec.period_s
    lo, hi = spec.L_range_m
    if spec.L_geometric:
        L = lo * (hi / lo) ** (0.5 * (1 + np.sin(w * t + a)))
    else:
        L = lo + (hi - lo) * 0.5 * (1 + np.sin(w * t + a))
    alpha = spec.alpha_amp_rad * np.sin(0.7 * w * t + b)
    phi = spec.phi_amp_rad * np.sin(1.3 * w * t + c) * np.cos(spec.phi_envelope * w * t)
    if spec.leave_view is not None:
        i0, i1 = spec.leave_view
        n = max(i1 - i0, 1)
        ramp = np.sin(np.pi * np.clip((np.arange(spec.n_frames) - i0 + 10) / (n + 20), 0, 1))
        phi = phi + 1.2 * ramp  # pushes the leader well past +psi_max (0.52 rad) mid-window
    return [PairState(float(x), float(y), float(z)) for x, y, z in zip(L, alpha, phi)]


def ahead_states(spec: DriveSpec) -> list[PairState]:
    """The pair state (L, alpha, phi) of every frame of the robot ahead, seen from the leader."""
    a = CHAIN_AHEAD
    return drive_states(replace(spec, L_range_m=a.L_range_m, L_geometric=False, alpha_amp_rad=a.alpha_amp_rad,
                                phi_amp_rad=a.phi_amp_rad, phi_envelope=0.0, leave_view=None), stream=1)


def drive(world, estimate: Callable, spec: DriveSpec, cfg: FovguardConfig, progress: bool = True) -> dict:
    """Render the drive in `world` (robots 0 and 1; with spec.robot_ahead robots 0, 1 and 2, the
    follower last) and run estimate(rgb, depth) on the follower's frames.

    Returns per-frame arrays: truth (L, phi, visible: leader box present), the estimator's
    raw and filtered values, status and in_view. Frames where a robot would stand inside
    scenery are skipped and counted."""
    d = cfg.controller.d_m
    rows: dict[str, list] = {k: [] for k in ("t", "L", "phi", "visible", "L_raw", "phi_raw", "L_f", "phi_f",
                                             "in_view", "status", "total_ms")}
    skipped = 0
    s0 = spec.seed * 7.3 % world.route.length_m
    ahead = ahead_states(spec) if spec.robot_ahead else None
    cam = 2 if ahead else 1
    for k, state in enumerate(tqdm(drive_states(spec), desc=f"drive {world.env}", disable=not progress, leave=False)):
        leader = world.route.pose_at(s0 + spec.leader_speed_mps * k * spec.dt_s)
        follower = follower_pose_for(leader, state, d)
        placed = [follower] if ahead is None else [leader_pose_for(leader, ahead[k], d), follower]  # off the route
        if any(world.spec.footprints.blocked(q.x, q.y, margin=0.3) for q in placed):
            skipped += 1
            continue
        world.set_poses([leader, follower] if ahead is None else [placed[0], leader, follower], stamp=k * spec.dt_s)
        frame = world.render(cam)
        truth = pair_state(leader, follower, d)
        est = estimate(frame.rgb, frame.depth)
        rows["t"].append(k * spec.dt_s)
        rows["L"].append(truth.L)
        rows["phi"].append(truth.phi)
        rows["visible"].append(world.leader_box(cam) is not None)
        rows["L_raw"].append(est.L_raw)
        rows["phi_raw"].append(est.phi_raw)
        rows["L_f"].append(est.L)
        rows["phi_f"].append(est.phi)
        rows["in_view"].append(est.in_view)
        rows["status"].append(est.status)
        rows["total_ms"].append(est.timings_ms.get("total", math.nan))
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["skipped"] = skipped
    return out


def drive_scores(r: dict, cfg: FovguardConfig, L_range: tuple[float, float] = (0.6, 4.0)) -> dict:
    """MAE of raw and filtered L [m] and phi [deg] over frames the estimator measured, with the
    leader truly visible, inside the FOV and with true L in L_range; plus the loss counts."""
    psi = cfg.camera.psi_max_rad
    inside = r["visible"] & (np.abs(r["phi"]) <= psi) & (r["L"] >= L_range[0]) & (r["L"] <= L_range[1])
    m = inside & r["in_view"]
    statuses, counts = np.unique(r["status"], return_counts=True)
    return {
        "frames": int(len(r["t"])),
        "scored": int(m.sum()),
        "truly_in_view": int(inside.sum()),
        "measured_fraction": float(m.sum() / max(inside.sum(), 1)),
        "L_mae_raw_m": float(np.mean(np.abs(r["L_raw"][m] - r["L"][m]))),
        "L_mae_filtered_m": float(np.mean(np.abs(r["L_f"][m] - r["L"][m]))),
        "phi_mae_raw_deg": float(np.degrees(np.mean(np.abs(r["phi_raw"][m] - r["phi"][m])))),
        "phi_mae_filtered_deg": float(np.degrees(np.mean(np.abs(r["phi_f"][m] - r["phi"][m])))),
        "numbers_while_out_of_view": int(np.sum(~r["visible"] & np.isfinite(r["L_raw"]))),
        "status_counts": {str(s): int(c) for s, c in zip(statuses, counts)},
        "skipped": int(r["skipped"]),
        "total_ms_median": float(np.nanmedian(r["total_ms"])),
    }


def plot_drive(r: dict, cfg: FovguardConfig, title: str, path: str) -> None:
    """The filter figure: true, raw and filtered phi [deg] and L [m] against time [s]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    psi = math.degrees(cfg.camera.psi_max_rad)
    ax[0].plot(r["t"], np.degrees(r["phi"]), "k-", lw=1.5, label="true")
    ax[0].plot(r["t"], np.degrees(r["phi_raw"]), ".", ms=2.5, color="tab:orange", label="raw (MLP)")
    ax[0].plot(r["t"], np.degrees(r["phi_f"]), "-", lw=1.0, color="tab:blue",
               label=f"filtered (K_f = {cfg.estimator.k_f})")
    for s in (-psi, psi):
        ax[0].axhline(s, color="r", ls="--", lw=0.8)
    ax[0].set_ylabel("phi [deg]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(r["t"], r["L"], "k-", lw=1.5, label="true")
    ax[1].plot(r["t"], r["L_raw"], ".", ms=2.5, color="tab:orange", label="raw (double box)")
    ax[1].plot(r["t"], r["L_f"], "-", lw=1.0, color="tab:blue", label="filtered")
    ax[1].set_ylabel("L [m]")
    ax[1].set_xlabel("t [s]")
    ax[1].legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def filter_figure(model: str, cfg: FovguardConfig, env: str, frames: int, png: str | None, seed: int = 0) -> dict:
    """Drive the learned estimator through `frames` rendered frames of world `env`; scores, and
    the filter figure at png when given."""
    from fovguard.agents.perception.estimator import LearnedEstimator
    from fovguard.sim.world import World

    est = LearnedEstimator(model, cfg)
    with World(env, cfg, 2, seed=seed) as world:
        r = drive(world, est.estimate, DriveSpec(n_frames=frames, seed=seed), cfg)
    s = drive_scores(r, cfg)
    if png:
        plot_drive(r, cfg, f"{env} world: filtered vs raw estimates "
                   f"(phi MAE raw {s['phi_mae_raw_deg']:.2f} deg, filtered {s['phi_mae_filtered_deg']:.2f} deg)", png)
    return {"env": env, **s}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="score the learned estimator on a rendered drive")
    ap.add_argument("--model", required=True)
    ap.add_argument("--env", default="oval", choices=WORLDS)
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None)
    ap.add_argument("--config", default=None)
    args = ap.parse_args(argv)
    print(json.dumps(filter_figure(args.model, load_config(args.config), args.env, args.frames, args.png, args.seed)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

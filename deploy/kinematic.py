"""Fast in-process chain of N unicycles (no rendering) for control experiments.

Each step of dt seconds: the leader follows the route, every follower runs the same
FollowerCore as the robot process with the oracle estimator (truth gated by the FOV, optional
noise), its leader's state reaches it through an impaired link, then all robots move with the
clipped commands (exact arc integration). Ground truth is recorded for the metrics only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agents.core import FollowerCore, LeaderCore, LeaderState, Odometry
from agents.perception.oracle import OracleEstimator
from common.config import FovguardConfig
from common.geometry import pair_state
from common.link import LinkImpairment
from common.mission import OvalRoute, start_poses
from common.unicycle import clip_command, integrate_unicycle


@dataclass
class ChainLog:
    """Per-step record of a run: arrays with a leading time axis; pair arrays have N-1 columns."""

    dt: float
    t: list = field(default_factory=list)
    poses: list = field(default_factory=list)  # (N, 3) world poses
    truth: list = field(default_factory=list)  # (N-1, 3) true L, alpha, phi
    est: list = field(default_factory=list)  # (N-1, 3) estimated L, alpha, phi (NaN when none)
    in_view: list = field(default_factory=list)  # (N-1,) this step measured the leader
    setpoint: list = field(default_factory=list)  # (N-1, 2) L_d, alpha_d
    stage: list = field(default_factory=list)  # stage index
    u: list = field(default_factory=list)  # (N, 2) applied commands
    u_nominal: list = field(default_factory=list)  # (N-1, 2)
    h: list = field(default_factory=list)  # (N-1, 4) barrier values the filter saw
    modified: list = field(default_factory=list)  # (N-1,) filter changed the command
    active: list = field(default_factory=list)  # (N-1, 4)
    slack: list = field(default_factory=list)  # (N-1,)
    solve_us: list = field(default_factory=list)  # (N-1,)
    mode: list = field(default_factory=list)  # (N-1,) str
    links: dict = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as numpy arrays, keyed by field name."""
        keys = ("t", "poses", "truth", "est", "in_view", "setpoint", "stage", "u", "u_nominal",
                "h", "modified", "active", "slack", "solve_us")
        out = {k: np.asarray(getattr(self, k), dtype=float) for k in keys}
        out["mode"] = np.asarray(self.mode, dtype=object)
        return out


def run_chain(
    cfg: FovguardConfig, n_robots: int, controller: str, route: OvalRoute | None = None,
    duration_s: float | None = None,
) -> ChainLog:
    """Simulate the chain through the stage schedule (or duration_s) and return its log."""
    if n_robots < 2:
        raise ValueError("a chain needs at least 2 robots")
    sc, d, dt = cfg.scenario, cfg.controller.d_m, cfg.sim.dt_s
    route = route or OvalRoute(sc.route_straight_m, sc.route_radius_m)
    poses = start_poses(cfg, route, n_robots)
    leader = LeaderCore(cfg, route)
    est_cfg = cfg.estimator
    oracles = [
        OracleEstimator(cfg, est_cfg.noise_L_std_m, est_cfg.noise_phi_std_rad, seed=cfg.sim.seed + i)
        for i in range(1, n_robots)
    ]
    cores = [FollowerCore(cfg, controller, o) for o in oracles]
    links = [LinkImpairment.from_config(cfg.link, seed=cfg.link.seed + i) for i in range(1, n_robots)]
    latest: list[LeaderState | None] = [None] * (n_robots - 1)
    log = ChainLog(dt=dt)
    n_steps = int(round((duration_s if duration_s is not None else sc.duration_s) / dt))
    u_prev = np.zeros((n_robots, 2))
    for k in range(n_steps + 1):
        t = k * dt
        u = np.zeros((n_robots, 2))
        odoms = [Odometry(p.x, p.y, p.theta, *u_prev[i], t) for i, p in enumerate(poses)]
        u[0] = clip_command(leader.step(t, odoms[0]), cfg.actuator)
        truth, est, row = [], [], {key: [] for key in ("in_view", "sp", "un", "h", "mod", "act", "slack", "us", "mode")}
        for j, core in enumerate(cores):
            i = j + 1
            # Robot i-1 publishes its state for this tick; robot i reads what its link delivered.
            links[j].send(LeaderState(*u[i - 1], poses[i - 1].theta, t, k), t)
            for msg in links[j].deliver(t):
                if latest[j] is None or msg.seq > latest[j].seq:
                    latest[j] = msg
            s = pair_state(poses[i - 1], poses[i], d)
            oracles[j].set_truth(s)
            out = core.step(t, None, None, odoms[i], latest[j])
            u[i] = clip_command(out.u, cfg.actuator)
            e = out.estimate
            alpha_est = out.diagnostics.get("alpha_est", math.nan)
            truth.append(s)
            est.append((e.L, alpha_est, e.phi) if e is not None else (math.nan,) * 3)
            r = out.result
            row["in_view"].append(bool(e is not None and e.in_view))
            row["sp"].append((out.diagnostics["L_d"], out.diagnostics["alpha_d"]))
            row["un"].append(out.u_nominal)
            row["h"].append(r.h if r is not None else (math.nan,) * 4)
            row["mod"].append(bool(r.modified) if r is not None else False)
            row["act"].append(r.active if r is not None else (False,) * 4)
            row["slack"].append(r.slack if r is not None else 0.0)
            row["us"].append(r.solve_us if r is not None else 0.0)
            row["mode"].append(out.mode)
        log.t.append(t)
        log.poses.append([tuple(p) for p in poses])
        log.truth.append([tuple(s) for s in truth])
        log.est.append(est)
        log.in_view.append(row["in_view"])
        log.setpoint.append(row["sp"])
        log.stage.append(cores[0].schedule.index_at(t))
        log.u.append(u.copy())
        log.u_nominal.append(row["un"])
        log.h.append(row["h"])
        log.modified.append(row["mod"])
        log.active.append(row["act"])
        log.slack.append(row["slack"])
        log.solve_us.append(row["us"])
        log.mode.append(row["mode"])
        poses = [integrate_unicycle(p, u[i], dt) for i, p in enumerate(poses)]
        u_prev = u
    log.links = {key: sum(link.counters()[key] for link in links) for key in ("sent", "dropped", "delivered")}
    return log

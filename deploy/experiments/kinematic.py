"""Fast in-process chain of N unicycles (no rendering) for control experiments.

Each step of dt seconds: the leader follows the route, every follower runs the same
FollowerCore as the robot process with the oracle estimator (truth gated by the FOV, optional
noise), its leader's state reaches it through an impaired link, then all robots move with the
clipped commands (exact arc integration). Ground truth is recorded for the metrics only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fovguard.agents.control.margin import ConformalMargin
from fovguard.agents.core import FollowerCore, LeaderCore
from fovguard.agents.perception.oracle import OracleEstimator
from fovguard.common.config import FovguardConfig
from fovguard.common.geometry import pair_state
from fovguard.common.link import LinkImpairment
from fovguard.common.messages import Odom, State
from fovguard.common.mission import OvalRoute, start_poses
from fovguard.common.step import StepLog
from fovguard.common.unicycle import clip_command, integrate_unicycle


@dataclass
class ChainLog:
    """A run of the chain: its per-tick log (common.step.StepLog, with u (T, N, 2) the applied
    commands of all robots) and the link counters summed over the pairs."""

    steps: StepLog
    links: dict

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as numpy arrays, keyed by field name."""
        return self.steps.arrays()


def run_chain(
    cfg: FovguardConfig, n_robots: int, controller: str, route: OvalRoute | None = None,
    duration_s: float | None = None, margins: list[ConformalMargin | None] | None = None,
    estimators: list | None = None,
) -> ChainLog:
    """Simulate the chain through the stage schedule (or duration_s) and return its log; margins: follower i's
    conformal margins at i - 1 when cfg.cbf.margin is 'conformal' (agents.control.margin.load_margin);
    estimators: follower i's at i - 1 in place of the oracle, each given the truth by set_truth (the
    falsification's perception-error model, deploy/experiments/falsify/errors.py)."""
    if n_robots < 2:
        raise ValueError("a chain needs at least 2 robots")
    sc, d, dt = cfg.scenario, cfg.controller.d_m, cfg.sim.dt_s
    route = route or OvalRoute.from_config(sc)
    poses = start_poses(cfg, route, n_robots)
    leader = LeaderCore(cfg, route)
    est_cfg = cfg.estimator
    oracles = estimators or [
        OracleEstimator(cfg, est_cfg.noise_L_std_m, est_cfg.noise_phi_std_rad, seed=cfg.estimator.oracle_seed + i)
        for i in range(1, n_robots)
    ]
    if len(oracles) != n_robots - 1:
        raise ValueError(f"{len(oracles)} estimators for {n_robots - 1} followers")
    margins = margins or [None] * len(oracles)
    if len(margins) != len(oracles):
        raise ValueError(f"{len(margins)} margins for {len(oracles)} followers")
    cores = [FollowerCore(cfg, controller, o, m) for o, m in zip(oracles, margins)]
    links = [LinkImpairment.from_config(cfg.link, seed=cfg.link.seed + i) for i in range(1, n_robots)]
    latest: list[State | None] = [None] * (n_robots - 1)
    steps = StepLog(d)
    n_steps = int(round((duration_s if duration_s is not None else sc.duration_s) / dt))
    u_prev = np.zeros((n_robots, 2))
    for k in range(n_steps + 1):
        t = k * dt
        u = np.zeros((n_robots, 2))
        odoms = [Odom(robot=i, seq=k, stamp=t, x=p.x, y=p.y, theta=p.theta, v=float(u_prev[i, 0]),
                      omega=float(u_prev[i, 1])) for i, p in enumerate(poses)]
        u[0] = clip_command(leader.step(t, odoms[0]), cfg.actuator)
        records = []
        for j, core in enumerate(cores):
            i = j + 1
            # Robot i-1 publishes its state for this tick; robot i reads what its link delivered.
            links[j].send(State(robot=i - 1, seq=k, stamp=t, v=float(u[i - 1, 0]), omega=float(u[i - 1, 1]),
                                theta=poses[i - 1].theta, inc=0), t)
            for msg in links[j].deliver(t):
                if latest[j] is None or msg.seq > latest[j].seq:
                    latest[j] = msg
            oracles[j].set_truth(pair_state(poses[i - 1], poses[i], d))
            out = core.step(t, None, None, odoms[i], latest[j])
            u[i] = clip_command(out.u, cfg.actuator)
            records.append(out.record())
        steps.add(t, poses, cores[0].schedule.index_at(t), records, u=u.copy())
        poses = [integrate_unicycle(p, u[i], dt) for i, p in enumerate(poses)]
        u_prev = u
    links_sum = {key: sum(link.counters()[key] for link in links) for key in ("sent", "dropped", "delivered")}
    return ChainLog(steps, links_sum)

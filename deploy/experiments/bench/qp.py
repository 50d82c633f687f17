"""`fovguard bench qp`: cost of one CBF filter call, side by side with two common alternatives.

All four solve the same QP on the same random states, interleaved call by call so that machine
noise hits them alike:
- filter:        CBFFilter.certify (OSQP set up once, updated in place, warm started; its answer
                 KKT-checked, exact_qp when the check fails), fixed margins;
- conformal:     the same filter with conformal margins (--calibration, else an example grid of
                 quantiles; the chain scene's table): the margins and their gradients at each state enter its rows;
- exact:         exact_qp alone, the filter's last resort (37 candidate points in plain Python);
- fresh_setup:   a new OSQP problem set up and solved each call (sparse matrices built per call);
- rebuilt:       the QP written the way CBF code usually is: a cvxpy problem built each call and
                 solved with OSQP.
Each time covers building the matrices from the state plus the solve.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fovguard.common.calibration import (
    FORMAT,
    Calibration,
    DataSource,
    SceneTable,
    calibration_settings,
    default_edges,
    load_calibration,
)
from fovguard.common.config import FovguardConfig, load_config
from fovguard.common.stats import percentiles

BLOCK = 50
HELP = "median/p99 microseconds of one CBF-QP filter call vs a fresh OSQP setup and a cvxpy rebuild"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--calls", type=int, default=3000, help="calls per variant")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--calibration", help="calibration file for the conformal variant (default: an example grid)")


def example_calibration(cfg: FovguardConfig) -> Calibration:
    """A calibration of the default bins with made-up quantiles that grow with range and near the edge."""
    r_edges, p_edges = default_edges(cfg)
    shape = (len(r_edges) - 1, len(p_edges) - 1)
    grid = lambda f: tuple(tuple(f(i, j) for j in range(shape[1])) for i in range(shape[0]))  # noqa: E731
    table = SceneTable(
        n=grid(lambda i, j: 100), group=grid(lambda i, j: i * shape[1] + j),
        q_phi_rad=grid(lambda i, j: 0.03 + 0.01 * i + 0.04 * j), q_L_m=grid(lambda i, j: 0.05 * 2 ** i),
        mlp_n=grid(lambda i, j: 100), mlp_q_phi_rad=grid(lambda i, j: 0.1), data=(DataSource(
            env="example", seeds=(0,), frames_per_drive=1, scores=100),),
    )
    return Calibration(format=FORMAT, model="example", model_sha256="0" * 64, alpha=0.05, min_scores=1,
                       settings=calibration_settings(cfg), range_edges_m=r_edges, abs_phi_edges_rad=p_edges,
                       head=table, chain=table)


def _states(n: int, seed: int, cfg: FovguardConfig):
    from fovguard.agents.control.cbf import Measurement
    from fovguard.agents.control.formation import FormationController

    rng = np.random.default_rng(seed)
    ctrl = FormationController(cfg.controller)
    for _ in range(n):
        m = Measurement(rng.uniform(0.8, 6.0), rng.uniform(-1.2, 1.2), rng.uniform(-0.5, 0.5))
        u_l = np.array([rng.uniform(0.0, 0.6), rng.uniform(-0.4, 0.4)])
        nominal = ctrl.command(*m, u_l, rng.uniform(1.0, 2.0), rng.uniform(-1.0, 1.0))
        yield m, u_l, nominal


def _stats(us: list[float]) -> dict:
    q = percentiles(us, digits=2)
    return {"median": q["p50"], "p99": q["p99"]}


def run(args: argparse.Namespace) -> dict:
    import cvxpy as cp  # the solvers and the filter: only for this target
    import osqp
    from scipy import sparse

    from fovguard.agents.control.cbf import CBFFilter, SafeSet, constraint_rows, exact_qp, qp_rows
    from fovguard.agents.control.margin import ConformalMargin

    cfg = FovguardConfig()
    safe = SafeSet.from_config(cfg.camera, cfg.cbf)
    filt = CBFFilter(safe, cfg.cbf, cfg.actuator, cfg.controller)
    cal = load_calibration(args.calibration) if args.calibration else example_calibration(cfg)
    conformal_cbf = load_config(None, {"cbf.margin": "conformal", "cbf.calibration": args.calibration or "example"}).cbf
    conformal_safe = SafeSet.from_config(cfg.camera, conformal_cbf, ConformalMargin(cal, "chain"))
    conformal = CBFFilter(conformal_safe, cfg.cbf, cfg.actuator, cfg.controller)
    gamma, d = tuple(cfg.cbf.gamma), cfg.controller.d_m
    ub = np.array([cfg.actuator.v_max_mps, cfg.actuator.w_max_rps])
    P = np.diag([cfg.cbf.weight_v, cfg.cbf.weight_w])
    eps = dict(eps_abs=cfg.cbf.eps, eps_rel=cfg.cbf.eps, max_iter=cfg.cbf.max_iter, polishing=False)
    states = list(_states(args.calls, args.seed, cfg))
    times: dict[str, list[float]] = {"filter": [], "conformal": [], "exact": [], "fresh": [], "rebuilt": []}
    sols: dict[str, list] = {name: [] for name in times}
    p, box = (cfg.cbf.weight_v, cfg.cbf.weight_w), (cfg.actuator.v_max_mps, cfg.actuator.w_max_rps)

    def exact(m, u_l, nominal):
        G, b, _ = constraint_rows(m, u_l, safe, gamma, d)
        return exact_qp(p, (float(nominal[0]), float(nominal[1])), qp_rows(G, b, box))

    def rows(m, u_l):
        G, b, _ = constraint_rows(m, u_l, safe, gamma, d)
        return np.reshape(G, (4, 2)), np.asarray(b)

    def fresh(m, u_l, nominal):
        G, b = rows(m, u_l)
        prob = osqp.OSQP()
        A = sparse.csc_matrix(np.vstack([np.eye(2), G]))
        prob.setup(sparse.csc_matrix(P), -P @ nominal, A, np.r_[-ub, b], np.r_[ub, np.full(4, np.inf)],
                   verbose=False, **eps)
        return prob.solve(raise_error=False).x

    def rebuilt(m, u_l, nominal):
        G, b = rows(m, u_l)
        u = cp.Variable(2)
        qp = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u - nominal, P)), [G @ u >= b, u >= -ub, u <= ub])
        qp.solve(solver=cp.OSQP, **eps)
        return u.value

    variants = {
        "filter": lambda m, u_l, n: filt.certify(n, m, u_l).u,
        "conformal": lambda m, u_l, n: conformal.certify(n, m, u_l).u,
        "exact": exact, "fresh": fresh, "rebuilt": rebuilt,
    }
    # Blocks of BLOCK calls per variant, interleaved: side by side in time, yet each variant runs
    # with its own code and data in cache, as it would in a control loop.
    for k in range(0, len(states), BLOCK):
        for name, fn in variants.items():
            for m, u_l, nominal in states[k : k + BLOCK]:
                t0 = time.perf_counter()
                x = fn(m, u_l, nominal)
                times[name].append((time.perf_counter() - t0) * 1e6)
                sols[name].append(x)
    max_diff = max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for other in ("exact", "fresh", "rebuilt")
        for a, b in zip(sols["filter"], sols[other])
        if b is not None
    )
    f, cf, ex, fr, rb = (_stats(times[k]) for k in ("filter", "conformal", "exact", "fresh", "rebuilt"))
    return {
        "calls": args.calls,
        "filter_us": f,
        "conformal_filter_us": cf,
        "conformal_margins": args.calibration or "example grid",
        "exact_qp_us": ex,
        "fresh_setup_us": fr,
        "rebuilt_us": rb,
        "speedup_vs_fresh": round(fr["median"] / f["median"], 2),
        "speedup_vs_rebuilt": round(rb["median"] / f["median"], 2),
        "rebuilt_with": f"cvxpy {cp.__version__}: Problem built each call, solved with OSQP",
        "max_abs_solution_difference": max_diff,
        "osqp": osqp.__version__,
    }

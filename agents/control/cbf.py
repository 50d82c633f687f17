"""CBF-QP field-of-view safety filter (paper Section IV) and the pass-through baseline.

Safe set of pair i: D_min <= L <= D_max and -psi_max <= phi <= psi_max, as four barriers

    h1 = L - D_min,  h2 = D_max - L,  h3 = phi + psi_max,  h4 = psi_max - phi.

The filter enforces a smaller set (SafeSet.from_config): margins, and the bearing bound narrowed
by the leader's half-width r seen at range L, beta(L) = atan(r / L), so that the whole body
stays in view: h3 = phi + psi - beta(L), h4 = psi - phi - beta(L). Then dh3/dt and dh4/dt gain
k dL/dt with k = -beta'(L) = r / (L^2 + r^2), which adds k times the L row of g to their rows of
G and k times the L row of f u_{i-1} to their drift.

Forward invariance with linear class-K functions gamma_j h_j needs, affine in u_i = [v, omega],

    G u_i >= b,   G = A g(phi, L) + Cbar,   b = -gamma * h - (A f(alpha, L) - Cbar) u_{i-1},

and the filter picks the u_i in the actuator box closest to the nominal command in the P norm.
Both filters share one entry point, `certify(nominal, meas, u_leader) -> FilterResult`, in the
manner of safe-control-gym's safety filters.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
import osqp
from scipy import sparse

from agents.control.formation import f_matrix, g_matrix
from common.config import ActuatorConfig, CameraConfig, CBFConfig, ControllerConfig

# Barrier rows: A r + C (theta_i - theta_{i-1}) with r = [L, alpha] (paper eq. compact CBF).
_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
_CBAR = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


class Measurement(NamedTuple):
    """What the follower knows of its pair: L [m], alpha [rad], phi [rad]."""

    L: float
    alpha: float
    phi: float


@dataclass(frozen=True)
class SafeSet:
    """Bounds the filter enforces: [L_min, L_max] metres and |phi| <= psi - atan(r / L) rad,
    r [m] the leader's half-width (0: its centre only)."""

    L_min: float
    L_max: float
    psi: float
    r: float = 0.0

    @classmethod
    def from_config(cls, camera: CameraConfig, cbf: CBFConfig) -> "SafeSet":
        """The camera's set, shrunk by the filter's margins and the leader's half-width."""
        return cls(
            L_min=camera.depth_min_m + cbf.margin_m,
            L_max=camera.depth_max_m - cbf.margin_m,
            psi=camera.psi_max_rad - cbf.margin_rad,
            r=cbf.leader_half_width_m,
        )

    def barriers(self, L: float, phi: float) -> tuple[float, float, float, float]:
        """h1..h4; all >= 0 inside the set."""
        psi = self.psi - math.atan2(self.r, L)
        return (L - self.L_min, self.L_max - L, phi + psi, psi - phi)

    def width_gain(self, L: float) -> float:
        """k = d/dL of the bearing bound psi - atan(r / L): r / (L^2 + r^2) [rad/m]."""
        return self.r / (L * L + self.r * self.r) if self.r > 0.0 else 0.0


@dataclass
class FilterResult:
    """A certified command and how it was obtained."""

    u: np.ndarray  # [v m/s, omega rad/s], always finite and inside the actuator box
    u_nominal: np.ndarray
    h: tuple[float, float, float, float]
    active: tuple[bool, bool, bool, bool] = (False, False, False, False)
    modified: bool = False  # the filter changed the nominal command
    slack: float = 0.0  # largest barrier relaxation needed (0 when the QP was feasible)
    status: str = "passthrough"
    solve_us: float = 0.0


class SafetyFilter(Protocol):
    def certify(self, nominal: np.ndarray, meas: Measurement, u_leader: np.ndarray) -> FilterResult: ...


_SOLVED = (1, 2)  # OSQP status_val: solved, solved inaccurate


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _stop(nominal: np.ndarray, h: tuple, status: str) -> FilterResult:
    return FilterResult(u=np.zeros(2), u_nominal=np.asarray(nominal, float), h=h, modified=True, status=status)


def constraint_rows(
    meas: Measurement, u_leader: np.ndarray, safe: SafeSet, gamma: tuple, d: float
) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(G, b, h) of the barrier constraints G u >= b at this state (4x2, 4, 4)."""
    h = safe.barriers(meas.L, meas.phi)
    k = safe.width_gain(meas.L)
    A = _A + np.array([[0.0, 0.0], [0.0, 0.0], [k, 0.0], [k, 0.0]])  # the bearing rows also see dL/dt
    G = A @ g_matrix(meas.phi, meas.L, d) + _CBAR
    b = -np.asarray(gamma) * np.asarray(h) - (A @ f_matrix(meas.alpha, meas.L) - _CBAR) @ np.asarray(u_leader, float)
    return G, b, h


class PassThroughFilter:
    """The baseline: returns the nominal command (clipped to the actuator box) with barrier values."""

    def __init__(self, safe: SafeSet, actuator: ActuatorConfig) -> None:
        self.safe = safe
        self._ub = np.array([actuator.v_max_mps, actuator.w_max_rps])

    def certify(self, nominal: np.ndarray, meas: Measurement, u_leader: np.ndarray) -> FilterResult:
        h = self.safe.barriers(meas.L, meas.phi)
        nominal = np.asarray(nominal, float)
        if not _finite(*nominal, *meas):
            return _stop(nominal, h, "invalid_input")
        u = np.clip(nominal, -self._ub, self._ub)
        return FilterResult(u=u, u_nominal=nominal, h=h, modified=bool(np.any(u != nominal)))


class CBFFilter:
    """CBF-QP solved with OSQP; the problems are set up once and updated in place each call.

    Two problems share the structure: the hard QP (box + four barriers) and, used only when the
    hard one is infeasible, a relaxed QP with one slack per barrier weighted by slack_weight.
    """

    _INF = 1.0e20

    def __init__(self, safe: SafeSet, cbf: CBFConfig, actuator: ActuatorConfig, controller: ControllerConfig) -> None:
        self.safe = safe
        self.gamma = tuple(cbf.gamma)
        self.d = controller.d_m
        self._w = (cbf.weight_v, cbf.weight_w)
        self._ub = np.array([actuator.v_max_mps, actuator.w_max_rps])
        self._box = (actuator.v_max_mps, actuator.w_max_rps)
        self._q = np.zeros(2)
        self._soft_q = np.zeros(6)
        settings = dict(
            verbose=False, eps_abs=cbf.eps, eps_rel=cbf.eps, max_iter=cbf.max_iter,
            polishing=False, warm_starting=True, check_termination=5,
        )
        # Hard QP: x = [v, w]; rows 0-1 box, rows 2-5 barriers. Every G entry stored explicitly
        # (even when 0) so that the sparsity pattern never changes and Ax can be updated in place.
        self._hard = osqp.OSQP()
        P = sparse.csc_matrix(np.diag(self._w))
        A = sparse.csc_matrix(
            (np.ones(10), np.array([0, 2, 3, 4, 5, 1, 2, 3, 4, 5]), np.array([0, 5, 10])), shape=(6, 2)
        )
        self._hard_l = np.concatenate([-self._ub, np.zeros(4)])
        self._hard_u = np.concatenate([self._ub, np.full(4, self._INF)])
        self._hard.setup(P, np.zeros(2), A, self._hard_l, self._hard_u, **settings)
        self._hard_Ax = np.ones(10)
        # Relaxed QP: x = [v, w, s1..s4]; cost 1/2 (u - u_nom)' P (u - u_nom) + slack_weight/2 |s|^2.
        # Rows 0-1 box on u, rows 2-5 G u + s >= b, rows 6-9 s >= 0. It runs only when the hard QP
        # is infeasible, so it may take more ADMM iterations; polishing makes its answer exact.
        self._soft = osqp.OSQP()
        rho = cbf.slack_weight
        Ps = sparse.csc_matrix(np.diag([*self._w, rho, rho, rho, rho]))
        idx = [0, 2, 3, 4, 5, 1, 2, 3, 4, 5] + [r for j in range(4) for r in (2 + j, 6 + j)]
        ptr = [0, 5, 10, 12, 14, 16, 18]
        vals = np.ones(len(idx))
        As = sparse.csc_matrix((vals, np.array(idx), np.array(ptr)), shape=(10, 6))
        self._soft_l = np.concatenate([-self._ub, np.zeros(8)])
        self._soft_u = np.concatenate([self._ub, np.full(8, self._INF)])
        self._soft_Ax = vals.copy()
        soft = {**settings, "eps_abs": 1e-5, "eps_rel": 1e-5, "polishing": True, "max_iter": 20 * cbf.max_iter}
        self._soft.setup(Ps, np.zeros(6), As, self._soft_l, self._soft_u, **soft)

    def _rows(self, meas: Measurement, u_leader: np.ndarray) -> tuple[list, list, tuple]:
        """G (row-major, 8 numbers) and b (4) in plain floats: cheaper than numpy for 2x4."""
        L, alpha, phi = meas
        d = self.d
        c, s = math.cos(phi), math.sin(phi)
        g00, g01, g10, g11 = -c, -d * s, -s / L, d * c / L
        ca, sa = math.cos(alpha), math.sin(alpha)
        f00, f10 = ca, -sa / L  # f = [[cos a, 0], [-sin a / L, 1]]
        vl, wl = float(u_leader[0]), float(u_leader[1])
        fL = f00 * vl  # row L of f u_leader
        fa = f10 * vl + wl  # row alpha of f u_leader
        h = self.safe.barriers(L, phi)
        k = self.safe.width_gain(L)
        g1, g2, g3, g4 = self.gamma
        # A g + Cbar: rows (g_L), (-g_L), (-g_a - [0,1] + k g_L), (g_a + [0,1] + k g_L);
        # (A f - Cbar) u_l likewise.
        G = [g00, g01, -g00, -g01, -g10 + k * g00, -g11 - 1.0 + k * g01, g10 + k * g00, g11 + 1.0 + k * g01]
        b = [-g1 * h[0] - fL, -g2 * h[1] + fL, -g3 * h[2] + fa - wl - k * fL, -g4 * h[3] - fa + wl - k * fL]
        return G, b, h

    def certify(self, nominal: np.ndarray, meas: Measurement, u_leader: np.ndarray) -> FilterResult:
        """The box-feasible command closest to `nominal` that keeps the barriers invariant."""
        t0 = time.perf_counter()
        nv, nw = float(nominal[0]), float(nominal[1])
        if not _finite(nv, nw, *meas, float(u_leader[0]), float(u_leader[1])) or meas.L <= 0.0:
            return _stop(np.array([nv, nw]), self.safe.barriers(meas.L, meas.phi), "invalid_input")
        G, b, h = self._rows(meas, u_leader)
        Ax = self._hard_Ax
        Ax[1:5] = G[0::2]
        Ax[6:10] = G[1::2]
        self._hard_l[2:] = b
        wv, ww = self._w
        self._q[0], self._q[1] = -wv * nv, -ww * nw
        self._hard.update(q=self._q, l=self._hard_l, Ax=Ax)
        res = self._hard.solve(raise_error=False)
        slack = 0.0
        if res.info.status_val in _SOLVED:
            status = res.info.status
            x, y = res.x, res.y[2:]
        else:
            Axs = self._soft_Ax
            Axs[1:5] = G[0::2]
            Axs[6:10] = G[1::2]
            self._soft_l[2:6] = b
            self._soft_q[:2] = self._q
            self._soft.update(q=self._soft_q, l=self._soft_l, Ax=Axs)
            res = self._soft.solve(raise_error=False)
            if res.info.status_val not in _SOLVED:
                return _stop(np.array([nv, nw]), h, f"fallback_stop ({res.info.status})")
            x, y = res.x, res.y[2:6]
            slack = max(0.0, float(max(res.x[2:])))
            status = f"relaxed ({res.info.status})"
        v, w = float(x[0]), float(x[1])
        if not (math.isfinite(v) and math.isfinite(w)):
            return _stop(np.array([nv, nw]), h, "fallback_stop (non-finite solution)")
        vm, wm = self._box
        v, w = min(max(v, -vm), vm), min(max(w, -wm), wm)
        active = tuple(abs(float(yj)) > 1e-9 for yj in y)
        return FilterResult(
            u=np.array([v, w]), u_nominal=np.array([nv, nw]), h=h, active=active,
            modified=abs(v - nv) > 1e-6 or abs(w - nw) > 1e-6, slack=slack, status=status,
            solve_us=(time.perf_counter() - t0) * 1e6,
        )


def make_filter(
    kind: str, camera: CameraConfig, cbf: CBFConfig, actuator: ActuatorConfig, controller: ControllerConfig
) -> SafetyFilter:
    """'cbf' for the CBF-QP filter, 'baseline' for the pass-through."""
    safe = SafeSet.from_config(camera, cbf)
    if kind == "cbf":
        return CBFFilter(safe, cbf, actuator, controller)
    if kind == "baseline":
        return PassThroughFilter(safe, actuator)
    raise ValueError(f"unknown controller {kind!r}: expected 'cbf' or 'baseline'")

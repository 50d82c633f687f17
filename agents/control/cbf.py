"""CBF-QP field-of-view safety filter (paper Section IV) and the pass-through baseline.

Safe set of pair i: D_min <= L <= D_max and -psi_max <= phi <= psi_max, as four barriers

    h1 = L - D_min,  h2 = D_max - L,  h3 = phi + psi_max,  h4 = psi_max - phi.

The filter enforces a smaller set (SafeSet.from_config): margins, and the bearing bound narrowed
by the leader's half-width r seen at range L, beta(L) = atan(r / L), so that the whole body
stays in view: h3 = phi + psi - beta(L), h4 = psi - phi - beta(L). Then dh3/dt and dh4/dt gain
k dL/dt with k = -beta'(L) = r / (L^2 + r^2), which adds k times the L row of g to their rows of
G and k times the L row of f u_{i-1} to their drift. The margins are fixed numbers (cbf.margin_m,
margin_rad) or conformal ones, smooth functions m_L, m_phi of the estimated (L, phi) from a
calibration (agents/control/margin.py): h1 = L - D_min - m_L, h2 = D_max - m_L - L,
h3 = phi + psi_max - beta(L) - m_phi, h4 = psi_max - phi - beta(L) - m_phi, whose gradients enter
the rows the same way (constraint_rows).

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

from fovguard.agents.control.margin import ConformalMargin
from fovguard.common.config import ActuatorConfig, CameraConfig, CBFConfig, ControllerConfig
from fovguard.common.geometry import fov_barriers
from fovguard.common.step import FilterStatus


class Measurement(NamedTuple):
    """What the follower knows of its pair: L [m], alpha [rad], phi [rad]."""

    L: float
    alpha: float
    phi: float


@dataclass(frozen=True)
class SafeSet:
    """Bounds the filter enforces: [L_min + m_L, L_max - m_L] metres and |phi| <= psi - atan(r / L) - m_phi
    rad, r [m] the leader's half-width (0: its centre only) and m_L, m_phi the conformal margins at the
    estimated state (margin; None: 0, the fixed margins being part of L_min, L_max and psi)."""

    L_min: float
    L_max: float
    psi: float
    r: float = 0.0
    margin: ConformalMargin | None = None

    @classmethod
    def from_config(cls, camera: CameraConfig, cbf: CBFConfig, margin: ConformalMargin | None = None) -> "SafeSet":
        """The camera's set, shrunk by the filter's margins (cbf.margin: fixed, or conformal from `margin`)
        and the leader's half-width."""
        if (cbf.margin == "conformal") != (margin is not None):
            raise ValueError(f"cbf.margin {cbf.margin!r} {'needs' if margin is None else 'takes no'} conformal margins")
        if margin is not None:
            return cls(camera.depth_min_m, camera.depth_max_m, camera.psi_max_rad, cbf.leader_half_width_m, margin)
        return cls(
            L_min=camera.depth_min_m + cbf.margin_m,
            L_max=camera.depth_max_m - cbf.margin_m,
            psi=camera.psi_max_rad - cbf.margin_rad,
            r=cbf.leader_half_width_m,
        )

    def barriers(self, L: float, phi: float) -> tuple[float, float, float, float]:
        """h1..h4; all >= 0 inside the set."""
        return self.barriers_and_slopes(L, phi)[0]

    def barriers_and_slopes(self, L: float, phi: float) -> tuple[tuple[float, float, float, float], tuple]:
        """(h1..h4, their slopes (dh1/dL, dh1/dphi, ..., dh4/dL, dh4/dphi)): [1] and [m/rad] for h1, h2 (metres),
        [rad/m] and [1] for h3, h4 (radians). With the half-width gain k = width_gain(L) and no conformal
        margin the slopes are (1, 0, -1, 0, k, 1, k, -1)."""
        k = self.width_gain(L)
        psi = self.psi - math.atan2(self.r, L)
        if self.margin is None:
            return fov_barriers(L, phi, self.L_min, self.L_max, psi), (1.0, 0.0, -1.0, 0.0, k, 1.0, k, -1.0)
        m_L, mL_L, mL_phi, m_phi, mphi_L, mphi_phi = self.margin.at(L, phi)
        h = fov_barriers(L, phi, self.L_min + m_L, self.L_max - m_L, psi - m_phi)
        return h, (1.0 - mL_L, -mL_phi, -1.0 - mL_L, -mL_phi, k - mphi_L, 1.0 - mphi_phi, k - mphi_L, -1.0 - mphi_phi)

    def width_gain(self, L: float) -> float:
        """k = d/dL of the bearing bound psi - atan(r / L): r / (L^2 + r^2) [rad/m]."""
        return self.r / (L * L + self.r * self.r) if self.r > 0.0 else 0.0


@dataclass(slots=True)
class FilterResult:
    """A certified command and how it was obtained."""

    u: np.ndarray  # [v m/s, omega rad/s], always finite and inside the actuator box
    u_nominal: np.ndarray
    h: tuple[float, float, float, float]
    active: tuple[bool, bool, bool, bool] = (False, False, False, False)
    modified: bool = False  # the filter changed the nominal command
    slack: float = 0.0  # largest barrier relaxation needed (0 when the QP was feasible)
    status: FilterStatus = "passthrough"
    solve_us: float = 0.0
    detail: str = ""  # the solver's own words where it has them (OSQP's status name)


class SafetyFilter(Protocol):
    def certify(self, nominal: np.ndarray, meas: Measurement, u_leader: np.ndarray) -> FilterResult: ...


_SOLVED = {1: "solved", 2: "solved inaccurate"}  # OSQP's status_val and status of its two solved answers
_INF = 1.0e20  # the upper bound of the barrier rows and slacks (OSQP treats it as infinite)
_ROW_TOL = 1e-9  # exact points: a row a u >= c holds to _ROW_TOL (1 + |c|), a multiplier is >= -_ROW_TOL
Row = tuple[float, float, float]  # (a0, a1, c): the half-plane a0 v + a1 omega >= c


class OSQPProblem:
    """An OSQP problem set up once by osqp's `OSQP.setup`, then updated and solved each call through the
    solver object that `OSQP.update` and `OSQP.solve` themselves call (osqp 1.1).

    Those two wrappers add about 25 us of Python to every call (bounds clamped again, a derivative cache
    kept, a namespace built of every info field) on top of the 26 us the update and solve take; the
    answers are the same bit for bit (tests/test_cbf.py). The lower bounds must be finite (they are: the
    box and the barrier rows), since the wrapper's clamping to OSQP's infinity is skipped.
    """

    def __init__(
        self, P: sparse.csc_matrix, A: sparse.csc_matrix, lower: np.ndarray, upper: np.ndarray, **settings
    ) -> None:
        self._prob = osqp.OSQP()
        self._prob.setup(P, np.zeros(P.shape[0]), A, lower, upper, **settings)
        self._solver = self._prob._solver  # the osqp.ext_builtin.OSQPSolver that OSQP wraps

    def update_settings(self, **settings) -> None:
        self._prob.update_settings(**settings)

    def solve(self, q: np.ndarray, lower: np.ndarray, Ax: np.ndarray) -> int:
        """OSQP's status_val after replacing q, the lower bounds and A's nonzeros (same pattern)."""
        s = self._solver
        s.update_data_vec(q, lower, None)  # (q, l, u); positional: pybind11's keyword matching costs a microsecond
        s.update_data_mat(None, None, Ax, None)  # (P_x, P_i, A_x, A_i)
        s.solve()
        return s.info.status_val

    @property
    def status(self) -> str:
        """OSQP's status of the last solve (e.g. "solved", "maximum iterations reached")."""
        return self._solver.info.status

    @property
    def x(self) -> np.ndarray:
        """The last primal solution (OSQP's own array, valid until the next solve)."""
        return self._solver.solution.x

    @property
    def y(self) -> np.ndarray:
        """The last dual solution (OSQP's own array, valid until the next solve)."""
        return self._solver.solution.y


def _finite(*xs: float) -> bool:
    """All finite; also False when their sum overflows (|x| near 1e308, no state or command of a robot)."""
    try:
        return math.isfinite(math.fsum(xs))  # C, and silent for numpy floats, unlike sum
    except (OverflowError, ValueError):  # fsum's answers to an overflowing sum and to inf - inf
        return False


def _stop(nominal: np.ndarray, h: tuple, status: FilterStatus, detail: str = "") -> FilterResult:
    return FilterResult(u=np.zeros(2), u_nominal=np.asarray(nominal, float), h=h, modified=True, status=status,
                        detail=detail)


def constraint_rows(
    meas: Measurement, u_leader: np.ndarray, safe: SafeSet, gamma: tuple, d: float
) -> tuple[list[float], list[float], tuple[float, float, float, float]]:
    """(G, b, h) of the barrier constraints G u >= b at this state, in plain floats (cheaper than numpy
    for 4x2): G row-major (8 numbers), b (4), h (4). Rows 1-2 in m/s, rows 3-4 in rad/s; d [m] is the
    follower's camera offset; u_leader = [v m/s, omega rad/s].

    Each barrier depends on (L, phi) only, so with its slopes (h_L, h_phi) (SafeSet.barriers_and_slopes)
    and phi' = omega_{i-1} - omega_i - alpha', its row is

        G_j = h_L g_L - h_phi (g_a + [0, 1]),   b_j = -gamma_j h_j - h_L f_L + h_phi (f_a - omega_{i-1}),

    g_L, g_a the rows of g and f_L, f_a those of f u_leader. With slopes (1, 0), (-1, 0), (k, 1), (k, -1)
    this is G = A g + Cbar and b = -gamma h - (A f - Cbar) u_leader, the bearing rows of A gaining the
    half-width gain k in their L column; a conformal margin's gradient enters through the slopes."""
    L, alpha, phi = meas
    c, s = math.cos(phi), math.sin(phi)
    g00, g01, g10, g11 = -c, -d * s, -s / L, d * c / L  # g = [[-cos phi, -d sin phi], [-sin phi / L, d cos phi / L]]
    g11 += 1.0  # the alpha row of g plus [0, 1] (from phi' = omega_{i-1} - omega_i - alpha')
    vl, wl = float(u_leader[0]), float(u_leader[1])
    fL = math.cos(alpha) * vl  # row L of f u_leader, f = [[cos a, 0], [-sin a / L, 1]]
    fa = -math.sin(alpha) / L * vl + wl  # row alpha of f u_leader
    h, (a1, p1, a2, p2, a3, p3, a4, p4) = safe.barriers_and_slopes(L, phi)
    g1, g2, g3, g4 = gamma
    G = [a1 * g00 - p1 * g10, a1 * g01 - p1 * g11, a2 * g00 - p2 * g10, a2 * g01 - p2 * g11,
         a3 * g00 - p3 * g10, a3 * g01 - p3 * g11, a4 * g00 - p4 * g10, a4 * g01 - p4 * g11]
    b = [-g1 * h[0] + p1 * fa - p1 * wl - a1 * fL, -g2 * h[1] + p2 * fa - p2 * wl - a2 * fL,
         -g3 * h[2] + p3 * fa - p3 * wl - a3 * fL, -g4 * h[3] + p4 * fa - p4 * wl - a4 * fL]
    return G, b, h


def qp_rows(G: list[float], b: list[float], ub: tuple[float, float]) -> list[Row]:
    """The eight half-planes of the QP: the four barrier rows (G row-major, 8 numbers; b) then the box
    v <= ub[0], v >= -ub[0], omega <= ub[1], omega >= -ub[1]."""
    vm, wm = ub
    return [
        (G[0], G[1], b[0]), (G[2], G[3], b[1]), (G[4], G[5], b[2]), (G[6], G[7], b[3]),
        (-1.0, 0.0, -vm), (1.0, 0.0, -vm), (0.0, -1.0, -wm), (0.0, 1.0, -wm),
    ]


def _face_point(
    rows: list[Row], p: tuple[float, float], n: tuple[float, float]
) -> tuple[float, float, list[float]] | None:
    """(v, omega, multipliers) minimising 1/2 (u - n)' diag(p) (u - n) with 0, 1 or 2 of the rows held
    as equalities: n, n's P-projection on the line, or the two lines' intersection. The multipliers
    lam solve P (u - n) = sum lam_j a_j; None when the rows are parallel (or a row is zero)."""
    (p0, p1), (n0, n1) = p, n
    if not rows:
        return n0, n1, []
    if len(rows) == 1:
        a0, a1, c = rows[0]
        q = a0 * a0 / p0 + a1 * a1 / p1
        if not q > 0.0:
            return None
        lam = (c - a0 * n0 - a1 * n1) / q
        return n0 + lam * a0 / p0, n1 + lam * a1 / p1, [lam]
    (a0, a1, c), (e0, e1, f) = rows
    det = a0 * e1 - a1 * e0
    if abs(det) <= 1e-12 * math.hypot(a0, a1) * math.hypot(e0, e1):
        return None
    v, w = (c * e1 - f * a1) / det, (a0 * f - e0 * c) / det
    r0, r1 = p0 * (v - n0), p1 * (w - n1)
    return v, w, [(r0 * e1 - r1 * e0) / det, (a0 * r1 - a1 * r0) / det]


def _holds(rows: list[Row], v: float, w: float) -> bool:
    """Every row holds at (v, omega) to _ROW_TOL (1 + |c|); False for NaN."""
    for a0, a1, c in rows:
        if not a0 * v + a1 * w >= c - _ROW_TOL * (1.0 + abs(c)):
            return False
    return True


def exact_qp(p: tuple[float, float], u_nom: tuple[float, float], rows: list[Row]) -> tuple[float, float] | None:
    """Exact minimiser of 1/2 (u - u_nom)' diag(p) (u - u_nom) over the half-planes `rows` (qp_rows).

    u = (v [m/s], omega [rad/s]); p > 0 the weights [1/(m/s)^2, 1/(rad/s)^2]. With two variables the
    optimum has at most two independent active rows, so it is the cheapest of the candidates that
    satisfy every row (to _ROW_TOL (1 + |c|)): u_nom, its P-projection on each row's line and each
    pair's intersection (37 for eight rows). Returns it, or None when no candidate satisfies every
    row, i.e. the QP is infeasible (or its input is not finite). Never raises.
    """
    best, best_cost = None, math.inf
    sets = [[]] + [[r] for r in rows] + [[r, r2] for i, r in enumerate(rows) for r2 in rows[i + 1:]]
    for active in sets:
        pt = _face_point(active, p, u_nom)
        if pt is None or not _holds(rows, pt[0], pt[1]):
            continue
        cost = p[0] * (pt[0] - u_nom[0]) ** 2 + p[1] * (pt[1] - u_nom[1]) ** 2
        if cost < best_cost:
            best, best_cost = (pt[0], pt[1]), cost
    return best


def certified_point(
    p: tuple[float, float], u_nom: tuple[float, float], rows: list[Row], active: list[int]
) -> tuple[float, float] | None:
    """The exact optimum if `active` (indices into rows) is the optimal active set, else None.

    The point of the face `active` closest to u_nom (P norm) is the optimum exactly when it satisfies
    every row and its multipliers are >= 0 (the KKT conditions, sufficient for this convex QP)."""
    if len(active) > 2:
        return None
    pt = _face_point([rows[j] for j in active], p, u_nom)
    if pt is None or min(pt[2], default=0.0) < -_ROW_TOL or not _holds(rows, pt[0], pt[1]):
        return None
    return pt[0], pt[1]


def _settings(cbf: CBFConfig) -> dict:
    """OSQP settings of the hard QP (the relaxed one changes tolerance, polishing and iterations)."""
    return dict(verbose=False, eps_abs=cbf.eps, eps_rel=cbf.eps, max_iter=cbf.max_iter,
                polishing=False, warm_starting=True, check_termination=5)


def hard_qp(
    weights: tuple[float, float], box: tuple[float, float], cbf: CBFConfig
) -> tuple[sparse.csc_matrix, sparse.csc_matrix, np.ndarray, np.ndarray, dict]:
    """(P, A, lower, upper, OSQP settings) of the filter's hard QP at setup: x = [v m/s, omega rad/s], cost
    1/2 x' diag(weights) x + q' x; rows 0-1 the box |v| <= box[0], |omega| <= box[1], rows 2-5 the barriers
    G x >= b (placeholders here: each call sets q, b and G). Every G entry is stored explicitly (even when
    0) so that the sparsity pattern never changes and A's nonzeros can be replaced in place, column-major:
    v column rows 0, 2-5, omega column rows 1, 2-5."""
    P = sparse.csc_matrix(np.diag(weights))
    A = sparse.csc_matrix((np.ones(10), np.array([0, 2, 3, 4, 5, 1, 2, 3, 4, 5]), np.array([0, 5, 10])), shape=(6, 2))
    ub = np.array(box)
    lower, upper = np.concatenate([-ub, np.zeros(4)]), np.concatenate([ub, np.full(4, _INF)])
    return P, A, lower, upper, _settings(cbf)


def relaxed_qp(
    weights: tuple[float, float], box: tuple[float, float], cbf: CBFConfig
) -> tuple[sparse.csc_matrix, sparse.csc_matrix, np.ndarray, np.ndarray, dict]:
    """(P, A, lower, upper, OSQP settings) of the relaxed QP, used only when the hard one is infeasible:
    x = [v, omega, s1..s4], cost 1/2 (u - u_nom)' diag(weights) (u - u_nom) + slack_weight/2 |s|^2; rows
    0-1 the box on u, rows 2-5 G u + s >= b, rows 6-9 s >= 0 (A's first ten nonzeros laid out as hard_qp's).
    It may take more ADMM iterations than the hard QP; polishing makes its answer exact."""
    rho = cbf.slack_weight
    P = sparse.csc_matrix(np.diag([*weights, rho, rho, rho, rho]))
    idx = [0, 2, 3, 4, 5, 1, 2, 3, 4, 5] + [r for j in range(4) for r in (2 + j, 6 + j)]
    A = sparse.csc_matrix((np.ones(len(idx)), np.array(idx), np.array([0, 5, 10, 12, 14, 16, 18])), shape=(10, 6))
    ub = np.array(box)
    lower, upper = np.concatenate([-ub, np.zeros(8)]), np.concatenate([ub, np.full(8, _INF)])
    settings = {**_settings(cbf), "eps_abs": 1e-5, "eps_rel": 1e-5, "polishing": True, "max_iter": 20 * cbf.max_iter}
    return P, A, lower, upper, settings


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

    A nominal command that already satisfies the box and every barrier row is the optimum and is
    returned as it is, without a solve. Two problems share the structure: the hard QP (box + four
    barriers) and, used only when the hard one is infeasible, a relaxed QP with one slack per
    barrier weighted by slack_weight.
    OSQP's hard answer is used only once checked: the active set its duals name must give a point that
    passes the KKT conditions (certified_point), so the answer is the exact optimum. An unchecked or
    unsolved one (iteration limit, inaccurate, infeasible) is replaced by exact_qp, which also decides
    whether the relaxed QP is needed.
    """

    def __init__(self, safe: SafeSet, cbf: CBFConfig, actuator: ActuatorConfig, controller: ControllerConfig) -> None:
        self.safe = safe
        self.gamma = tuple(cbf.gamma)
        self.d = controller.d_m
        self._w = (cbf.weight_v, cbf.weight_w)
        self._box = (actuator.v_max_mps, actuator.w_max_rps)
        self._q = np.zeros(2)
        self._soft_q = np.zeros(6)
        P, A, self._hard_l, upper, settings = hard_qp(self._w, self._box, cbf)
        self._hard = OSQPProblem(P, A, self._hard_l, upper, **settings)
        self._hard_Ax = A.data.copy()
        Ps, As, self._soft_l, upper, soft = relaxed_qp(self._w, self._box, cbf)
        self._soft = OSQPProblem(Ps, As, self._soft_l, upper, **soft)
        self._soft_Ax = As.data.copy()

    def _hard_solve(
        self, G: list[float], b: list[float], nominal: tuple[float, float]
    ) -> tuple[tuple[float, float] | None, tuple[bool, ...], FilterStatus, str]:
        """(u, active barriers, status, OSQP's status name) of the hard QP: "solved", the point of the active
        set OSQP's duals name when OSQP says solved (accurate or not) and that point passes the KKT check,
        else "exact", exact_qp's answer (u None: infeasible)."""
        Ax, lower = self._hard_Ax, self._hard_l  # hard_qp's layout
        Ax[1], Ax[2], Ax[3], Ax[4], Ax[6], Ax[7], Ax[8], Ax[9] = G[0], G[2], G[4], G[6], G[1], G[3], G[5], G[7]
        lower[2], lower[3], lower[4], lower[5] = b
        status_val = self._hard.solve(self._q, lower, Ax)
        rows = qp_rows(G, b, self._box)
        if status_val in _SOLVED:
            # duals: box rows 0-1 (> 0: upper bound active, < 0: lower), barrier rows 2-5 (< 0: active)
            yv, yw, y1, y2, y3, y4 = self._hard.y.tolist()
            barriers = (y1 < -1e-9, y2 < -1e-9, y3 < -1e-9, y4 < -1e-9)
            active = [j for j in range(4) if barriers[j]]
            if abs(yv) > 1e-9:
                active.append(4 if yv > 0.0 else 5)  # qp_rows' box order: v <= v_max, v >= -v_max, omega ...
            if abs(yw) > 1e-9:
                active.append(6 if yw > 0.0 else 7)
            u = certified_point(self._w, nominal, rows, active)
            if u is not None:
                return u, barriers, "solved", _SOLVED[status_val]
        detail = self._hard.status
        u = exact_qp(self._w, nominal, rows)
        tight = (False,) * 4 if u is None else tuple(
            a0 * u[0] + a1 * u[1] - c <= _ROW_TOL * (1.0 + abs(c)) for a0, a1, c in rows[:4]
        )
        return u, tight, "exact", detail

    def certify(self, nominal: np.ndarray, meas: Measurement, u_leader: np.ndarray) -> FilterResult:
        """The box-feasible command closest to `nominal` that keeps the barriers invariant; never raises."""
        t0 = time.perf_counter()
        nv, nw = float(nominal[0]), float(nominal[1])
        if not _finite(nv, nw, *meas, float(u_leader[0]), float(u_leader[1])) or meas.L <= 0.0:
            return _stop(np.array([nv, nw]), self.safe.barriers(meas.L, meas.phi), "invalid_input")
        G, b, h = constraint_rows(meas, u_leader, self.safe, self.gamma, self.d)
        if not math.isfinite(sum(G) + sum(b)):  # finite input, yet overflowing rows (L near 0)
            return _stop(np.array([nv, nw]), h, "invalid_input")
        vm, wm = self._box
        if abs(nv) <= vm and abs(nw) <= wm and all(G[2 * j] * nv + G[2 * j + 1] * nw >= b[j] for j in range(4)):
            # the nominal satisfies every row: it is the strictly convex QP's optimum, no solver needed
            return FilterResult(u=np.array([nv, nw]), u_nominal=np.array([nv, nw]), h=h, active=(False,) * 4,
                                modified=False, status="solved", solve_us=(time.perf_counter() - t0) * 1e6)
        wv, ww = self._w
        self._q[0], self._q[1] = -wv * nv, -ww * nw
        u, active, status, detail = self._hard_solve(G, b, (nv, nw))
        slack = 0.0
        if u is None:
            Axs = self._soft_Ax
            Axs[1:5] = G[0::2]
            Axs[6:10] = G[1::2]
            self._soft_l[2:6] = b
            self._soft_q[:2] = self._q
            soft = self._soft
            status_val = soft.solve(self._soft_q, self._soft_l, Axs)
            if status_val not in _SOLVED:
                return _stop(np.array([nv, nw]), h, "fallback_stop", soft.status)
            x, y = soft.x, soft.y
            u = float(x[0]), float(x[1])
            if not _finite(*u):
                return _stop(np.array([nv, nw]), h, "fallback_stop", "non-finite solution")
            active = tuple(abs(float(yj)) > 1e-9 for yj in y[2:6])
            slack = max(0.0, float(max(x[2:])))
            status, detail = "relaxed", _SOLVED[status_val]
        v, w = min(max(u[0], -vm), vm), min(max(u[1], -wm), wm)
        return FilterResult(
            u=np.array([v, w]), u_nominal=np.array([nv, nw]), h=h, active=active,
            modified=abs(v - nv) > 1e-6 or abs(w - nw) > 1e-6, slack=slack, status=status,
            solve_us=(time.perf_counter() - t0) * 1e6, detail=detail,
        )


def make_filter(
    kind: str, camera: CameraConfig, cbf: CBFConfig, actuator: ActuatorConfig, controller: ControllerConfig,
    margin: ConformalMargin | None = None,
) -> SafetyFilter:
    """'cbf' for the CBF-QP filter, 'baseline' for the pass-through; margin: the calibration's margins when
    cbf.margin is 'conformal'."""
    safe = SafeSet.from_config(camera, cbf, margin)
    if kind == "cbf":
        return CBFFilter(safe, cbf, actuator, controller)
    if kind == "baseline":
        return PassThroughFilter(safe, actuator)
    raise ValueError(f"unknown controller {kind!r}: expected 'cbf' or 'baseline'")

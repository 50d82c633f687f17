"""The conformal safety margins: a smooth function of the estimated state (L~ [m], phi~ [rad]).

A calibration (common/calibration.py) gives one quantile per bin of (L, |phi|). The filter needs
margins m_L(L, phi) [m] and m_phi(L, phi) [rad] that are differentiable (their gradient enters the
barrier rows), so each axis gets nodes at its bin centres and its inner bin edges, and the margin
is the tensor-product smoothstep blend of the 2 x 2 node values q around (x, y) = (L, |phi|),

    s(t) = t^2 (3 - 2 t),   m = (1 - s_y) ((1 - s_x) q00 + s_x q10) + s_y ((1 - s_x) q01 + s_x q11),

t in [0, 1] the position between the lower and the upper node on each axis. A centre node carries
its bin's quantile, an edge node the largest quantile of the bins it touches, so the margin is
never below the quantile of the bin the estimate lies in (the per-bin guarantee carries over) and
is exactly that quantile at each bin's centre. s'(0) = s'(1) = 0 makes the margin C1 with a zero
gradient at every node; below the first and above the last node it is constant. The first |phi|
node is the centre of the centre bin (> 0), so the margin is flat around phi = 0 and |phi| costs
no smoothness.
"""

from __future__ import annotations

import bisect
from pathlib import Path

from fovguard.common.calibration import Calibration, Scene, load_checked, scene_of
from fovguard.common.config import FovguardConfig

# (m_L [m], dm_L/dL [1], dm_L/dphi [m/rad], m_phi [rad], dm_phi/dL [rad/m], dm_phi/dphi [1]) at a state: a plain
# tuple, since building a NamedTuple would cost as much as the rest of the call.
MarginValue = tuple[float, float, float, float, float, float]


def _nodes(edges: tuple[float, ...]) -> tuple[list[float], list[tuple[int, ...]]]:
    """Node positions along one axis (each bin's centre and each inner edge, ascending) and the bins each touches."""
    pos: list[float] = []
    touches: list[tuple[int, ...]] = []
    for i in range(len(edges) - 1):
        if i > 0:
            pos.append(edges[i])
            touches.append((i - 1, i))
        pos.append(0.5 * (edges[i] + edges[i + 1]))
        touches.append((i,))
    return pos, touches


def _blend(nodes: list[float], inv_width: list[float], x: float) -> tuple[int, float, float]:
    """(k, s, ds/dx): x between nodes k and k+1 with blend weight s on node k+1; constant outside the nodes
    (and the first node's value for NaN). inv_width[k] = 1 / (nodes[k+1] - nodes[k])."""
    if not x > nodes[0]:
        return 0, 0.0, 0.0
    if x >= nodes[-1]:
        return len(nodes) - 2, 1.0, 0.0
    k = bisect.bisect_right(nodes, x) - 1
    t = (x - nodes[k]) * inv_width[k]
    return k, t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) * inv_width[k]


class ConformalMargin:
    """m_L and m_phi of one scene of a calibration as smooth functions of the estimated (L, phi) (module
    docstring)."""

    def __init__(self, cal: Calibration, scene: Scene) -> None:
        self.range_nodes, r_touch = _nodes(cal.range_edges_m)
        self.phi_nodes, p_touch = _nodes(cal.abs_phi_edges_rad)
        self._inv_r = [1.0 / (b - a) for a, b in zip(self.range_nodes, self.range_nodes[1:])]
        self._inv_p = [1.0 / (b - a) for a, b in zip(self.phi_nodes, self.phi_nodes[1:])]

        def node_values(q: tuple[tuple[float, ...], ...]) -> list[list[float]]:
            return [[max(q[i][j] for i in ri for j in pj) for pj in p_touch] for ri in r_touch]

        table = cal.table(scene)
        q_L, q_phi = node_values(table.q_L_m), node_values(table.q_phi_rad)
        # per cell between nodes (i, j) and (i + 1, j + 1): the corner values of m_L, then of m_phi, at
        # (x, y) = (0, 0), (1, 0), (0, 1), (1, 1)
        corners = lambda i, j: ((i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1))  # noqa: E731
        self._cells = [[tuple(q[a][b] for q in (q_L, q_phi) for a, b in corners(i, j))
                        for j in range(len(self.phi_nodes) - 1)] for i in range(len(self.range_nodes) - 1)]

    def at(self, L: float, phi: float) -> MarginValue:
        """(m_L, dm_L/dL, dm_L/dphi, m_phi, dm_phi/dL, dm_phi/dphi) at the estimated state L [m], phi [rad]
        (MarginValue; plain floats: it runs in every filter call)."""
        i, sx, dsx = _blend(self.range_nodes, self._inv_r, L)
        sign = -1.0 if phi < 0.0 else 1.0
        j, sy, dsy = _blend(self.phi_nodes, self._inv_p, sign * phi)
        dsy *= sign  # d|phi|/dphi
        a, b, c, d, e, f, g, h = self._cells[i][j]
        low, high = a + sx * (b - a), c + sx * (d - c)  # m_L along L at the lower and the upper |phi| node
        low2, high2 = e + sx * (f - e), g + sx * (h - g)  # the same for m_phi
        return (low + sy * (high - low), dsx * ((b - a) + sy * ((d - c) - (b - a))), dsy * (high - low),
                low2 + sy * (high2 - low2), dsx * ((f - e) + sy * ((h - g) - (f - e))), dsy * (high2 - low2))


def load_margin(cfg: FovguardConfig, model: str | Path | None, leader: int) -> ConformalMargin | None:
    """None with cbf.margin 'fixed'; with 'conformal' the margins of cfg.cbf.calibration for the follower of robot
    `leader` (its scene, common.calibration.scene_of), refused (CalibrationError, one line) unless made for the
    model file `model` (None: no model in use, e.g. an oracle) and cfg's settings."""
    if cfg.cbf.margin != "conformal":
        return None
    return ConformalMargin(load_checked(cfg.cbf.calibration, cfg, model), scene_of(leader))

"""The conformal margin: never below its bin's quantile, its bin's quantile at each centre, C1 with the
gradient it reports, flat around phi = 0."""

import math
from collections import namedtuple

import numpy as np
import pytest

from conftest import calibration_doc
from fovguard.agents.control.margin import ConformalMargin
from fovguard.common.calibration import Calibration

CAL = Calibration.model_validate(calibration_doc(seed=3))
MARGIN = ConformalMargin(CAL, "chain")
TABLE = CAL.chain
R, P = CAL.range_edges_m, CAL.abs_phi_edges_rad
Named = namedtuple("Named", "m_L dmL_dL dmL_dphi m_phi dmphi_dL dmphi_dphi")  # the order of MarginValue


def _at(L: float, phi: float) -> Named:
    return Named(*MARGIN.at(L, phi))


def _states(n: int, seed: int = 0) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    return [(float(rng.uniform(R[0] - 0.2, R[-1] + 0.5)), float(rng.uniform(-P[-1] - 0.05, P[-1] + 0.05)))
            for _ in range(n)]


def test_the_margin_is_never_below_the_quantile_of_the_bin_of_the_state():
    tight = 0
    for L, phi in _states(5000):
        i, j = CAL.cell(L, phi)
        m = _at(L, phi)
        assert m.m_L >= TABLE.q_L_m[i][j] - 1e-12 and m.m_phi >= TABLE.q_phi_rad[i][j] - 1e-12
        tight += m.m_phi < TABLE.q_phi_rad[i][j] + 1e-9
    assert tight > 500  # and equals it over a good part of the space, not only far above


def test_at_each_bin_centre_the_margin_is_that_bins_quantile():
    for i in range(len(R) - 1):
        for j in range(len(P) - 1):
            L, phi = 0.5 * (R[i] + R[i + 1]), 0.5 * (P[j] + P[j + 1])
            for sign in (1.0, -1.0):
                m = _at(L, sign * phi)
                assert m.m_L == pytest.approx(TABLE.q_L_m[i][j]) and m.m_phi == pytest.approx(TABLE.q_phi_rad[i][j])


def test_the_gradient_is_the_finite_difference_of_the_margin():
    eps = 1e-7
    for L, phi in _states(2000, seed=1):
        m = _at(L, phi)
        dL = [(a - b) / (2 * eps) for a, b in zip(MARGIN.at(L + eps, phi), MARGIN.at(L - eps, phi))]
        dp = [(a - b) / (2 * eps) for a, b in zip(MARGIN.at(L, phi + eps), MARGIN.at(L, phi - eps))]
        np.testing.assert_allclose([m.dmL_dL, m.dmphi_dL], [dL[0], dL[3]], atol=2e-5)
        np.testing.assert_allclose([m.dmL_dphi, m.dmphi_dphi], [dp[0], dp[3]], atol=2e-5)


def test_value_and_gradient_are_continuous_across_every_node_and_phi_zero():
    """C1: at the bin centres and edges (where the blend changes segment) both sides agree; phi = 0 is flat."""
    eps = 1e-9
    nodes_L = [0.5 * (a + b) for a, b in zip(R, R[1:])] + list(R[1:-1])
    nodes_p = [0.5 * (a + b) for a, b in zip(P, P[1:])] + list(P[1:-1])
    for x in nodes_L:
        for phi in (0.1, 0.4, 0.45, -0.47):
            a, b = MARGIN.at(x - eps, phi), MARGIN.at(x + eps, phi)
            np.testing.assert_allclose(a, b, atol=1e-6)
    for y in nodes_p + [0.0]:
        for L in (0.7, 1.3, 2.9, 5.0):
            a, b = MARGIN.at(L, y - eps), MARGIN.at(L, y + eps)
            np.testing.assert_allclose(a, b, atol=1e-6)
    assert _at(1.5, 0.0).dmphi_dphi == 0.0 and _at(1.5, 0.1).dmphi_dphi == 0.0


def test_the_margin_is_even_in_phi():
    for L, phi in _states(200, seed=2):
        a, b = _at(L, phi), _at(L, -phi)
        assert (a.m_L, a.dmL_dL, a.m_phi, a.dmphi_dL) == (b.m_L, b.dmL_dL, b.m_phi, b.dmphi_dL)
        assert (a.dmL_dphi, a.dmphi_dphi) == (-b.dmL_dphi, -b.dmphi_dphi)


def test_non_finite_states_give_finite_margins():
    for L, phi in ((math.nan, 0.1), (1.5, math.nan), (math.inf, -math.inf)):
        assert all(math.isfinite(x) for x in MARGIN.at(L, phi))


def test_a_follower_takes_the_table_of_its_scene_in_the_chain(tmp_path):
    """The follower of robot 0 (nothing ahead of its leader) reads the head table, any other follower the chain
    table: at each bin's centre the margin is that table's quantile."""
    from fovguard.agents.control.margin import load_margin
    from fovguard.common.config import load_config

    path = tmp_path / "c.json"
    path.write_text(CAL.model_dump_json())
    cfg = load_config(None, {"cbf.margin": "conformal", "cbf.calibration": str(path)})
    L, phi = 0.5 * (R[1] + R[2]), 0.5 * (P[1] + P[2])  # the centre of bin (1, 1)
    for leader, table in ((0, CAL.head), (1, CAL.chain), (4, CAL.chain)):
        m = Named(*load_margin(cfg, None, leader).at(L, phi))
        assert m.m_phi == pytest.approx(table.q_phi_rad[1][1]) and m.m_L == pytest.approx(table.q_L_m[1][1])
    assert CAL.head.q_phi_rad[1][1] != CAL.chain.q_phi_rad[1][1]  # the two tables differ there

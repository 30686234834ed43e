"""The floors' linear form (bias_to_misalignment, prior_misalignment_cov) against the closed-form
floors of misalignment_floor, for a tilted, turned body: the matrix the coarse prior and every
reported sigma use must be the same physics as the floors the accuracy tests compare with."""

import math

import numpy as np
import pytest

from rocketalign.align import earth, floors
from rocketalign.align.rotations import dcm_from_euler

LAT = math.radians(32.0)
G = 9.7949


@pytest.mark.parametrize("euler_deg", [(0.0, 0.0, 30.0), (3.0, -4.0, 200.0), (10.0, 20.0, -75.0)])
def test_linear_form_is_the_closed_form_floor_of_each_horizontal_error(euler_deg):
    c = dcm_from_euler(np.radians(euler_deg))
    a = floors.bias_to_misalignment(c, LAT, G)
    rng = np.random.default_rng(3)
    for _ in range(5):
        nab = np.array([*rng.normal(0, 1e-3, 2), 0.0])  # m/s^2, x and y only (z: the second term)
        eps = rng.normal(0, 1e-7, 3)  # rad/s
        phi = floors.misalignment_floor(c @ nab, c @ eps, LAT, G)
        assert a @ np.r_[nab[:2], eps] == pytest.approx(phi, rel=1e-12, abs=1e-18)


def test_prior_cov_is_the_covariance_of_the_floors_of_errors_drawn_from_the_priors():
    c = dcm_from_euler(np.radians([4.0, -3.0, 120.0]))  # tilted: the z bias reaches the horizontal
    s_ab, s_eps, s_z = 50e-6 * 9.8, 0.02 * math.pi / 180 / 3600, 200e-6 * 9.8
    cov = floors.prior_misalignment_cov(c, LAT, G, np.array([s_ab] * 2 + [s_eps] * 3) ** 2, s_z ** 2)
    rng = np.random.default_rng(7)
    n = 200_000
    nab = rng.normal(0.0, 1.0, (n, 3)) * [s_ab, s_ab, s_z]
    eps = rng.normal(0.0, s_eps, (n, 3))
    phi = np.array([-(nab @ c[1]) / G, (nab @ c[0]) / G,
                    math.tan(LAT) * (nab @ c[0]) / G - (eps @ c[0]) / (earth.OMEGA_IE * math.cos(LAT))]).T
    mc = np.cov(phi.T)
    # 200 000 draws: the sample covariance within ~1 % of each variance
    assert np.diag(cov) == pytest.approx(np.diag(mc), rel=0.02)
    assert cov[0, 1] == pytest.approx(mc[0, 1], abs=0.02 * math.sqrt(mc[0, 0] * mc[1, 1]))
    # the z bias is what makes the tilted body's floor larger than the level one's
    level = floors.prior_misalignment_cov(c, LAT, G, np.array([s_ab] * 2 + [s_eps] * 3) ** 2, 0.0)
    assert cov[0, 0] > level[0, 0] and cov[1, 1] > level[1, 1]

"""The independent generator (sim/independent.py) agrees with sim/ to stated tolerances, and
shares no numerical code with the aligner."""

import ast
import math
import pathlib

import numpy as np
import pytest

from rocketalign.align import earth
from rocketalign.align.rotations import rotvec_from_dcm
from rocketalign.sim import independent
from rocketalign.sim.imu import SimulatedImu
from rocketalign.sim.scenario import preset

#: stated agreement with sim/ on the paper's pad (error-free sensors)
GYRO_TOL_RAD_S = 1e-10  # 2e-5 °/h
ACCEL_TOL_MPS2 = 3e-7  # 0.03 µg: sim/ leaves out Omega x (Omega x d), 2e-7 m/s^2 on 40 m
ATT_TOL_RAD = 1e-10  # 2e-5 arcsec, the integrated truth against sim's closed form


def test_imports_nothing_numerical_from_align_or_sim_motion():
    src = pathlib.Path(independent.__file__).read_text()
    mods = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.ImportFrom):
            mods.add(("." * node.level) + (node.module or ""))
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    assert mods <= {"__future__", "numpy", "scipy.integrate", ".scenario"}, mods


@pytest.mark.parametrize("yaw,lat", [(30.0, 32.0), (0.0, 60.0)])
def test_agrees_with_sim(yaw, lat):
    sc = preset("ideal", yaw0_deg=yaw, lat_deg=lat, duration_s=40.0, pitch0_deg=2.0)
    t = np.arange(int(sc.duration_s * sc.rate_hz) + 1) / sc.rate_hz
    d = SimulatedImu(sc, 3).next_chunk(t.size)
    pad = independent.IndependentPad(sc, 3)
    w, f, c = pad.omega_ib_b(t), pad.specific_force_b(t), pad.integrated_truth(t)
    assert np.abs(w - d.gyro).max() < GYRO_TOL_RAD_S
    df = f - d.accel
    assert np.abs(df).max() < ACCEL_TOL_MPS2
    # ... and the difference is the term sim/ leaves out, not noise
    om = earth.OMEGA_IE
    r = np.asarray(sc.lever_arm_m)
    assert 0.3 * om**2 * np.hypot(r[2], 1.0) < np.abs(df).max()
    assert np.abs(rotvec_from_dcm(c @ np.swapaxes(d.c_b_n, -1, -2))).max() < ATT_TOL_RAD


def test_a_convention_slip_would_show():
    """The same data with the yaw sense flipped is caught by many orders of magnitude."""
    sc = preset("ideal", duration_s=5.0)
    t = np.arange(501) / 100.0
    d = SimulatedImu(sc.replace(yaw0_deg=-30.0), 3).next_chunk(501)
    w = independent.IndependentPad(sc, 3).omega_ib_b(t)
    assert np.abs(w - d.gyro).max() > 1e4 * GYRO_TOL_RAD_S


def test_own_gravity_and_earth_rate_agree_with_align_earth():
    for lat in (0.0, 32.0, 70.0):
        for h in (0.0, 2000.0):
            g = independent.normal_gravity(math.radians(lat), h)
            assert g == pytest.approx(float(earth.normal_gravity(math.radians(lat), h)), abs=1e-9)
    assert independent._OMEGA == pytest.approx(earth.OMEGA_IE, rel=1e-12)

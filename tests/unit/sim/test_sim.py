"""The simulator is verified against finite differences of the true motion, and the i_b0
velocity loci of the core against numerical integration."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from rocketalign.align import coarse, earth
from rocketalign.align.units import DPH, UG
from rocketalign.sim.imu import SimulatedImu, simulate
from rocketalign.sim.motion import body_rate_from_euler, kinematics
from rocketalign.sim.scenario import preset

SC = preset("paper")
PH = SC.phases(5)


def c_b_i(t, sc=SC):
    """True C_b^i(t) = C_e^i(t) C_n^e C_b^n(t) (inertial frame = earth axes at t = 0)."""
    lat, lon = math.radians(sc.lat_deg), math.radians(sc.lon_deg)
    kin = kinematics(np.atleast_1d(t), sc, PH)
    c_e_i = np.swapaxes(earth.c_i_e(np.atleast_1d(t)), -1, -2)
    return c_e_i @ earth.c_e_n(lat, lon).T @ kin.c_b_n


def test_angular_rate_against_finite_differences():
    t = np.array([0.3, 3.7, 11.1, 42.0])
    h = 1e-4
    kin = kinematics(t, SC, PH)
    cp, cm = c_b_i(t + h), c_b_i(t - h)
    c0 = c_b_i(t)
    w_skew = np.swapaxes(c0, 1, 2) @ (cp - cm) / (2 * h)  # [omega_ib^b x]
    w_fd = np.stack([w_skew[:, 2, 1], w_skew[:, 0, 2], w_skew[:, 1, 0]], -1)
    assert np.allclose(w_fd, kin.omega_ib_b, atol=1e-11, rtol=1e-7)
    # angular acceleration
    wd_fd = (kinematics(t + h, SC, PH).omega_ib_b - kinematics(t - h, SC, PH).omega_ib_b) / (2 * h)
    assert np.allclose(wd_fd, kin.omega_ib_b_dot, atol=1e-10)


def test_body_rate_per_component_is_the_vector_form_to_the_bit():
    rng = np.random.default_rng(5)
    e, ed, edd = rng.uniform(-3, 3, (500, 3)), rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    p, r, pd, rd, yd = e[:, 0], e[:, 1], ed[:, 0], ed[:, 1], ed[:, 2]
    sp, cp, sr, cr = np.sin(p), np.cos(p), np.sin(r), np.cos(r)
    a = np.stack([-sr * cp, sp, cr * cp], -1)  # Ry^T Rx^T e_z
    b = np.stack([cr, np.zeros_like(cr), sr], -1)  # Ry^T e_x
    ey = np.array([0.0, 1.0, 0.0])
    a_dot = np.stack([-cr * rd * cp + sr * sp * pd, cp * pd, -sr * rd * cp - cr * sp * pd], -1)
    b_dot = np.stack([-sr * rd, np.zeros_like(rd), cr * rd], -1)
    w = yd[:, None] * a + pd[:, None] * b + rd[:, None] * ey
    w_dot = (edd[:, 2:3] * a + yd[:, None] * a_dot + edd[:, 0:1] * b + pd[:, None] * b_dot + edd[:, 1:2] * ey)
    w1, w_dot1 = body_rate_from_euler(e, ed, edd)
    assert np.array_equal(w1, w) and np.array_equal(w_dot1, w_dot)


def test_specific_force_against_finite_differences_of_inertial_position():
    # IMU position relative to the sway centre, inertial axes: d = C_b^i r. The centre's own
    # inertial acceleration minus gravitation is -g (uniform field), so f^i = d'' - g^i.
    r = np.asarray(SC.lever_arm_m)
    lat, lon = math.radians(SC.lat_deg), math.radians(SC.lon_deg)
    g = earth.normal_gravity(lat, SC.height_m)
    t = np.array([1.0, 5.5, 17.3, 60.2])
    h = 2e-3
    d = lambda tt: c_b_i(tt) @ r
    d_dd = (d(t + h) - 2 * d(t) + d(t - h)) / h**2
    f_i = d_dd - coarse.gravity_i(t, lat, lon, g)
    f_b_fd = np.einsum("kji,kj->ki", c_b_i(t), f_i)
    kin = kinematics(t, SC, PH)
    assert np.allclose(f_b_fd, kin.f_b, atol=2e-7)  # 0.02 µg; the lever arm terms are ~1e-1
    assert np.abs(kin.f_b[:, :2]).max() > 1e-2  # and the sway is really there


def test_still_scenario_is_gravity_and_earth_rate():
    sc = preset("still", gyro_white_sigma_dph=0.0, accel_white_sigma_ug=0.0,
                gyro_drift_dph=(0, 0, 0), accel_bias_ug=(0, 0, 0), duration_s=1.0)
    run = simulate(sc, 1)
    lat = math.radians(sc.lat_deg)
    assert np.allclose(np.linalg.norm(run.gyro, axis=1), earth.OMEGA_IE, rtol=1e-12)
    assert np.allclose(np.linalg.norm(run.accel, axis=1), earth.normal_gravity(lat), rtol=1e-12)


def test_velocity_locus_against_numeric_integration():
    lat, lon, g = math.radians(32.0), math.radians(118.0), 9.7946
    for t in (0.1, 120.0, 900.0, 7200.0):
        num = [quad(lambda s, i=i: -coarse.gravity_i(s, lat, lon, g)[i], 0.0, t, epsabs=1e-12, epsrel=1e-13)[0]
               for i in range(3)]
        assert np.allclose(coarse.velocity_locus_i(t, lat, lon, g), num, rtol=1e-11, atol=1e-12)
        nump = [quad(lambda s, i=i: coarse.velocity_locus_i(s, lat, lon, g)[i], 0.0, t, epsabs=1e-10, epsrel=1e-12)[0]
                for i in range(3)]
        assert np.allclose(coarse.position_locus_i(t, lat, lon, g), nump, rtol=1e-9, atol=1e-9)


def test_ib0_velocity_of_the_simulator_matches_the_locus():
    # no lever arm, no sensor errors: integral of C_b^ib0 f^b equals C_i^ib0 V^i (eq. 3-6)
    sc = preset("ideal", lever_arm_m=(0.0, 0.0, 0.0), duration_s=60.0)
    lat, lon = math.radians(sc.lat_deg), math.radians(sc.lon_deg)
    g = earth.normal_gravity(lat, sc.height_m)
    t = np.linspace(0.0, 60.0, 60001)
    kin = kinematics(t, sc, PH)
    cbi = c_b_i(t, sc)
    c_i_ib0 = cbi[0].T
    f_ib0 = np.einsum("ij,kjl,kl->ki", c_i_ib0, cbi, kin.f_b)
    v = np.sum(0.5 * (f_ib0[1:] + f_ib0[:-1]) * np.diff(t)[:, None], axis=0)
    assert np.allclose(v, c_i_ib0 @ coarse.velocity_locus_i(60.0, lat, lon, g), atol=2e-6)


def test_sensor_errors_and_reproducibility():
    sc = preset("paper", duration_s=200.0, sway_amp_deg=(0.0, 0.0, 0.0), lever_arm_m=(0, 0, 0))
    a = simulate(sc, 7)
    b = SimulatedImu(sc, 7)
    parts = [b.next_chunk(n) for n in (1, 999, 5000, 14001)]
    assert b.done
    assert np.array_equal(np.concatenate([p.gyro for p in parts]), a.gyro)
    assert np.array_equal(np.concatenate([p.accel for p in parts]), a.accel)
    kin = kinematics(a.t, sc, sc.phases(7))
    gn = a.gyro - kin.omega_ib_b - 0.01 * DPH
    an = a.accel - kin.f_b - 10 * UG
    assert np.std(gn) == pytest.approx(0.005 * DPH, rel=0.02)
    assert np.std(an) == pytest.approx(50 * UG, rel=0.02)
    assert abs(np.mean(an)) < 5 * 50 * UG / math.sqrt(an.size)
    assert not np.array_equal(simulate(sc, 8).gyro, a.gyro)


def test_gauss_markov_bias_statistics():
    sc = preset("still", gyro_bias_instability_dph=0.1, gyro_bias_tau_s=10.0, duration_s=2000.0,
                rate_hz=20.0, gyro_white_sigma_dph=0.0)
    run = simulate(sc, 3)
    gm = run.gyro_bias[:, 0] / DPH - 0.01
    assert np.std(gm) == pytest.approx(0.1, rel=0.25)
    lag = int(10.0 * 20)
    rho = np.corrcoef(gm[:-lag], gm[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1), abs=0.12)

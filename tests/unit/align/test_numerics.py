"""Unit tests of the core's building blocks: FIR, strapdown increments, loci solvers, Kalman
model, observability."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocketalign.align import coarse, earth
from rocketalign.align import observability as ob
from rocketalign.align.fir import StreamingFir, design_kaiser_lowpass
from rocketalign.align.kalman import (
    H_VELOCITY,
    FineAlignmentKf,
    discretize,
    process_noise_psd,
    system_matrix,
)
from rocketalign.align.lever_arm import lever_arm_centrifugal, lever_arm_tangential
from rocketalign.align.rotations import dcm_from_euler, dcm_from_rotvec, quat_from_rotvec, quat_to_dcm, rotvec_from_dcm
from rocketalign.align.strapdown import epoch_increments
from rocketalign.align.units import ARCSEC, DPH, UG
from rocketalign.sim.motion import kinematics
from rocketalign.sim.scenario import preset

LAT, LON = math.radians(32.0), math.radians(118.0)
G = float(earth.normal_gravity(LAT))
AS = ARCSEC


# ---------------------------------------------------------------- FIR (eq. 10-14)
def test_kaiser_fir_meets_sway_attenuation_and_is_linear_phase():
    d = design_kaiser_lowpass(10.0, 0.01, 0.14, 60.0)
    assert d.numtaps % 2 == 1
    assert np.allclose(d.taps, d.taps[::-1])  # symmetric: linear phase, delay (N-1)/2
    assert d.taps.sum() == pytest.approx(1.0, abs=1e-12)  # unity DC gain
    sway_hz = [1 / 7.0, 1 / 6.0, 1 / 5.0]
    assert np.all(d.response_db(sway_hz) <= -60.0)
    assert d.stopband_atten_db() >= 60.0
    assert abs(d.response_db([0.005])[0]) < 0.01  # passband
    # the paper's minimum, 40 dB, with a shorter filter
    d40 = design_kaiser_lowpass(10.0, 0.01, 0.14, 40.0)
    assert np.all(d40.response_db(sway_hz) <= -40.0) and d40.numtaps < d.numtaps


def test_the_fir_design_is_cached_shared_read_only_and_the_same_as_a_fresh_one():
    d = design_kaiser_lowpass(10.0, 0.01, 0.14, 60.0)
    assert design_kaiser_lowpass(10, 0.01, 0.14, 60) is d  # int or float arguments: one design
    with pytest.raises(ValueError):
        d.taps[0] = 0.0  # shared by every aligner: nobody may change it
    design_kaiser_lowpass.cache_clear()
    fresh = design_kaiser_lowpass(10.0, 0.01, 0.14, 60.0)
    assert fresh is not d and np.array_equal(fresh.taps, d.taps) and fresh.beta == d.beta


def test_streaming_fir_is_block_size_independent_and_delays_by_design():
    d = design_kaiser_lowpass(10.0, 0.01, 0.14, 60.0)
    x = np.random.default_rng(0).normal(size=(3000, 3))
    whole = StreamingFir(d)(x)
    f = StreamingFir(d)
    parts = np.concatenate([f(x[i:j]) for i, j in [(0, 1), (1, 17), (17, 900), (900, 3000)]])
    assert np.allclose(parts, whole, atol=1e-14)
    # a slow ramp comes out delayed by exactly (N-1)/2 samples
    ramp = np.tile(np.arange(3000.0)[:, None], (1, 3)) * 1e-3
    y = StreamingFir(d)(ramp)
    k = np.arange(d.numtaps, 3000)
    assert np.allclose(y[k], ramp[k - d.delay_samples], atol=1e-12)


# ---------------------------------------------------------------- strapdown increments
def test_epoch_increments_match_the_true_rotation_and_velocity():
    sc = preset("ideal", duration_s=30.0)
    ph = sc.phases(2)
    t = np.arange(0.0, 30.0 + 1e-9, 0.01)
    kin = kinematics(t, sc, ph)
    edges = np.arange(0.0, 30.0 + 1e-9, 0.1)
    dth, dv = epoch_increments(t, kin.omega_ib_b, kin.f_b, edges, lever_arm_mode="none")
    # reference: body rotation between edges from the closed-form attitude (C_b^i)
    lat, lon = math.radians(sc.lat_deg), math.radians(sc.lon_deg)
    ke = kinematics(edges, sc, ph)
    cbi = np.swapaxes(earth.c_i_e(edges), -1, -2) @ earth.c_e_n(lat, lon).T @ ke.c_b_n
    ref = rotvec_from_dcm(np.swapaxes(cbi[:-1], 1, 2) @ cbi[1:])
    # trapezoid of instantaneous rates: O(dt^2) per epoch, periodic, so it does not accumulate
    assert np.abs(dth - ref).max() < 5e-9  # rad per epoch
    assert np.abs(np.cumsum(dth - ref, axis=0)).max() < 1e-7
    # velocity increment against a fine trapezoid of C_b^b0 f over the epoch
    fine_t = np.linspace(0.0, 0.1, 2001)
    kf = kinematics(fine_t, sc, ph)
    cf = np.swapaxes(earth.c_i_e(fine_t), -1, -2) @ earth.c_e_n(lat, lon).T @ kf.c_b_n
    f_b0 = np.einsum("ji,kjl,kl->ki", cf[0], cf, kf.f_b)
    dv_ref = np.sum(0.5 * (f_b0[1:] + f_b0[:-1]) * np.diff(fine_t)[:, None], axis=0)
    assert np.allclose(dv[0], dv_ref, atol=2e-7)


def test_rotation_since_is_the_epoch_increment_whatever_the_blocks():
    """RotationSince (the carry's rotation from the last edge to the newest sample, its sums
    in C: _carry_sums.coning_sums) equals epoch_increments' dtheta over the same samples (an
    epoch from t_from, between two samples, to the last one), and the true body rotation to
    the method's O(dt^2); the same bits however the samples are cut into blocks, from plain
    arrays or from strided views of a decoder's (n, 7) block."""
    from rocketalign.align.strapdown import RotationSince

    sc = preset("paper", duration_s=30.0)
    ph = sc.phases(3)
    t = 20.0 + np.arange(0.0, 0.2 + 1e-9, 0.001)  # (sway: 2-3 deg at ~0.1-0.5 Hz)
    kin = kinematics(t, sc, ph)
    w, f = kin.omega_ib_b, kin.f_b
    rng = np.random.default_rng(11)
    lat, lon = math.radians(sc.lat_deg), math.radians(sc.lon_deg)
    for t_from in (float(t[0]), float(t[0]) + 0.00037, float(t[3]) + 0.0005):
        whole = RotationSince(t_from).extend(t, w)
        ref = epoch_increments(t, w, f, np.array([t_from, t[-1]]), lever_arm_mode="none")[0][0]
        assert whole.t_last == t[-1] and np.abs(whole.rotvec() - ref).max() < 1e-17 + 1e-15 * np.abs(ref).max()
        kt = kinematics(np.array([t_from, t[-1]]), sc, ph)
        cbi = np.swapaxes(earth.c_i_e(np.array([t_from, t[-1]])), -1, -2) @ earth.c_e_n(lat, lon).T @ kt.c_b_n
        assert np.abs(whole.rotvec() - rotvec_from_dcm(cbi[0].T @ cbi[1])).max() < 1e-9
        rows = np.zeros((t.size, 7))
        rows[:, 0], rows[:, 1:4] = t, w
        for trial in range(20):
            cuts = np.sort(rng.choice(np.arange(1, t.size), size=int(rng.integers(1, 12)), replace=False))
            r = RotationSince(t_from)
            for blk in np.split(np.arange(t.size), cuts):
                if trial % 2:
                    r.extend(rows[blk[0]:blk[-1] + 1, 0], rows[blk[0]:blk[-1] + 1, 1:4])
                else:
                    r.extend(t[blk], w[blk])
            assert r.rotvec().tobytes() == whole.rotvec().tobytes() and r.t_last == whole.t_last


def test_full_lever_arm_removes_the_whole_of_equation_9():
    sc = preset("ideal", duration_s=20.0)
    ph = sc.phases(4)
    t = np.arange(0.0, 20.0 + 1e-9, 0.01)
    with_arm = kinematics(t, sc, ph)
    centre = kinematics(t, sc.replace(lever_arm_m=(0.0, 0.0, 0.0)), ph)
    edges = np.arange(0.0, 20.0 + 1e-9, 0.1)
    _, dv_full = epoch_increments(t, with_arm.omega_ib_b, with_arm.f_b, edges, sc.lever_arm_m, "full")
    _, dv_centre = epoch_increments(t, centre.omega_ib_b, centre.f_b, edges, lever_arm_mode="none")
    _, dv_cent = epoch_increments(t, with_arm.omega_ib_b, with_arm.f_b, edges, sc.lever_arm_m, "centrifugal")
    _, dv_none = epoch_increments(t, with_arm.omega_ib_b, with_arm.f_b, edges, sc.lever_arm_m, "none")
    err_full = np.abs(dv_full - dv_centre).max()
    err_cent = np.abs(dv_cent - dv_centre).max()
    err_none = np.abs(dv_none - dv_centre).max()
    assert err_full < 5e-7  # m/s per epoch: the sway centre's own increment
    assert err_full < 1e-4 * err_cent < err_none  # the paper's split leaves the tangential term
    # eq. (9) terms themselves
    w = with_arm.omega_ib_b
    r = np.asarray(sc.lever_arm_m)
    assert np.allclose(lever_arm_centrifugal(w, r), w * (w @ r)[:, None] - r * (w * w).sum(1)[:, None])
    # ... against the independent generator's lever-arm acceleration (the IMU's inertial
    # acceleration by differentiation, no cross products): equal to 2e-7 m/s^2, the
    # Omega x (Omega x r) that eq. (9) with omega_ib counts and the rigid earth cancels;
    # the terms themselves are ~0.2 m/s^2
    from rocketalign.sim.independent import IndependentPad

    arm = IndependentPad(sc, 4).specific_force_b(t) - IndependentPad(sc.replace(lever_arm_m=(0.0, 0.0, 0.0)), 4).specific_force_b(t)
    eq9 = lever_arm_tangential(with_arm.omega_ib_b_dot, r) + lever_arm_centrifugal(w, r)
    assert np.abs(eq9).max() > 0.1
    assert np.abs(arm - eq9).max() < 3e-7


def test_epoch_edges_between_samples_and_irregular_sampling():
    # constant rotation about z; samples jittered; edges fall between samples
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.008, 0.012, 400))
    w = np.tile([0.0, 0.0, 0.02], (t.size, 1))
    f = np.tile([0.0, 0.0, 9.8], (t.size, 1))
    edges = np.arange(t[0], t[-1], 0.1)
    dth, dv = epoch_increments(t, w, f, edges)
    assert np.allclose(dth, [0.0, 0.0, 0.002], atol=1e-15)
    assert np.allclose(dv, [0.0, 0.0, 0.98], atol=1e-12)


# ---------------------------------------------------------------- coarse alignment
def _synthetic_loci(c_ib0_i, times):
    vi = coarse.velocity_locus_i(times, LAT, LON, G)
    return vi, vi @ c_ib0_i  # rows: V~^ib0 = C_i^ib0 V^i  -> row form V^T C_ib0^i


def test_two_epoch_solution_is_exact_on_exact_loci():
    c = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    vi, vb = _synthetic_loci(c, np.array([60.0, 120.0]))
    got = coarse.solve_two_epoch(vi[0], vi[1], vb[0], vb[1])
    assert np.allclose(got, c, atol=1e-9)
    assert np.allclose(coarse.solve_two_epoch(vi[0], vi[1], vb[0], vb[1], orthonormal=True), c, atol=1e-9)
    assert np.allclose(coarse.solve_two_epoch_triad(vi[0], vi[1], vb[0], vb[1]), c, atol=1e-9)


def test_two_epoch_triad_keeps_the_tilt_the_svd_spreads():
    """Paper's (7) on the simulated pad at 120 s: TRIAD anchored on V(t_k2) gives the tilt of
    the Wahba fit (measured 2.4"/1.5" RMS, 3.0" worst over 16 runs), the SVD's nearest
    rotation 9-33" RMS."""
    from rocketalign.align.aligner import Aligner
    from rocketalign.sim.imu import SimulatedImu
    from rocketalign.tools.cli.common import align_config_for
    from rocketalign.tools.paper.report import attitude_errors

    for seed, yaw in ((1, 30.0), (2, 0.0)):
        sc = preset("paper", yaw0_deg=yaw, duration_s=121.0)
        imu = SimulatedImu(sc, seed)
        d = imu.next_chunk(imu.n_total)
        e = {}
        for m in ("two_epoch_triad", "two_epoch"):
            al = Aligner(align_config_for(sc).replace(alignment_duration_s=120.0, coarse_method=m))
            al.push(d.t, d.gyro, d.accel)
            s = al.solution()
            e[m] = attitude_errors(s.coarse_c_b_n, imu.truth_at(s.coarse_time_s)[0][0])
        tri, svd = e["two_epoch_triad"], e["two_epoch"]
        assert abs(tri["pitch_arcsec"]) < 3.2 and abs(tri["roll_arcsec"]) < 3.2, tri
        assert max(abs(svd["pitch_arcsec"]), abs(svd["roll_arcsec"])) > 2 * max(abs(tri["pitch_arcsec"]), abs(tri["roll_arcsec"]))


def test_wahba_matches_scipy_align_vectors():
    c = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    times = np.linspace(1.0, 300.0, 40)
    vi, vb = _synthetic_loci(c, times)
    vb = vb + np.random.default_rng(2).normal(scale=1e-3, size=vb.shape)
    got = coarse.solve_wahba(coarse.wahba_outer(vi, vb))
    ref, _ = Rotation.align_vectors(vi, vb)
    assert np.allclose(got, ref.as_matrix(), atol=1e-12)
    assert np.allclose(got @ got.T, np.eye(3), atol=1e-14)


# ---------------------------------------------------------------- Kalman model (eq. 15-24)
def test_system_matrix_against_the_error_dynamics():
    c = dcm_from_euler(np.radians([0.1, -0.05, 30.0]))
    f_n = np.array([1e-3, -2e-3, G])
    f = system_matrix(LAT, 0.0, c, f_n)
    w = earth.omega_ie_n(LAT)
    x = np.array([0.01, -0.02, 1e-5, -2e-5, 3e-4, 1e-4, -2e-4, 1e-7, -2e-7, 3e-7])
    dv, phi, nab, eps = x[:2], x[2:5], np.r_[x[5:7], 0.0], x[7:]
    # dV' = f^n x phi - 2 w x dV + C nabla;  phi' = phi x w_in + d(w_in) - C eps
    rm, rn = earth.radii_of_curvature(LAT)
    dv3 = np.r_[dv, 0.0]
    d_win = np.array([-dv[1] / rm, dv[0] / rn, dv[0] * math.tan(LAT) / rn])
    dv_dot = np.cross(f_n, phi) - np.cross(2 * w, dv3) + c @ nab
    phi_dot = np.cross(phi, w) + d_win - c @ eps
    assert np.allclose(f @ x, np.r_[dv_dot[:2], phi_dot, np.zeros(5)], rtol=1e-12, atol=1e-18)
    # the paper's row 2 typo: F22 is -V_U/R_M, not F21
    f_v = system_matrix(LAT, 0.0, c, f_n, v_n=(0.0, 0.0, 2.0))
    assert f_v[1, 1] == pytest.approx(-2.0 / rm) and f_v[1, 0] != f_v[1, 1]


def test_discretization_and_joseph_update():
    f = system_matrix(LAT, 0.0, np.eye(3), [0.0, 0.0, G])
    phi, qd = discretize(f, process_noise_psd(1e-6, 1e-4), 1.0)
    series, term = np.eye(10), np.eye(10)
    for n in range(1, 12):
        term = term @ f / n
        series = series + term
    assert np.allclose(phi, series, rtol=1e-10, atol=1e-14)
    # positive semi-definite to eigvalsh's own rounding (eps x the largest eigenvalue x n: an
    # absolute -1e-30 failed on numpy 2.4's LAPACK with -2.6e-30 against eigenvalues of 1e-8)
    ev = np.linalg.eigvalsh(qd)
    assert np.all(ev >= -10 * np.finfo(float).eps * ev.max() * qd.shape[0])
    sig = np.array([0.01, 0.01, 1e-4, 1e-4, 1e-2, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7])
    kf = FineAlignmentKf(sig, 1e-3)
    kf.predict(phi, qd)
    kf.update([0.001, -0.002])
    p = kf.P
    assert np.allclose(p, p.T) and np.all(np.linalg.eigvalsh(p) > 0)
    assert kf.sigma()[0] < 2e-3  # a velocity measurement pins the velocity
    assert H_VELOCITY.shape == (2, 10)


def test_observability_fixed_base_rank_7_and_what_sway_adds():
    sig = np.array([0.01, 0.01, 20 * AS, 20 * AS, math.radians(1), 20 * UG, 20 * UG] + [0.02 * DPH] * 3)
    c = dcm_from_euler(np.radians([0.0, 0.0, 30.0]))
    f_fixed = system_matrix(LAT, 0.0, c, [0.0, 0.0, G])
    rank, sv, null = ob.som_rank(ob.stripped_observability_matrix([f_fixed], scale=sig, t_scale=600.0))
    assert rank == 7
    assert sv[7] / sv[6] < 1e-12  # a clean gap: exactly unobservable
    # the unobservable subspace: east drift and both horizontal accelerometer errors, through
    # the tilts and heading they feed (no velocity component)
    assert np.allclose(null[:2], 0.0, atol=1e-9)
    east_drift_dir = c.T @ [1.0, 0.0, 0.0]  # eps_E in body axes
    proj = null[7:10].T @ (east_drift_dir * sig[7:10] / sig[7])
    assert np.linalg.norm(proj) > 0.1
    # sway: C_b^n changes, formally rank 10, but the new directions are weak
    sc = preset("paper")
    kin = kinematics(np.arange(0.0, 60.0, 1.0), sc, sc.phases(1))
    fs = [system_matrix(LAT, 0.0, cc, [0.0, 0.0, G]) for cc in kin.c_b_n]
    rank_s, sv_s, _ = ob.som_rank(ob.stripped_observability_matrix(fs, scale=sig, t_scale=600.0))
    assert rank_s == 10
    assert sv_s[7:].max() / sv_s[6] < 0.2
    # degree of observability over a 780 s fine alignment
    q = process_noise_psd(math.radians(1e-4) / 60, 3e-3 / 60)
    deg_fixed, _, _ = ob.degree_of_observability([f_fixed] * 780, q, 1e-3, sig, 1.0)
    deg_sway, _, _ = ob.degree_of_observability(fs * 13, q, 1e-3, sig, 1.0)
    assert np.all(deg_fixed[[0, 1, 4]] > 0.9)  # velocities and heading well observed
    assert np.all(deg_fixed[5:7] < 0.05)  # accelerometer biases: not separable from tilt
    assert np.all(np.abs(deg_sway - deg_fixed) < 0.01)  # sway adds almost nothing


def test_system_matrix_with_velocity_against_the_full_error_dynamics():
    """F at V != 0 against the standard ENU error model (Titterton & Weston 12.3, no position
    error states): dV' = f x phi - (2 w_ie + w_en) x dV - d(w_en) x V + C nabla,
    phi' = phi x w_in + d(w_en) - C eps, with w_en = (-Vn/Rm, Ve/Rn, Ve tanL/Rn)."""
    c = dcm_from_euler(np.radians([0.1, -0.05, 30.0]))
    f_n = np.array([1e-3, -2e-3, G])
    v = np.array([3.0, -2.0, 0.5])
    f = system_matrix(LAT, 100.0, c, f_n, v_n=v)
    rm, rn = earth.radii_of_curvature(LAT)
    rm, rn = rm + 100.0, rn + 100.0
    tl = math.tan(LAT)
    w_ie = earth.omega_ie_n(LAT)
    w_en = np.array([-v[1] / rm, v[0] / rn, v[0] * tl / rn])
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.normal(size=10) * np.r_[1e-2, 1e-2, 1e-5, 1e-5, 1e-3, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7]
        dv3, phi, nab, eps = np.r_[x[:2], 0.0], x[2:5], np.r_[x[5:7], 0.0], x[7:]
        d_wen = np.array([-dv3[1] / rm, dv3[0] / rn, dv3[0] * tl / rn])
        dv_dot = np.cross(f_n, phi) - np.cross(2 * w_ie + w_en, dv3) - np.cross(d_wen, v) + c @ nab
        phi_dot = np.cross(phi, w_ie + w_en) + d_wen - c @ eps
        assert np.allclose(f @ x, np.r_[dv_dot[:2], phi_dot, np.zeros(5)], rtol=1e-9, atol=1e-18)


def _reference_carry_products(q, drift, dtheta, dt_s, t_rel, c_e_n, c_ib0_i, left, c_ib0_fit):
    """carry.carry's attitude products as the plain-float Python they were before
    _carry_sums.carry_dcm: the reference it must equal to the bit."""
    from rocketalign.align.rotations import hamilton, mat3_mul_rows, quat_from_rotvec_floats, quat_to_dcm_rows

    if dt_s != 0.0 and dtheta is not None:
        dx, dy, dz = (float(v) for v in dtheta)
        if drift is not None:
            dx, dy, dz = dx - drift[0] * dt_s, dy - drift[1] * dt_s, dz - drift[2] * dt_s
        q = hamilton(q, quat_from_rotvec_floats(dx, dy, dz))
    c_i_n = mat3_mul_rows(c_e_n, earth.c_i_e_rows(t_rel))
    c_b_ib0 = quat_to_dcm_rows(*q)
    c = mat3_mul_rows(mat3_mul_rows(c_i_n, c_ib0_i), c_b_ib0)
    if left is not None:
        c = mat3_mul_rows(left, c)
    ib0 = None if c_ib0_fit is None else mat3_mul_rows(mat3_mul_rows(c_i_n, c_ib0_fit), c_b_ib0)
    return c, ib0


def test_the_carry_products_in_c_are_the_plain_float_formulas_to_the_bit():
    """_carry_sums.carry_dcm against the Python it replaced, bit for bit: random edges (site,
    quaternion, alignment unknown, left correction, fit) and rotations from none through the
    small-angle series and its threshold to large, with and without drift, dt 0, an array
    dtheta; and refusal of what is not the carry's shapes."""
    import struct

    from rocketalign.align._carry_sums import carry_dcm

    rng = np.random.default_rng(23)

    def rows(m):
        return tuple(tuple(float(x) for x in r) for r in m)

    def bits(m):
        return None if m is None else [struct.pack("<d", x) for r in m for x in r]

    rots = Rotation.random(400, random_state=5)
    for j in range(400):
        c_e_n = rows(earth.c_e_n(math.radians(rng.uniform(-90, 90)), math.radians(rng.uniform(-180, 180))))
        q = tuple(float(x) for x in np.roll(rots[j].as_quat(), 1))
        c_ib0_i = rows(Rotation.random(random_state=j).as_matrix())
        left = None if j % 3 == 0 else rows(dcm_from_rotvec(rng.normal(0, 1e-3, 3)))
        fit = None if j % 4 == 1 else rows(Rotation.random(random_state=1000 + j).as_matrix())
        drift = None if j % 2 else tuple(float(x) for x in rng.normal(0, 1e-7, 3))
        scale = [0.0, 1e-9, 9.99e-7, 1e-6, 1.0000001e-6, 1e-3, 0.3, 2.5][j % 8]
        dtheta = None if j % 11 == 5 else tuple(float(x) for x in rng.normal(0, scale + 1e-300, 3))
        if j % 17 == 3:  # the series' threshold itself: |dtheta|^2 exactly 1e-12
            dtheta, drift = (1e-6, 0.0, 0.0), None
        if j % 13 == 7 and dtheta is not None:
            dtheta = np.asarray(dtheta)
        dt_s = 0.0 if j % 9 == 4 else float(rng.uniform(0.0, 0.1))
        t_rel = float(rng.uniform(0.0, 900.0)) + dt_s
        want = _reference_carry_products(q, drift, dtheta, dt_s, t_rel, c_e_n, c_ib0_i, left, fit)
        got = carry_dcm(q, drift, dtheta, dt_s, t_rel, c_e_n, c_ib0_i, left, fit, earth.OMEGA_IE)
        assert bits(got[0]) == bits(want[0]) and bits(got[1]) == bits(want[1]), j
        assert (got[1] is None) == (fit is None)
    eye = rows(np.eye(3))
    with pytest.raises(ValueError):
        carry_dcm((1.0, 0.0, 0.0), None, None, 0.0, 0.0, eye, eye, None, None, earth.OMEGA_IE)
    with pytest.raises(ValueError):
        carry_dcm((1.0, 0.0, 0.0, 0.0), None, None, 0.0, 0.0, eye[:2], eye, None, None, earth.OMEGA_IE)
    with pytest.raises(TypeError):
        carry_dcm((1.0, 0.0, 0.0, 0.0), None, None, 0.0, 0.0, eye, eye, None, None)
    with pytest.raises(TypeError):
        carry_dcm((1.0, 0.0, 0.0, 0.0), None, ("a", 0.0, 0.0), 0.1, 0.0, eye, eye, None, None, earth.OMEGA_IE)

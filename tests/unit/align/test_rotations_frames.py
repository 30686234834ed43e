"""Conventions, written once and tested once: quaternions, DCMs, PSINS Euler angles, and the
one conversion to MAVLink's FRD/NED frames, each against a known attitude."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rocketalign.align import frames
from rocketalign.align.rotations import (
    attitude_error,
    dcm_from_euler,
    dcm_from_rotvec,
    dcm_to_quat,
    euler_from_dcm,
    heading_from_yaw,
    orthonormalize,
    quat_from_rotvec,
    quat_mul,
    quat_to_dcm,
    rot_x,
    rot_y,
    rot_z,
    rotvec_from_dcm,
    quat_from_dcm_rows,
    rotvec_from_quat,
)

rng = np.random.default_rng(3)


def test_quaternion_dcm_round_trip_and_product():
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    c = quat_to_dcm(q)
    assert np.allclose(c @ np.swapaxes(c, 1, 2), np.eye(3), atol=1e-14)
    q2 = dcm_to_quat(c)
    assert np.allclose(np.abs(np.sum(q * q2, axis=1)), 1.0, atol=1e-12)
    # product composes DCMs in the same order
    p = q[::-1]
    assert np.allclose(quat_to_dcm(quat_mul(p, q)), quat_to_dcm(p) @ quat_to_dcm(q), atol=1e-13)
    # agrees with scipy (scalar-last) on what a quaternion means
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    assert np.allclose(r.as_matrix(), c, atol=1e-13)


def test_rotation_vector_exact_and_small_angle():
    rv = np.array([[0.3, -0.2, 0.1], [1e-9, 2e-9, -3e-9], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    assert np.allclose(quat_to_dcm(quat_from_rotvec(rv)), Rotation.from_rotvec(rv).as_matrix(), atol=1e-15)
    assert np.allclose(rotvec_from_quat(quat_from_rotvec(rv)), rv, atol=1e-15)
    assert np.allclose(rotvec_from_dcm(dcm_from_rotvec(rv[:2])), rv[:2], rtol=1e-9, atol=1e-16)


def test_the_closed_form_dcm_is_the_product_of_the_elementary_rotations():
    att = rng.uniform(-np.pi, np.pi, (2000, 3))
    prod = rot_z(att[:, 2]) @ rot_x(att[:, 0]) @ rot_y(att[:, 1])
    assert np.abs(dcm_from_euler(att) - prod).max() <= 4.5e-16  # 2 ulp of 1
    assert dcm_from_euler(att.reshape(40, 50, 3)).shape == (40, 50, 3, 3)
    assert np.array_equal(dcm_from_euler(att[7]), dcm_from_euler(att)[7])


def test_psins_euler_convention():
    # a2mat: C_b^n = Rz(yaw) Rx(pitch) Ry(roll)
    att = np.radians([10.0, -20.0, 30.0])
    c = dcm_from_euler(att)
    sp, cp = math.sin(att[0]), math.cos(att[0])
    sr, cr = math.sin(att[1]), math.cos(att[1])
    sy, cy = math.sin(att[2]), math.cos(att[2])
    psins = np.array(
        [
            [cr * cy - sp * sr * sy, -cp * sy, sr * cy + sp * cr * sy],
            [cr * sy + sp * sr * cy, cp * cy, sr * sy - sp * cr * cy],
            [-cp * sr, sp, cp * cr],
        ]
    )
    assert np.allclose(c, psins, atol=1e-15)
    assert np.allclose(euler_from_dcm(c), att, atol=1e-14)
    # yaw 30° counter-clockwise from north is heading 330°
    assert math.isclose(math.degrees(heading_from_yaw(math.radians(30.0))), 330.0)
    # body forward (y) at yaw 90° points west in ENU
    assert np.allclose(dcm_from_euler(np.radians([0, 0, 90.0])) @ [0, 1, 0], [-1, 0, 0], atol=1e-15)


def test_attitude_error_convention():
    c_true = dcm_from_euler(np.radians([0.1, -0.2, 30.0]))
    phi = np.array([1e-5, -2e-5, 3e-4])
    c_est = (np.eye(3) - np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])) @ c_true
    c_est = orthonormalize(c_est)
    got, d = attitude_error(c_est, c_true)
    assert np.allclose(got, phi, rtol=1e-3, atol=1e-12)
    # a heading error phi_U shows as yaw error -phi_U (est yaw smaller when phi_U > 0)
    assert d[2] == pytest.approx(-phi[2], rel=1e-2)


def test_mavlink_frames_known_attitudes():
    # level, nose to the east: MAVLink yaw +90° (clockwise from north)
    c = dcm_from_euler(np.radians([0.0, 0.0, -90.0]))
    q, roll, pitch, yaw = frames.mavlink_attitude(c)
    assert math.degrees(yaw) == pytest.approx(90.0, abs=1e-9)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert np.allclose(q, [math.cos(math.radians(45)), 0, 0, math.sin(math.radians(45))], atol=1e-12)
    # nose up 10° (PSINS pitch about the right axis) is MAVLink pitch +10°
    _, roll, pitch, yaw = frames.mavlink_attitude(dcm_from_euler(np.radians([10.0, 0.0, 0.0])))
    assert math.degrees(pitch) == pytest.approx(10.0, abs=1e-9) and abs(roll) < 1e-12
    # PSINS roll +5° tips the up axis towards the right: right side down, MAVLink roll +5°
    _, roll, pitch, yaw = frames.mavlink_attitude(dcm_from_euler(np.radians([0.0, 5.0, 0.0])))
    assert math.degrees(roll) == pytest.approx(5.0, abs=1e-9)
    # quaternion from MAVLink's own Euler composition (Z-Y-X, body FRD relative to NED)
    att = np.radians([3.0, -4.0, 50.0])
    q, roll, pitch, yaw = frames.mavlink_attitude(dcm_from_euler(att))
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x y z w
    assert np.allclose(np.abs(np.dot(q, ref[[3, 0, 1, 2]])), 1.0, atol=1e-12)
    # and back again
    assert np.allclose(frames.internal_attitude_from_mavlink(q), dcm_from_euler(att), atol=1e-12)


def test_frd_rfu_vectors_and_mounting():
    # at rest an accelerometer reads +g up (RFU z) = -g along FRD z (down)
    assert np.allclose(frames.frd_to_rfu([0.0, 0.0, -9.8]), [0.0, 0.0, 9.8])
    assert np.allclose(frames.frd_to_rfu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    v = rng.normal(size=(5, 3))
    assert np.allclose(frames.rfu_to_frd(frames.frd_to_rfu(v)), v)
    # an IMU mounted yawed 90° in the vehicle: the vehicle's heading differs by 90°
    c_imu = dcm_from_euler(np.radians([0.0, 0.0, 0.0]))
    _, _, _, yaw = frames.mavlink_attitude(c_imu, mounting_deg=(0.0, 0.0, 90.0))
    assert math.degrees(yaw) == pytest.approx(90.0, abs=1e-9)


def test_one_attitude_in_floats_equals_the_array_path():
    """mavlink_attitude of one C_b^n (plain floats, every output) against the same attitudes
    as a stack (numpy), with mountings: equal to rounding."""
    from scipy.spatial.transform import Rotation as R

    cs = R.random(200, random_state=3).as_matrix()
    for mount in [(0.0, 0.0, 0.0), (1.5, -2.0, 90.0), (30.0, 10.0, -135.0)]:
        q_all, roll_all, pitch_all, yaw_all = frames.mavlink_attitude(cs, mount)
        for k in range(len(cs)):
            q, roll, pitch, yaw = frames.mavlink_attitude(cs[k], mount)
            assert type(q) is tuple and all(type(x) is float for x in q)
            np.testing.assert_allclose(q, q_all[k], rtol=0, atol=2e-15)
            np.testing.assert_allclose([roll, pitch, yaw], [roll_all[k], pitch_all[k], yaw_all[k]], rtol=0, atol=5e-15)


# The plain-float Python that align/_frames.c replaced (frames.mavlink_attitude's one-attitude
# branch with rotations.quat_from_dcm_rows, and the telemetry's body rates, as they were), kept
# here as the reference the C must equal to the bit.
def _reference_one_attitude(c_b_n, mounting_deg, gyro):
    rows = np.asarray(c_b_n, dtype=float).tolist()
    m = tuple(tuple(r) for r in frames.mounting_dcm(mounting_deg).tolist())
    v = [[a0 * b0 + a1 * b1 + a2 * b2 for (b0, b1, b2) in m] for (a0, a1, a2) in rows]
    (i0, i1, i2), (s0, s1, s2) = frames.FRD_TO_RFU_INDEX, frames.FRD_TO_RFU_SIGN
    r0, r1, r2 = v[i0], v[i1], v[i2]
    c = ((s0 * s0 * r0[i0], s0 * s1 * r0[i1], s0 * s2 * r0[i2]),
         (s1 * s0 * r1[i0], s1 * s1 * r1[i1], s1 * s2 * r1[i2]),
         (s2 * s0 * r2[i0], s2 * s1 * r2[i1], s2 * s2 * r2[i2]))
    (c00, _, _), (c10, _, _), (c20, c21, c22) = c
    q = quat_from_dcm_rows(c)  # (rotations' own single-matrix Shepperd, which _frames.c writes out)
    att = (math.atan2(c21, c22), -math.asin(min(1.0, max(-1.0, c20))), math.atan2(c10, c00))
    if gyro is None:
        rates = (0.0, 0.0, 0.0)
    else:
        gx, gy, gz = (float(x) for x in gyro)
        xyz = [a * gx + b * gy + c * gz for a, b, c in m]
        rates = (s0 * xyz[i0], s1 * xyz[i1], s2 * xyz[i2])
    return q, att, rates


def _bits(values):
    """Each float's IEEE bits (so -0.0 differs from 0.0), NaNs as one token."""
    import struct

    return ["nan" if math.isnan(x) else struct.pack("<d", x) for x in values]


def test_one_attitude_in_c_is_the_plain_float_formulas_to_the_bit():
    """mavlink_attitude_rates (align/_frames.c) against the plain-float Python it replaced, bit
    for bit: random attitudes and gyro samples under several mountings, each of Shepperd's four
    branches, ties between them, the Euler clip at and past +-1, signed zeros, no gyro sample,
    and matrices with a NaN or an inf (an output never sees one; the C must still not differ)."""
    cs = list(Rotation.random(3000, random_state=11).as_matrix())
    # each branch of the quaternion (the largest of trace, c00, c11, c22) and exact ties
    cs += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
           rot_x(math.pi), rot_y(math.pi), rot_z(math.pi), rot_z(math.pi / 2), rot_y(math.pi / 2), rot_y(-math.pi / 2)]
    # pitch's clip: c20 exactly +-1 and a rounding past it
    cs += [np.array([[0.0, 0.0, -1.0000000000000002], [0.0, 1.0, 0.0], [1.0000000000000002, 0.0, 0.0]]),
           np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])]
    bad = np.eye(3)
    bad[1, 2] = np.nan
    worse = rot_z(0.3).copy()
    worse[0, 0] = np.inf
    cs += [bad, worse]
    gyros = [None, [0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [1e-3, -2e-3, 7.29e-5], [3, -1, 2]]
    for mount in [(0.0, 0.0, 0.0), (1.5, -2.0, 90.0), (30.0, 10.0, -135.0), (0.0, 0.0, 180.0)]:
        for j, c in enumerate(cs):
            g = gyros[j % len(gyros)] if j >= 5 else gyros[j]
            if j % 7 == 3:
                g = list(rng.normal(0.0, 0.5, 3))
            q, att, rates = _reference_one_attitude(c, mount, g)
            q_c, roll, pitch, yaw, rates_c = frames.mavlink_attitude_rates(c, mount, g)
            assert _bits(q_c + (roll, pitch, yaw) + rates_c) == _bits(q + att + rates), (mount, j, c, g)
            # the one-attitude branch of mavlink_attitude is the same call
            assert frames.mavlink_attitude(c, mount) == (q_c, roll, pitch, yaw) or math.isnan(sum(q_c))
    # a strided view (a transposed matrix) reads the same values as its copy
    c = cs[7].T
    assert frames.mavlink_attitude(c) == frames.mavlink_attitude(np.ascontiguousarray(c))


def test_one_attitude_in_c_refuses_what_is_not_a_3x3_of_doubles():
    from rocketalign.align import _frames

    m = frames.mounting_dcm((0.0, 0.0, 0.0))
    idx, sgn = frames.FRD_TO_RFU_INDEX, frames.FRD_TO_RFU_SIGN
    with pytest.raises(ValueError):
        _frames.mavlink_attitude_rates(np.eye(3, dtype=np.float32), m, None, idx, sgn)
    with pytest.raises(ValueError):
        _frames.mavlink_attitude_rates(np.eye(4), m, None, idx, sgn)
    with pytest.raises(ValueError):
        _frames.mavlink_attitude_rates(np.eye(3), m, [1.0, 2.0], idx, sgn)
    with pytest.raises(ValueError):
        _frames.mavlink_attitude_rates(np.eye(3), m, None, (1, 0, 3), sgn)
    with pytest.raises(TypeError):
        _frames.mavlink_attitude_rates(np.eye(3), m, None, idx)
    with pytest.raises(TypeError):
        _frames.mavlink_attitude_rates(np.eye(3), m, ["x", 0.0, 0.0], idx, sgn)

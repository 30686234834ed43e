"""Rotations: quaternions (scalar first, w x y z), direction cosine matrices, Euler angles.

Conventions (written once, tested once):

* ``C_b^n`` transforms a vector's coordinates from frame b to frame n: ``v^n = C_b^n v^b``.
* The quaternion ``q`` that goes with ``C_b^n`` is PSINS's ``qnb``: the rotation that carries
  the n axes onto the b axes. Quaternions are arrays ``[..., 4]`` ordered ``w, x, y, z``.
* Euler angles follow PSINS's ``a2mat``: ``att = [pitch, roll, yaw]`` with
  ``C_b^n = Rz(yaw) Rx(pitch) Ry(roll)``; pitch about x (right), roll about y (forward),
  yaw about z (up), yaw positive counter-clockwise from north. Heading (clockwise from
  north) is ``-yaw`` wrapped to [0, 2 pi).
* Misalignment ``phi`` of a computed frame: ``C~_b^n = (I - [phi x]) C_b^n``
  (PSINS's convention), so the correction is ``C_b^n = exp([phi x]) C~_b^n``.

Every function accepts stacked inputs along leading axes and is vectorized over them.
"""

from __future__ import annotations

import math

import numpy as np


def cross3(a, b):
    """a x b of 3-vectors [..., 3], single or stacked (broadcast). np.cross costs ~25 µs a
    call in its axis handling whatever the size; this is the same products and differences
    (bit for bit) for the per-sample and per-epoch paths."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape == (3,) and b.shape == (3,):  # one pair: plain floats
        (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    # component i is a_{i+1} b_{i+2} - a_{i+2} b_{i+1}: four gathers, three operations
    return a[..., _NEXT] * b[..., _NEXT2] - a[..., _NEXT2] * b[..., _NEXT]


_NEXT = np.array([1, 2, 0])
_NEXT2 = np.array([2, 0, 1])


def skew(v):
    """Skew-symmetric cross-product matrix [v x], shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def hamilton(p, q):
    """The Hamilton product of two quaternions given as 4 components (floats or arrays)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def quat_mul(p, q):
    """Hamilton product p * q for quaternions [..., 4] (w first)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if p.shape == (4,) and q.shape == (4,):  # one pair (every carried output): plain floats
        return np.array(hamilton(p.tolist(), q.tolist()))
    return np.stack(hamilton(np.moveaxis(p, -1, 0), np.moveaxis(q, -1, 0)), -1)


def quat_propagate(q0, dq):
    """Sequential q_k+1 = q_k * dq_k, normalised, from q0 (4,) and increments dq (K, 4);
    returns the K+1 edges. A scalar loop (sequential by nature; floats beat numpy here)."""
    out = np.empty((dq.shape[0] + 1, 4))
    q = tuple(float(x) for x in q0)
    out[0] = q
    for i, d in enumerate(dq.tolist()):
        w, x, y, z = hamilton(q, d)
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        q = (w * n, x * n, y * n, z * n)
        out[i + 1] = q
    return out


def quat_conj(q):
    """Conjugate (inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q):
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_rotvec_floats(x, y, z):
    """:func:`quat_from_rotvec` of one rotation vector given as three floats; a tuple."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        w, k = 1.0 - a2 / 8.0, 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        w, k = math.cos(0.5 * a), math.sin(0.5 * a) / a
    return (w, x * k, y * k, z * k)


def quat_from_rotvec(rv):
    """Quaternion of a rotation vector [..., 3] (rad); exact, safe at zero angle."""
    rv = np.asarray(rv, dtype=float)
    if rv.shape == (1, 3):  # one epoch (a streaming edge): the plain-float path below
        return quat_from_rotvec(rv[0])[None, :]
    if rv.shape == (3,):
        return np.array(quat_from_rotvec_floats(*rv.tolist()))
    a2 = np.sum(rv * rv, axis=-1)
    a = np.sqrt(a2)
    small = a2 < 1e-12
    # series for tiny angles keeps the result exact to double precision
    half_sinc = np.where(small, 0.5 - a2 / 48.0, np.sin(0.5 * a) / np.where(small, 1.0, a))
    w = np.where(small, 1.0 - a2 / 8.0, np.cos(0.5 * a))
    return np.concatenate([w[..., None], rv * half_sinc[..., None]], axis=-1)


def rotvec_from_quat(q):
    """Rotation vector [..., 3] (rad) of a unit quaternion, angle in [0, pi]."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):  # one quaternion (every epoch edge's heading fit): plain floats
        w, x, y, z = q.tolist()
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        s = math.sqrt(x * x + y * y + z * z)
        k = 2.0 / w if s < 1e-12 else 2.0 * math.atan2(s, w) / s
        return np.array([x * k, y * k, z * k])
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    a = 2.0 * np.arctan2(s, q[..., 0])
    small = s < 1e-12
    k = np.where(small, 2.0 / np.where(small, q[..., 0], 1.0), a / np.where(small, 1.0, s))
    return v * k[..., None]


def quat_to_dcm_rows(w, x, y, z):
    """:func:`quat_to_dcm` of one quaternion given as four floats; three rows of floats."""
    return (
        (w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )


def mat3_mul_rows(a, b):
    """a @ b of two 3 x 3 matrices given as rows of floats; rows of floats (equal to numpy's
    product to the last bit or so: BLAS may add the terms in another order). For one attitude
    per call, where numpy's per-call cost is many times the arithmetic."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22))


def quat_to_dcm(q):
    """C_b^n [..., 3, 3] from the attitude quaternion q_nb [..., 4]."""
    q = np.asarray(q, dtype=float)
    if q.shape == (1, 4):  # one epoch (a streaming edge): the plain-float path below
        return quat_to_dcm(q[0])[None, :, :]
    if q.shape == (4,):  # one quaternion: plain floats are ~10x faster than stacked arrays
        return np.array(quat_to_dcm_rows(*q.tolist()))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
        ],
        -2,
    )


def _dcm_to_quat_one(c):
    return np.array(quat_from_dcm_rows(c.tolist()))


def quat_from_dcm_rows(rows):
    """:func:`dcm_to_quat` of one C_b^n given as three rows of floats; a tuple of floats (the
    same arithmetic: an output at 50 Hz pays numpy's per-call cost, not the sums)."""
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = rows
    tr = c00 + c11 + c22
    k = max(range(4), key=(tr, c00, c11, c22).__getitem__)
    if k == 0:
        s = math.sqrt(max(1.0 + tr, 1e-300)) * 2
        q = (0.25 * s, (c21 - c12) / s, (c02 - c20) / s, (c10 - c01) / s)
    elif k == 1:
        s = math.sqrt(max(1.0 + c00 - c11 - c22, 1e-300)) * 2
        q = ((c21 - c12) / s, 0.25 * s, (c01 + c10) / s, (c02 + c20) / s)
    elif k == 2:
        s = math.sqrt(max(1.0 + c11 - c00 - c22, 1e-300)) * 2
        q = ((c02 - c20) / s, (c01 + c10) / s, 0.25 * s, (c12 + c21) / s)
    else:
        s = math.sqrt(max(1.0 + c22 - c00 - c11, 1e-300)) * 2
        q = ((c10 - c01) / s, (c02 + c20) / s, (c12 + c21) / s, 0.25 * s)
    q0, q1, q2, q3 = q
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    sign = -1.0 if q0 < 0.0 else 1.0
    return (sign * q0 / n, sign * q1 / n, sign * q2 / n, sign * q3 / n)


def dcm_to_quat(c):
    """Attitude quaternion q_nb (w >= 0) from C_b^n [..., 3, 3] (Shepperd's method)."""
    c = np.asarray(c, dtype=float)
    if c.shape == (3, 3):
        return _dcm_to_quat_one(c)
    tr = c[..., 0, 0] + c[..., 1, 1] + c[..., 2, 2]
    cand = np.stack([tr, c[..., 0, 0], c[..., 1, 1], c[..., 2, 2]], -1)
    i = np.argmax(cand, axis=-1)
    q = np.empty(c.shape[:-2] + (4,))
    # four branches, each numerically safe where its pivot is the largest
    b0 = i == 0
    b1 = i == 1
    b2 = i == 2
    b3 = i == 3
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2
        q0 = np.stack([0.25 * s, (c[..., 2, 1] - c[..., 1, 2]) / s, (c[..., 0, 2] - c[..., 2, 0]) / s, (c[..., 1, 0] - c[..., 0, 1]) / s], -1)
        s = np.sqrt(np.maximum(1.0 + c[..., 0, 0] - c[..., 1, 1] - c[..., 2, 2], 1e-300)) * 2
        q1 = np.stack([(c[..., 2, 1] - c[..., 1, 2]) / s, 0.25 * s, (c[..., 0, 1] + c[..., 1, 0]) / s, (c[..., 0, 2] + c[..., 2, 0]) / s], -1)
        s = np.sqrt(np.maximum(1.0 + c[..., 1, 1] - c[..., 0, 0] - c[..., 2, 2], 1e-300)) * 2
        q2 = np.stack([(c[..., 0, 2] - c[..., 2, 0]) / s, (c[..., 0, 1] + c[..., 1, 0]) / s, 0.25 * s, (c[..., 1, 2] + c[..., 2, 1]) / s], -1)
        s = np.sqrt(np.maximum(1.0 + c[..., 2, 2] - c[..., 0, 0] - c[..., 1, 1], 1e-300)) * 2
        q3 = np.stack([(c[..., 1, 0] - c[..., 0, 1]) / s, (c[..., 0, 2] + c[..., 2, 0]) / s, (c[..., 1, 2] + c[..., 2, 1]) / s, 0.25 * s], -1)
    q = np.where(b0[..., None], q0, q)
    q = np.where(b1[..., None], q1, q)
    q = np.where(b2[..., None], q2, q)
    q = np.where(b3[..., None], q3, q)
    q = quat_normalize(q)
    return np.where(q[..., :1] < 0.0, -q, q)


def dcm_from_rotvec(rv):
    """exp([rv x]) as a DCM [..., 3, 3]."""
    return quat_to_dcm(quat_from_rotvec(rv))


def rotvec_from_dcm(c):
    """Rotation vector of a DCM: inverse of :func:`dcm_from_rotvec`."""
    return rotvec_from_quat(dcm_to_quat(c))


def orthonormalize(c):
    """Nearest rotation matrix (in the Frobenius sense) via SVD; det forced to +1."""
    u, _, vt = np.linalg.svd(np.asarray(c, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, -1] *= np.asarray(d)[..., None]
    return u @ vt


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def dcm_from_euler(att):
    """PSINS ``a2mat``: C_b^n = Rz(yaw) Rx(pitch) Ry(roll) from att = [pitch, roll, yaw] (rad),
    [..., 3] -> [..., 3, 3].

    The product written out entry by entry: the simulator calls this on every sample, and the
    closed form is ~3.5x faster than stacking and multiplying the three elementary rotations
    (it agrees with ``rot_z @ rot_x @ rot_y`` to 1 ulp; tested).
    """
    att = np.asarray(att, dtype=float)
    p, r, y = att[..., 0], att[..., 1], att[..., 2]
    sp, cp, sr, cr, sy, cy = np.sin(p), np.cos(p), np.sin(r), np.cos(r), np.sin(y), np.cos(y)
    sysp, cysp = sy * sp, cy * sp
    c = np.empty(att.shape[:-1] + (3, 3))
    c[..., 0, 0] = cy * cr - sysp * sr
    c[..., 0, 1] = -sy * cp
    c[..., 0, 2] = cy * sr + sysp * cr
    c[..., 1, 0] = sy * cr + cysp * sr
    c[..., 1, 1] = cy * cp
    c[..., 1, 2] = sy * sr - cysp * cr
    c[..., 2, 0] = -cp * sr
    c[..., 2, 1] = sp
    c[..., 2, 2] = cp * cr
    return c


def euler_from_dcm(c):
    """PSINS ``m2att``: att = [pitch, roll, yaw] (rad) from C_b^n [..., 3, 3].

    Pitch is in [-pi/2, pi/2]; near +-90 deg pitch (not the pad attitude, where the
    rocket's long axis is z) roll and yaw become coupled as for any Euler sequence.
    """
    c = np.asarray(c, dtype=float)
    pitch = np.arcsin(np.clip(c[..., 2, 1], -1.0, 1.0))
    roll = np.arctan2(-c[..., 2, 0], c[..., 2, 2])
    yaw = np.arctan2(-c[..., 0, 1], c[..., 1, 1])
    return np.stack([pitch, roll, yaw], -1)


def heading_from_yaw(yaw_rad):
    """Heading clockwise from north in [0, 2 pi) from PSINS yaw (counter-clockwise)."""
    return np.mod(-np.asarray(yaw_rad, dtype=float), 2.0 * np.pi)


def wrap_pi(a):
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def attitude_error(c_est, c_true):
    """Errors of an estimated C_b^n against truth.

    Returns ``(phi_n, d_att)``: ``phi_n`` the misalignment (E, N, U) [rad] with
    ``C_est = (I - [phi x]) C_true`` and ``d_att`` the Euler differences
    [pitch, roll, yaw] [rad] (yaw wrapped), est - true.
    """
    c_est = np.asarray(c_est, dtype=float)
    c_true = np.asarray(c_true, dtype=float)
    # C_true C_est^T = exp([phi x])
    phi = rotvec_from_dcm(c_true @ np.swapaxes(c_est, -1, -2))
    d = euler_from_dcm(c_est) - euler_from_dcm(c_true)
    d = wrap_pi(d)
    return phi, d

"""The one place that converts between our internal frames and MAVLink's.

Internal: body b = IMU axes x right, y forward, z up (RFU); navigation n = East-North-Up.
MAVLink: body FRD (x forward, y right, z down); local frame NED; quaternions w first.

Both changes of axes are the same proper rotation ``P`` (swap the first two axes, negate
the third), so ``C_frd^ned = P C_b^n P^T``. An optional fixed mounting rotation maps IMU axes
to vehicle axes (both RFU): ``v^veh = C_imu^veh v^imu``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .rotations import dcm_from_euler, dcm_to_quat, euler_from_dcm, quat_from_dcm_rows, quat_to_dcm

#: RFU -> FRD and ENU -> NED: (a, b, c) -> (b, a, -c). Its own inverse and transpose.
P_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def frd_to_rfu(v):
    """Vectors [..., 3] from MAVLink body FRD to internal body RFU (and NED -> ENU)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], -1)


rfu_to_frd = frd_to_rfu  # the swap is an involution: one function, two names for readers

#: the same swap as a column index and a sign per output axis (P_SWAP's nonzero entries):
#: ``frd_to_rfu(v) == v[..., FRD_TO_RFU_INDEX] * FRD_TO_RFU_SIGN``, for decoders that turn
#: packed rows of several vectors in one step
FRD_TO_RFU_INDEX = tuple(int(i) for i in np.argmax(np.abs(P_SWAP), axis=1))
FRD_TO_RFU_SIGN = tuple(float(P_SWAP[r, c]) for r, c in enumerate(FRD_TO_RFU_INDEX))


def mounting_dcm(mounting_deg):
    """C_imu^veh from the mounting angles [pitch, roll, yaw] in degrees (PSINS order)."""
    return _mounting_dcm(tuple(float(x) for x in np.asarray(mounting_deg, dtype=float).reshape(3)))


@functools.lru_cache(maxsize=16)
def _mounting_dcm(mounting_deg):
    # a constant of the installation, asked for at every attitude output
    m = dcm_from_euler(np.radians(np.asarray(mounting_deg)))
    m.setflags(write=False)
    return m


@functools.lru_cache(maxsize=16)
def mounting_rows(mounting_deg):
    """:func:`mounting_dcm` as three rows of floats, for ``mounting_deg`` a tuple (the attitude
    output's single-attitude arithmetic)."""
    return tuple(tuple(r) for r in _mounting_dcm(tuple(float(x) for x in mounting_deg)).tolist())


def vehicle_dcm(c_imu_n, mounting_deg=(0.0, 0.0, 0.0)):
    """C_veh^n = C_imu^n (C_imu^veh)^T."""
    return np.asarray(c_imu_n, dtype=float) @ mounting_dcm(mounting_deg).T


def mavlink_attitude(c_b_n, mounting_deg=(0.0, 0.0, 0.0)):
    """MAVLink attitude of the vehicle from the internal C_b^n (IMU RFU -> ENU).

    Returns ``(q_wxyz, roll, pitch, yaw)`` of body FRD relative to NED, as
    ATTITUDE_QUATERNION and ATTITUDE define them (aerospace Z-Y-X Euler angles, rad,
    yaw clockwise from north in (-pi, pi]); for one attitude q is a tuple of floats.
    """
    if (c_b_n.shape if type(c_b_n) is np.ndarray else np.shape(c_b_n)) == (3, 3):
        # one attitude (every output, 50 Hz): the same products in plain floats, since numpy's
        # per-call cost (paid cold at each output) is many times the arithmetic. C_veh^n =
        # C_imu^n M^T, then P_SWAP C P_SWAP^T: entry (i, j) is s_i s_j C[idx_i][idx_j]
        rows = np.asarray(c_b_n, dtype=float).tolist()
        m = mounting_rows(tuple(mounting_deg))
        v = [[a0 * b0 + a1 * b1 + a2 * b2 for (b0, b1, b2) in m] for (a0, a1, a2) in rows]
        (i0, i1, i2), (s0, s1, s2) = FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN
        r0, r1, r2 = v[i0], v[i1], v[i2]
        c = ((s0 * s0 * r0[i0], s0 * s1 * r0[i1], s0 * s2 * r0[i2]),
             (s1 * s0 * r1[i0], s1 * s1 * r1[i1], s1 * s2 * r1[i2]),
             (s2 * s0 * r2[i0], s2 * s1 * r2[i1], s2 * s2 * r2[i2]))
        (c00, _, _), (c10, _, _), (c20, c21, c22) = c
        return (quat_from_dcm_rows(c), math.atan2(c21, c22), -math.asin(min(1.0, max(-1.0, c20))),
                math.atan2(c10, c00))
    c = P_SWAP @ vehicle_dcm(c_b_n, mounting_deg) @ P_SWAP.T
    q = dcm_to_quat(c)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    pitch = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    return q, roll, pitch, yaw


def internal_attitude_from_mavlink(q_wxyz, mounting_deg=(0.0, 0.0, 0.0)):
    """Inverse of :func:`mavlink_attitude`: internal C_b^n of the IMU from an FRD/NED quaternion."""
    c_veh_ned = quat_to_dcm(np.asarray(q_wxyz, dtype=float))
    c_veh_n = P_SWAP.T @ c_veh_ned @ P_SWAP
    return c_veh_n @ mounting_dcm(mounting_deg)


__all__ = [
    "P_SWAP",
    "frd_to_rfu",
    "rfu_to_frd",
    "mounting_dcm",
    "mounting_rows",
    "vehicle_dcm",
    "mavlink_attitude",
    "internal_attitude_from_mavlink",
    "euler_from_dcm",
]

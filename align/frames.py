"""The one place that converts between our internal frames and MAVLink's.

Internal: body b = IMU axes x right, y forward, z up (RFU); navigation n = East-North-Up.
MAVLink: body FRD (x forward, y right, z down); local frame NED; quaternions w first.

Both changes of axes are the same proper rotation ``P`` (swap the first two axes, negate
the third), so ``C_frd^ned = P C_b^n P^T``. An optional fixed mounting rotation maps IMU axes
to vehicle axes (both RFU): ``v^veh = C_imu^veh v^imu``.
"""

from __future__ import annotations

import functools

import numpy as np

from . import _frames
from .rotations import dcm_from_euler, dcm_to_quat, euler_from_dcm, quat_to_dcm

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
        q0, q1, q2, q3, roll, pitch, yaw, _, _, _ = _one_attitude(c_b_n, mounting_deg, None)
        return (q0, q1, q2, q3), roll, pitch, yaw
    c = P_SWAP @ vehicle_dcm(c_b_n, mounting_deg) @ P_SWAP.T
    q = dcm_to_quat(c)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    pitch = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    return q, roll, pitch, yaw


def mavlink_attitude_rates(c_b_n, mounting_deg, gyro_rfu):
    """One attitude output: :func:`mavlink_attitude` of one C_b^n and the vehicle's body rates
    FRD [rad/s] from the IMU's gyro sample ``gyro_rfu`` (3 floats, rad/s; None: zero rates), as
    ATTITUDE and ATTITUDE_QUATERNION carry them (rates = P C_imu^veh w). Returns
    ``(q_wxyz, roll, pitch, yaw, (p, q, r))``, tuples of floats."""
    q0, q1, q2, q3, roll, pitch, yaw, p, q, r = _one_attitude(c_b_n, mounting_deg, gyro_rfu)
    return (q0, q1, q2, q3), roll, pitch, yaw, (p, q, r)


def _one_attitude(c_b_n, mounting_deg, gyro_rfu):
    # one attitude at every output (50 Hz): in C, one call (align/_frames.c: the products of the
    # array path above and rotations.dcm_to_quat written out for one matrix), since numpy's
    # per-call cost, paid cold at each output, is many times the arithmetic
    c = c_b_n if type(c_b_n) is np.ndarray and c_b_n.dtype == np.float64 else np.asarray(c_b_n, dtype=float)
    m = _mounting_dcm(mounting_deg) if type(mounting_deg) is tuple else mounting_dcm(mounting_deg)  # (the gateway's is a tuple)
    return _frames.mavlink_attitude_rates(c, m, gyro_rfu, FRD_TO_RFU_INDEX, FRD_TO_RFU_SIGN)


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
    "vehicle_dcm",
    "mavlink_attitude",
    "mavlink_attitude_rates",
    "internal_attitude_from_mavlink",
    "euler_from_dcm",
]

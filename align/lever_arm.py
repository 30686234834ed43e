"""Lever-arm terms of a rigid body swaying about a fixed centre (paper section 3, eq. (8)-(9)).

    f_p = f_o + d(omega_ib)/dt x r_p + omega_ib x (omega_ib x r_p)          (9)

The paper compensates the centrifugal term from the gyros and leaves the tangential term to
the FIR prefilter, because differentiating noisy gyro rates amplifies their noise. We also
offer the integral of the whole of (9), which needs no derivative: in any inertial frame,

    integral of C_b^i (omega_dot x r + omega x (omega x r)) dt = [C_b^i (omega x r)]

so over an integration epoch the lever-arm velocity change is exact from the gyro rates at
the two epoch edges. Vectors are body axes; units m, rad/s, m/s^2.
"""

from __future__ import annotations

import numpy as np

from .rotations import cross3


def lever_arm_centrifugal(omega_ib_b, r_b):
    """Centrifugal term of the lever-arm acceleration, omega x (omega x r).

    Parameters
    ----------
    omega_ib_b : (..., 3) angular rate of the body, body axes [rad/s].
    r_b : (3,) lever arm from the sway centre to the IMU, body axes [m].

    Returns
    -------
    (..., 3) acceleration [m/s^2], body axes.

    References
    ----------
    The paper, eq. (9), third term; its compensation in section 3.
    """
    omega = np.asarray(omega_ib_b, dtype=float)
    r = np.asarray(r_b, dtype=float)
    return cross3(omega, cross3(omega, r))


def lever_arm_tangential(omega_dot_b, r_b):
    """Tangential term of the lever-arm acceleration, d(omega)/dt x r (simulator and tests).

    Parameters
    ----------
    omega_dot_b : (..., 3) angular acceleration of the body, body axes [rad/s^2].
    r_b : (3,) lever arm, body axes [m].

    Returns
    -------
    (..., 3) acceleration [m/s^2], body axes.

    References
    ----------
    The paper, eq. (9), second term.
    """
    return cross3(omega_dot_b, r_b)


def lever_arm_velocity(omega_ib_b, r_b):
    """Velocity of the lever-arm point relative to the sway centre, omega x r.

    Its change over an epoch, resolved in an inertial frame, is the exact integral of the whole
    of eq. (9) (module docstring), with no derivative of the gyro rates.

    Parameters
    ----------
    omega_ib_b : (..., 3) angular rate of the body, body axes [rad/s].
    r_b : (3,) lever arm, body axes [m].

    Returns
    -------
    (..., 3) velocity [m/s], body axes.

    References
    ----------
    The paper, eq. (8)-(9).
    """
    return cross3(omega_ib_b, r_b)

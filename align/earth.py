"""WGS-84 earth model: rotation rate, radii of curvature and normal gravity.

Units: radians, metres, seconds. The navigation frame n is local level East-North-Up (ENU),
as in the paper (Zhu & Cheng 2013, section 4).
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: WGS-84 semi-major axis [m]
WGS84_A = 6378137.0
#: WGS-84 flattening
WGS84_F = 1.0 / 298.257223563
#: WGS-84 first eccentricity squared
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
#: WGS-84 semi-minor axis [m]
WGS84_B = WGS84_A * (1.0 - WGS84_F)
#: Earth's gravitational constant GM [m^3/s^2]
WGS84_GM = 3.986004418e14
#: Earth rotation rate Omega_ie [rad/s]
OMEGA_IE = 7.2921151467e-5
#: Normal gravity at the equator and at the pole [m/s^2] (Somigliana constants)
GAMMA_E = 9.7803253359
GAMMA_P = 9.8321849378
#: Standard gravity, used only to convert g-units (µg) at the edges [m/s^2]
G0 = 9.80665

_K_SOMIGLIANA = (WGS84_B * GAMMA_P) / (WGS84_A * GAMMA_E) - 1.0
_M = OMEGA_IE**2 * WGS84_A**2 * WGS84_B / WGS84_GM


def normal_gravity(lat_rad, height_m=0.0):
    """Magnitude of WGS-84 normal gravity at geodetic latitude and ellipsoidal height.

    Somigliana's closed formula at the ellipsoid, with the second-order free-air height
    correction. Includes the centrifugal part, i.e. it is the "g" of the paper's equation
    (5), not the mass attraction alone.

    Parameters
    ----------
    lat_rad : geodetic latitude [rad], scalar or array.
    height_m : ellipsoidal height [m], scalar or array.

    Returns
    -------
    gamma [m/s^2], the broadcast shape of the inputs.

    References
    ----------
    NIMA TR8350.2 (WGS-84), eq. 4-1 and 4-3; the paper, eq. (5).
    """
    s2 = np.sin(lat_rad) ** 2
    gamma0 = GAMMA_E * (1.0 + _K_SOMIGLIANA * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    h = np.asarray(height_m, dtype=float)
    corr = (
        1.0
        - 2.0 / WGS84_A * (1.0 + WGS84_F + _M - 2.0 * WGS84_F * s2) * h
        + 3.0 / WGS84_A**2 * h**2
    )
    return gamma0 * corr


def gravity_n(lat_rad, height_m=0.0):
    """Normal gravity vector g^n in ENU [m/s^2]: (0, 0, -gamma)."""
    return np.array([0.0, 0.0, -float(normal_gravity(lat_rad, height_m))])


def omega_ie_n(lat_rad):
    """Earth rate in the ENU frame, omega_ie^n = Omega (0, cos L, sin L) [rad/s]."""
    return OMEGA_IE * np.array([0.0, np.cos(lat_rad), np.sin(lat_rad)])


def radii_of_curvature(lat_rad):
    """Meridian radius R_M and prime-vertical radius R_N [m] at geodetic latitude."""
    s2 = np.sin(lat_rad) ** 2
    w = np.sqrt(1.0 - WGS84_E2 * s2)
    r_n = WGS84_A / w
    r_m = r_n * (1.0 - WGS84_E2) / w**2
    return r_m, r_n


def c_e_n(lat_rad, lon_rad):
    """Direction cosine matrix C_e^n (earth ECEF -> ENU), as printed under the paper's eq. (1).

    A constant of the site that every epoch edge asks for: computed once per site and
    shared, so the returned array is read-only."""
    return _c_e_n(float(lat_rad), float(lon_rad))


@functools.lru_cache(maxsize=16)
def _c_e_n(lat_rad, lon_rad):
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    m = np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )
    m.setflags(write=False)
    return m


def c_i_e_rows(dt_s: float):
    """:func:`c_i_e` of one instant as three rows of floats (the carry of every output)."""
    a = OMEGA_IE * dt_s
    c, s = math.cos(a), math.sin(a)
    return ((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0))


def c_i_e(dt_s):
    """C_i^e(t - t0): inertial frame (earth axes frozen at t0) -> earth axes at t.

    Parameters
    ----------
    dt_s : elapsed time t - t0 [s], scalar or (n,).

    Returns
    -------
    (3, 3) or (n, 3, 3) direction cosine matrix, a rotation by Omega_ie (t - t0) about z.

    References
    ----------
    The paper, eq. (1).
    """
    if isinstance(dt_s, float):  # one instant (every output): plain floats, no 0-d array
        return np.array(c_i_e_rows(dt_s))
    a = OMEGA_IE * np.asarray(dt_s, dtype=float)
    if a.ndim == 0:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    m = np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)
    return m

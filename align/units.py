"""Units at the edges (config, reports, the wire's custom fields), each defined once. Inside,
everything is SI: multiply a value in these units by the constant to get SI, divide to go back
(``drift_dph = drift_rad_s / DPH``)."""

from __future__ import annotations

import math

from .earth import G0

DEG = math.pi / 180.0  # 1 degree [rad]
ARCMIN = DEG / 60.0  # 1 arc-minute [rad]
ARCSEC = DEG / 3600.0  # 1 arc-second [rad]
DPH = DEG / 3600.0  # 1 °/h [rad/s]
UG = 1e-6 * G0  # 1 µg [m/s^2] (standard gravity, as the paper's "0.01e-3 g")

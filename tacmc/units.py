"""Unit factors: multiply a value in the named unit to get SI (rad, s, m, m/s, m/s^2).

Everything inside tacmc is SI; these appear only at the edges (configs, reports).
Example: ``0.2 * DEG_PER_H`` is 0.2 °/h in rad/s; ``x / ARCMIN`` converts rad to arcmin.
"""

import math

from tacmc.frames.earth import G0

DEG = math.pi / 180.0
ARCMIN = DEG / 60.0
ARCSEC = DEG / 3600.0
MRAD = 1e-3
HOUR = 3600.0
DEG_PER_H = DEG / HOUR  # gyro bias, rad/s
DEG_PER_SQRT_H = DEG / math.sqrt(HOUR)  # angle random walk, rad/sqrt(s)
G = G0  # m/s^2
MG = 1e-3 * G0
UG = 1e-6 * G0
UG_PER_SQRT_HZ = UG  # velocity random walk density, (m/s^2)/sqrt(Hz) = (m/s)/sqrt(s)
PPM = 1e-6

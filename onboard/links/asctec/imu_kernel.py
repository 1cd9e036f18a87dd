"""The compiled part of the AscTec IMU telemetry encoder (protocol.encode_imu): its counts.

The codec module itself imports no numba: the fuzzers instrument it, and numba compiles from
bytecode that must not carry atheris' hooks (fuzz/_harness.py leaves modules that import
numba uninstrumented).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _motor_byte(rad_s, rpm_per_rad_s):
    """protocol._telemetry_motor_byte: 0 below 1000 rpm (or NaN), else the direct-command
    byte clamped to 1..200; -1 when the byte is no finite number."""
    rpm = rad_s * rpm_per_rad_s
    if not rpm >= 1000.0:
        return 0
    b = np.rint((8.0 * rpm - 8600.0) / 301.0)
    if not math.isfinite(b):
        return -1
    return 1 if b < 1.0 else 200 if b > 200.0 else int(b)


_DECLINED = (False, (0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))


@njit(cache=True)
def imu_telemetry_counts(ax, ay, az, p, q, r, roll, pitch, yaw, height, climb_rate, m0, m1, m2, m3,
                         k_acc, k_rate, k_angle, rpm_per_rad_s):
    """(True, the wire counts of an IMU telemetry frame) — onboard/links/asctec/protocol.py's
    encode_imu: acc, rates, roll, pitch, yaw, height, climb rate, four motor bytes, with the same
    products and round-half-even (rint is Python's round of a float) as its Python path; or
    (False, zeros) when a count is out of its field's range or a value is not finite: that path
    clamps or refuses those."""
    c = (np.rint(ax * k_acc), np.rint(ay * k_acc), np.rint(az * k_acc), np.rint(p * k_rate),
         np.rint(q * k_rate), np.rint(r * k_rate), np.rint(roll * k_angle), np.rint(pitch * k_angle))
    for v in c:
        if not -32768.0 <= v <= 32767.0:                       # also NaN
            return _DECLINED
    y = np.rint(yaw * k_angle)
    h = np.rint(height * 1000.0)
    dh = np.rint(climb_rate * 1000.0)
    if not (-4.0e18 <= y <= 4.0e18 and -2147483648.0 <= h <= 2147483647.0
            and -32768.0 <= dh <= 32767.0):
        return _DECLINED
    mb0, mb1 = _motor_byte(m0, rpm_per_rad_s), _motor_byte(m1, rpm_per_rad_s)
    mb2, mb3 = _motor_byte(m2, rpm_per_rad_s), _motor_byte(m3, rpm_per_rad_s)
    if mb0 < 0 or mb1 < 0 or mb2 < 0 or mb3 < 0:
        return _DECLINED
    return (True, (int(c[0]), int(c[1]), int(c[2]), int(c[3]), int(c[4]), int(c[5]), int(c[6]), int(c[7]),
                   int(y) % 36000, int(h), int(dh), mb0, mb1, mb2, mb3))

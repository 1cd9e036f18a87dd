"""Frame conversions between Tandem and MAVLink — the one place they meet (DESIGN.md §3).

Tandem (onboard.model.quaternion): world frame z up (the thesis' inertial frame, which is
the Vicon world frame, see onboard/links/vicon.py); body frame x forward, y left, z up
(FLU); quaternions scalar first, body→world, Euler Z-Y-X (roll φ, pitch θ, yaw ψ).

MAVLink (mavlink_autopilot.md, "Telemetry" and "Offboard"): LOCAL_POSITION_NED and
SET_POSITION_TARGET_LOCAL_NED are x north, y east, z down; ATTITUDE / ATTITUDE_QUATERNION
describe the FRD body (x forward, y right, z down) in NED, quaternion ``q1..q4 = w, x, y, z``,
Euler Z-Y-X; ATTITUDE rollspeed/pitchspeed/yawspeed are FRD body rates.

The mapping (decision)
----------------------
Tandem world x is declared North, so

    north = x,   east = −y,   down = −z        (Tandem world is North-West-Up)
    fwd   = x,   right = −y,  down = −z        (body FLU → FRD)

Both are the same matrix ``F = diag(1, −1, −1)``, a rotation of π about x. Why this one and
not "x East, y North" (ENU):

* It is a proper rotation (det F = +1), so handedness survives and attitudes convert by
  conjugation: ``R_ned_frd = F R_q F`` and, for quaternions, ``q_mav = [w, x, −y, −z]``.
* Yaw 0 means the same physical heading in both worlds (nose along world +x = north), so
  the thesis paths, which fly along x, keep their headings; only signs flip:
  ``roll_mav = φ``, ``pitch_mav = −θ``, ``yaw_mav = −ψ``. With ENU every yaw would also
  carry a 90° offset.
* Tandem flies indoors in a Vicon frame with no geographic meaning; which way "north" is
  matters only for GLOBAL_POSITION_INT, which is built from a configured geodetic origin
  after this conversion. A lab whose Vicon x is not north would add a heading offset there,
  not here.

Consequences worth remembering: world +y is West (east = −y); a positive Tandem yaw
(counter-clockwise seen from above) is a negative MAVLink yaw; a right-wing-down roll is
positive in both; nose-up is negative Tandem pitch and positive MAVLink pitch; climbing is a
negative NED vz.

Geodetic origin (``GeodeticOrigin``): GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION and
SET_POSITION_TARGET_GLOBAL_INT place Tandem's world origin at a configured WGS-84 latitude,
longitude and altitude AMSL. Flat earth: a local tangent plane with the equatorial radius
for both directions, valid for the few hundred metres a lab or field flight covers (at 1 km
the error is below 0.1 m). North and east come from the NED helpers here, so the geodetic
maths never sees Tandem's axes.

Every function is pure (no state, no I/O), takes and returns SI units (m, m/s, rad, rad/s)
as named, and has an exact inverse. Functions that take MAVLink input validate it, because
those numbers come off the wire (DESIGN.md §8: bad input gets a clear error).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from onboard.model import quaternion as quat
from onboard.model.vector import all_finite, norm

__all__ = [
    "FrameError",
    "position_ned_m", "position_from_ned_m",
    "velocity_ned_m_s", "velocity_from_ned_m_s",
    "acceleration_ned_m_s2", "acceleration_from_ned_m_s2",
    "body_frd", "body_from_frd",
    "angular_velocity_frd_rad_s", "angular_velocity_from_frd_rad_s",
    "quaternion_ned_frd", "quaternion_from_ned_frd",
    "euler_ned_frd_rad", "quaternion_from_euler_ned_frd_rad",
    "yaw_ned_rad", "yaw_from_ned_rad",
    "yaw_rate_ned_rad_s", "yaw_rate_from_ned_rad_s",
    "GeodeticOrigin", "EARTH_RADIUS_M",
]

EARTH_RADIUS_M = 6378137.0           # WGS-84 equatorial radius, flat-earth approximation

# F = diag(1, -1, -1): rotation of π about x. It is its own inverse and transpose, so the
# same sign pattern converts in both directions and for world and body vectors alike.
_FLIP = np.array([1.0, -1.0, -1.0])


class FrameError(ValueError):
    """A vector or quaternion that cannot be converted (wrong shape, NaN, zero norm)."""


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise FrameError(f"{what}: expected 3 components, got shape {a.shape}")
    # every ODOMETRY of a team passes four vectors through here (200 messages/s per follower)
    if not all_finite(a):
        raise FrameError(f"{what}: non-finite component in {a.tolist()}")
    return a


def _flip(v, what: str) -> np.ndarray:
    return _FLIP * _vec3(v, what)


# --- world-frame vectors: Tandem (N, W, U) <-> MAVLink local NED ------------------------

def position_ned_m(position_m) -> np.ndarray:
    """Tandem world position [m] → LOCAL_POSITION_NED x, y, z [m]."""
    return _flip(position_m, "position_m")


def position_from_ned_m(position_ned_m_) -> np.ndarray:
    """LOCAL_POSITION_NED / SET_POSITION_TARGET_LOCAL_NED x, y, z [m] → Tandem world [m]."""
    return _flip(position_ned_m_, "position_ned_m")


def velocity_ned_m_s(velocity_m_s) -> np.ndarray:
    """Tandem world velocity [m/s] → NED vx, vy, vz [m/s] (climbing is negative vz)."""
    return _flip(velocity_m_s, "velocity_m_s")


def velocity_from_ned_m_s(velocity_ned_m_s_) -> np.ndarray:
    """NED vx, vy, vz [m/s] → Tandem world velocity [m/s]."""
    return _flip(velocity_ned_m_s_, "velocity_ned_m_s")


def acceleration_ned_m_s2(acceleration_m_s2) -> np.ndarray:
    """Tandem world acceleration [m/s²] → NED afx, afy, afz [m/s²]."""
    return _flip(acceleration_m_s2, "acceleration_m_s2")


def acceleration_from_ned_m_s2(acceleration_ned_m_s2_) -> np.ndarray:
    """NED afx, afy, afz [m/s²] (SET_POSITION_TARGET_*) → Tandem world [m/s²]."""
    return _flip(acceleration_ned_m_s2_, "acceleration_ned_m_s2")


# --- body-frame vectors: FLU <-> FRD ----------------------------------------------------

def body_frd(vector_flu) -> np.ndarray:
    """Any body-frame vector, FLU → FRD (same units out as in)."""
    return _flip(vector_flu, "vector_flu")


def body_from_frd(vector_frd) -> np.ndarray:
    """Any body-frame vector, FRD → FLU (same units out as in)."""
    return _flip(vector_frd, "vector_frd")


def angular_velocity_frd_rad_s(omega_flu_rad_s) -> np.ndarray:
    """Body rates FLU [rad/s] → ATTITUDE rollspeed, pitchspeed, yawspeed (FRD) [rad/s]."""
    return _flip(omega_flu_rad_s, "omega_flu_rad_s")


def angular_velocity_from_frd_rad_s(omega_frd_rad_s) -> np.ndarray:
    """FRD body rates [rad/s] (e.g. SET_ATTITUDE_TARGET body_*_rate) → FLU [rad/s]."""
    return _flip(omega_frd_rad_s, "omega_frd_rad_s")


# --- attitude ---------------------------------------------------------------------------

def quaternion_ned_frd(q) -> np.ndarray:
    """Tandem q (scalar first, FLU body → z-up world) → MAVLink [w, x, y, z] of FRD in NED.

    R_mav = F R_q F with F the π rotation about x; conjugating a quaternion by that rotation
    negates its y and z components. No normalisation or sign change, so the inverse is exact
    and ATTITUDE_QUATERNION q1..q4 can be filled straight from the result.
    """
    a = np.asarray(q, dtype=float)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise FrameError(f"q: expected 4 finite components, got {a.tolist()}")
    return np.array([a[0], a[1], -a[2], -a[3]])


def quaternion_from_ned_frd(q_ned_frd) -> np.ndarray:
    """MAVLink [w, x, y, z] (FRD body in NED, e.g. SET_ATTITUDE_TARGET.q) → Tandem q.

    Input comes off the wire, so it is normalised; a zero, non-finite or wrongly sized
    quaternion raises FrameError rather than producing an attitude.
    """
    a = np.asarray(q_ned_frd, dtype=float)
    if a.shape != (4,) or not all_finite(a):
        raise FrameError(f"q_ned_frd: expected 4 finite components, got {a.tolist()}")
    with np.errstate(over="ignore"):        # an overflowing norm is refused below, not warned about
        n = norm(a)
    if n < 1e-6:
        raise FrameError(f"q_ned_frd: zero-norm quaternion {a.tolist()}")
    if n == math.inf:
        # components past 1e154: the norm overflows and a / n would be a zero quaternion
        # (found by tests/unit/test_properties_mavlink.py)
        raise FrameError(f"q_ned_frd: quaternion too large to normalise {a.tolist()}")
    a = a / n
    return np.array([a[0], a[1], -a[2], -a[3]])


def euler_ned_frd_rad(q) -> tuple[float, float, float]:
    """Tandem q → (roll, pitch, yaw) [rad] as MAVLink ATTITUDE expects.

    MAVLink's Euler angles are Z-Y-X of the FRD body in NED — the same composition as
    quaternion.to_euler, so it is applied to the converted quaternion. Yaw is in [−π, π].
    """
    roll, pitch, yaw = quat.to_euler(quat.normalize(quaternion_ned_frd(q)))
    return float(roll), float(pitch), float(yaw)


def quaternion_from_euler_ned_frd_rad(roll_rad: float, pitch_rad: float,
                                      yaw_rad: float) -> np.ndarray:
    """MAVLink (roll, pitch, yaw) [rad], Z-Y-X FRD in NED → Tandem q.

    Equivalent to quaternion.from_euler(roll, −pitch, −yaw) (F Rz(ψ) Ry(θ) Rx(φ) F =
    Rz(−ψ) Ry(−θ) Rx(φ)); written via the quaternion so that there is one formula.
    """
    angles = _vec3([roll_rad, pitch_rad, yaw_rad], "euler_ned_frd_rad")
    return quaternion_from_ned_frd(quat.from_euler(angles[0], angles[1], angles[2]))


def _wrap_pi(angle_rad: float) -> float:
    # Wrap to [−π, π): MAVLink yaw fields are −π..π and headings compare modulo 2π.
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _finite(x, what: str) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise FrameError(f"{what}: non-finite value {x}")
    return x


def yaw_ned_rad(yaw_rad: float) -> float:
    """Tandem yaw ψ (counter-clockwise from above, 0 = nose along world +x) → NED yaw.

    NED yaw is clockwise from north, so the sign flips; wrapped to [−π, π).
    """
    return _wrap_pi(-_finite(yaw_rad, "yaw_rad"))


def yaw_from_ned_rad(yaw_ned_rad_: float) -> float:
    """NED yaw (clockwise from north, e.g. SET_POSITION_TARGET yaw) → Tandem ψ, [−π, π)."""
    return _wrap_pi(-_finite(yaw_ned_rad_, "yaw_ned_rad"))


def yaw_rate_ned_rad_s(yaw_rate_rad_s: float) -> float:
    """Tandem yaw rate (about world z up) [rad/s] → NED yaw rate (about down) [rad/s]."""
    return -_finite(yaw_rate_rad_s, "yaw_rate_rad_s")


def yaw_rate_from_ned_rad_s(yaw_rate_ned_rad_s_: float) -> float:
    """NED yaw rate (e.g. SET_POSITION_TARGET yaw_rate) [rad/s] → Tandem [rad/s]."""
    return -_finite(yaw_rate_ned_rad_s_, "yaw_rate_ned_rad_s")


# --- geodetic origin ----------------------------------------------------------------------

def _wrap_180(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0


@dataclasses.dataclass(frozen=True)
class GeodeticOrigin:
    """WGS-84 position of Tandem's world origin: latitude, longitude [deg], altitude AMSL [m].

    Flat earth (see the module docstring); latitude limited to ±89° because east distances
    divide by cos(latitude). Raises FrameError for a non-finite or out-of-range origin.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self):
        for name in ("lat_deg", "lon_deg", "alt_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise FrameError(f"origin {name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if not -89.0 <= self.lat_deg <= 89.0:
            raise FrameError(f"origin lat_deg must be within ±89° (flat earth), got "
                             f"{self.lat_deg}")
        object.__setattr__(self, "lon_deg", _wrap_180(self.lon_deg))

    @property
    def _east_radius_m(self) -> float:
        return EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))

    def to_global(self, position_m) -> tuple[int, int, int]:
        """Tandem world position [m] → (lat 1e7 deg, lon 1e7 deg, alt AMSL mm), the integer
        fields of GLOBAL_POSITION_INT / GPS_RAW_INT / HOME_POSITION (rounded to nearest)."""
        north, east, down = position_ned_m(position_m)
        lat = self.lat_deg + math.degrees(north / EARTH_RADIUS_M)
        lon = _wrap_180(self.lon_deg + math.degrees(east / self._east_radius_m))
        return (round(lat * 1e7), round(lon * 1e7), round((self.alt_m - down) * 1000.0))

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        """(lat, lon [deg], alt AMSL [m]), e.g. SET_POSITION_TARGET_GLOBAL_INT → Tandem world
        position [m]. Longitude differences are wrapped, so the antimeridian is no edge."""
        lat, lon, alt = (_finite(v, what) for v, what in (
            (lat_deg, "lat_deg"), (lon_deg, "lon_deg"), (alt_amsl_m, "alt_amsl_m")))
        if not -90.0 <= lat <= 90.0:
            raise FrameError(f"lat_deg must be within ±90°, got {lat}")
        north = math.radians(lat - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(_wrap_180(lon - self.lon_deg)) * self._east_radius_m
        return position_from_ned_m([north, east, self.alt_m - alt])

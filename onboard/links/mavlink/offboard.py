"""Offboard set-points: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and
SET_ATTITUDE_TARGET decoded into one Tandem ``Setpoint`` (mavlink_autopilot.md, "Offboard";
common.xml POSITION_TARGET_TYPEMASK, ATTITUDE_TARGET_TYPEMASK, MAV_FRAME).

Pure: a pymavlink message and the vehicle's current position / yaw in, a ``Setpoint`` (SI,
Tandem world z up, FLU body) out, or ``SetpointError(reason)`` with words fit for a
STATUSTEXT. All frame conversion goes through ``frames``. Target ids are not checked here
(the caller routes messages by target).

type_mask (honoured bit by bit)
-------------------------------
A set bit means "ignore". An ignored field may hold anything, NaN included, and is never
read. A vector whose three components are all ignored is ``None``; a component ignored
while others of the same vector are used is NaN ("not commanded", the convention of PX4's
trajectory set-point). Used fields must be finite. Bit 9 (FORCE_SET, "afx/afy/afz are
forces") is refused: Tandem takes accelerations only. Undefined bits (12..15 of the position
mask; 3, 4 of the attitude mask) carry no meaning and are ignored. Attitude-mask bit 5
(THRUST_BODY_SET in newer common.xml, a 3-D body thrust instead of ``thrust``) is refused.
A set-point with every field ignored is refused: it commands nothing.

Frames (SET_POSITION_TARGET_LOCAL_NED; PX4 semantics, since Tandem's identity is PX4)
------------------------------------------------------------------------------------
* LOCAL_NED (1): absolute x north, y east, z down [m], velocities / accelerations in NED.
* LOCAL_OFFSET_NED (7): position = current position + (x, y, z); velocity and
  acceleration as in LOCAL_NED.
* BODY_NED (8), BODY_OFFSET_NED (9): both as PX4 treats them — vectors are given in the
  vehicle's heading frame (x forward, y right, z down, rotated by the current yaw only, not
  roll or pitch); position = current position + rotated offset; velocity and acceleration
  rotated. Because the rotation mixes x and y, x and y must both be used or both ignored.
* Yaw and yaw rate are absolute NED values in every frame, as PX4 reads them (ArduPilot
  takes body-frame yaw as relative to the current heading; Tandem does not).
* Any other coordinate_frame is refused.

SET_POSITION_TARGET_GLOBAL_INT: GLOBAL_INT (5, alt AMSL [m]) and GLOBAL_RELATIVE_ALT_INT (6,
alt above ``home_alt_amsl_m``) are placed with the geodetic origin (``GeodeticOrigin``,
flat earth, where north and east separate, so lat, lon and alt may be ignored one by one);
GLOBAL_TERRAIN_ALT_INT (11) and the rest are refused (no terrain model). Velocities,
accelerations and yaw are NED.

SET_ATTITUDE_TARGET: ``q`` = w, x, y, z of the FRD body in NED (converted by
``frames.quaternion_from_ned_frd``, which normalises); refused when ‖q‖ is more than 0.05
from 1. Body rates FRD → FLU. ``thrust`` is normalised, refused outside [0, 1].

Safety net: any position (after conversion, ignoring NaN components) more than
MAX_DISTANCE_FROM_ORIGIN_M = 1000 m from the world origin is refused.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink import frames
from onboard.links.mavlink.frames import FrameError, GeodeticOrigin

__all__ = ["Setpoint", "SetpointError", "decode_setpoint", "MAX_DISTANCE_FROM_ORIGIN_M",
           "QUATERNION_NORM_TOLERANCE"]

M = mavlink2
MAX_DISTANCE_FROM_ORIGIN_M = 1000.0
QUATERNION_NORM_TOLERANCE = 0.05

# POSITION_TARGET_TYPEMASK
_P = (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
      M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_V = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
      M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_A = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
      M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FORCE = M.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# ATTITUDE_TARGET_TYPEMASK
_RATES = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
          M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
          M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
_THROTTLE = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ATTITUDE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THRUST_BODY_SET = 32           # common.xml ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (newer)

_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED: "LOCAL_NED", M.MAV_FRAME_LOCAL_OFFSET_NED:
                 "LOCAL_OFFSET_NED", M.MAV_FRAME_BODY_NED: "BODY_NED",
                 M.MAV_FRAME_BODY_OFFSET_NED: "BODY_OFFSET_NED"}
_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL_INT: "GLOBAL_INT",
                  M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "GLOBAL_RELATIVE_ALT_INT"}


@dataclasses.dataclass(frozen=True)
class Setpoint:
    """One offboard set-point in Tandem's frames; ``None`` = not commanded (ignored)."""

    kind: str                                    # "position" or "attitude"
    position_m: np.ndarray | None = None         # Tandem world (z up)
    velocity_m_s: np.ndarray | None = None
    acceleration_m_s2: np.ndarray | None = None
    yaw_rad: float | None = None                 # Tandem yaw (about z up)
    yaw_rate_rad_s: float | None = None
    quaternion: np.ndarray | None = None         # attitude: body (FLU) → world, scalar first
    body_rate_rad_s: np.ndarray | None = None    # FLU
    thrust: float | None = None                  # attitude: normalised 0..1


class SetpointError(ValueError):
    """A refused set-point; ``reason`` says why (≤ 50 characters where possible)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _name(msg) -> str:
    return msg.get_type()


def _used(mask: int, bits) -> list[bool]:
    return [not mask & b for b in bits]


def _raw(msg, fields, used, what: str) -> np.ndarray:
    """Used components as floats (checked finite), ignored ones as 0 for the conversion."""
    out = np.zeros(len(fields))
    for i, (f, u) in enumerate(zip(fields, used)):
        if u:
            v = float(getattr(msg, f))
            if not math.isfinite(v):
                raise SetpointError(f"{what}: {f} is {v}")
            out[i] = v
    return out


def _mark_ignored(v: np.ndarray, used) -> np.ndarray | None:
    if not any(used):
        return None
    v = np.array(v, dtype=float)
    v[[not u for u in used]] = np.nan
    return v


def _rot_yaw(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_distance(position_m: np.ndarray | None, what: str) -> None:
    if position_m is None:
        return
    d = float(np.linalg.norm(np.nan_to_num(position_m, nan=0.0)))
    if d > MAX_DISTANCE_FROM_ORIGIN_M:
        raise SetpointError(f"{what}: target {d:.0f} m from origin > "
                            f"{MAX_DISTANCE_FROM_ORIGIN_M:.0f}")


def _yaws(msg, mask: int, what: str) -> tuple[float | None, float | None]:
    yaw = yaw_rate = None
    if not mask & _YAW:
        yaw = frames.yaw_from_ned_rad(_raw(msg, ("yaw",), [True], what)[0])
    if not mask & _YAW_RATE:
        yaw_rate = frames.yaw_rate_from_ned_rad_s(_raw(msg, ("yaw_rate",), [True], what)[0])
    return yaw, yaw_rate


def _common_position_mask_checks(mask: int, what: str) -> None:
    if mask & _FORCE:
        raise SetpointError(f"{what}: force set-points unsupported")
    if all(mask & b for b in (*_P, *_V, *_A, _YAW, _YAW_RATE)):
        raise SetpointError(f"{what}: type_mask ignores every field")


def _local_ned(msg, position_m, yaw_rad) -> Setpoint:
    what = "SET_POSITION_TARGET_LOCAL_NED"
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in _LOCAL_FRAMES:
        raise SetpointError(f"{what}: frame {frame} unsupported")
    _common_position_mask_checks(mask, what)
    up, uv, ua = _used(mask, _P), _used(mask, _V), _used(mask, _A)
    p = _raw(msg, ("x", "y", "z"), up, what)
    v = _raw(msg, ("vx", "vy", "vz"), uv, what)
    a = _raw(msg, ("afx", "afy", "afz"), ua, what)
    yaw, yaw_rate = _yaws(msg, mask, what)
    name = _LOCAL_FRAMES[frame]

    if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        for vec, used in (("position", up), ("velocity", uv), ("acceleration", ua)):
            if used[0] != used[1]:
                raise SetpointError(f"{name}: {vec} x/y must be used together")
        # Heading frame: FRD axes with roll and pitch removed → FLU → world by yaw only.
        r = _rot_yaw(_current_yaw(yaw_rad))
        pos = _current(position_m) + r @ frames.body_from_frd(p) if any(up) else None
        vel = r @ frames.body_from_frd(v)
        acc = r @ frames.body_from_frd(a)
    else:
        pos = frames.position_from_ned_m(p)
        if frame == M.MAV_FRAME_LOCAL_OFFSET_NED and any(up):
            pos = _current(position_m) + pos
        vel = frames.velocity_from_ned_m_s(v)
        acc = frames.acceleration_from_ned_m_s2(a)
    pos = _mark_ignored(pos, up) if pos is not None else None
    sp = Setpoint("position", position_m=pos, velocity_m_s=_mark_ignored(vel, uv),
                  acceleration_m_s2=_mark_ignored(acc, ua), yaw_rad=yaw,
                  yaw_rate_rad_s=yaw_rate)
    _check_distance(sp.position_m, name)
    return sp


def _global_int(msg, origin: GeodeticOrigin, home_alt_amsl_m) -> Setpoint:
    what = "SET_POSITION_TARGET_GLOBAL_INT"
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in _GLOBAL_FRAMES:
        raise SetpointError(f"{what}: frame {frame} unsupported")
    _common_position_mask_checks(mask, what)
    up, uv, ua = _used(mask, _P), _used(mask, _V), _used(mask, _A)
    lat_e7, lon_e7, alt = _raw(msg, ("lat_int", "lon_int", "alt"), up, what)
    v = _raw(msg, ("vx", "vy", "vz"), uv, what)
    a = _raw(msg, ("afx", "afy", "afz"), ua, what)
    yaw, yaw_rate = _yaws(msg, mask, what)
    name = _GLOBAL_FRAMES[frame]
    pos = None
    if any(up):
        if frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and up[2]:
            home = float(home_alt_amsl_m)
            if not math.isfinite(home):
                raise SetpointError(f"{name}: home altitude unknown")
            alt = alt + home
        # Ignored components are placed at the origin; they are NaN afterwards. Flat earth
        # keeps north, east and up separate, so that changes nothing in the used ones.
        lat_deg = lat_e7 * 1e-7 if up[0] else origin.lat_deg
        lon_deg = lon_e7 * 1e-7 if up[1] else origin.lon_deg
        if not -90.0 <= lat_deg <= 90.0 or not -180.0 <= lon_deg <= 180.0:
            raise SetpointError(f"{name}: lat/lon out of range")
        try:
            pos = origin.to_local(lat_deg, lon_deg, alt if up[2] else origin.alt_m)
        except FrameError as e:
            raise SetpointError(f"{name}: {e}") from None
        pos = _mark_ignored(pos, up)
    sp = Setpoint("position", position_m=pos,
                  velocity_m_s=_mark_ignored(frames.velocity_from_ned_m_s(v), uv),
                  acceleration_m_s2=_mark_ignored(frames.acceleration_from_ned_m_s2(a), ua),
                  yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
    _check_distance(sp.position_m, name)
    return sp


def _attitude(msg) -> Setpoint:
    what = "SET_ATTITUDE_TARGET"
    mask = int(msg.type_mask)
    if mask & _THRUST_BODY_SET:
        raise SetpointError(f"{what}: 3-D body thrust unsupported")
    if all(mask & b for b in (*_RATES, _THROTTLE, _ATTITUDE)):
        raise SetpointError(f"{what}: type_mask ignores every field")
    q = None
    if not mask & _ATTITUDE:
        raw_q = np.array([float(c) for c in msg.q])
        if not np.all(np.isfinite(raw_q)):
            raise SetpointError(f"{what}: q is {raw_q.tolist()}")
        n = float(np.linalg.norm(raw_q))
        if abs(n - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise SetpointError(f"{what}: |q| = {n:.3g}, not unit")
        q = frames.quaternion_from_ned_frd(raw_q)
    ur = _used(mask, _RATES)
    rates = _raw(msg, ("body_roll_rate", "body_pitch_rate", "body_yaw_rate"), ur, what)
    thrust = None
    if not mask & _THROTTLE:
        thrust = float(msg.thrust)
        if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
            raise SetpointError(f"{what}: thrust {thrust} not in [0, 1]")
    return Setpoint("attitude", quaternion=q,
                    body_rate_rad_s=_mark_ignored(frames.angular_velocity_from_frd_rad_s(rates),
                                                  ur),
                    thrust=thrust)


def _current(position_m) -> np.ndarray:
    p = np.array(position_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise SetpointError(f"current position unusable: {p.tolist()}")
    return p


def _current_yaw(yaw_rad) -> float:
    yaw = float(yaw_rad)
    if not math.isfinite(yaw):
        raise SetpointError(f"current yaw unusable: {yaw}")
    return yaw


def decode_setpoint(msg, *, position_m, yaw_rad: float, origin: GeodeticOrigin,
                    home_alt_amsl_m: float) -> Setpoint:
    """Decode an offboard set-point message (see the module docstring for every rule).

    ``position_m`` / ``yaw_rad``: the vehicle's current Tandem world position [m] and yaw
    [rad] (for the offset and body frames); ``origin``: the geodetic origin of the world;
    ``home_alt_amsl_m``: home altitude AMSL [m] (GLOBAL_RELATIVE_ALT_INT). Raises
    SetpointError(reason) for anything refused, including messages of another type.
    """
    kind = _name(msg)
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        return _local_ned(msg, position_m, yaw_rad)
    if kind == "SET_POSITION_TARGET_GLOBAL_INT":
        return _global_int(msg, origin, home_alt_amsl_m)
    if kind == "SET_ATTITUDE_TARGET":
        return _attitude(msg)
    raise SetpointError(f"{kind} is not an offboard set-point")

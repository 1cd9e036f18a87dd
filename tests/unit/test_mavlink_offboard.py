"""Offboard set-point decoding (onboard.links.mavlink.offboard): frames, type masks, signs,
refusals. Every message goes through pymavlink's packer and parser first."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.frames import GeodeticOrigin
from onboard.links.mavlink.offboard import Setpoint, SetpointError, decode_setpoint
from onboard.model import quaternion as quat

M = mavlink2
NAN = float("nan")
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
HOME_ALT = 488.5

# MAVSDK offboard_impl.cpp masks (ignore bits set)
POS_YAW = 0x09F8            # set_position_ned: VX|VY|VZ|AX|AY|AZ|YAW_RATE
VEL_YAW = 0x09C7            # set_velocity_ned: X|Y|Z|AX|AY|AZ|YAW_RATE
POS_VEL_YAW = 0x09C0        # set_position_velocity_ned: AX|AY|AZ|YAW_RATE
ACC = 0x0C3F                # set_acceleration_ned: X|Y|Z|VX|VY|VZ|YAW|YAW_RATE
VEL_BODY_YAWRATE = 0x05C7   # set_velocity_body (BODY_NED): X|Y|Z|AX|AY|AZ|YAW
# The classic "position only" / "velocity only" masks (yaw ignored too, ArduPilot docs)
POS_ONLY = 0x0DF8           # 3576
VEL_ONLY = 0x0DC7           # 3527
ALL_IGNORED = 0x0DFF


def wire(msg):
    tx = M.MAVLink(None, srcSystem=245, srcComponent=190)
    (got,) = M.MAVLink(None).parse_buffer(bytearray(msg.pack(tx)))
    assert got.get_type() == msg.get_type()
    return got


def local(frame, mask, p=(0, 0, 0), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0, yaw_rate=0.0):
    return wire(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *p, *v, *a, yaw, yaw_rate))


def glob(frame, mask, lat_e7=0, lon_e7=0, alt=0.0, v=(0, 0, 0), yaw=0.0):
    return wire(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, mask, lat_e7, lon_e7, alt, *v, 0, 0, 0, yaw, 0.0))


def att(mask, q=(1, 0, 0, 0), rates=(0, 0, 0), thrust=0.5):
    return wire(M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust))


def decode(msg, position_m=(0.0, 0.0, 0.0), yaw_rad=0.0) -> Setpoint:
    return decode_setpoint(msg, position_m=np.array(position_m, float), yaw_rad=yaw_rad,
                           origin=ORIGIN, home_alt_amsl_m=HOME_ALT)


# ------------------------------------------------------------------ LOCAL_NED, signs

def test_position_only_signs():
    sp = decode(local(M.MAV_FRAME_LOCAL_NED, POS_ONLY, p=(1.0, 0.0, 0.0)))
    assert sp.kind == "position" and sp.position_m == pytest.approx([1.0, 0.0, 0.0])
    assert sp.velocity_m_s is None and sp.acceleration_m_s2 is None
    assert sp.yaw_rad is None and sp.yaw_rate_rad_s is None and sp.quaternion is None
    assert decode(local(1, POS_ONLY, p=(0.0, 1.0, 0.0))).position_m == pytest.approx([0, -1, 0])
    assert decode(local(1, POS_ONLY, p=(0.0, 0.0, 1.0))).position_m == pytest.approx([0, 0, -1])


def test_mavsdk_position_with_yaw():
    sp = decode(local(M.MAV_FRAME_LOCAL_NED, POS_YAW, p=(2.0, 3.0, -1.5), yaw=math.pi / 2,
                      v=(NAN, NAN, NAN), a=(NAN,) * 3, yaw_rate=NAN))
    assert sp.position_m == pytest.approx([2.0, -3.0, 1.5])
    assert sp.yaw_rad == pytest.approx(-math.pi / 2)             # NED +90° (east) → −90°
    assert sp.velocity_m_s is None and sp.yaw_rate_rad_s is None


def test_velocity_masks():
    sp = decode(local(1, VEL_ONLY, p=(NAN,) * 3, v=(1.0, 2.0, -0.5)))
    assert sp.position_m is None and sp.yaw_rad is None
    assert sp.velocity_m_s == pytest.approx([1.0, -2.0, 0.5])
    sp = decode(local(1, VEL_YAW, v=(0.0, 1.0, 0.0), yaw=math.radians(-30)))
    assert sp.velocity_m_s == pytest.approx([0.0, -1.0, 0.0])
    assert sp.yaw_rad == pytest.approx(math.radians(30))


def test_position_velocity_yaw():
    sp = decode(local(1, POS_VEL_YAW, p=(1, 1, -2), v=(0.5, 0, 0), yaw=0.1))
    assert sp.position_m == pytest.approx([1, -1, 2]) and sp.velocity_m_s == pytest.approx(
        [0.5, 0, 0])
    assert sp.yaw_rad == pytest.approx(-0.1) and sp.acceleration_m_s2 is None


def test_acceleration_and_yaw_rate():
    sp = decode(local(1, ACC, p=(NAN,) * 3, a=(0.0, 0.0, -1.0), yaw=NAN, yaw_rate=NAN))
    assert sp.acceleration_m_s2 == pytest.approx([0.0, 0.0, 1.0])
    assert sp.position_m is None and sp.velocity_m_s is None and sp.yaw_rad is None
    yaw_rate_only = 0x0FFF & ~M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE & ~512
    sp = decode(local(1, yaw_rate_only, yaw_rate=0.3))
    assert sp.yaw_rate_rad_s == pytest.approx(-0.3) and sp.position_m is None


def test_partial_position_is_nan_component():
    mask = POS_ONLY | M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    sp = decode(local(1, mask, p=(NAN, NAN, -2.0)))
    assert np.isnan(sp.position_m[0]) and np.isnan(sp.position_m[1])
    assert sp.position_m[2] == pytest.approx(2.0)


# ------------------------------------------------------------------ offset / body frames

def test_local_offset_adds_current_position():
    sp = decode(local(M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY, p=(1.0, 1.0, -1.0)),
                position_m=(10.0, 5.0, 2.0), yaw_rad=1.0)
    assert sp.position_m == pytest.approx([11.0, 4.0, 3.0])       # yaw does not matter
    sp = decode(local(M.MAV_FRAME_LOCAL_OFFSET_NED, VEL_ONLY, v=(1.0, 0.0, 0.0)),
                position_m=(10.0, 5.0, 2.0), yaw_rad=1.0)
    assert sp.velocity_m_s == pytest.approx([1.0, 0.0, 0.0])


@pytest.mark.parametrize("frame", [M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED])
def test_body_frames_rotate_by_yaw_only(frame):
    west = math.pi / 2                                           # Tandem yaw: nose along +y
    sp = decode(local(frame, VEL_BODY_YAWRATE, v=(1.0, 0.0, 0.0), yaw_rate=0.2),
                yaw_rad=west)
    assert sp.velocity_m_s == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)   # forward = west
    assert sp.yaw_rate_rad_s == pytest.approx(-0.2)
    sp = decode(local(frame, VEL_ONLY, v=(0.0, 1.0, 0.5)), yaw_rad=west)  # right = north
    assert sp.velocity_m_s == pytest.approx([1.0, 0.0, -0.5], abs=1e-12)
    sp = decode(local(frame, POS_ONLY, p=(2.0, 0.0, -1.0)), position_m=(1.0, 1.0, 1.0),
                yaw_rad=west)
    assert sp.position_m == pytest.approx([1.0, 3.0, 2.0], abs=1e-12)
    # yaw stays absolute NED (PX4), not relative to the heading
    sp = decode(local(frame, POS_YAW, p=(0, 0, 0), yaw=0.5), yaw_rad=west)
    assert sp.yaw_rad == pytest.approx(-0.5)


def test_body_frame_xy_must_be_paired():
    mask = VEL_ONLY | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
    with pytest.raises(SetpointError, match="x/y"):
        decode(local(M.MAV_FRAME_BODY_NED, mask, v=(1.0, NAN, 0.0)))


def test_unsupported_local_frames():
    for frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_LOCAL_ENU, 0):
        with pytest.raises(SetpointError, match="frame"):
            decode(local(frame, POS_ONLY, p=(1, 0, 0)))


# ------------------------------------------------------------------ GLOBAL_INT

def test_global_int_amsl_and_relative():
    lat, lon, _ = ORIGIN.to_global([10.0, -20.0, 0.0])
    sp = decode(glob(M.MAV_FRAME_GLOBAL_INT, POS_YAW, lat, lon, 490.0, yaw=math.pi))
    assert sp.position_m == pytest.approx([10.0, -20.0, 2.0], abs=0.01)
    assert abs(sp.yaw_rad) == pytest.approx(math.pi)
    sp = decode(glob(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, lat, lon, 1.5))
    assert sp.position_m == pytest.approx([10.0, -20.0, 2.0], abs=0.01)   # 488.5 + 1.5
    sp = decode(glob(M.MAV_FRAME_GLOBAL_INT, VEL_ONLY, v=(0.0, 2.0, 0.0)))
    assert sp.position_m is None and sp.velocity_m_s == pytest.approx([0.0, -2.0, 0.0])


def test_global_int_refusals():
    with pytest.raises(SetpointError, match="frame"):
        decode(glob(M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, POS_ONLY, 473977420, 85455940, 2.0))
    far_lat = round((ORIGIN.lat_deg + 0.1) * 1e7)               # ~11 km north
    with pytest.raises(SetpointError, match="origin"):
        decode(glob(M.MAV_FRAME_GLOBAL_INT, POS_ONLY, far_lat, 85455940, 488.0))
    with pytest.raises(SetpointError):
        decode(glob(M.MAV_FRAME_GLOBAL_INT, POS_ONLY, 473977420, 85455940, NAN))


# ------------------------------------------------------------------ attitude

def test_attitude_target():
    q_ned = quat.from_euler(0.1, 0.2, math.pi / 2)               # NED yaw 90° = east
    sp = decode(att(0b111, q=q_ned, rates=(NAN, NAN, NAN), thrust=0.6))
    assert sp.kind == "attitude" and sp.thrust == pytest.approx(0.6)
    assert sp.body_rate_rad_s is None and sp.position_m is None
    roll, pitch, yaw = quat.to_euler(sp.quaternion)
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, -math.pi / 2), abs=1e-6)
    rates = decode(att(M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, q=(0, 0, 0, 0),
                       rates=(0.1, 0.2, 0.3), thrust=0.4))                # MAVSDK rates
    assert rates.quaternion is None
    assert rates.body_rate_rad_s == pytest.approx([0.1, -0.2, -0.3])
    only_yaw_rate = decode(att(0b11 | 64 | 128, q=(NAN,) * 4, rates=(NAN, NAN, 0.5),
                               thrust=NAN))
    assert np.isnan(only_yaw_rate.body_rate_rad_s[:2]).all()
    assert only_yaw_rate.body_rate_rad_s[2] == pytest.approx(-0.5)
    assert only_yaw_rate.thrust is None


def test_attitude_refusals():
    with pytest.raises(SetpointError, match="unit"):
        decode(att(0b111, q=(1.1, 0, 0, 0)))
    assert decode(att(0b111, q=(1.04, 0, 0, 0))).quaternion == pytest.approx([1, 0, 0, 0])
    for thrust in (-0.01, 1.01, NAN, math.inf):
        with pytest.raises(SetpointError, match="thrust"):
            decode(att(0b111, thrust=thrust))
    with pytest.raises(SetpointError):
        decode(att(0b111, q=(NAN, 0, 0, 0)))
    with pytest.raises(SetpointError):
        decode(att(128, rates=(0.1, math.inf, 0.0)))
    with pytest.raises(SetpointError, match="every field"):
        decode(att(0b111 | 64 | 128))
    with pytest.raises(SetpointError, match="body thrust"):
        decode(att(0b111 | 32))


# ------------------------------------------------------------------ refusals

@pytest.mark.parametrize("bad", [NAN, math.inf, -math.inf])
def test_non_finite_used_field_refused(bad):
    with pytest.raises(SetpointError):
        decode(local(1, POS_ONLY, p=(1.0, bad, 0.0)))
    with pytest.raises(SetpointError):
        decode(local(1, VEL_ONLY, v=(bad, 0.0, 0.0)))
    with pytest.raises(SetpointError):
        decode(local(1, ACC, a=(0.0, 0.0, bad)))
    with pytest.raises(SetpointError):
        decode(local(1, POS_YAW, yaw=bad))
    # the same value in an ignored field is fine
    assert decode(local(1, POS_ONLY, v=(bad,) * 3, yaw=bad, yaw_rate=bad)).position_m is not None


def test_force_all_ignored_and_far_refused():
    with pytest.raises(SetpointError, match="force"):
        decode(local(1, ACC | M.POSITION_TARGET_TYPEMASK_FORCE_SET, a=(1, 0, 0)))
    with pytest.raises(SetpointError, match="every field"):
        decode(local(1, ALL_IGNORED))
    with pytest.raises(SetpointError, match="origin"):
        decode(local(1, POS_ONLY, p=(800.0, 700.0, 0.0)))
    with pytest.raises(SetpointError, match="origin"):
        decode(local(M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY, p=(10.0, 0.0, 0.0)),
               position_m=(995.0, 0.0, 0.0))
    assert decode(local(1, POS_ONLY, p=(999.0, 0.0, 0.0))).position_m[0] == pytest.approx(999)
    with pytest.raises(SetpointError, match="not an offboard"):
        decode(wire(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    with pytest.raises(SetpointError, match="current"):
        decode(local(M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY, p=(1, 0, 0)),
               position_m=(NAN, 0.0, 0.0))

"""The leader's state on the wire (onboard/links/mavlink/leader_link.py): ODOMETRY, packed and
parsed by pymavlink, round-trips position, velocity, attitude and rates through NED/FRD."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.links.mavlink.frames import FrameError
from onboard.links.mavlink.leader_link import leader_state_from_message, leader_state_message
from onboard.model.quaternion import from_euler


def test_round_trip_through_the_wire():
    q = from_euler(math.radians(5), math.radians(-10), math.radians(120))
    msg = leader_state_message(1765500000.123456, [1.5, -2.0, 3.25], [0.3, -0.1, 0.2], q, [0.1, -0.2, 0.3])
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    wire = msg.pack(mav)
    rx = M.MAVLink(None).parse_char(wire)
    assert rx.get_type() == "ODOMETRY" and rx.time_usec == 1765500000123456
    assert (rx.x, rx.y, rx.z) == pytest.approx((1.5, 2.0, -3.25), abs=1e-6)   # NED: y west → east, z up → down
    s = leader_state_from_message(rx, source_id=1)
    assert s.source_id == 1 and s.t_source_s == pytest.approx(1765500000.123456, abs=1e-6)
    np.testing.assert_allclose(s.position_m, [1.5, -2.0, 3.25], atol=1e-6)
    np.testing.assert_allclose(s.velocity_m_s, [0.3, -0.1, 0.2], atol=1e-6)
    np.testing.assert_allclose(s.angular_velocity_rad_s, [0.1, -0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(s.quaternion, q, atol=1e-6)
    assert s.acceleration_m_s2 is None


def test_other_frames_and_bad_fields_are_refused():
    msg = leader_state_message(1.0, [0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    msg.child_frame_id = M.MAV_FRAME_BODY_FRD
    with pytest.raises(FrameError, match="LOCAL_NED"):
        leader_state_from_message(msg, 1)
    msg = leader_state_message(1.0, [0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    msg.x = math.nan
    with pytest.raises(FrameError):
        leader_state_from_message(msg, 1)

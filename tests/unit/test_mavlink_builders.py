"""GPS_RAW_INT, AUTOPILOT_VERSION and STATUSTEXT builders (onboard.links.mavlink.streams)."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.control.types import VehicleState
from onboard.links.mavlink.frames import GeodeticOrigin
from onboard.links.mavlink.streams import (
    CAPABILITIES, StreamScheduler, TANDEM_DEFAULT_RATES_HZ, TelemetryBuilder, flight_sw_version,
)

M = mavlink2
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)


def state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    return VehicleState(0.0, np.array(pos, float), np.array(vel, float),
                        np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def wire(msg, sysid=1):
    tx = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = M.MAVLink(None).parse_buffer(bytearray(msg.pack(tx)))
    assert out and len(out) == 1 and out[0].get_type() == msg.get_type()
    return out[0]


@pytest.fixture
def tb():
    return TelemetryBuilder(3, origin=ORIGIN, boot_t_s=10.0)


def test_gps_raw_int(tb):
    s = state(pos=(100.0, -50.0, 2.0), vel=(0.0, -3.0, 0.5))     # moving east at 3 m/s
    g = wire(tb.gps_raw_int(s, 12.5))
    lat, lon, alt = ORIGIN.to_global(s.position_m)
    assert (g.lat, g.lon, g.alt) == (lat, lon, alt) and g.alt == 490000
    assert g.fix_type == M.GPS_FIX_TYPE_3D_FIX and g.satellites_visible == 12
    assert 0 < g.eph <= 100 and 0 < g.epv <= 100
    assert g.time_usec == 2_500_000
    assert g.vel == 300 and g.cog == 9000                       # east = 90.00°
    assert 0 < g.h_acc <= 100 and 0 < g.v_acc <= 100
    still = wire(tb.gps_raw_int(state(), 13.0))
    assert still.vel == 0 and still.cog == 65535                # course unknown
    west = wire(tb.gps_raw_int(state(vel=(0.0, 1.0, 0.0)), 13.0))
    assert west.cog == 27000


def test_autopilot_version(tb):
    v = wire(tb.autopilot_version(), 3)
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert v.capabilities & bit
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT, M.MAV_PROTOCOL_CAPABILITY_FTP,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST, M.MAV_PROTOCOL_CAPABILITY_TERRAIN):
        assert not v.capabilities & bit
    assert v.capabilities == CAPABILITIES
    version = importlib.metadata.version("tandem")
    major, minor, patch = (int(x) for x in version.split(".")[:3])
    assert v.flight_sw_version == (major << 24) | (minor << 16) | (patch << 8) | 255
    assert v.uid != 0 and v.uid & 0xFF == 3
    assert any(v.uid2) and len(v.uid2) == 18
    other = wire(TelemetryBuilder(4, origin=ORIGIN).autopilot_version(), 4)
    assert other.uid != v.uid and list(other.uid2) != list(v.uid2)


def test_flight_sw_version_parsing():
    assert flight_sw_version("0.1.0") == 0x000100FF
    assert flight_sw_version("1.2.3") == 0x010203FF
    assert flight_sw_version("2.0") == 0x020000FF
    assert flight_sw_version("1.2.3rc1") & 0xFF == M.FIRMWARE_VERSION_TYPE_RC
    assert flight_sw_version("1.2.3.dev4") & 0xFF == M.FIRMWARE_VERSION_TYPE_DEV
    assert flight_sw_version("1.0b2") & 0xFF == M.FIRMWARE_VERSION_TYPE_BETA
    assert flight_sw_version("1.0a1") & 0xFF == M.FIRMWARE_VERSION_TYPE_ALPHA
    assert flight_sw_version("0.1.0+abc") == 0x000100FF         # local label: still release
    assert flight_sw_version("garbage") == 0x000100FF           # fallback 0.1.0


def test_statustext_truncates_once(tb):
    s = wire(tb.statustext(M.MAV_SEVERITY_WARNING, "x" * 49 + "yz-too-long"))
    assert s.severity == M.MAV_SEVERITY_WARNING
    text = s.text if isinstance(s.text, str) else s.text.decode()
    assert text == "x" * 49 + "y"
    short = wire(TelemetryBuilder.statustext(M.MAV_SEVERITY_INFO, "Armed"))
    assert (short.text if isinstance(short.text, str) else short.text.decode()) == "Armed"
    odd = wire(tb.statustext(M.MAV_SEVERITY_INFO, "ρ=0.5"))
    assert (odd.text if isinstance(odd.text, str) else odd.text.decode()) == "?=0.5"
    with pytest.raises(ValueError):
        tb.statustext(9, "bad severity")


def test_ids_supported_by_scheduler():
    sched = StreamScheduler(TANDEM_DEFAULT_RATES_HZ)
    for msg_id in (M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
        assert sched.supports(msg_id)
    assert sched.interval_s(M.MAVLINK_MSG_ID_GPS_RAW_INT) is not None      # streamed
    assert sched.interval_s(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) is None    # on request
    assert sched.request_once(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == M.MAV_RESULT_ACCEPTED
    assert M.MAVLINK_MSG_ID_AUTOPILOT_VERSION in sched.due(0.0)
    assert M.MAVLINK_MSG_ID_AUTOPILOT_VERSION not in sched.due(5.0)

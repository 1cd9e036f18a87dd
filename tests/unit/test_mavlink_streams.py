"""Stream scheduler and telemetry builder (onboard/links/mavlink/streams.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.control.types import VehicleState
from onboard.links.mavlink import px4_modes
from onboard.links.mavlink.commands import CommandResult, CommandService
from onboard.links.mavlink.px4_modes import PX4Mode
from onboard.links.mavlink.streams import (
    DATA_STREAM_GROUPS, EARTH_RADIUS_M, StreamScheduler, TANDEM_DEFAULT_RATES_HZ,
    TelemetryBuilder,
)
from onboard.model import quaternion as quat

M = mavlink2
HB = M.MAVLINK_MSG_ID_HEARTBEAT
ATT = M.MAVLINK_MSG_ID_ATTITUDE
SYS = M.MAVLINK_MSG_ID_SYS_STATUS
BAT = M.MAVLINK_MSG_ID_BATTERY_STATUS
VER = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
LPN = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def run(sched: StreamScheduler, t0: float, t1: float, dt: float = 0.001) -> dict[int, int]:
    counts: dict[int, int] = {}
    for k in range(int(round((t1 - t0) / dt))):
        for m in sched.due(t0 + k * dt):
            counts[m] = counts.get(m, 0) + 1
    return counts


# -------------------------------------------------------------------------- scheduler

def test_default_rates_over_10_s():
    sched = StreamScheduler({HB: 1.0, SYS: 2.0, ATT: 50.0, BAT: 0.0})
    counts = run(sched, 0.0, 10.0)
    assert abs(counts[HB] - 10) <= 1
    assert abs(counts[SYS] - 20) <= 1
    assert abs(counts[ATT] - 500) <= 1
    assert BAT not in counts                    # supported but off by default


def test_no_drift_with_jittery_calls():
    # Calls every 7 ms with jitter: a 10 Hz stream must still give 100 in 10 s, because the
    # next slot is previous slot + interval, not call time + interval.
    sched = StreamScheduler({ATT: 10.0})
    rng = np.random.default_rng(1)
    t, n = 0.0, 0
    while t < 10.0:
        n += len(sched.due(t))
        t += 0.007 + rng.uniform(0.0, 0.006)
    assert abs(n - 100) <= 1


def test_set_interval_semantics():
    sched = StreamScheduler({HB: 1.0, ATT: 10.0, BAT: 0.0})
    res = sched.set_interval(ATT, 200_000)                  # 5 Hz
    assert isinstance(res, CommandResult) and res.result == M.MAV_RESULT_ACCEPTED
    assert abs(run(sched, 0.0, 10.0).get(ATT, 0) - 50) <= 1
    assert sched.interval_us(ATT) == 200_000

    assert sched.set_interval(ATT, -1).result == M.MAV_RESULT_ACCEPTED
    assert ATT not in run(sched, 10.0, 20.0)
    assert sched.interval_us(ATT) == -1

    assert sched.set_interval(ATT, 0).result == M.MAV_RESULT_ACCEPTED      # default 10 Hz
    assert abs(run(sched, 20.0, 30.0)[ATT] - 100) <= 1

    # A supported stream that is off by default can be turned on; 0 turns it off again.
    assert sched.set_interval(BAT, 500_000).result == M.MAV_RESULT_ACCEPTED
    assert abs(run(sched, 30.0, 40.0)[BAT] - 20) <= 1
    sched.set_interval(BAT, 0)
    assert BAT not in run(sched, 40.0, 50.0)


def test_set_interval_refusals():
    sched = StreamScheduler({HB: 1.0, ATT: 10.0})
    unknown = sched.set_interval(60000, 100_000)            # not a common.xml message
    unsupported = sched.set_interval(M.MAVLINK_MSG_ID_RAW_IMU, 100_000)
    for res in (unknown, unsupported):
        assert res.result == M.MAV_RESULT_DENIED and res.reason
    assert "RAW_IMU" in unsupported.reason
    assert sched.set_interval(HB, -1).result == M.MAV_RESULT_DENIED      # never silent
    assert abs(run(sched, 0.0, 10.0)[HB] - 10) <= 1
    assert sched.interval_us(60000) == 0                    # MESSAGE_INTERVAL: not available


def test_no_burst_after_stall_and_phase_kept():
    sched = StreamScheduler({ATT: 10.0})
    assert sched.due(0.0) == [ATT]
    assert sched.due(0.05) == []
    assert sched.due(3.0) == [ATT]                # 29 missed slots: one message, no burst
    assert sched.due(3.001) == []
    assert sched.due(3.05) == []
    assert sched.due(3.1) == [ATT]                # phase of the original 0.1 s grid kept
    counts = run(sched, 3.101, 13.101)
    assert abs(counts[ATT] - 100) <= 1


def test_request_once():
    sched = StreamScheduler({HB: 1.0, ATT: 10.0}, extra_supported=[VER])
    sched.due(0.0)
    assert sched.request_once(VER).result == M.MAV_RESULT_ACCEPTED
    assert sched.due(0.01) == [VER]
    assert sched.due(0.02) == []
    sched.request_once(VER)
    sched.request_once(VER)                       # twice before a tick: still one message
    assert sched.due(0.03) == [VER]
    # Requested while its stream is also due: sent once.
    sched.request_once(ATT)
    assert sched.due(0.1) == [ATT]
    assert sched.request_once(M.MAVLINK_MSG_ID_RAW_IMU).result == M.MAV_RESULT_DENIED
    assert VER not in run(sched, 1.0, 5.0)        # not streamed


def test_plugs_into_command_service():
    sched = StreamScheduler({HB: 1.0, ATT: 10.0}, extra_supported=[VER])
    svc = CommandService(1, on_request_message=sched.request_message,
                         on_set_interval=sched.set_interval)

    def cmd(command, p1, p2=0.0):
        msg = M.MAVLink_command_long_message(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)
        msg._header = M.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
        return svc.handle(msg, 0.0)[0]

    assert cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, ATT, 1e6).result == M.MAV_RESULT_ACCEPTED
    assert sched.interval_us(ATT) == 1_000_000
    assert cmd(M.MAV_CMD_REQUEST_MESSAGE, VER).result == M.MAV_RESULT_ACCEPTED
    assert VER in sched.due(0.0)
    assert cmd(M.MAV_CMD_REQUEST_MESSAGE, 27).result == M.MAV_RESULT_DENIED


def test_legacy_data_streams():
    sched = StreamScheduler(TANDEM_DEFAULT_RATES_HZ)
    changed = sched.request_data_stream(M.MAV_DATA_STREAM_EXTRA1, 4, 1)
    assert set(changed) == {ATT, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}
    assert abs(run(sched, 0.0, 10.0)[ATT] - 40) <= 1
    sched.request_data_stream(M.MAV_DATA_STREAM_POSITION, 2, 1)
    c = run(sched, 10.0, 20.0)
    assert abs(c[LPN] - 20) <= 1 and abs(c[GPI] - 20) <= 1
    # ALL, stop: every grouped stream off, HEARTBEAT (no group) untouched.
    msg = M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 4, 0)
    assert sched.handle_request_data_stream(msg, sysid=1)
    c = run(sched, 20.0, 30.0)
    assert set(c) == {HB, M.MAVLINK_MSG_ID_HOME_POSITION}
    # Addressed to another vehicle: ignored.
    other = M.MAVLink_request_data_stream_message(2, 1, M.MAV_DATA_STREAM_ALL, 4, 1)
    assert sched.handle_request_data_stream(other, sysid=1) == []
    # ArduPilot groups: SYS_STATUS in EXTENDED_STATUS, VFR_HUD in EXTRA2, battery in EXTRA3.
    assert SYS in DATA_STREAM_GROUPS[M.MAV_DATA_STREAM_EXTENDED_STATUS]
    assert M.MAVLINK_MSG_ID_VFR_HUD in DATA_STREAM_GROUPS[M.MAV_DATA_STREAM_EXTRA2]
    assert BAT in DATA_STREAM_GROUPS[M.MAV_DATA_STREAM_EXTRA3]
    assert sched.request_data_stream(M.MAV_DATA_STREAM_EXTRA2, 100, 1) == [
        M.MAVLINK_MSG_ID_VFR_HUD]
    assert sched.interval_us(M.MAVLINK_MSG_ID_VFR_HUD) == 20_000        # capped at 50 Hz


# -------------------------------------------------------------------------- builder

ORIGIN = dict(origin_lat_deg=47.397742, origin_lon_deg=8.545594, origin_alt_m=488.0)


def state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0),
          omega=(0.0, 0.0, 0.0), t_s=0.0) -> VehicleState:
    return VehicleState(t_s, np.array(pos, float), np.array(vel, float), np.array(q, float),
                        np.array(omega, float))


def wire(msg, sysid=1):
    """Pack with MAVLink 2 and parse back with a separate parser."""
    tx = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    buf = msg.pack(tx)
    assert buf[0] == 0xFD                                       # MAVLink 2 magic
    rx = M.MAVLink(None)
    out = rx.parse_buffer(bytearray(buf))
    assert out and len(out) == 1
    got = out[0]
    assert got.get_type() == msg.get_type()
    assert got.get_srcSystem() == sysid and got.get_srcComponent() == 1
    return got


@pytest.fixture
def tb():
    return TelemetryBuilder(1, **ORIGIN)


def test_local_position_and_attitude(tb):
    s = state(pos=(1.0, 2.0, 3.0), vel=(0.0, 0.0, 1.0))
    lp = wire(tb.local_position_ned(s, 1.5))
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -2.0, -3.0))
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.0, 0.0, -1.0))
    assert lp.time_boot_ms == 1500
    att = wire(tb.attitude(s, 1.6))
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-7)


def test_attitude_signs(tb):
    # Tandem yaw +30° (CCW from above) is NED yaw −30°; FLU yaw rate +0.5 is FRD −0.5.
    s = state(q=quat.from_euler(0.1, 0.2, math.radians(30.0)), omega=(0.3, 0.4, 0.5))
    att = wire(tb.attitude(s, 0.0))
    assert att.roll == pytest.approx(0.1, abs=1e-6)
    assert att.pitch == pytest.approx(-0.2, abs=1e-6)
    assert att.yaw == pytest.approx(math.radians(-30.0), abs=1e-6)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.3, -0.4, -0.5))
    aq = wire(tb.attitude_quaternion(s, 0.0))
    q = np.array([aq.q1, aq.q2, aq.q3, aq.q4])
    roll, pitch, yaw = quat.to_euler(q)
    assert (roll, pitch, yaw) == pytest.approx((0.1, -0.2, math.radians(-30.0)), abs=1e-6)
    assert aq.yawspeed == pytest.approx(-0.5)
    gp = wire(tb.global_position_int(s, 0.0))
    assert gp.hdg == 33000                                     # −30° → 330.00°


def test_global_position_moves_north_and_east(tb):
    lat0, lon0 = ORIGIN["origin_lat_deg"], ORIGIN["origin_lon_deg"]
    g0 = wire(tb.global_position_int(state(), 0.0))
    assert (g0.lat, g0.lon) == (round(lat0 * 1e7), round(lon0 * 1e7))
    assert g0.alt == 488000 and g0.relative_alt == 0 and g0.hdg == 0
    d_lat_1e7 = math.degrees(100.0 / EARTH_RADIUS_M) * 1e7               # ≈ 8983
    d_lon_1e7 = d_lat_1e7 / math.cos(math.radians(lat0))                # ≈ 13233
    north = wire(tb.global_position_int(state(pos=(100.0, 0.0, 0.0)), 0.1))
    assert north.lat - g0.lat == pytest.approx(d_lat_1e7, abs=1) and north.lon == g0.lon
    east = wire(tb.global_position_int(state(pos=(0.0, -100.0, 0.0)), 0.2))   # −y is east
    assert east.lon - g0.lon == pytest.approx(d_lon_1e7, abs=1) and east.lat == g0.lat
    assert 8900 < d_lat_1e7 < 9050 and 13000 < d_lon_1e7 < 13400         # sanity, by hand
    up = wire(tb.global_position_int(state(pos=(0.0, 0.0, 2.5), vel=(1.0, -2.0, 1.0)), 0.3))
    assert up.relative_alt == 2500 and up.alt == 490500
    assert (up.vx, up.vy, up.vz) == (100, 200, -100)
    facing_west = state(q=quat.from_euler(0.0, 0.0, math.pi / 2))     # nose along +y
    assert wire(tb.global_position_int(facing_west, 0.4)).hdg == 27000
    nearly_north = state(q=quat.from_euler(0.0, 0.0, math.radians(0.001)))
    assert wire(tb.global_position_int(nearly_north, 0.5)).hdg in (0, 35999)


def test_home_position(tb):
    tb.set_home([1.0, 2.0, 0.5])
    h = wire(tb.home_position(2.0))
    assert (h.x, h.y, h.z) == pytest.approx((1.0, -2.0, -0.5))
    assert h.latitude == tb.geodetic([1.0, 2.0, 0.5])[0]
    assert h.altitude == 488500
    assert list(h.q) == pytest.approx([1.0, 0.0, 0.0, 0.0])
    g = wire(tb.global_position_int(state(pos=(1.0, 2.0, 1.5)), 2.0))
    assert g.relative_alt == 1000                           # relative to home, not origin


@pytest.mark.parametrize("mode", list(PX4Mode))
def test_heartbeat_mode_string(tb, mode):
    hb = wire(tb.heartbeat(mode, armed=True, system_status=M.MAV_STATE_ACTIVE))
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.system_status == M.MAV_STATE_ACTIVE and hb.mavlink_version == 3
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert mavutil.mode_string_v10(hb) == px4_modes.PYMAVLINK_NAMES[mode]
    assert px4_modes.decode(hb.custom_mode) is mode


def test_heartbeat_disarmed_and_posctl_name(tb):
    hb = wire(tb.heartbeat(PX4Mode.POSCTL, armed=False, system_status=M.MAV_STATE_STANDBY))
    assert mavutil.mode_string_v10(hb) == "POSCTL"
    assert hb.custom_mode == 196608 and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_sys_status_prearm_follows_armable(tb):
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    ok = wire(tb.sys_status(True, voltage_v=11.1, current_a=4.2, remaining_pct=80))
    no = wire(tb.sys_status(False))
    for s in (ok, no):
        assert s.onboard_control_sensors_present & prearm
        assert s.onboard_control_sensors_enabled & prearm
        for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                    M.MAV_SYS_STATUS_SENSOR_3D_MAG):
            assert s.onboard_control_sensors_health & bit
    assert ok.onboard_control_sensors_health & prearm
    assert not no.onboard_control_sensors_health & prearm
    assert (ok.voltage_battery, ok.current_battery, ok.battery_remaining) == (11100, 420, 80)
    assert (no.voltage_battery, no.current_battery, no.battery_remaining) == (65535, -1, -1)
    bad_mag = wire(tb.sys_status(True, sensors_unhealthy=M.MAV_SYS_STATUS_SENSOR_3D_MAG))
    assert not bad_mag.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_MAG
    assert bad_mag.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_3D_MAG


def test_extended_sys_state_battery_vfr(tb):
    e = wire(tb.extended_sys_state(M.MAV_LANDED_STATE_IN_AIR))
    assert e.landed_state == M.MAV_LANDED_STATE_IN_AIR
    b = wire(tb.battery_status(voltage_v=11.1, current_a=3.0, remaining_pct=75))
    assert b.voltages[0] == 11100 and all(v == 65535 for v in b.voltages[1:])
    assert (b.current_battery, b.battery_remaining, b.type) == (
        300, 75, M.MAV_BATTERY_TYPE_LIPO)
    s = state(pos=(0.0, 0.0, 2.0), vel=(3.0, -4.0, 1.0),
              q=quat.from_euler(0.0, 0.0, math.radians(-90.0)))       # nose east
    v = wire(tb.vfr_hud(s, throttle_pct=55))
    assert v.groundspeed == pytest.approx(5.0) and v.climb == pytest.approx(1.0)
    assert v.heading == 90 and v.throttle == 55 and v.alt == pytest.approx(490.0)


def test_time_boot_ms_monotonic():
    tb = TelemetryBuilder(3, boot_t_s=100.0, **ORIGIN)
    assert wire(tb.attitude(state(), 100.25), 3).time_boot_ms == 250
    assert wire(tb.attitude(state(), 100.10), 3).time_boot_ms == 250    # clock stepped back
    assert wire(tb.local_position_ned(state(), 101.0), 3).time_boot_ms == 1000


def test_builder_rejects_bad_config():
    with pytest.raises(ValueError):
        TelemetryBuilder(0, **ORIGIN)
    with pytest.raises(ValueError):
        TelemetryBuilder(1, origin_lat_deg=math.nan, origin_lon_deg=0.0, origin_alt_m=0.0)


# -------------------------------------------------------------------------- SYSTEM_TIME, geofence
STIME = M.MAVLINK_MSG_ID_SYSTEM_TIME


def test_system_time_streamed_at_1_hz_by_default():
    sched = StreamScheduler(TANDEM_DEFAULT_RATES_HZ)
    assert sched.interval_s(STIME) == pytest.approx(1.0)
    counts = run(sched, 0.0, 10.0)
    assert counts[STIME] == 10
    # and still switchable like any other stream
    assert sched.set_interval(STIME, -1).result == M.MAV_RESULT_ACCEPTED
    assert STIME not in run(sched, 10.0, 13.0)


def test_system_time_boot_ms_and_unix_time_on_the_vehicle_clock():
    tb = TelemetryBuilder(1, **ORIGIN, boot_t_s=100.0)
    epoch = 1_800_000_000.25              # Unix time of control time 0, from the driver
    st = wire(tb.system_time(112.5, epoch))
    assert st.time_boot_ms == 12_500
    assert st.time_unix_usec == 1_800_000_112_750_000
    # both advance together with the control clock (a speed-up or lock-step changes neither)
    st2 = wire(tb.system_time(212.5, epoch))
    assert st2.time_boot_ms - st.time_boot_ms == 100_000
    assert st2.time_unix_usec - st.time_unix_usec == 100_000_000
    # the same time_boot_ms as every other message at that instant (one monotonic clock)
    assert wire(tb.attitude(state(), 212.5)).time_boot_ms == st2.time_boot_ms
    assert wire(tb.system_time(150.0, epoch)).time_boot_ms == st2.time_boot_ms   # never back
    # no epoch given (the driver knows none): 0, "no Unix time"
    assert wire(tb.system_time(300.0)).time_unix_usec == 0
    assert wire(tb.system_time(300.0, float("nan"))).time_unix_usec == 0


def test_sys_status_geofence_bits_read_as_no_breach(tb):
    fence = M.MAV_SYS_STATUS_GEOFENCE
    # Tandem has no fence: not present, not enabled, and healthy (no breach), which is what
    # MAVProxy's fence module reads as "no breach" (it says "fence breach" on a clear bit)
    s = wire(tb.sys_status(True))
    assert not s.onboard_control_sensors_present & fence
    assert not s.onboard_control_sensors_enabled & fence
    assert s.onboard_control_sensors_health & fence
    assert wire(tb.sys_status(False)).onboard_control_sensors_health & fence
    # with a fence: present and enabled; breached: the health bit clears
    f = wire(tb.sys_status(True, geofence=True))
    assert f.onboard_control_sensors_present & fence and f.onboard_control_sensors_enabled & fence
    assert f.onboard_control_sensors_health & fence
    b = wire(tb.sys_status(True, geofence=True, geofence_breached=True))
    assert not b.onboard_control_sensors_health & fence
    # the other bits are untouched by the fence
    assert b.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK

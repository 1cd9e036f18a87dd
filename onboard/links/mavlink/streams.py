"""Telemetry streams: which message is due when, and how each one is built
(mavlink_autopilot.md, "Telemetry streamed by default"; DESIGN.md §7).

Pure: no sockets, no clock. Two pieces:

* ``StreamScheduler`` — one per link (MAV_CMD_SET_MESSAGE_INTERVAL applies only to the link
  it arrived on). ``due(t_s)`` returns the message ids to send now. Its ``set_interval`` and
  ``request_message`` plug straight into ``CommandService(on_set_interval=...,
  on_request_message=...)`` and return ``commands.CommandResult``.
* ``TelemetryBuilder`` — pymavlink MAVLink 2 ``common`` message objects from a
  ``VehicleState`` (SI, z-up world, FLU body). All frame conversion goes through
  ``frames``; nothing here flips a sign of its own.

Scheduling rules (decisions)
----------------------------
* A stream is scheduled at ``interval_s``; the first call of ``due`` after the stream is
  (re)configured sends it and sets its phase. After that ``next = previous due + interval``
  (no drift from late calls). If ``due`` is called so late that several slots were missed
  (a stall) the message is sent once and the missed slots are dropped, keeping the phase:
  never a burst.
* ``set_interval``: −1 disables, 0 restores the default (off if the default is off), > 0 is
  the interval in µs. The message id must be one this scheduler can produce (``defaults``
  plus ``extra_supported``); otherwise MAV_RESULT_DENIED — common.xml MAV_RESULT:
  UNSUPPORTED means "command is not supported (unknown)", while DENIED covers "value allowed
  by spec but not supported by flight stack". The command service already answers DENIED
  for ids outside 0..2^24−1 and intervals < −1. HEARTBEAT cannot be disabled (a client
  drops a vehicle after 3 s without one): −1 on it is DENIED, other intervals are accepted.
* ``request_once`` / ``request_message``: the message is returned by the next ``due`` call,
  exactly once (and not twice if its stream is also due then). Supported ids only (DENIED).
* Legacy REQUEST_DATA_STREAM (MAVProxy sends it, ``streamrate`` 4 Hz by default): groups as
  ArduPilot's GCS_MAVLink defines them, restricted to what this scheduler supports; the rate
  is capped at 50 Hz like ArduPilot; start_stop 0 or rate 0 stops the group. It has no ACK.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import re
from typing import Iterable, Mapping

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.control.types import VehicleState
from onboard.links.mavlink import frames, px4_modes
from onboard.links.mavlink.commands import CommandResult
from onboard.links.mavlink.frames import EARTH_RADIUS_M, GeodeticOrigin
from onboard.links.mavlink.params import STATUSTEXT_LEN
from onboard.model import quaternion as quat

__all__ = [
    "StreamScheduler", "TelemetryBuilder", "DATA_STREAM_GROUPS", "TANDEM_DEFAULT_RATES_HZ",
    "DEFAULT_SENSORS", "EARTH_RADIUS_M", "MAX_DATA_STREAM_RATE_HZ", "CAPABILITIES",
    "flight_sw_version",
]

M = mavlink2
ID = {name: getattr(M, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "LOCAL_POSITION_NED",
    "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
    "BATTERY_STATUS", "VFR_HUD", "MISSION_CURRENT", "RAW_IMU", "SCALED_IMU",
    "SCALED_PRESSURE", "RC_CHANNELS", "SERVO_OUTPUT_RAW", "NAV_CONTROLLER_OUTPUT",
    "SYSTEM_TIME", "POWER_STATUS", "AUTOPILOT_VERSION")}

# What Tandem streams unprompted (mavlink_autopilot.md rates). Only messages the builder
# below can make; MISSION_CURRENT is added by whoever builds it. 0 Hz = supported (may be
# requested with REQUEST_MESSAGE / SET_MESSAGE_INTERVAL) but not streamed.
TANDEM_DEFAULT_RATES_HZ: dict[int, float] = {
    ID["HEARTBEAT"]: 1.0,
    ID["SYS_STATUS"]: 2.0,
    ID["EXTENDED_SYS_STATE"]: 2.0,
    ID["HOME_POSITION"]: 0.5,
    ID["ATTITUDE"]: 20.0,
    ID["ATTITUDE_QUATERNION"]: 20.0,
    ID["LOCAL_POSITION_NED"]: 10.0,
    ID["GLOBAL_POSITION_INT"]: 10.0,
    ID["BATTERY_STATUS"]: 1.0,
    ID["VFR_HUD"]: 4.0,
    ID["GPS_RAW_INT"]: 2.0,
    # PX4's default set streams it at 1 Hz; ground stations read the vehicle's clock from it
    # (QGroundControl-style connection probes, ArduPilot's autotest times out on it)
    ID["SYSTEM_TIME"]: 1.0,
    ID["AUTOPILOT_VERSION"]: 0.0,
}

# Legacy MAV_DATA_STREAM groups, after ArduPilot's GCS_MAVLink stream tables (which MAVProxy
# and Mission Planner expect). Messages not supported by a scheduler are ignored by it.
_GROUPS_NO_ALL: dict[int, frozenset[int]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: frozenset({ID["RAW_IMU"], ID["SCALED_IMU"],
                                              ID["SCALED_PRESSURE"]}),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: frozenset({
        ID["SYS_STATUS"], ID["POWER_STATUS"], ID["MISSION_CURRENT"], ID["GPS_RAW_INT"],
        ID["NAV_CONTROLLER_OUTPUT"], ID["EXTENDED_SYS_STATE"]}),
    M.MAV_DATA_STREAM_RC_CHANNELS: frozenset({ID["RC_CHANNELS"], ID["SERVO_OUTPUT_RAW"]}),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: frozenset(),
    M.MAV_DATA_STREAM_POSITION: frozenset({ID["GLOBAL_POSITION_INT"],
                                           ID["LOCAL_POSITION_NED"]}),
    M.MAV_DATA_STREAM_EXTRA1: frozenset({ID["ATTITUDE"], ID["ATTITUDE_QUATERNION"]}),
    M.MAV_DATA_STREAM_EXTRA2: frozenset({ID["VFR_HUD"]}),
    M.MAV_DATA_STREAM_EXTRA3: frozenset({ID["SYSTEM_TIME"], ID["BATTERY_STATUS"]}),
}
DATA_STREAM_GROUPS: dict[int, frozenset[int]] = {
    M.MAV_DATA_STREAM_ALL: frozenset().union(*_GROUPS_NO_ALL.values()),
    **_GROUPS_NO_ALL,
}
MAX_DATA_STREAM_RATE_HZ = 50.0
_SLOT_EPS = 1e-6              # of one interval


@dataclasses.dataclass
class _Stream:
    default_interval_s: float | None
    interval_s: float | None
    t0_s: float | None = None    # phase: slot k is at t0_s + k·interval_s; None = unphased
    k: int = 0                   # index of the next slot

    def reset(self) -> None:
        self.t0_s, self.k = None, 0


def _interval_from_rate(rate_hz: float) -> float | None:
    rate_hz = float(rate_hz)
    if not math.isfinite(rate_hz) or rate_hz < 0:
        raise ValueError(f"rate must be finite and >= 0 Hz, got {rate_hz}")
    return None if rate_hz == 0 else 1.0 / rate_hz


class StreamScheduler:
    """Per-link message schedule. ``defaults``: msg_id → rate [Hz] (0 = supported, off)."""

    def __init__(self, defaults: Mapping[int, float] = TANDEM_DEFAULT_RATES_HZ, *,
                 extra_supported: Iterable[int] = (),
                 undisableable: Iterable[int] = (ID["HEARTBEAT"],)):
        self._streams: dict[int, _Stream] = {}
        for msg_id, rate_hz in defaults.items():
            iv = _interval_from_rate(rate_hz)
            self._streams[int(msg_id)] = _Stream(iv, iv)
        for msg_id in extra_supported:
            self._streams.setdefault(int(msg_id), _Stream(None, None))
        self._undisableable = frozenset(int(i) for i in undisableable)
        self._once: list[int] = []

    # -- queries
    def supports(self, msg_id: int) -> bool:
        return msg_id in self._streams

    @property
    def supported(self) -> tuple[int, ...]:
        return tuple(self._streams)

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval [s], None when off (KeyError if unsupported)."""
        return self._streams[msg_id].interval_s

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: −1 disabled, 0 not available, > 0 interval [µs]."""
        s = self._streams.get(msg_id)
        if s is None:
            return 0
        return -1 if s.interval_s is None else max(1, round(s.interval_s * 1e6))

    # -- configuration
    def _refuse_unsupported(self, what: str, msg_id: int) -> CommandResult | None:
        if msg_id in self._streams:
            return None
        name = M.mavlink_map[msg_id].msgname if msg_id in M.mavlink_map else "unknown"
        return CommandResult(M.MAV_RESULT_DENIED, f"{what}: msg {msg_id} ({name}) unsupported")

    def set_interval(self, msg_id: int, interval_us: int) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics (−1 off, 0 default, > 0 µs)."""
        msg_id, interval_us = int(msg_id), int(interval_us)
        refusal = self._refuse_unsupported("SET_MESSAGE_INTERVAL", msg_id)
        if refusal is not None:
            return refusal
        s = self._streams[msg_id]
        if interval_us < -1:
            return CommandResult(M.MAV_RESULT_DENIED, f"bad interval {interval_us} us")
        if interval_us == -1:
            if msg_id in self._undisableable:
                return CommandResult(M.MAV_RESULT_DENIED, f"msg {msg_id} cannot be disabled")
            s.interval_s = None
        elif interval_us == 0:
            s.interval_s = s.default_interval_s
        else:
            s.interval_s = interval_us * 1e-6
        s.reset()
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    def set_rate_hz(self, msg_id: int, rate_hz: float) -> None:
        """Set a supported stream's rate directly (0 = off); KeyError if unsupported."""
        s = self._streams[msg_id]
        iv = _interval_from_rate(rate_hz)
        if iv is None and msg_id in self._undisableable:
            return
        s.interval_s = iv
        s.reset()

    def request_once(self, msg_id: int) -> CommandResult:
        """Send ``msg_id`` once at the next ``due`` call (MAV_CMD_REQUEST_MESSAGE)."""
        msg_id = int(msg_id)
        refusal = self._refuse_unsupported("REQUEST_MESSAGE", msg_id)
        if refusal is not None:
            return refusal
        if msg_id not in self._once:
            self._once.append(msg_id)
        return CommandResult(M.MAV_RESULT_ACCEPTED)

    def request_message(self, msg_id: int, params: tuple = ()) -> CommandResult:
        """``CommandService(on_request_message=...)`` callback; params 2..7 are ignored."""
        return self.request_once(msg_id)

    def request_data_stream(self, stream_id: int, rate_hz: float, start_stop: int) -> list[int]:
        """Legacy REQUEST_DATA_STREAM; returns the message ids whose rate changed."""
        group = DATA_STREAM_GROUPS.get(int(stream_id))
        if group is None:
            return []
        rate = 0.0 if int(start_stop) == 0 else min(max(float(rate_hz), 0.0),
                                                    MAX_DATA_STREAM_RATE_HZ)
        changed = [m for m in self._streams if m in group]
        for msg_id in changed:
            self.set_rate_hz(msg_id, rate)
        return changed

    def handle_request_data_stream(self, msg, sysid: int, compid: int = 1) -> list[int]:
        """REQUEST_DATA_STREAM message addressed to (sysid, compid or 0); others ignored."""
        if msg.get_type() != "REQUEST_DATA_STREAM" or msg.target_system != sysid \
                or msg.target_component not in (compid, 0):
            return []
        return self.request_data_stream(msg.req_stream_id, msg.req_message_rate,
                                        msg.start_stop)

    # -- the clock
    def due(self, t_s: float) -> list[int]:
        """Message ids to send at ``t_s`` (at most one of each), in ``defaults`` order."""
        t_s = float(t_s)
        out: list[int] = []
        for msg_id, s in self._streams.items():
            if s.interval_s is None:
                s.reset()
                continue
            if s.t0_s is None:
                s.t0_s, s.k = t_s, 0
            # Slots are computed from the phase, never accumulated, so rounding cannot
            # drift; _SLOT_EPS absorbs the last-bit error of t0 + k·interval.
            slots = (t_s - s.t0_s) / s.interval_s
            if slots >= s.k - _SLOT_EPS:
                out.append(msg_id)
                # Next slot strictly after now: missed slots of a stall are dropped.
                s.k = max(s.k + 1, math.floor(slots + _SLOT_EPS) + 1)
        for msg_id in self._once:
            if msg_id not in out:
                out.append(msg_id)
        self._once.clear()
        return out


# --------------------------------------------------------------------------------------
# Building the messages

UINT16_MAX = 2 ** 16 - 1
INT16_MAX = 2 ** 15 - 1

S = M  # sensor bits: MAV_SYS_STATUS_SENSOR_*
DEFAULT_SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | S.MAV_SYS_STATUS_SENSOR_GPS | S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                   | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | S.MAV_SYS_STATUS_SENSOR_BATTERY)
"""Hummingbird LLP IMU (gyro, accel, mag), pressure sensor, Vicon (vision position and the
synthesised GPS fix of GLOBAL_POSITION_INT), estimator, motors, battery."""


def _clamp_int(x: float, lo: int, hi: int) -> int:
    return int(min(max(round(x), lo), hi))


# AUTOPILOT_VERSION.capabilities: only what Tandem's services really do (common.xml
# MAV_PROTOCOL_CAPABILITY). Not MISSION_FLOAT: missions.py tolerates a legacy MISSION_ITEM
# on upload, but it requests items with MISSION_REQUEST_INT and answers every download
# (legacy MISSION_REQUEST included) with MISSION_ITEM_INT, so a float-only client would not
# get the float protocol. Not PARAM_FLOAT (deprecated) nor PARAM_ENCODE_C_CAST (params.py
# encodes byte-wise; the two flags are exclusive). MAVSDK refuses mission uploads without
# MISSION_INT (mavlink_autopilot.md).
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

_FALLBACK_VERSION = "0.1.0"
# PEP 440 pre-release / dev markers → common.xml FIRMWARE_VERSION_TYPE.
_VERSION_TYPES = (("dev", M.FIRMWARE_VERSION_TYPE_DEV), ("rc", M.FIRMWARE_VERSION_TYPE_RC),
                  ("a", M.FIRMWARE_VERSION_TYPE_ALPHA), ("b", M.FIRMWARE_VERSION_TYPE_BETA))


def flight_sw_version(version: str | None = None) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major<<24 | minor<<16 | patch<<8 | type.

    ``version`` defaults to the installed ``tandem`` distribution's version (pyproject.toml,
    via importlib.metadata), 0.1.0 when not installed. Type is OFFICIAL (255, a release)
    unless the version carries a PEP 440 dev / rc / alpha / beta marker. Components are
    clamped to 0..255.
    """
    if version is None:
        try:
            version = importlib.metadata.version("tandem")
        except importlib.metadata.PackageNotFoundError:
            version = _FALLBACK_VERSION
    m = re.match(r"\s*v?(\d+)(?:\.(\d+))?(?:\.(\d+))?(.*)", version)
    if m is None:
        m = re.match(r"(\d+)\.(\d+)\.(\d+)(.*)", _FALLBACK_VERSION)
    major, minor, patch = (min(int(g or 0), 255) for g in m.groups()[:3])
    rest = m.group(4).lower().split("+")[0]          # a local version label is no marker
    vtype = M.FIRMWARE_VERSION_TYPE_OFFICIAL
    for marker, t in _VERSION_TYPES:
        if re.search(rf"(^|[.\-_]|\d){marker}\d*", rest):
            vtype = t
            break
    return (major << 24) | (minor << 16) | (patch << 8) | vtype


class TelemetryBuilder:
    """MAVLink 2 telemetry from Tandem's state. ``time_boot_ms`` = t_s − boot_t_s, never
    decreasing. GLOBAL_POSITION_INT / HOME_POSITION / VFR_HUD.alt come from the configured
    geodetic origin (WGS-84 lat/lon in degrees, altitude AMSL in metres) placed at Tandem's
    world origin, north = world +x, east = world −y (frames.py)."""

    # GPS_RAW_INT quality (decisions): the "fix" is Vicon, millimetre-accurate, so the
    # figures are small but honest-looking: HDOP/VDOP 0.5, 12 satellites, 1 cm / 1 cm/s.
    GPS_SATELLITES = 12
    GPS_DOP_X100 = 50
    GPS_ACC_MM = 10
    GPS_VEL_ACC_MM_S = 10
    GPS_COG_MIN_SPEED_M_S = 0.05   # below this the course over ground is sent as unknown

    def __init__(self, sysid: int, compid: int = 1, *, origin_lat_deg: float | None = None,
                 origin_lon_deg: float | None = None, origin_alt_m: float | None = None,
                 origin: GeodeticOrigin | None = None, boot_t_s: float = 0.0):
        """The origin is given either as ``origin`` or as the three ``origin_*`` numbers."""
        if not 1 <= int(sysid) <= 254:
            raise ValueError(f"sysid must be 1..254, got {sysid}")
        if not math.isfinite(float(boot_t_s)):
            raise ValueError(f"boot_t_s must be finite, got {boot_t_s}")
        if origin is None:
            if None in (origin_lat_deg, origin_lon_deg, origin_alt_m):
                raise ValueError("need origin= or all of origin_lat_deg/lon_deg/alt_m")
            origin = GeodeticOrigin(origin_lat_deg, origin_lon_deg, origin_alt_m)
        elif not (origin_lat_deg is None and origin_lon_deg is None and origin_alt_m is None):
            raise ValueError("give origin= or the origin_* numbers, not both")
        self.sysid, self.compid = int(sysid), int(compid)
        self.origin = origin
        self.boot_t_s = float(boot_t_s)
        self._last_ms = 0
        self.home_position_m = np.zeros(3)
        self.home_yaw_rad = 0.0

    @property
    def origin_lat_deg(self) -> float:
        return self.origin.lat_deg

    @property
    def origin_lon_deg(self) -> float:
        return self.origin.lon_deg

    @property
    def origin_alt_m(self) -> float:
        return self.origin.alt_m

    # -- helpers
    def time_boot_ms(self, t_s: float) -> int:
        ms = max(self._last_ms, int(math.floor((float(t_s) - self.boot_t_s) * 1000.0)))
        self._last_ms = ms
        return ms & 0xFFFFFFFF

    def set_home(self, position_m, yaw_rad: float = 0.0) -> None:
        """Home in Tandem world coordinates [m] and Tandem yaw [rad]."""
        home = np.asarray(position_m, dtype=float)
        if home.shape != (3,) or not np.all(np.isfinite(home)) or not math.isfinite(yaw_rad):
            raise ValueError(f"home must be 3 finite metres and a finite yaw, got {position_m}")
        self.home_position_m = home.copy()
        self.home_yaw_rad = float(yaw_rad)

    def geodetic(self, position_m) -> tuple[int, int, int]:
        """(lat 1e7 deg, lon 1e7 deg, alt AMSL mm) of a Tandem world position; delegates to
        ``self.origin.to_global`` (kept for existing callers)."""
        return self.origin.to_global(position_m)

    def time_boot_us(self, t_s: float) -> int:
        """µs since boot (HOME_POSITION / GPS_RAW_INT time_usec), 0 before boot."""
        return max(0, int(math.floor((float(t_s) - self.boot_t_s) * 1e6)))

    @staticmethod
    def _hdg_cdeg(yaw_ned_rad: float) -> int:
        return round(math.degrees(yaw_ned_rad) * 100.0) % 36000

    # -- messages
    def heartbeat(self, mode: px4_modes.PX4Mode, armed: bool, system_status: int):
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, px4_modes.base_mode(mode, armed),
            px4_modes.encode(mode), int(system_status), 3)

    def system_time(self, t_s: float, unix_epoch_s: float | None = None):
        """SYSTEM_TIME: ``time_boot_ms`` on the vehicle's clock (the one ``time_boot_ms``);
        ``time_unix_usec`` = the vehicle's own UTC, ``unix_epoch_s`` (the Unix time of control
        time 0, given by the driver) + the control time: the host's Unix time at 1x, like PX4
        SITL, and in lock-step or at a speed-up a simulated UTC that advances with
        ``time_boot_ms`` (as ArduPilot SITL's GPS time does). Unknown epoch (None): 0."""
        boot_ms = self.time_boot_ms(t_s)
        unix_us = 0
        if unix_epoch_s is not None and math.isfinite(float(unix_epoch_s)):
            unix_us = max(0, int(math.floor((float(unix_epoch_s) + float(t_s)) * 1e6)))
        return M.MAVLink_system_time_message(unix_us, boot_ms)

    def attitude(self, state: VehicleState, t_s: float):
        roll, pitch, yaw = frames.euler_ned_frd_rad(state.quaternion)
        p, q, r = frames.angular_velocity_frd_rad_s(state.angular_velocity_rad_s)
        return M.MAVLink_attitude_message(self.time_boot_ms(t_s), roll, pitch, yaw, p, q, r)

    def attitude_quaternion(self, state: VehicleState, t_s: float):
        w, x, y, z = frames.quaternion_ned_frd(quat.normalize(state.quaternion))
        p, q, r = frames.angular_velocity_frd_rad_s(state.angular_velocity_rad_s)
        return M.MAVLink_attitude_quaternion_message(self.time_boot_ms(t_s), w, x, y, z, p, q, r)

    def local_position_ned(self, state: VehicleState, t_s: float):
        x, y, z = frames.position_ned_m(state.position_m)
        vx, vy, vz = frames.velocity_ned_m_s(state.velocity_m_s)
        return M.MAVLink_local_position_ned_message(self.time_boot_ms(t_s), x, y, z, vx, vy, vz)

    def global_position_int(self, state: VehicleState, t_s: float):
        lat, lon, alt_mm = self.geodetic(state.position_m)
        down = frames.position_ned_m(state.position_m)[2]
        home_down = frames.position_ned_m(self.home_position_m)[2]
        v_cm_s = frames.velocity_ned_m_s(state.velocity_m_s) * 100.0
        vx, vy, vz = (_clamp_int(v, -INT16_MAX - 1, INT16_MAX) for v in v_cm_s)
        yaw = frames.euler_ned_frd_rad(state.quaternion)[2]
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms(t_s), lat, lon, alt_mm, round((home_down - down) * 1000.0),
            vx, vy, vz, self._hdg_cdeg(yaw))

    def home_position(self, t_s: float):
        lat, lon, alt_mm = self.geodetic(self.home_position_m)
        x, y, z = frames.position_ned_m(self.home_position_m)
        q = frames.quaternion_ned_frd(quat.from_euler(0.0, 0.0, self.home_yaw_rad))
        return M.MAVLink_home_position_message(
            lat, lon, alt_mm, x, y, z, [float(c) for c in q], 0.0, 0.0, 0.0,
            self.time_boot_us(t_s))

    def extended_sys_state(self, landed_state: int):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED,
                                                    int(landed_state))

    def sys_status(self, armable: bool, *, voltage_v: float | None = None,
                   current_a: float | None = None, remaining_pct: float | None = None,
                   sensors_present: int = DEFAULT_SENSORS, sensors_unhealthy: int = 0,
                   load_pct: float = 0.0, geofence: bool = False, geofence_breached: bool = False):
        """PREARM_CHECK is present and enabled always, healthy exactly when ``armable``.

        GEOFENCE: present and enabled only with ``geofence`` (Tandem has none); its health bit
        is set unless ``geofence_breached`` — also without a fence, since no fence means no
        breach, and ground stations read a clear health bit as a breach (MAVProxy says "fence
        breach" when the bit is clear, whether or not a fence is present, as ArduPilot sets it).
        """
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        fence = M.MAV_SYS_STATUS_GEOFENCE
        present = int(sensors_present) | prearm
        if geofence:
            present |= fence
        health = present & ~int(sensors_unhealthy) & ~prearm
        if armable:
            health |= prearm
        health = health | fence if not geofence_breached else health & ~fence
        return M.MAVLink_sys_status_message(
            present, present, health, _clamp_int(load_pct * 10.0, 0, 1000),
            UINT16_MAX if voltage_v is None else _clamp_int(voltage_v * 1000.0, 0, UINT16_MAX - 1),
            -1 if current_a is None else _clamp_int(current_a * 100.0, 0, INT16_MAX),
            -1 if remaining_pct is None else _clamp_int(remaining_pct, 0, 100),
            0, 0, 0, 0, 0, 0)

    def battery_status(self, *, voltage_v: float | None, current_a: float | None = None,
                       remaining_pct: float | None = None, consumed_mah: float | None = None):
        """One LiPo pack; cell voltages unknown, so the total goes in cell 0 (common.xml)."""
        voltages = [UINT16_MAX] * 10
        if voltage_v is not None:
            voltages[0] = _clamp_int(voltage_v * 1000.0, 0, UINT16_MAX - 1)
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, INT16_MAX, voltages,
            -1 if current_a is None else _clamp_int(current_a * 100.0, 0, INT16_MAX),
            -1 if consumed_mah is None else _clamp_int(consumed_mah, 0, 2 ** 31 - 1),
            -1,
            -1 if remaining_pct is None else _clamp_int(remaining_pct, 0, 100))

    def vfr_hud(self, state: VehicleState, throttle_pct: float = 0.0):
        """No airspeed sensor indoors: airspeed = groundspeed (horizontal speed)."""
        vn, ve, vd = frames.velocity_ned_m_s(state.velocity_m_s)
        ground = math.hypot(vn, ve)
        yaw = frames.euler_ned_frd_rad(state.quaternion)[2]
        alt_m = self.origin_alt_m - frames.position_ned_m(state.position_m)[2]
        return M.MAVLink_vfr_hud_message(ground, ground, round(math.degrees(yaw)) % 360,
                                         _clamp_int(throttle_pct, 0, 100), alt_m, -vd)

    def gps_raw_int(self, state: VehicleState, t_s: float):
        """GPS_RAW_INT synthesised from the state and the origin (time_usec since boot).

        fix_type 3D_FIX, not RTK_FIXED (decision): the position is as good as RTK, but
        RTK claims a base station and corrections, which ground stations show and act on
        (QGC's RTK status, PX4-style checks of GPS_RTK messages) and which do not exist.
        alt_ellipsoid = alt (no geoid model; geoid separation taken as 0). cog is
        UINT16_MAX ("unknown", common.xml) below GPS_COG_MIN_SPEED_M_S; GPS yaw 0 = none.
        """
        lat, lon, alt_mm = self.origin.to_global(state.position_m)
        vn, ve, _ = frames.velocity_ned_m_s(state.velocity_m_s)
        ground_m_s = math.hypot(vn, ve)
        vel = _clamp_int(ground_m_s * 100.0, 0, UINT16_MAX - 1)
        if ground_m_s < self.GPS_COG_MIN_SPEED_M_S:
            cog = UINT16_MAX
        else:
            cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
        return M.MAVLink_gps_raw_int_message(
            self.time_boot_us(t_s), M.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm,
            self.GPS_DOP_X100, self.GPS_DOP_X100, vel, cog, self.GPS_SATELLITES,
            alt_ellipsoid=alt_mm, h_acc=self.GPS_ACC_MM, v_acc=self.GPS_ACC_MM,
            vel_acc=self.GPS_VEL_ACC_MM_S, hdg_acc=0, yaw=0)

    def uid(self) -> int:
        """AUTOPILOT_VERSION.uid: non-zero, fixed per system id ("TDM" tag | sysid), so a
        client sees the same vehicle across restarts and two instances never collide."""
        return (0x54444D << 40) | self.sysid

    def uid2(self) -> list[int]:
        """AUTOPILOT_VERSION.uid2 (18 bytes): b"TANDEM", the sysid, zero padding."""
        raw = b"TANDEM" + bytes([self.sysid])
        return list(raw.ljust(18, b"\0"))

    def autopilot_version(self, version: str | None = None):
        """AUTOPILOT_VERSION (answer to REQUEST_MESSAGE(148) and
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES): CAPABILITIES, ``flight_sw_version(version)``,
        uid/uid2 from the sysid; the other versions and ids are 0 (not available)."""
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, flight_sw_version(version), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, self.uid(), self.uid2())

    @staticmethod
    def statustext(severity: int, text: str):
        """STATUSTEXT (the one place Tandem truncates it): ASCII ("?" for anything else),
        at most STATUSTEXT_LEN = 50 characters — common.xml char[50], no terminator needed
        when full. Longer texts are cut, not split into chunks (id 0)."""
        severity = int(severity)
        if not M.MAV_SEVERITY_EMERGENCY <= severity <= M.MAV_SEVERITY_DEBUG:
            raise ValueError(f"severity must be MAV_SEVERITY 0..7, got {severity}")
        data = str(text).encode("ascii", errors="replace")[:STATUSTEXT_LEN]
        return M.MAVLink_statustext_message(severity, data)

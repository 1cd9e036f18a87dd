"""`MavlinkAutopilot`: the MAVLink face of one vehicle (mavlink_autopilot.md; DESIGN.md §7).

Pure like the services it wires together: received pymavlink messages and the time go in
(`handle(msg, link_id, t_s, wall_s)`, `tick(t_s, wall_s)`), `(link_id, message)` pairs come
out (`link_id` None = every link). It owns

* the micro-services — commands, parameters, missions (commands.py, params.py,
  missions.py), one telemetry `StreamScheduler` per link (streams.py);
* the translation between MAVLink and the `FlightCore` mode machine (onboard/flight.py):
  COMMAND_LONG / COMMAND_INT, DO_SET_MODE and SET_MODE become the core's pilot commands, the
  core's refusals become DENIED / TEMPORARILY_REJECTED with a STATUSTEXT, the core's modes
  become PX4 custom modes and landed states (table `PX4_MODE_OF`);
* the ground-station failsafe: the core cannot see heartbeats, this object can;
* what signing leaves to it (docs/signing.md): on a link added with ``signed=True`` only
  signed messages count — an unsigned HEARTBEAT is not a live ground station, an unsigned
  ODOMETRY never a teammate's state, anything else unsigned is ignored (the endpoint has
  refused it already; this is the second line) — and ``signing_refused`` turns the
  endpoint's refusals into a counter (``signing_rejected``, NAMED_VALUE_INT ``SIGN_REJ`` at
  1 Hz on every non-team link) and a STATUSTEXT at most every ``REFUSAL_TEXT_PERIOD_S``;
  SETUP_SIGNING is taken only signed with the current key or on a serial link.

`t_s` is the vehicle's control clock (the simulated time at a speed-up or in lock-step);
`wall_s` is the wall clock, read by the driver, on which a ground station's heartbeats and an
offboard client's set-points are sent. Their loss failsafes judge the silence on both clocks
(it grows by the lesser advance of the two: liveness.py), so that neither a speed-up nor a
paused lock-step run trips them, while a client that goes away still does (docs/mavlink.md,
"Time"). Every
`time_boot_ms` and the TIMESYNC answers are on the control clock; SYSTEM_TIME's Unix time is
`unix_epoch_s` (set by the driver: the Unix time of control time 0) + `t_s`.

Fly a thesis path by name: MAV_CMD_USER_1 (31010, ``MAV_CMD_TDM_FLY_PATH``) with param1 =
the path's index in `onboard.guidance.paths.PATHS` (NaN: parameter TDM_PATH), from Hold or
armed on the floor. Its x/y start is placed over home. docs/mavlink.md lists every command,
mode and parameter.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.flight import FlightCommandError, FlightCore, MissionStep, Mode
from onboard.links.mavlink import frames, px4_modes, responders
from onboard.links.mavlink.commands import CommandResult, CommandService
from onboard.links.mavlink.frames import FrameError, GeodeticOrigin
from onboard.links.mavlink.liveness import PeerSilence
from onboard.links.mavlink.missions import MissionService
from onboard.links.mavlink.offboard import SetpointError, decode_setpoint
from onboard.config import ConfigError
from onboard.links.mavlink.leader_link import (leader_state_from_message, leader_state_message,
                                               planned_acceleration_from_message, planned_acceleration_message)
from onboard.links.mavlink.params import FLIGHT_CONTROLLERS, ParamService, ParamTable, tandem_parameters
from onboard.links.mavlink.px4_modes import ModeError, PX4Mode
from onboard.model import quaternion as quat
from onboard.links.mavlink.streams import ID, StreamScheduler, TANDEM_DEFAULT_RATES_HZ, TelemetryBuilder

M = mavlink2
MAV_CMD_TDM_FLY_PATH = M.MAV_CMD_USER_1           # 31010: fly a named path
FORCE_MAGIC = 21196                               # ARM_DISARM param2: force
ID_POSITION_TARGET = M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED

# PX4's Zurich SITL home: a place every PX4 user's tools already show sensibly.
DEFAULT_ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)

RATES_HZ = dict(TANDEM_DEFAULT_RATES_HZ)
RATES_HZ[ID["MISSION_CURRENT"]] = 1.0
RATES_HZ[ID_POSITION_TARGET] = 10.0               # what the vehicle aims for: `gcs log plot`
ID_ODOMETRY = M.MAVLINK_MSG_ID_ODOMETRY
# This vehicle's state for the others of a team (leader_link.py): every control step on a team
# link, 10 Hz on the others (enough for `gcs formation status`, and what a relaying ground
# station forwards when it relays at that rate; SET_MESSAGE_INTERVAL changes it).
RATES_HZ[ID_ODOMETRY] = 10.0
TEAM_ODOMETRY_HZ = 50.0
REFUSAL_TEXT_PERIOD_S = 5.0                       # unsigned-refused STATUSTEXT: at most this often
SIGN_REJ_NAME = b"SIGN_REJ"                       # NAMED_VALUE_INT: messages refused for signing
# What this vehicle is doing, for the others of a team (a follower must not follow it into a
# landing, docs/formation.md §5): HEARTBEAT (armed bit, custom mode, system status) and
# EXTENDED_SYS_STATE (landed state) — both also at once whenever one of them changes, so a
# follower learns of a landing within a control period and its link delay, not a second later.
TEAM_STATUS_HZ = 2.0

PX4_MODE_OF = {
    Mode.WAITING: PX4Mode.AUTO_LOITER, Mode.ON_GROUND: PX4Mode.AUTO_LOITER,
    Mode.STARTING: PX4Mode.AUTO_LOITER, Mode.ARMED: PX4Mode.AUTO_LOITER,
    Mode.TAKEOFF: PX4Mode.AUTO_TAKEOFF, Mode.FLYING: PX4Mode.AUTO_MISSION,
    Mode.MISSION: PX4Mode.AUTO_MISSION, Mode.OFFBOARD: PX4Mode.OFFBOARD,
    Mode.FOLLOWING: PX4Mode.AUTO_FOLLOW_TARGET,
    Mode.HOLDING: PX4Mode.AUTO_LOITER, Mode.RETURNING: PX4Mode.AUTO_RTL,
    Mode.LANDING: PX4Mode.AUTO_LAND, Mode.MOCAP_LOST_DESCENT: PX4Mode.AUTO_LAND,
    Mode.LINK_LOST: PX4Mode.AUTO_LAND, Mode.LANDED: PX4Mode.AUTO_LOITER,
}
_SEVERITY = {"info": M.MAV_SEVERITY_INFO, "warning": M.MAV_SEVERITY_WARNING,
             "critical": M.MAV_SEVERITY_CRITICAL}


def vehicle_activity(armed: bool, custom_mode: int, system_status: int, landed_state: int | None = None):
    """What another vehicle is doing (onboard.guidance.leader_state.LeaderActivity), from its
    HEARTBEAT (armed bit, PX4 custom mode, system status) and EXTENDED_SYS_STATE (landed state;
    None before one arrived). A critical or emergency vehicle that is coming down (AUTO.LAND or
    a landing / unknown landed state: Tandem's mocap-loss descent, its vehicle-link loss, a
    ground-station-loss landing) is in a failsafe descent; AUTO.RTL counts as landing."""
    from onboard.guidance.leader_state import LeaderActivity as A
    try:
        mode = px4_modes.decode(int(custom_mode))
    except ModeError:
        mode = None
    if not armed:
        return A.DISARMED
    coming_down = mode is PX4Mode.AUTO_LAND or landed_state in (M.MAV_LANDED_STATE_LANDING,
                                                                 M.MAV_LANDED_STATE_UNDEFINED)
    if system_status in (M.MAV_STATE_CRITICAL, M.MAV_STATE_EMERGENCY) and coming_down:
        return A.FAILSAFE
    if landed_state == M.MAV_LANDED_STATE_ON_GROUND:
        return A.LANDED
    if coming_down or mode is PX4Mode.AUTO_RTL:
        return A.LANDING
    if landed_state == M.MAV_LANDED_STATE_TAKEOFF or mode is PX4Mode.AUTO_TAKEOFF:
        return A.TAKING_OFF
    return A.FLYING


@dataclasses.dataclass
class _Link:
    scheduler: StreamScheduler
    team: bool = False


def _ok() -> CommandResult:
    return CommandResult(M.MAV_RESULT_ACCEPTED)


def _refused(exc: FlightCommandError) -> CommandResult:
    return CommandResult(M.MAV_RESULT_TEMPORARILY_REJECTED if exc.temporary else M.MAV_RESULT_DENIED,
                         exc.reason)


def _denied(reason: str) -> CommandResult:
    return CommandResult(M.MAV_RESULT_DENIED, reason)


class _RefusingRegistry:
    """Registers handlers so that the core's FlightCommandError becomes the command's
    refusal (DENIED / TEMPORARILY_REJECTED with the reason) in one place."""

    def __init__(self, service: CommandService):
        self.service = service

    def register(self, command_id: int, handler) -> None:
        def refusing(params, ctx) -> CommandResult:
            try:
                return handler(params, ctx)
            except FlightCommandError as exc:
                return _refused(exc)
        self.service.register(command_id, refusing)


class MavlinkAutopilot:
    def __init__(self, core: FlightCore, *, sysid: int, compid: int = 1,
                 origin: GeodeticOrigin = DEFAULT_ORIGIN, params: ParamTable | None = None,
                 paths=None, path_factory=None):
        """`paths`: the names flown by MAV_CMD_TDM_FLY_PATH in index order; `path_factory(name)`
        builds one (defaults: onboard.guidance.paths)."""
        from onboard.guidance import paths as path_registry
        self.core = core
        self.sysid, self.compid = int(sysid), int(compid)
        self.origin = origin
        self.paths = list(paths if paths is not None else path_registry.PATHS)
        self.path_factory = path_factory or path_registry.make_path
        self.params = params if params is not None else tandem_parameters()
        if "MAV_SYS_ID" in self.params and self.params.get("MAV_SYS_ID") != self.sysid:
            self.params.set("MAV_SYS_ID", self.sysid)
        self.telemetry = TelemetryBuilder(self.sysid, self.compid, origin=origin)
        self.commands = CommandService(self.sysid, self.compid, on_request_message=self._request_message,
                                       on_set_interval=self._set_interval)
        self.param_service = ParamService(self.params, self.sysid, self.compid)
        self.missions = MissionService(self.sysid, self.compid)
        self.links: dict[int, _Link] = {}
        self._link_now: int | None = None
        self._n_events = 0
        self._home_set = False
        self._mission_version_flown = -1
        self.gcs_heartbeat_wall_s: float | None = None
        self._gcs_stage = 0                      # 0 fine, 1 held, 2 landing (ground-station loss)
        self.setpoints_refused = 0
        self.messages_in = 0
        self.team_states_bad = 0
        self.signed_links: set[int] = set()      # links that require signed messages
        self.serial_links: set[int] = set()      # links on which SETUP_SIGNING may come unsigned
        self._team_links: set[int] = set()
        self.signing_rejected = 0                # refused for their signature, every link
        self.signing_rejected_by_type: dict[str, int] = {}
        self.unsigned_ignored = 0                # unsigned on a signed link that still got here
        self._refusal_text_wall_s: float | None = None
        self._sign_rej_wall_s: float | None = None
        self.on_setup_signing = None             # callable(SigningKey | None, timestamp) -> str | None
        self.time_scale = 1.0                    # control clock / wall clock (the SITL's --speedup)
        self._wall_now = 0.0
        self.unix_epoch_s: float | None = None   # Unix time of control time 0 (driver's); SYSTEM_TIME
        self.gcs_link = PeerSilence()            # ground-station heartbeats, on both clocks
        self.offboard_link = PeerSilence()       # offboard set-points, on both clocks
        core.offboard_silence = self.offboard_link.silence_s
        self._status_sent = None                 # (mode, armed, system status, landed state) last announced
        self._others: dict[int, dict] = {}       # another vehicle's HEARTBEAT / EXTENDED_SYS_STATE fields
        self._register_commands()
        self._next_controller = None             # built by the TDM_CTRL check, installed on change
        self.params.add_check(self._check_param)
        self.params.on_change(self._on_param)
        self._apply_settings()
        if "TDM_CMD_MODE" in self.params:
            # the table's value (a boot --param) is the mode flown; on the floor it always takes
            from onboard.control.attitude_mode import COMMAND_MODES
            self.core.switch_command_mode(COMMAND_MODES[int(self.params.get("TDM_CMD_MODE"))])

    # -- links ------------------------------------------------------------------------------
    def add_link(self, link_id: int, team: bool = False, *, signed: bool = False,
                 serial: bool = False) -> None:
        """A link to serve; `team`: a vehicle-to-vehicle link (ODOMETRY every control step);
        `signed`: only signed messages count on it; `serial`: a serial / USB link (SETUP_SIGNING
        accepted on it unsigned)."""
        if signed:
            self.signed_links.add(link_id)
        if serial:
            self.serial_links.add(link_id)
        if team:
            self._team_links.add(link_id)
        rates = dict(RATES_HZ)
        if team:
            # A vehicle-to-vehicle link carries what the others use, not the ground station's
            # telemetry: every vehicle of a team hears every other one, and the full set
            # (~80 messages/s) from four teammates was most of a follower's parsing. The rest
            # stays available on request (SET_MESSAGE_INTERVAL).
            rates = {msg_id: 0.0 for msg_id in rates}
            rates[ID["HEARTBEAT"]] = 1.0
            rates[ID["EXTENDED_SYS_STATE"]] = TEAM_STATUS_HZ
            rates[ID_ODOMETRY] = TEAM_ODOMETRY_HZ
            # the reference flown, for its planned acceleration: the others' feed-forward
            # (docs/formation.md §2.1)
            rates[ID_POSITION_TARGET] = TEAM_ODOMETRY_HZ
        self.links[link_id] = _Link(StreamScheduler(rates, extra_supported=()), team)

    # -- input ------------------------------------------------------------------------------
    def handle(self, msg, link_id: int, t_s: float, wall_s: float) -> list:
        """Answers to one received message, as (link_id or None, message) pairs."""
        self.messages_in += 1
        kind = msg.get_type()
        if kind == "BAD_DATA" or msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return []
        self._link_now = link_id
        here = lambda msgs: [(link_id, m) for m in msgs]   # noqa: E731  answers go back where asked
        if link_id in self.signed_links and not msg.get_signed():
            # a HEARTBEAT (the endpoint lets it through: the client is visible) is no live
            # ground station; RADIO_STATUS commands nothing; the rest should not be here at all
            if kind not in ("HEARTBEAT", "RADIO_STATUS"):
                self.unsigned_ignored += 1
            self._link_now = None
            return []
        try:
            if kind == "SETUP_SIGNING":
                return here(self._on_setup_signing(msg, link_id))
            if kind == "HEARTBEAT":
                self._on_heartbeat(msg, wall_s, t_s)
                self._on_vehicle_status(msg, t_s)
                return []
            if kind == "EXTENDED_SYS_STATE":
                self._on_vehicle_status(msg, t_s)
                return []
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                return here(self.commands.handle(msg, t_s))
            if kind.startswith("PARAM_"):
                return here(self.param_service.handle(msg, t_s))
            if kind.startswith("MISSION_"):
                out = here(self.missions.handle(msg, t_s))
                if self.core.mode is Mode.MISSION and (kind == "MISSION_SET_CURRENT" or
                                                       self.missions.version != self._mission_version_flown):
                    # a new current item, or the mission replaced / cleared in flight (PX4:
                    # fly the new one from its current item; none left: hold)
                    try:
                        self._start_mission(t_s, self.missions.current)
                    except FlightCommandError as exc:
                        self._mission_version_flown = self.missions.version
                        self.core.hold(t_s, f"{exc.reason}: holding", "warning")
                return out
            if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET"):
                return here(self._on_setpoint(msg, t_s, wall_s))
            if kind == "ODOMETRY":
                self._on_odometry(msg, t_s, wall_s)
                return []
            if kind == "POSITION_TARGET_LOCAL_NED":
                self._on_position_target(msg, t_s)
                return []
            if kind == "SET_MODE":
                if msg.target_system != self.sysid:
                    return []
                res = self._set_px4_mode(t_s, px4_modes.decode(int(msg.custom_mode)))
                return here(self._statustext_for(res))
            if kind == "PING":
                return here(responders.answer_ping(msg, self.sysid, self.compid, t_s))
            if kind == "TIMESYNC":
                # tc1 on the clock of time_boot_ms (the vehicle's, simulated in SITL)
                return here(responders.answer_timesync(msg, self.sysid, self.compid,
                                                       t_s - self.telemetry.boot_t_s))
            if kind == "FILE_TRANSFER_PROTOCOL":      # no files: NAK at once (MAVProxy's param FTP)
                return here(responders.answer_ftp(msg, self.sysid, self.compid, t_s))
            if kind == "REQUEST_DATA_STREAM":
                if link_id in self.links:
                    self.links[link_id].scheduler.handle_request_data_stream(msg, self.sysid, self.compid)
                return []
        except ModeError as exc:
            return here([self.telemetry.statustext(M.MAV_SEVERITY_WARNING, f"mode refused: {exc.reason}")])
        finally:
            self._link_now = None
        return []

    # -- the control instant ------------------------------------------------------------------
    def tick(self, t_s: float, wall_s: float) -> list:
        core = self.core
        out: list = []
        self._wall_now = wall_s
        self.offboard_link.now(t_s, wall_s)
        self._gcs_failsafe(t_s, wall_s)
        out += self._sign_rej(t_s, wall_s)
        self._follow_home(t_s)
        self._status_on_change()
        for ev in core.events[self._n_events:]:
            out.append((None, self.telemetry.statustext(_SEVERITY.get(ev.severity, M.MAV_SEVERITY_INFO), ev.text)))
        self._n_events = len(core.events)
        if core.mission_reached:
            for seq in core.mission_reached:
                out.append((None, self.missions.item_reached(seq)))
            core.mission_reached = []
            if core.mode is Mode.MISSION or core.mission_finished:
                self.missions.set_current(core.mission_current_seq)
        out += [(None, m) for m in self.param_service.tick(t_s)]
        out += [(None, m) for m in self.missions.tick(t_s)]
        state = core.last_state if core.last_state is not None else (
            core.estimator.estimate(t_s) if core.estimator.initialised else None)
        for link_id, link in self.links.items():
            for msg_id in link.scheduler.due(t_s):
                m = self._build(msg_id, state, t_s)
                if m is not None:
                    out.append((link_id, m))
        return out

    # -- telemetry ----------------------------------------------------------------------------
    @property
    def px4_mode(self) -> PX4Mode:
        return PX4_MODE_OF[self.core.mode]

    def landed_state(self) -> int:
        core = self.core
        if core.mode in (Mode.WAITING, Mode.ON_GROUND, Mode.STARTING, Mode.ARMED, Mode.LANDED):
            return M.MAV_LANDED_STATE_ON_GROUND
        if core.mode is Mode.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if core.in_landing:
            return M.MAV_LANDED_STATE_LANDING
        if core.mode is Mode.LINK_LOST:
            return M.MAV_LANDED_STATE_UNDEFINED
        return M.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        core = self.core
        if core.mode is Mode.LINK_LOST:
            return M.MAV_STATE_EMERGENCY
        if core.mode is Mode.MOCAP_LOST_DESCENT or self._gcs_stage:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if core.armed else M.MAV_STATE_STANDBY

    def _build(self, msg_id: int, state, t_s: float):
        tb, core = self.telemetry, self.core
        if msg_id == ID["HEARTBEAT"]:
            return tb.heartbeat(self.px4_mode, core.armed, self.system_status())
        if msg_id == ID["SYS_STATUS"]:
            return tb.sys_status(core.armable(t_s) is None, voltage_v=core.telemetry.battery_v)
        if msg_id == ID["EXTENDED_SYS_STATE"]:
            return tb.extended_sys_state(self.landed_state())
        if msg_id == ID["BATTERY_STATUS"]:
            return tb.battery_status(voltage_v=core.telemetry.battery_v)
        if msg_id == ID["MISSION_CURRENT"]:
            return self.missions.mission_current()
        if msg_id == ID["AUTOPILOT_VERSION"]:
            return tb.autopilot_version()
        if msg_id == ID["SYSTEM_TIME"]:
            return tb.system_time(t_s, self.unix_epoch_s)
        if msg_id == ID["HOME_POSITION"]:
            return tb.home_position(t_s) if self._home_set else None
        if state is None:
            return None
        if msg_id == ID_ODOMETRY:
            # the current estimate, not core.last_state: that freezes once the vehicle stops
            # flying (landed), and its repeats would be refused as out of order, the followers
            # timing out on a leader that is still there
            fresh = self.core.estimator.estimate(t_s) if self.core.estimator.initialised else None
            return self._odometry(fresh if fresh is not None else state, t_s)
        if msg_id == ID["ATTITUDE"]:
            return tb.attitude(state, t_s)
        if msg_id == ID["ATTITUDE_QUATERNION"]:
            return tb.attitude_quaternion(state, t_s)
        if msg_id == ID["LOCAL_POSITION_NED"]:
            return tb.local_position_ned(state, t_s)
        if msg_id == ID["GLOBAL_POSITION_INT"]:
            return tb.global_position_int(state, t_s)
        if msg_id == ID["GPS_RAW_INT"]:
            return tb.gps_raw_int(state, t_s)
        if msg_id == ID["VFR_HUD"]:
            cmd = core.last_command
            throttle = 0.0 if cmd is None or not core.armed else 100.0 * cmd.thrust_n / core.airframe.max_thrust_n
            return tb.vfr_hud(state, throttle)
        if msg_id == ID_POSITION_TARGET:
            return self._position_target(t_s)
        return None

    def _position_target(self, t_s: float):
        # guidance's plan before the separation guard and the avoidance (docs/formation.md §3.2):
        # on team links its acceleration is the others' feed-forward, and one vehicle's evasive
        # manoeuvre must not be fed into another's reference (same source as sim_vehicle/flights/team.py)
        ref = self.core.planned_reference
        if ref is None or self.core.mode not in (Mode.TAKEOFF, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD,
                                                 Mode.HOLDING, Mode.RETURNING, Mode.LANDING, Mode.FOLLOWING):
            return None
        return planned_acceleration_message(self.telemetry.time_boot_ms(t_s), ref.position_m, ref.velocity_m_s,
                                            ref.acceleration_m_s2, ref.yaw_rad, ref.yaw_rate_rad_s)

    def _follow_home(self, t_s: float) -> None:
        """Home is where the vehicle stands when it becomes ready, then where it arms."""
        core = self.core
        if core.home_m is not None:
            # lists, not np.array_equal (this runs every tick): the same answer for 3 floats
            if not self._home_set or core.home_m.tolist() != self.telemetry.home_position_m.tolist():
                self.telemetry.set_home(core.home_m, core.home_yaw_rad)
                self._home_set = True
        elif not self._home_set and core.mode is Mode.ON_GROUND:
            st = core.estimator.estimate(t_s)
            self.telemetry.set_home(st.position_m, 0.0)
            self._home_set = True

    def _home_alt_amsl_m(self) -> float:
        return self.origin.alt_m + float(self.telemetry.home_position_m[2])

    # -- failsafes ------------------------------------------------------------------------------
    def _on_heartbeat(self, msg, wall_s: float, t_s: float) -> None:
        if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            if self._gcs_stage and self.gcs_link.heard:
                self._announce("info", f"ground station heartbeat back after "
                                       f"{self.gcs_link.silence_s(t_s, wall_s):.1f} s")
            self.gcs_heartbeat_wall_s = wall_s
            self.gcs_link.hear(t_s, wall_s)
            self._gcs_stage = 0

    def _announce(self, severity: str, text: str) -> None:
        self.core.announce(severity, text)

    def _gcs_failsafe(self, t_s: float, wall_s: float) -> None:
        """Ground station heartbeat lost, as NAV_DLL_ACT says (0, the default: nothing, as PX4 and
        ArduPilot ship it — a CLI whose every command is its own process leaves gaps between
        them; docs/mavlink.md "Failsafes"): 1 hold after COM_DL_LOSS_T, then land after
        TDM_DL_LAND_T; 2 return, 3 land, at COM_DL_LOSS_T (wall-clock seconds; < 0 disables a
        stage). Every vehicle the same way, a follower included. Only in the air, and only once
        a GCS was heard."""
        action = int(self.params.get("NAV_DLL_ACT")) if "NAV_DLL_ACT" in self.params else 1
        if self.gcs_heartbeat_wall_s is None or action == 0:
            return
        silent = self.gcs_link.silence_s(t_s, wall_s)     # on both clocks: liveness.py
        core = self.core
        airborne = core.mode in (Mode.TAKEOFF, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD, Mode.HOLDING,
                                 Mode.RETURNING, Mode.FOLLOWING)
        hold_s, land_s = self.params.get("COM_DL_LOSS_T"), self.params.get("TDM_DL_LAND_T")
        if action in (2, 3):
            if self._gcs_stage < 2 and hold_s >= 0 and silent > hold_s and airborne:
                self._gcs_stage = 2
                if action == 2 and core.mode is not Mode.RETURNING:
                    core.return_home(t_s)
                    self._announce("critical", f"ground station lost ({silent:.1f} s): returning")
                elif action == 3:
                    core.land(t_s, f"ground station lost ({silent:.1f} s): landing", "critical")
            return
        if self._gcs_stage < 2 and land_s >= 0 and silent > land_s and (airborne or core.mode is Mode.LANDING):
            self._gcs_stage = 2
            if core.mode is not Mode.LANDING:
                core.land(t_s, f"ground station lost ({silent:.1f} s): landing", "critical")
        elif self._gcs_stage < 1 and hold_s >= 0 and silent > hold_s and airborne:
            self._gcs_stage = 1
            if core.mode is Mode.HOLDING:
                n = len(core.events)
                core.hold(t_s, f"ground station lost ({silent:.1f} s): holding", "critical")   # ends a wait to rejoin
                if len(core.events) == n:
                    self._announce("critical", f"ground station lost ({silent:.1f} s): holding")
            else:
                core.hold(t_s, f"ground station lost ({silent:.1f} s): holding", "critical")

    # -- signing --------------------------------------------------------------------------------
    def signing_refused(self, link_id: int, msg_ids, wall_s: float) -> list:
        """The endpoint refused these messages for their signature: count them; a STATUSTEXT on
        that link at most every REFUSAL_TEXT_PERIOD_S (a flood of forgeries is no flood of text)."""
        msg_ids = list(msg_ids)
        if not msg_ids:
            return []
        self.signing_rejected += len(msg_ids)
        names = []
        for msg_id in msg_ids:
            cls = M.mavlink_map.get(msg_id)
            name = cls.msgname if cls is not None else str(msg_id)
            self.signing_rejected_by_type[name] = self.signing_rejected_by_type.get(name, 0) + 1
            names.append(name)
        last = self._refusal_text_wall_s
        if last is not None and wall_s - last < REFUSAL_TEXT_PERIOD_S:
            return []
        self._refusal_text_wall_s = wall_s
        return [(link_id, self.telemetry.statustext(
            M.MAV_SEVERITY_WARNING, f"unsigned {names[-1]} refused: signing required"))]

    def _sign_rej(self, t_s: float, wall_s: float) -> list:
        if not self.signed_links:
            return []
        if self._sign_rej_wall_s is not None and wall_s - self._sign_rej_wall_s < 1.0:
            return []
        self._sign_rej_wall_s = wall_s
        msg = M.MAVLink_named_value_int_message(self.telemetry.time_boot_ms(t_s), SIGN_REJ_NAME,
                                                min(self.signing_rejected, 2 ** 31 - 1))
        return [(i, msg) for i in self.links if i not in self._team_links]

    def _on_setup_signing(self, msg, link_id: int) -> list:
        """SETUP_SIGNING: signed with the current key, or on a serial link; never unsigned over
        UDP (MAVLink signing guide: keys are set up over a secure link)."""
        if msg.target_system != self.sysid:
            return []
        why = None
        if not (msg.get_signed() or link_id in self.serial_links):
            why = "SETUP_SIGNING refused: unsigned, not serial"
        elif self.on_setup_signing is None:
            why = "SETUP_SIGNING refused: no --signing-key file"
        else:
            from onboard.links.mavlink.signing import SigningError, SigningKey
            raw = bytes(msg.secret_key)
            try:
                why = self.on_setup_signing(None if not any(raw) else SigningKey(raw),
                                            int(msg.initial_timestamp))
            except SigningError as exc:
                why = f"SETUP_SIGNING failed: {exc.reason}"
        if why is not None:
            self.signing_rejected_by_type["SETUP_SIGNING"] = self.signing_rejected_by_type.get("SETUP_SIGNING", 0) + 1
            return [self.telemetry.statustext(M.MAV_SEVERITY_WARNING, why)]
        return [self.telemetry.statustext(M.MAV_SEVERITY_NOTICE, "signing key replaced")]
    # -- the others' status (team safety) ---------------------------------------------------------
    def _status_on_change(self) -> None:
        """HEARTBEAT and EXTENDED_SYS_STATE at once on the team links when what they say changes."""
        now = (self.px4_mode, self.core.armed, self.system_status(), self.landed_state())
        if now == self._status_sent:
            return
        self._status_sent = now
        for link in self.links.values():
            if link.team:
                link.scheduler.request_once(ID["HEARTBEAT"])
                link.scheduler.request_once(ID["EXTENDED_SYS_STATE"])

    def _on_vehicle_status(self, msg, t_s: float) -> None:
        """Another vehicle's HEARTBEAT or EXTENDED_SYS_STATE: what it says it is doing goes to its
        tracker (a follower holds while its leader lands, onboard/flight.py)."""
        sysid = msg.get_srcSystem()
        if sysid == self.sysid or msg.get_srcComponent() != 1:
            return
        if msg.get_type() == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            fields = self._others.setdefault(sysid, {})
            fields.update(armed=bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
                          custom_mode=int(msg.custom_mode), system_status=int(msg.system_status))
        else:
            if sysid not in self._others:
                return                            # a vehicle's status starts with its heartbeat
            self._others[sysid]["landed_state"] = int(msg.landed_state)
        self._team().receive_activity(sysid, vehicle_activity(**self._others[sysid]), t_s)

    # -- offboard -------------------------------------------------------------------------------
    def _on_setpoint(self, msg, t_s: float, wall_s: float) -> list:
        if getattr(msg, "target_system", self.sysid) != self.sysid:
            return []
        core = self.core
        st = core.last_state if core.last_state is not None else (
            core.estimator.estimate(t_s) if core.estimator.initialised else None)
        if st is None:
            return []
        try:
            sp = decode_setpoint(msg, position_m=st.position_m,
                                 yaw_rad=float(quat.to_euler(st.quaternion)[2]),
                                 origin=self.origin, home_alt_amsl_m=self._home_alt_amsl_m())
        except SetpointError as exc:
            self.setpoints_refused += 1
            # one STATUSTEXT per burst, not one per set-point at 20 Hz
            if self.setpoints_refused == 1 or self.setpoints_refused % 50 == 0:
                return [self.telemetry.statustext(M.MAV_SEVERITY_WARNING, f"set-point refused: {exc}")]
            return []
        core.offboard_setpoint(t_s, sp)
        self.offboard_link.hear(t_s, wall_s)
        return []

    # -- commands -------------------------------------------------------------------------------
    def _register_commands(self) -> None:
        c = _RefusingRegistry(self.commands)
        c.register(M.MAV_CMD_COMPONENT_ARM_DISARM, self._cmd_arm)
        c.register(M.MAV_CMD_NAV_TAKEOFF, self._cmd_takeoff)
        c.register(M.MAV_CMD_NAV_LAND, self._cmd(lambda t, p: self.core.land(t)))
        c.register(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, self._cmd(lambda t, p: self.core.return_home(t)))
        c.register(M.MAV_CMD_DO_SET_MODE, self._cmd_set_mode)
        c.register(M.MAV_CMD_MISSION_START, self._cmd_mission_start)
        c.register(M.MAV_CMD_DO_REPOSITION, self._cmd_reposition)
        c.register(M.MAV_CMD_DO_CHANGE_SPEED, self._cmd_change_speed)
        c.register(M.MAV_CMD_DO_SET_HOME, self._cmd_set_home)
        c.register(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, self._cmd_capabilities)
        c.register(MAV_CMD_TDM_FLY_PATH, self._cmd_fly_path)

    def _cmd(self, action):
        """A handler for a command that only calls the core (its refusal: `_refusing`)."""
        def handler(params, ctx) -> CommandResult:
            action(ctx.t_s, params)
            return _ok()
        return handler

    def _cmd_arm(self, params, ctx) -> CommandResult:
        p1, p2 = params[0], params[1]
        force = p2 == FORCE_MAGIC
        if p1 == 1.0:
            if not self.core.armed:
                if self.core.pending_gains and self.core.armable(ctx.t_s) is None:
                    self._apply_gains()
                self.core.arm(ctx.t_s)
        elif p1 == 0.0:
            self.core.disarm(ctx.t_s, force=force)
        else:
            return _denied(f"arm: param1 must be 0 or 1 (got {p1:g})")
        return _ok()

    def _cmd_takeoff(self, params, ctx) -> CommandResult:
        # PX4 (Navigator takeoff.cpp): param7 is the altitude AMSL; NaN, or below home +
        # MIS_TAKEOFF_ALT (MAVProxy's `takeoff 2` means 2 m AMSL), takes off to home +
        # MIS_TAKEOFF_ALT and says "Using minimum takeoff altitude" — critical when the asked
        # altitude was more than 0.1 m below that, info otherwise. Above 20 m: refused (a room).
        alt_amsl = params[6]
        minimum = float(self.core.settings.takeoff_altitude_m)
        rel, text = None, None
        if math.isfinite(alt_amsl):
            rel = alt_amsl - self._home_alt_amsl_m()
            if rel > 20.0:
                return _denied(f"take-off alt {alt_amsl:.1f} m AMSL is {rel:.1f} m above home")
            if rel < minimum:
                if rel < minimum - 0.1:
                    text = ("critical", f"Using minimum takeoff altitude: {minimum:.2f} m")
                rel = minimum
        else:
            text = ("info", f"Using minimum takeoff altitude: {minimum:.2f} m")
        self.core.takeoff(ctx.t_s, rel)
        if text is not None:
            self._announce(*text)
        return _ok()

    def _cmd_set_mode(self, params, ctx) -> CommandResult:
        base = params[0]
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _denied("DO_SET_MODE needs the custom-mode flag (PX4 modes)")
        try:
            mode = px4_modes.from_main_sub(params[1], 0 if math.isnan(params[2]) else params[2])
        except ModeError as exc:
            return _denied(exc.reason)
        return self._set_px4_mode(ctx.t_s, mode)

    def _set_px4_mode(self, t_s: float, mode: PX4Mode) -> CommandResult:
        core = self.core
        try:
            # FLYING (a named path) shows as AUTO.MISSION too: asking for AUTO.MISSION then
            # means "fly the uploaded mission" (MAVSDK's start_mission), not "stay"
            if mode is self.px4_mode and not (mode is PX4Mode.AUTO_MISSION and core.mode is Mode.FLYING) \
                    and not (mode is PX4Mode.AUTO_LOITER and core.waiting_for_leader):
                # (Hold asked of a follower holding for its leader: stay, do not rejoin — core.hold)
                return _ok()
            if mode is PX4Mode.AUTO_LOITER:
                core.hold(t_s)
            elif mode is PX4Mode.AUTO_RTL:
                core.return_home(t_s)
            elif mode is PX4Mode.AUTO_LAND:
                core.land(t_s)
            elif mode is PX4Mode.AUTO_TAKEOFF:
                core.takeoff(t_s, None)
            elif mode is PX4Mode.AUTO_MISSION:
                self._start_mission(t_s, self.missions.current)
            elif mode is PX4Mode.OFFBOARD:
                core.start_offboard(t_s)
            elif mode is PX4Mode.AUTO_FOLLOW_TARGET:
                core.follow(t_s, self._follower_guidance())
            else:
                return _denied(f"{mode.name_px4} needs a pilot's sticks; Tandem has none")
        except FlightCommandError as exc:
            return _refused(exc)
        return _ok()

    def _cmd_mission_start(self, params, ctx) -> CommandResult:
        first = params[0]
        # p1 = first item (PX4); NaN or negative: the current item
        seq = int(first) if math.isfinite(first) and first >= 0 else self.missions.current
        self._start_mission(ctx.t_s, seq)
        return _ok()

    def _start_mission(self, t_s: float, first_seq: int) -> None:
        items = self.missions.items
        if not items:
            raise FlightCommandError("mission refused: no mission uploaded")
        steps = [self._mission_step(it) for it in items]
        self.core.start_mission(t_s, steps, first=min(max(int(first_seq), 0), len(steps) - 1))
        self._mission_version_flown = self.missions.version

    def _mission_step(self, it) -> MissionStep:
        cmd = it.command
        pos = self._item_position(it)
        yaw = None if not math.isfinite(it.param4) else frames.yaw_from_ned_rad(math.radians(it.param4))
        hold = it.param1 if math.isfinite(it.param1) else 0.0
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            radius = it.param2 if math.isfinite(it.param2) and it.param2 > 0 else None
            return MissionStep("waypoint", it.seq, pos, hold_s=hold, acceptance_radius_m=radius, yaw_rad=yaw)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return MissionStep("takeoff", it.seq, pos, yaw_rad=yaw)
        if cmd == M.MAV_CMD_NAV_LAND:
            return MissionStep("land", it.seq)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return MissionStep("rtl", it.seq)
        if cmd == M.MAV_CMD_NAV_LOITER_TIME:
            return MissionStep("loiter_time", it.seq, pos, hold_s=hold, yaw_rad=yaw)
        if cmd == M.MAV_CMD_NAV_DELAY:
            return MissionStep("delay", it.seq, hold_s=hold)
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            return MissionStep("change_speed", it.seq, speed_m_s=it.param2 if it.param2 > 0 else None)
        if cmd == M.MAV_CMD_DO_JUMP:
            return MissionStep("jump", it.seq, jump_to=self._index_of_seq(int(it.param1)),
                               repeat=10 ** 6 if it.param2 < 0 else int(it.param2))
        raise FlightCommandError(f"mission item {it.seq}: command {cmd} not supported")

    def _index_of_seq(self, seq: int) -> int:
        for i, it in enumerate(self.missions.items):
            if it.seq == seq:
                return i
        return seq

    def _item_position(self, it) -> np.ndarray | None:
        f = it.frame
        if f in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            return self.origin.to_local(it.x * 1e-7, it.y * 1e-7, it.z)
        if f in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return self.origin.to_local(it.x * 1e-7, it.y * 1e-7, self._home_alt_amsl_m() + it.z)
        if f == M.MAV_FRAME_LOCAL_NED:
            return frames.position_from_ned_m([it.x * 1e-4, it.y * 1e-4, it.z])
        return None

    def _cmd_reposition(self, params, ctx) -> CommandResult:
        speed, flags, _, yaw_deg, lat, lon, alt = params
        st = self.core.estimator.estimate(ctx.t_s)
        here = self.origin.to_global(st.position_m)
        lat = lat if math.isfinite(lat) else here[0] * 1e-7
        lon = lon if math.isfinite(lon) else here[1] * 1e-7
        alt = alt if math.isfinite(alt) else here[2] * 1e-3
        try:
            target = self.origin.to_local(lat, lon, alt)
        except FrameError as exc:
            return _denied(f"reposition: {exc}")
        if np.linalg.norm(target - st.position_m) > 100.0:
            return _denied("reposition: target more than 100 m away")
        yaw = None if not math.isfinite(yaw_deg) else frames.yaw_from_ned_rad(math.radians(yaw_deg))
        self.core.goto(ctx.t_s, target, yaw, speed if math.isfinite(speed) and speed > 0 else None)
        return _ok()

    def _cmd_change_speed(self, params, ctx) -> CommandResult:
        speed = params[1]
        if not math.isfinite(speed) or speed == -1:
            return _ok()
        if not 0.05 <= speed <= 2.0:
            return _denied(f"speed {speed:g} m/s outside 0.05..2")
        self.core.set_speed(speed)
        return _ok()

    def _cmd_set_home(self, params, ctx) -> CommandResult:
        core = self.core
        if params[0] == 1.0:
            home = core.estimator.estimate(ctx.t_s).position_m.copy()
        else:
            lat, lon, alt = params[4], params[5], params[6]
            if not all(math.isfinite(v) for v in (lat, lon, alt)):
                return _denied("set home: lat, lon and alt needed")
            try:
                home = self.origin.to_local(lat, lon, alt)
            except FrameError as exc:
                return _denied(f"set home: {exc}")
            if np.linalg.norm(home) > 1000.0:
                return _denied("set home: more than 1 km from the origin")
        if core.home_m is not None:
            # home z is the floor landings descend to (FlightCore): a home set in the air
            # (or at a made-up altitude) moves it in x/y only, else the vehicle would take
            # the air under it for the floor and stop its motors there
            home[2] = core.home_m[2]
        core.home_m = home
        return _ok()

    def _cmd_capabilities(self, params, ctx) -> CommandResult:
        if self._link_now in self.links:
            return self.links[self._link_now].scheduler.request_once(ID["AUTOPILOT_VERSION"])
        return _ok()

    def _cmd_fly_path(self, params, ctx) -> CommandResult:
        idx = params[0]
        if math.isnan(idx):
            idx = self.params.get("TDM_PATH")
        if not float(idx).is_integer() or not 0 <= idx < len(self.paths):
            return _denied(f"no path {idx:g} (0..{len(self.paths) - 1})")
        name = self.paths[int(idx)]
        path = self.path_factory(name)
        lands = float(path.reference(path.duration_s).position_m[2]) <= 0.02
        self.core.fly_path(ctx.t_s, path, land_at_end=lands)
        return _ok()

    def _request_message(self, msg_id: int, params: tuple) -> CommandResult:
        if self._link_now not in self.links:
            return _denied("no link")
        return self.links[self._link_now].scheduler.request_message(msg_id, params)

    def _set_interval(self, msg_id: int, interval_us: int) -> CommandResult:
        if self._link_now not in self.links:
            return _denied("no link")
        return self.links[self._link_now].scheduler.set_interval(msg_id, interval_us)

    def _statustext_for(self, res: CommandResult) -> list:
        if res.result == M.MAV_RESULT_ACCEPTED:
            return []
        return [self.telemetry.statustext(M.MAV_SEVERITY_WARNING, res.reason)]

    # -- parameters -----------------------------------------------------------------------------
    _SETTING_OF = {
        "MIS_TAKEOFF_ALT": "takeoff_altitude_m", "RTL_RETURN_ALT": "return_altitude_m",
        "MPC_XY_CRUISE": "cruise_speed_m_s", "MPC_Z_VEL_MAX_UP": "vertical_speed_m_s",
        "MPC_LAND_SPEED": "landing_speed_m_s", "NAV_ACC_RAD": "acceptance_radius_m",
        "COM_OF_LOSS_T": "offboard_loss_s", "COM_DISARM_PRFLT": "disarm_preflight_s",
        "TDM_MOCAP_TO_S": "mocap_timeout_s", "TDM_LINK_TO_S": "link_timeout_s",
        "TDM_FOL_MIN_ALT": "min_altitude_m", "TDM_FOL_LDG_ACT": "leader_landing_action",
        "COM_DISARM_LAND": "disarm_land_s",
    }

    def _apply_settings(self) -> None:
        values = {field: float(self.params.get(name)) for name, field in self._SETTING_OF.items()
                  if name in self.params}
        if "leader_landing_action" in values:
            values["leader_landing_action"] = int(values["leader_landing_action"])
        self.core.settings = dataclasses.replace(self.core.settings, **values)

    # -- formation --------------------------------------------------------------------------------
    def _team(self):
        """The other vehicles heard (ODOMETRY on any link), created with the TDM_FOL_TO_S and
        TDM_SEP_MIN parameters; the flight core guards every reference against them."""
        from onboard.guidance.follower import Team, TrackerSettings
        if self.core.team is None:
            self.core.team = Team(self.sysid, TrackerSettings(timeout_s=float(self.params.get("TDM_FOL_TO_S"))),
                                  float(self.params.get("TDM_SEP_MIN")))
        return self.core.team

    def follower_guidance(self):
        """The FollowerGuidance of the TDM_FOL_* parameters (FlightCommandError without a leader)."""
        return self._follower_guidance()

    def _follower_guidance(self):
        from onboard.guidance.follower import FollowerGuidance
        from onboard.guidance.formation import FormationGeometry
        leader = int(self.params.get("TDM_FOL_LEAD"))
        if leader == 0:
            raise FlightCommandError("follow refused: no leader (set TDM_FOL_LEAD)")
        geometry = FormationGeometry(float(self.params.get("TDM_FOL_D")), math.radians(self.params.get("TDM_FOL_RHO")),
                                     math.radians(self.params.get("TDM_FOL_SIG")))
        head = int(self.params.get("TDM_FOL_HEAD"))     # 0: the vehicle followed (star)
        return FollowerGuidance(self._team(), leader, geometry, head_id=head or None)

    def _on_odometry(self, msg, t_s: float, wall_s: float) -> None:
        """Another vehicle's state: stamped with its wall clock (leader_link.py), aged on ours and
        placed on our control clock (which runs time_scale times the wall clock)."""
        if msg.get_srcSystem() == self.sysid:
            return
        try:
            state = leader_state_from_message(msg, msg.get_srcSystem())
        except ValueError:
            self.team_states_bad += 1
            return
        age_wall = wall_s - state.t_source_s
        state.t_source_s = t_s - age_wall * self.time_scale     # a fresh object: re-stamped in place
        self._team().receive(state, t_s)

    def _on_position_target(self, msg, t_s: float) -> None:
        """Another vehicle's reference: its planned acceleration is the feed-forward a follower
        uses instead of differencing that vehicle's velocities (docs/formation.md §2.1)."""
        if msg.get_srcSystem() == self.sysid:
            return
        acc = planned_acceleration_from_message(msg)
        if acc is None:
            self.team_states_bad += 1
            return
        self._team().receive_planned_acceleration(msg.get_srcSystem(), acc, t_s)

    def _odometry(self, state, t_s: float):
        """This vehicle's state for the others, stamped with the wall clock of the estimate."""
        if state is None:
            return None
        wall = self._wall_now - (t_s - state.t_s) / self.time_scale
        return leader_state_message(wall, state.position_m, state.velocity_m_s, state.quaternion,
                                    state.angular_velocity_rad_s)

    def _check_param(self, table, name: str, value) -> str | None:
        """State-dependent refusals: a controller switch the flight core would not take now."""
        if name == "TDM_CMD_MODE":
            from onboard.control.attitude_mode import COMMAND_MODES
            return self.core.command_mode_refusal(COMMAND_MODES[int(value)],
                                                  allow_in_air=table.get("TDM_CTRL_AIRSW") == 1)
        if name != "TDM_CTRL":
            return None
        from onboard.control import make_controller
        candidate = FLIGHT_CONTROLLERS[int(value)]
        if candidate == self.core.controller.name:
            self._next_controller = None
            return None
        try:
            new = make_controller(candidate, self.core.airframe)
        except (ValueError, KeyError, ConfigError) as exc:
            return f"{candidate}: {exc}"
        why = self.core.controller_switch_refusal(new, allow_in_air=table.get("TDM_CTRL_AIRSW") == 1)
        if why is not None:
            return why
        self._next_controller = new
        return None

    def _on_param(self, name: str, old, new) -> None:
        if name in ("TDM_FOL_TO_S", "TDM_SEP_MIN") and self.core.team is not None:
            self.core.team.configure(self.params.get("TDM_FOL_TO_S"), self.params.get("TDM_SEP_MIN"))
        if name == "TDM_CMD_MODE":
            from onboard.control.attitude_mode import COMMAND_MODES
            self.core.switch_command_mode(COMMAND_MODES[int(new)], allow_in_air=self.params.get("TDM_CTRL_AIRSW") == 1)
        if name == "TDM_CTRL" and self._next_controller is not None:
            ctrl, self._next_controller = self._next_controller, None
            self.core.switch_controller(ctrl, allow_in_air=self.params.get("TDM_CTRL_AIRSW") == 1)
        elif name in self._SETTING_OF:
            self._apply_settings()
        elif name.startswith("HINF_"):
            if self.core.armed:
                self.core.pending_gains = True
                self._announce("info", f"{name} takes effect at the next arming")
            else:
                self._apply_gains()

    _GAIN_OF = {"HINF_KQ_XY": ("k_q", (0, 1)), "HINF_KQ_Z": ("k_q", (2,)),
                "HINF_KW_XY": ("k_omega", (0, 1)), "HINF_KW_Z": ("k_omega", (2,)),
                "HINF_KP_XY": ("k_p", (0, 1)), "HINF_KP_Z": ("k_p", (2,)),
                "HINF_KV_XY": ("k_v", (0, 1)), "HINF_KV_Z": ("k_v", (2,))}

    def _apply_gains(self) -> None:
        """Rebuild the H∞ laws from the HINF_* parameters (on the floor only: a new law
        object starts with a cleared z integral)."""
        core = self.core
        gains = getattr(core.controller, "gains", None)
        if gains is None or not hasattr(gains, "k_q"):
            return
        values = {name: self.params.get(name) for name in self._GAIN_OF if name in self.params}
        values["HINF_KI_Z"] = self.params.get("HINF_KI_Z")
        values["HINF_TILT_MAX"] = self.params.get("HINF_TILT_MAX")
        new = hinf_gains_from_params(gains, values)
        core.controller = type(core.controller)(core.airframe, new)
        if core.descent_controller is not None:
            core.descent_controller = type(core.descent_controller)(core.airframe, new)
        core.pending_gains = False



def hinf_gains_from_params(gains, values: dict):
    """The H∞ gain record `gains` with the HINF_* parameters in `values` ({name: value}) put
    in; the others kept. The autopilot's parameters and replay's --param share it."""
    vec = {k: np.array(getattr(gains, k), float) for k in ("k_q", "k_omega", "k_p", "k_v")}
    for name, (field, idx) in MavlinkAutopilot._GAIN_OF.items():
        if name in values:
            for i in idx:
                vec[field][i] = values[name]
    if "HINF_KI_Z" in values:
        vec["k_iz"] = float(values["HINF_KI_Z"])
    if "HINF_TILT_MAX" in values:
        vec["max_tilt_rad"] = math.radians(values["HINF_TILT_MAX"])
    return dataclasses.replace(gains, **vec)

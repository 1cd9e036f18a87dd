"""The onboard flight logic: modes, guidance, control and failsafes — no I/O, no clock.

`FlightCore.step(t_s)` is called at the control rate by a thin wrapper (the `onboard`
process, or the in-process simulator) that feeds it decoded telemetry and mocap frames
through the estimator and carries its actions to the vehicle link. The same object flies
in both, which is what makes the in-process and `--processes` runs comparable. A pilot
(the MAVLink autopilot, onboard/links/mavlink/autopilot.py) drives it through the command
methods `arm`, `disarm`, `takeoff`, `hold`, `land`, `return_home`, `fly_path`,
`start_mission` and `start_offboard`; each either accepts or raises `FlightCommandError`
with the reason, and changes nothing when it refuses.

Modes (docs/modes.md has the full transition table)::

    WAITING ─telemetry+mocap─▶ ON_GROUND ─arm─▶ STARTING ─motors run─▶ ARMED ─takeoff─▶ TAKEOFF ─▶ HOLDING
    HOLDING ◀─hold─ FLYING (a named path) · MISSION · OFFBOARD · RETURNING · LANDING
    LANDING / RETURNING ─on the floor─▶ LANDED (motors stopped, disarmed) ─motors stopped─▶ ON_GROUND
    any airborne mode ─mocap lost─▶ MOCAP_LOST_DESCENT ─on the floor─▶ LANDED
    any mode ─vehicle link silent─▶ LINK_LOST (the vehicle's own failsafe descends it)

With `FlightSettings.auto_start` (the scenario runs of `sim_vehicle fly`) the core arms
itself as soon as it is ready and flies its path from the moment the motors run: the
sequence WAITING → STARTING → FLYING → HOLDING / LANDED of the first issue, unchanged.

Failsafe choices (documented in onboard/README.md):

* Motion capture lost (no frame for `mocap_timeout_s`): position is unknown, so hold the
  attitude level (gyro-propagated attitude), descend at `descent_speed_m_s` using the
  HLP's barometric climb rate, stop the motors on touch-down.
* Vehicle link lost (no telemetry for `link_timeout_s`): nothing sent would arrive; stop
  commanding so that the HLP's 300 ms command timeout hands the vehicle to the LLP's level
  1 m/s emergency descent, and say so. The mode is latched: a link that comes back does not
  resume the path (a pilot decides that).
* Offboard set-points lost (none for `offboard_loss_s`): hold the last position.
* Ground-station loss is the autopilot's business (it sees the heartbeats); it calls
  `hold` and `land` with its reason.
* Team safety (docs/formation.md §5): a follower whose leader lands, has landed, is disarmed
  or in a failsafe descent holds at a safe altitude (or lands, or follows a commanded landing
  down: `leader_landing_action`); references from outside (FOLLOWING, OFFBOARD, MISSION,
  HOLDING) stay above the floor + `min_altitude_m` once the vehicle was above it, except in a
  landing; on the floor in those modes with the reference at the floor the motors stop after
  `disarm_land_s`.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from onboard.control.types import Command, Reference, VehicleState
from onboard.estimation.estimator import StateEstimator
from onboard.guidance.leader_state import LeaderActivity
from onboard.guidance.paths import SegmentTrajectory
from onboard.model import quaternion as quat
from onboard.model.airframe import Airframe


class Mode(enum.Enum):
    WAITING = "waiting"                 # no telemetry or no mocap yet: not armable
    ON_GROUND = "on_ground"             # ready, motors off
    STARTING = "starting"               # motor start requested (armed, spinning up)
    ARMED = "armed"                     # motors idle on the floor, waiting for a take-off
    TAKEOFF = "takeoff"
    FLYING = "flying"                   # a named path (onboard.guidance.paths)
    MISSION = "mission"
    OFFBOARD = "offboard"
    FOLLOWING = "following"             # a follower of a formation: the tracked leader's offset set-point
    HOLDING = "holding"
    RETURNING = "returning"
    LANDING = "landing"
    MOCAP_LOST_DESCENT = "mocap_lost_descent"
    LINK_LOST = "link_lost"
    LANDED = "landed"                   # down after a flight, motors stopped or stopping


AIRBORNE_MODES = (Mode.TAKEOFF, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD, Mode.FOLLOWING, Mode.HOLDING,
                  Mode.RETURNING, Mode.LANDING, Mode.MOCAP_LOST_DESCENT)
# modes in which the position controller flies a reference
GUIDED_MODES = (Mode.TAKEOFF, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD, Mode.FOLLOWING, Mode.HOLDING,
                Mode.RETURNING, Mode.LANDING)
DISARMED_MODES = (Mode.WAITING, Mode.ON_GROUND, Mode.LANDED)
# modes in which a silent vehicle link is not a failsafe (a module constant: step() asks every
# tick, and each Mode.X lookup goes through EnumType's __getattr__ hook)
LINK_UNWATCHED_MODES = (Mode.WAITING, Mode.LINK_LOST, Mode.LANDED, Mode.ON_GROUND)
# The modes step() tests every tick, as module names for the same reason: a Mode.X is an
# attribute of a class whose metaclass defines __getattr__, which Python 3.11 looks up through
# its slow generic hook (~5x a global's load).
_WAITING, _STARTING, _ARMED = Mode.WAITING, Mode.STARTING, Mode.ARMED
_MOCAP_LOST_DESCENT, _LANDED, _ON_GROUND = Mode.MOCAP_LOST_DESCENT, Mode.LANDED, Mode.ON_GROUND

# A controller switch in the air is bumpless when the new law, asked about the present state
# and reference, commands within these of the active law (≈ 10 % of hover thrust; the torque
# of a ≈ 2° attitude error under the H∞ attitude gains); the two commands are then blended
# linearly over CONTROLLER_BLEND_S so that neither the rotors nor the integrators see a step.
BUMPLESS_THRUST_N = 0.5
BUMPLESS_TORQUE_NM = 0.02
CONTROLLER_BLEND_S = 0.5
# The floor of references from outside (FlightSettings.min_altitude_m) is raised by the distance
# to stop the vehicle's sink at this deceleration: half the trackers' acceleration bound, the
# separation guard's braking allowance (onboard/guidance/follower.py GUARD_BRAKE_ACCEL_M_S2).
FLOOR_BRAKE_M_S2 = 2.5
# A command-mode switch in the air (TDM_CMD_MODE) hands the attitude loop between the law's
# torques and the LLP's controller; the thrust is the same either way. It is bumpless when
# the vehicle is at the law's desired attitude and nearly still in rotation, so neither loop
# takes over an error it must first remove.
BUMPLESS_ATTITUDE_RAD = 0.05          # ≈ 3°
BUMPLESS_RATE_RAD_S = 0.2


class FlightCommandError(Exception):
    """A pilot command the core refuses; `reason` says why (sent as STATUSTEXT).
    `temporary`: retrying later may work (MAVLink TEMPORARILY_REJECTED, else DENIED)."""

    def __init__(self, reason: str, temporary: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.temporary = temporary


@dataclasses.dataclass(frozen=True)
class FlightSettings:
    control_rate_hz: float = 50.0
    imu_period_ms: int = 10
    status_period_ms: int = 100
    link_timeout_s: float = 0.2           # telemetry silence that counts as a lost link: 20 IMU frames
    mocap_timeout_s: float = 0.25         # ~12 Vicon frames at 50 Hz
    resend_s: float = 0.5                 # subscription / motor-start retry period
    descent_speed_m_s: float = 0.5
    descent_gain_1_s: float = 4.0         # climb-rate loop of the mocap-loss descent
    landed_height_m: float = 0.08
    landed_speed_m_s: float = 0.15
    land_at_end: bool = False             # the path ends on the floor: stop motors there
    auto_start: bool = True               # arm and fly the path as soon as ready (scenario runs)
    # pilot-commanded flight (MAVLink parameters of the same meaning, onboard/links/mavlink/params.py)
    takeoff_altitude_m: float = 1.5       # MIS_TAKEOFF_ALT
    return_altitude_m: float = 1.5        # RTL_RETURN_ALT
    cruise_speed_m_s: float = 0.5         # MPC_XY_CRUISE: moves, missions, returns
    vertical_speed_m_s: float = 0.4       # MPC_Z_VEL_MAX_UP: take-off and climbs
    landing_speed_m_s: float = 0.3        # MPC_LAND_SPEED
    max_accel_m_s2: float = 0.5           # MPC_ACC_HOR
    acceptance_radius_m: float = 0.15     # NAV_ACC_RAD: a waypoint is reached within this
    offboard_loss_s: float = 1.0          # COM_OF_LOSS_T: set-point silence → hold
    offboard_fresh_s: float = 0.5         # entering OFFBOARD needs a set-point this recent (> 2 Hz)
    motor_start_timeout_s: float = 3.0    # STARTING gives up after this
    disarm_preflight_s: float = 10.0      # COM_DISARM_PRFLT: armed on the floor without a take-off
    path_start_tolerance_m: float = 0.2   # closer than this to a path's start: start it at once
    # references from outside (another vehicle, a ground station; docs/formation.md §5):
    # FOLLOWING, OFFBOARD, MISSION and HOLDING never fly a reference below the floor + this once
    # the vehicle has been above it, except in a landing (TDM_FOL_MIN_ALT; 0: no floor)
    min_altitude_m: float = 0.5
    # what a follower does while its leader lands, has landed, is disarmed or in a failsafe
    # descent (TDM_FOL_LDG_ACT): 0 hold at a safe altitude, 1 land, 2 follow the landing down
    # to a stop with motors off (a failsafe descent is held: its position is the leader's guess)
    leader_landing_action: int = 0
    # on the floor in FOLLOWING / OFFBOARD / MISSION / HOLDING with the reference at the floor
    # this long: motors stopped (PX4's COM_DISARM_LAND; < 0 never) — never armed on the floor
    # pushing against it
    disarm_land_s: float = 2.0
    # what the onboard sends the HLP (onboard.control.attitude_mode, TDM_CMD_MODE):
    # "thrust-torque" (CONTROL_THRUST_TORQUE, the thesis' architecture) or "attitude"
    # (CONTROL_LL to the LLP's own attitude controller, the stock ETH firmware's packet)
    command_mode: str = "thrust-torque"


@dataclasses.dataclass(slots=True)
class Telemetry:
    """What the HLP reports, in SI (decoded by the link layer)."""
    motors_running: bool = False
    height_m: float | None = None
    climb_rate_m_s: float | None = None
    attitude_quaternion: np.ndarray | None = None  # the LLP's own fusion
    battery_v: float | None = None


@dataclasses.dataclass(slots=True)
class Action:
    """One thing to send to the vehicle. kind: 'control', 'motors', 'subscribe'."""
    kind: str
    command: Command | None = None
    start: bool | None = None


@dataclasses.dataclass(slots=True)
class Event:
    t_s: float
    severity: str        # "info", "warning", "critical"
    text: str


@dataclasses.dataclass(frozen=True)
class MissionStep:
    """One mission item in Tandem's terms (the autopilot converts MAVLink items).

    kind: "waypoint" (fly to `position_m`, stay `hold_s`), "takeoff" (climb to
    `position_m[2]` above the current point), "land", "rtl", "loiter_time" (stay
    `hold_s` at `position_m`, or here when None), "delay" (stay `hold_s`),
    "change_speed" (`speed_m_s`), "jump" (to `jump_to` index, `repeat` more times).
    `seq` is the MAVLink sequence number reported in MISSION_CURRENT / ITEM_REACHED.
    """
    kind: str
    seq: int
    position_m: np.ndarray | None = None
    hold_s: float = 0.0
    acceptance_radius_m: float | None = None
    yaw_rad: float | None = None
    speed_m_s: float | None = None
    jump_to: int = 0
    repeat: int = 0


class _Move:
    """A rest-to-rest trajectory started at `t0_s`, flown at a fixed yaw."""

    def __init__(self, trajectory: SegmentTrajectory, t0_s: float, yaw_rad: float):
        self.trajectory, self.t0_s, self.yaw_rad = trajectory, t0_s, yaw_rad

    def reference(self, t_s: float) -> Reference:
        ref = self.trajectory.reference(t_s - self.t0_s)
        return _with_yaw(ref, self.yaw_rad)

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.trajectory.duration_s

    @property
    def end_m(self) -> np.ndarray:
        return self.trajectory.reference(self.trajectory.duration_s).position_m


def _with_yaw(ref: Reference, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> Reference:
    ref.yaw_rad, ref.yaw_rate_rad_s = float(yaw_rad), float(yaw_rate_rad_s)
    ref.quaternion = quat.from_euler(0.0, 0.0, yaw_rad)
    ref.angular_velocity_rad_s = np.array([0.0, 0.0, yaw_rate_rad_s])
    return ref


class FlightCore:
    def __init__(self, airframe: Airframe, controller, path, estimator: StateEstimator,
                 settings: FlightSettings = FlightSettings(), descent_controller=None, team=None,
                 follower=None):
        """`descent_controller` is an attitude law used level-only in the mocap-loss descent
        (its thrust is replaced by the climb-rate loop) and for offboard attitude
        set-points; without one the torque is zero. `team` (onboard.guidance.follower.Team):
        the other vehicles heard; every reference flown is kept clear of them. `follower`
        (FollowerGuidance): this vehicle follows a leader — a scenario run flies FOLLOWING
        instead of its path."""
        self.airframe = airframe
        self.controller = controller
        self.descent_controller = descent_controller
        self.path = path
        self.path_offset_m = np.zeros(3)
        self.estimator = estimator
        self.settings = settings
        self.mode = Mode.WAITING
        self.telemetry = Telemetry()
        self.events: list[Event] = []
        self.path_t0_s: float | None = None
        self.t_last_telemetry: float | None = None
        self.home_m: np.ndarray | None = None
        self.home_yaw_rad = 0.0
        self.mission: tuple[MissionStep, ...] = ()
        self.mission_index = 0                   # index into `mission` of the current step
        self.mission_reached: list[int] = []     # seqs reached since the autopilot last looked
        self.mission_finished = False
        self._t_last_resend = -np.inf          # subscription retries
        self._t_last_motor_cmd = -np.inf       # motor start/stop retries (their own timer)
        self._t_mode = 0.0
        self._move: _Move | None = None         # TAKEOFF, transit, mission legs, RETURNING
        self._hold_m: np.ndarray | None = None
        self._hold_yaw = 0.0
        self._after_start: str | None = None    # what STARTING leads to: "takeoff", "path", "mission"
        self._takeoff_altitude_m = settings.takeoff_altitude_m
        self._transit = False                   # FLYING: still moving to the path's start
        self._landing_phase = False             # RETURNING: descending over home
        self._step_t0 = 0.0                     # MISSION: when the current step began
        self._step_arrived: float | None = None
        self._jumps_left: dict[int, int] = {}
        self._speed_m_s = settings.cruise_speed_m_s
        self._offboard = None                   # the latest offboard set-point
        self._t_offboard: float | None = None
        # Who sends the set-points may judge their silence (MAVLink: a wall-paced client, on
        # both clocks — onboard/links/mavlink/liveness.py); None: on the control clock
        self.offboard_silence = None            # callable(t_s) -> s
        self._offboard_ref: Reference | None = None
        self._t_last_step: float | None = None
        self._t_previous_step: float | None = None   # the step before it (_step_dt_s)
        self._implicit_takeoff = False          # MISSION: climbing before the first item
        self._settling = False                  # HOLDING at the end of a ground path: land there
        self.pending_gains = False              # new gains wait for the next arming
        self.command_mode = settings.command_mode   # "thrust-torque" or "attitude" (switch_command_mode)
        self._blend_from = None                 # (previous controller, switch time): bumpless blend
        self.team = team
        self.follower = follower
        self._rejoin_follow = False             # HOLDING because the leader fell silent: follow again when back
        self._following_landing = False         # FOLLOWING the leader's landing down (leader_landing_action 2)
        self._cleared_min_alt = False           # above floor + min_altitude_m since the arming: the floor applies
        self._t_on_floor: float | None = None   # since when on the floor with the reference at the floor
        self.last_command: Command | None = None
        self.last_reference: Reference | None = None
        # the reference guidance planned in the last control step, before the separation guard
        # and the avoidance (§3.2): the source of the broadcast planned acceleration
        self.planned_reference: Reference | None = None
        self.last_state: VehicleState | None = None

    # -- inputs from the link layer ----------------------------------------------------
    def on_telemetry(self, t_s: float) -> None:
        """Any valid frame from the vehicle: the link is alive."""
        self.t_last_telemetry = t_s

    # -- what the autopilot reports ------------------------------------------------------
    @property
    def armed(self) -> bool:
        if self.mode is Mode.LINK_LOST:
            return self.telemetry.motors_running
        return self.mode not in DISARMED_MODES

    def armable(self, t_s: float) -> str | None:
        """None when `arm` would be accepted now, else the reason it would not."""
        if self.mode is Mode.WAITING:
            return "no telemetry or no mocap yet"
        if self.mode is Mode.LINK_LOST:
            return "vehicle link lost"
        if self.mode not in (Mode.ON_GROUND, Mode.LANDED):
            return "already armed"
        if self.telemetry.motors_running:
            return "motors still stopping"
        if self.estimator.mocap_age_s(t_s) > self.settings.mocap_timeout_s:
            return "no mocap"
        if self.t_last_telemetry is None or t_s - self.t_last_telemetry > self.settings.link_timeout_s:
            return "no telemetry"
        return None

    @property
    def waiting_for_leader(self) -> bool:
        """HOLDING because the leader fell silent or stopped flying: it rejoins when the leader flies."""
        return self.mode is Mode.HOLDING and self._rejoin_follow

    @property
    def in_landing(self) -> bool:
        return self.mode in (Mode.LANDING, Mode.MOCAP_LOST_DESCENT) or \
            (self.mode is Mode.RETURNING and self._landing_phase) or \
            (self.mode is Mode.FOLLOWING and self._following_landing)

    # -- pilot commands --------------------------------------------------------------------
    def arm(self, t_s: float) -> None:
        why = self.armable(t_s)
        if why is not None:
            raise FlightCommandError(f"arming refused: {why}", temporary=self.mode is Mode.WAITING)
        self._arm(t_s)

    def _arm(self, t_s: float, quiet: bool = False) -> None:
        state = self.estimator.estimate(t_s)
        self.home_m = state.position_m.copy()
        if self.telemetry.motors_running:
            self.home_m[2] = 0.0                 # an airborne start: the floor is the world's z = 0
        self.home_yaw_rad = float(quat.to_euler(state.quaternion)[2])
        self._after_start = None
        self._t_last_motor_cmd = -np.inf
        self._cleared_min_alt = False
        self._set_mode(t_s, Mode.STARTING, "info", None if quiet else "arming: starting the motors")

    def disarm(self, t_s: float, force: bool = False) -> None:
        if self.mode in DISARMED_MODES:
            return
        if self.mode in AIRBORNE_MODES and not force:
            raise FlightCommandError("disarming refused: in the air (land first, or force)")
        airborne = self.mode in AIRBORNE_MODES
        self._stop_motors(t_s, "forced disarm in the air: motors stopped" if airborne else "disarmed: motors stopped",
                          "critical" if airborne else "info", sent=False)

    def takeoff(self, t_s: float, altitude_m: float | None = None) -> None:
        alt = self.settings.takeoff_altitude_m if altitude_m is None or not math.isfinite(altitude_m) else altitude_m
        if not 0.2 <= alt <= 20.0:
            raise FlightCommandError(f"take-off altitude {alt:g} m outside 0.2..20 m")
        if self.mode is Mode.STARTING:
            self._after_start, self._takeoff_altitude_m = "takeoff", alt
            return
        if self.mode is Mode.ARMED or (self.mode is Mode.OFFBOARD and self._on_floor(t_s)):
            self._start_takeoff(t_s, alt)
            return
        if self.mode in (Mode.ON_GROUND, Mode.LANDED, Mode.WAITING):
            raise FlightCommandError("take-off refused: not armed")
        if self.mode is Mode.TAKEOFF:
            return                               # a repeat
        raise FlightCommandError(f"take-off refused: already flying ({self.mode.value})")

    def hold(self, t_s: float, reason: str | None = None, severity: str = "info") -> None:
        if self.mode in (Mode.WAITING, Mode.ON_GROUND, Mode.LANDED, Mode.ARMED, Mode.STARTING):
            return                                 # on the floor: nothing to hold
        if self.mode in (Mode.MOCAP_LOST_DESCENT, Mode.LINK_LOST):
            raise FlightCommandError(f"hold refused: failsafe {self.mode.value} in progress")
        if self.mode is Mode.HOLDING:
            if self._rejoin_follow:
                # a follower waiting for its leader: a pilot's (or a failsafe's) hold ends the wait
                self._rejoin_follow = False
                self.events.append(Event(t_s, severity, reason or "holding position"))
            return
        self._start_hold(t_s, reason or "holding position", severity)

    def follow(self, t_s: float, follower) -> None:
        """FOLLOWING behind `follower.leader_id` (a FollowerGuidance; PX4 AUTO.FOLLOW_TARGET).
        From the air only, and only while the leader's state arrives; a leader that falls silent
        later makes it hold and rejoin (the tracker's timeout)."""
        if self.mode not in (Mode.HOLDING, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD, Mode.FOLLOWING):
            raise FlightCommandError(f"follow refused: {'take off first' if self.mode not in AIRBORNE_MODES else 'not now (' + self.mode.value + ')'}")
        if follower.leader_lost(t_s):
            age = follower.leader.age_s(t_s)
            raise FlightCommandError(f"follow refused: no state from vehicle {follower.leader_id}"
                                     + (f" for {age:.1f} s" if math.isfinite(age) else ""), temporary=True)
        stopping = follower.leader_stopping()
        if stopping is not None:
            raise FlightCommandError(f"follow refused: vehicle {follower.leader_id} is {stopping.value}",
                                     temporary=True)
        self.follower = follower
        self._rejoin_follow = False
        self._move = None
        self._set_mode(t_s, Mode.FOLLOWING, "info", f"following vehicle {follower.leader_id}")

    def land(self, t_s: float, reason: str | None = None, severity: str = "info") -> None:
        if self.mode in (Mode.WAITING, Mode.ON_GROUND, Mode.LANDED, Mode.LANDING):
            return
        if self.mode in (Mode.MOCAP_LOST_DESCENT, Mode.LINK_LOST):
            raise FlightCommandError(f"land refused: failsafe {self.mode.value} in progress")
        if self.mode in (Mode.ARMED, Mode.STARTING):
            self._stop_motors(t_s, "landing on the floor: motors stopped", sent=False)
            return
        self._start_landing(t_s, Mode.LANDING, reason or "landing", severity)

    def return_home(self, t_s: float) -> None:
        if self.mode in (Mode.MOCAP_LOST_DESCENT, Mode.LINK_LOST):
            raise FlightCommandError(f"return refused: failsafe {self.mode.value} in progress")
        if self.mode in (Mode.ON_GROUND, Mode.LANDED, Mode.ARMED, Mode.STARTING, Mode.WAITING):
            raise FlightCommandError("return refused: not flying")
        if self.mode is Mode.RETURNING:
            return
        s = self.settings
        state = self.estimator.estimate(t_s)
        start = self._reference_start(state)
        alt = self.home_m[2] + s.return_altitude_m
        traj = SegmentTrajectory("return", start, self._speed_m_s, s.max_accel_m_s2, s.vertical_speed_m_s)
        if start[2] < alt:
            traj.line_to([start[0], start[1], alt], "climb", s.vertical_speed_m_s)
        traj.line_to([self.home_m[0], self.home_m[1], max(alt, start[2])], "home")
        self._move = _Move(traj.hold(0.5), t_s, self._yaw(state))
        self._landing_phase = False
        self._set_mode(t_s, Mode.RETURNING, "info",
                       f"returning home at {max(alt, start[2]) - self.home_m[2]:.1f} m, then landing")

    def fly_path(self, t_s: float, path, land_at_end: bool) -> None:
        """Fly a named path from HOLDING or from the floor (armed or arming). Its start is
        placed over home (x, y) with its z above the home's floor; when the vehicle is not
        there, it first moves to the start at cruise speed."""
        if self.mode not in (Mode.HOLDING, Mode.ARMED, Mode.STARTING, Mode.FLYING):
            raise FlightCommandError(f"path refused: arm or hold first (mode {self.mode.value})")
        self.path = path
        self.settings = dataclasses.replace(self.settings, land_at_end=land_at_end)
        self.path_offset_m = self.home_m - np.array([path.initial_position_m[0], path.initial_position_m[1], 0.0])
        if self.mode is Mode.STARTING:
            self._after_start = "path"
            return
        self._begin_path(t_s)

    def start_mission(self, t_s: float, steps, first: int = 0) -> None:
        steps = tuple(steps)
        if not steps:
            raise FlightCommandError("mission refused: no mission items")
        if not 0 <= first < len(steps):
            raise FlightCommandError(f"mission refused: no item {first}")
        if self.mode not in (Mode.HOLDING, Mode.ARMED, Mode.STARTING, Mode.MISSION, Mode.FLYING,
                             Mode.OFFBOARD, Mode.TAKEOFF):
            raise FlightCommandError(f"mission refused: arm or fly first (mode {self.mode.value})")
        self.mission, self.mission_index = steps, first
        self.mission_finished = False
        self.mission_reached = []
        self._jumps_left = {}
        self._speed_m_s = self.settings.cruise_speed_m_s
        if self.mode is Mode.STARTING:
            self._after_start = "mission"
            return
        self._begin_mission(t_s)

    def goto(self, t_s: float, position_m, yaw_rad: float | None = None, speed_m_s: float | None = None) -> None:
        """Fly to a point and hold there (MAVLink DO_REPOSITION): HOLDING with a move."""
        if self.mode not in GUIDED_MODES or self.mode in (Mode.LANDING, Mode.TAKEOFF):
            raise FlightCommandError(f"reposition refused: not flying (mode {self.mode.value})")
        s = self.settings
        state = self.estimator.estimate(t_s)
        start = self._reference_start(state)
        traj = SegmentTrajectory("reposition", start, speed_m_s or self._speed_m_s, s.max_accel_m_s2,
                                 s.vertical_speed_m_s).line_to(position_m)
        yaw = self._yaw(state) if yaw_rad is None else yaw_rad
        self._start_hold(t_s, f"repositioning to {np.round(np.asarray(position_m, float), 2).tolist()}",
                         point=position_m, yaw=yaw)
        self._move = _Move(traj, t_s, yaw)

    def set_speed(self, speed_m_s: float) -> None:
        """Cruise speed of the next moves (MAVLink DO_CHANGE_SPEED)."""
        self._speed_m_s = float(speed_m_s)

    def announce(self, severity: str, text: str) -> None:
        """An event from outside the core (the autopilot's own failsafes)."""
        self.events.append(Event(self._t_last_step or 0.0, severity, text))

    def offboard_setpoint(self, t_s: float, target) -> None:
        """`target`: an offboard set-point with the fields position_m, velocity_m_s,
        acceleration_m_s2, yaw_rad, yaw_rate_rad_s (None = not commanded, NaN components =
        not commanded either), quaternion and thrust (normalised 0..1 of the maximum thrust)
        — onboard.links.mavlink.offboard.Setpoint."""
        self._offboard = target
        self._t_offboard = t_s

    def offboard_silence_s(self, t_s: float) -> float:
        """Since the latest offboard set-point [s] (inf: none yet)."""
        if self._t_offboard is None:
            return math.inf
        if self.offboard_silence is not None:
            return float(self.offboard_silence(t_s))
        return t_s - self._t_offboard

    def start_offboard(self, t_s: float) -> None:
        s = self.settings
        if self.mode is Mode.OFFBOARD:
            return
        if self.mode not in GUIDED_MODES and self.mode is not Mode.ARMED:
            raise FlightCommandError(f"offboard refused: arm or fly first (mode {self.mode.value})")
        # PX4's rule: a set-point younger than the stream's period at 2 Hz. One is enough —
        # MAVSDK sends its first set-point and asks for OFFBOARD within the same few ms, its
        # 20 Hz stream following; the loss timeout then holds the stream to > 1/COM_OF_LOSS_T.
        if self._t_offboard is None or self.offboard_silence_s(t_s) > s.offboard_fresh_s:
            raise FlightCommandError("offboard refused: no set-point stream (> 2 Hz) yet")
        if self.mode is Mode.ARMED:
            self.controller.reset()
        self._offboard_ref = None
        self._set_mode(t_s, Mode.OFFBOARD, "info", "offboard: following set-points")

    # -- the control step ----------------------------------------------------------------
    def step(self, t_s: float) -> list[Action]:
        s = self.settings
        actions: list[Action] = []
        link_age = np.inf if self.t_last_telemetry is None else t_s - self.t_last_telemetry
        self._t_previous_step, self._t_last_step = self._t_last_step, t_s

        if self.mode not in LINK_UNWATCHED_MODES and link_age > s.link_timeout_s:
            self._set_mode(t_s, Mode.LINK_LOST, "critical",
                           f"vehicle link lost ({link_age * 1000:.0f} ms without telemetry): "
                           "not commanding; the vehicle's own failsafe descends it")
            return actions

        if self.mode is _WAITING:
            if t_s - self._t_last_resend >= s.resend_s:
                self._t_last_resend = t_s
                actions.append(Action("subscribe"))
            if link_age <= s.link_timeout_s and self.estimator.initialised:
                self._set_mode(t_s, Mode.ON_GROUND, "info", "telemetry and mocap present")
                if s.auto_start:
                    self._arm(t_s, quiet=True)
                    self._after_start = "path"
                elif self.telemetry.motors_running:
                    state = self.estimator.estimate(t_s)
                    self.home_m = state.position_m * np.array([1.0, 1.0, 0.0])
                    self._start_hold(t_s, "found flying: holding position", "warning")
        if self.mode is _STARTING:
            if self.telemetry.motors_running:
                self._started(t_s)
            elif not s.auto_start and t_s - self._t_mode > s.motor_start_timeout_s:
                self._set_mode(t_s, Mode.ON_GROUND, "warning",
                               f"motors did not start within {s.motor_start_timeout_s:g} s: disarmed")
                self._t_last_motor_cmd = t_s
                return [Action("motors", start=False)]
            elif t_s - self._t_last_motor_cmd >= s.resend_s:
                self._t_last_motor_cmd = t_s
                actions.append(Action("motors", start=True))
                return actions
            else:
                return actions
        if self.mode is _ARMED:
            if self.estimator.mocap_age_s(t_s) > s.mocap_timeout_s:
                self._stop_motors(t_s, "mocap lost on the floor: motors stopped", "critical")
                return [Action("motors", start=False)]
            if t_s - self._t_mode > s.disarm_preflight_s:
                self._stop_motors(t_s, f"no take-off within {s.disarm_preflight_s:g} s: disarmed")
                return [Action("motors", start=False)]
            # idle on the floor: zero thrust keeps the rotors at their minimum speed and the
            # HLP in control (no 300 ms timeout)
            cmd = Command(thrust_n=0.0, torque_body_nm=np.zeros(3))
            self.last_command = cmd
            return [Action("control", command=cmd)]

        if self.mode in GUIDED_MODES:
            if self.estimator.mocap_age_s(t_s) > s.mocap_timeout_s:
                self._set_mode(t_s, Mode.MOCAP_LOST_DESCENT, "critical",
                               f"mocap lost ({self.estimator.mocap_age_s(t_s) * 1000:.0f} ms without a frame): "
                               f"descending level at {s.descent_speed_m_s:g} m/s")
            else:
                guided = self._guided(t_s)
                if self._pushing_the_floor(t_s):
                    guided = [Action("motors", start=False)]
                actions.extend(guided)
        if self.mode is _MOCAP_LOST_DESCENT:
            actions.extend(self._descend(t_s))
        if self.mode is _LANDED:
            if self.telemetry.motors_running and t_s - self._t_last_motor_cmd >= s.resend_s:
                # A stop frame can be lost on the radio: repeat it until STATUS says stopped.
                self._t_last_motor_cmd = t_s
                actions.append(Action("motors", start=False))
            elif not self.telemetry.motors_running and not s.auto_start:
                self._set_mode(t_s, Mode.ON_GROUND, "info", None)
        elif self.mode is _ON_GROUND and self.telemetry.motors_running and \
                t_s - self._t_last_motor_cmd >= s.resend_s:
            # disarmed but spinning (a start that completed after a disarm): stop them
            self._t_last_motor_cmd = t_s
            actions.append(Action("motors", start=False))
        return actions

    def _step_dt_s(self) -> float:
        """Since the previous control step, clamped to 0..0.1 s (the offboard set-point's
        integration): asked only where it is used, not in every step."""
        t0 = self._t_previous_step
        return 0.0 if t0 is None else min(max(self._t_last_step - t0, 0.0), 0.1)

    def path_time_s(self, t_s: float) -> float | None:
        return None if self.path_t0_s is None else t_s - self.path_t0_s

    # -- modes ------------------------------------------------------------------------
    def _started(self, t_s: float) -> None:
        after, self._after_start = self._after_start, None
        self.controller.reset()
        if after == "path":
            if self.settings.auto_start and self.follower is not None:
                self.path_t0_s = t_s
                self._set_mode(t_s, Mode.FOLLOWING, "info",
                               f"motors running: following vehicle {self.follower.leader_id}")
            elif self.settings.auto_start:
                self.path_t0_s = t_s
                self._transit = False
                self._set_mode(t_s, Mode.FLYING, "info", f"motors running: flying path {self.path.name!r}")
            else:
                self._begin_path(t_s)
        elif after == "takeoff":
            self._start_takeoff(t_s, self._takeoff_altitude_m)
        elif after == "mission":
            self._begin_mission(t_s)
        else:
            self._set_mode(t_s, Mode.ARMED, "info", "armed: motors idle")

    def _guided(self, t_s: float) -> list[Action]:
        state = self.estimator.estimate(t_s)
        m = self.mode
        s = self.settings
        if not self._cleared_min_alt and s.min_altitude_m > 0.0 and \
                state.position_m[2] - self._floor_m() >= s.min_altitude_m:
            self._cleared_min_alt = True
        if m is Mode.FLYING:
            return self._fly(t_s, state)
        if m is Mode.OFFBOARD:
            return self._fly_offboard(t_s, state)
        if m is Mode.FOLLOWING or (m is Mode.HOLDING and self._rejoin_follow
                                   and not self.follower.leader_lost(t_s) and self.follower.leader_flying()):
            return self._follow(t_s, state)
        if m is Mode.HOLDING:
            if self._move is not None:               # a reposition on its way
                ref = self._move.reference(t_s)
                if self._move.done(t_s):
                    self._move = None
            else:
                ref = _with_yaw(Reference(t_s=t_s, position_m=self._hold_m.copy()), self._hold_yaw)
            if self._settling and self._landed(state):
                self._stop_motors(t_s, "landed: motors stopped")
                return [Action("motors", start=False)]
        elif m is Mode.MISSION:
            ref = self._mission_reference(t_s, state)
            if self.mode is not Mode.MISSION:        # the mission ended in this step
                return self._guided(t_s) if self.mode in GUIDED_MODES else []
        else:                                        # TAKEOFF, RETURNING, LANDING: a move
            ref = self._move.reference(t_s)
            if m is Mode.TAKEOFF and self._move.done(t_s):
                self._start_hold(t_s, f"take-off complete at {self._move.end_m[2] - self.home_m[2]:.2f} m",
                                 "info", point=self._move.end_m)
            elif m is Mode.RETURNING and not self._landing_phase and self._move.done(t_s):
                self._landing_phase = True
                self._move = self._landing_move(t_s, state)
                self.events.append(Event(t_s, "info", "over home: landing"))
            elif self.in_landing and self._landed(state) and \
                    state.position_m[2] - self._floor_m() < self._move.reference(t_s).position_m[2] - self._floor_m() + 0.1:
                # down and slow, and the descent has (nearly) reached the floor too: not a
                # pause in a descent that happens to be slow near the ground
                self._stop_motors(t_s, "landed: motors stopped")
                return [Action("motors", start=False)]
        return [self._control(state, ref)]

    def _follow(self, t_s: float, state: VehicleState) -> list[Action]:
        """FOLLOWING: the leader's offset set-point; a silent leader → HOLDING, and back to
        FOLLOWING as soon as its state arrives again (the tracker's timeout, both ways)."""
        f = self.follower
        ref = f.reference(t_s)
        if ref is None:
            age = f.leader.age_s(t_s)
            self._start_hold(t_s, f"leader {f.leader_id} lost ({age:.2f} s without its state): holding"
                             if math.isfinite(age) else f"no state from leader {f.leader_id} yet: holding",
                             "warning" if math.isfinite(age) else "info")
            self._rejoin_follow = True
            return self._guided(t_s)
        stopping = f.leader_stopping()
        if stopping is not None:
            # Never follow a vehicle into the ground or into its landing (docs/formation.md §5,
            # team safety): hold (default), land, or follow a commanded landing down to a stop.
            act = self.settings.leader_landing_action
            if act == 2 and stopping is LeaderActivity.LANDING:
                if not self._following_landing:
                    self._following_landing = True
                    self.events.append(Event(t_s, "warning", f"leader {f.leader_id} landing: following it down"))
                if self._on_floor_now(state) and ref.position_m[2] - self._floor_m() < self.settings.landed_height_m:
                    self._stop_motors(t_s, f"landed with leader {f.leader_id}: motors stopped")
                    return [Action("motors", start=False)]
                return [self._control(state, ref)]
            self._following_landing = False
            if act == 1 or (act == 2 and stopping is not LeaderActivity.FAILSAFE):
                self._start_landing(t_s, Mode.LANDING, f"leader {f.leader_id} {stopping.value}: landing", "warning")
                return self._guided(t_s)
            self._start_hold(t_s, None)
            self.events.append(Event(t_s, "warning", f"leader {f.leader_id} {stopping.value}: holding at "
                                     f"{self._hold_m[2] - self._floor_m():.2f} m"))
            self._rejoin_follow = True          # back when the leader flies again
            return self._guided(t_s)
        self._following_landing = False
        if self.mode is not Mode.FOLLOWING:
            self._rejoin_follow = False
            self._set_mode(t_s, Mode.FOLLOWING, "info", f"leader {f.leader_id} back: rejoining the formation")
        return [self._control(state, ref)]

    # -- the floor of references from outside (docs/formation.md §5) -------------------
    FLOORED_MODES = (Mode.FOLLOWING, Mode.OFFBOARD, Mode.MISSION, Mode.HOLDING)

    def _floor_applies(self) -> bool:
        return (self.settings.min_altitude_m > 0.0 and self._cleared_min_alt and self.mode in self.FLOORED_MODES
                and not self._settling and not self._following_landing)

    def _min_z_m(self) -> float:
        return self._floor_m() + self.settings.min_altitude_m

    def _floored(self, ref: Reference, state: VehicleState) -> Reference:
        """`ref` with its z no lower than the floor + min_altitude_m — plus, coming down, the
        distance to stop from the vehicle's sink rate at FLOOR_BRAKE_M_S2, so that the vehicle,
        not only its set-point, stays above it — and no z feed-forward where it was raised, when
        the floor applies; else `ref` itself."""
        if not self._floor_applies():
            return ref
        sink = max(-float(state.velocity_m_s[2]), 0.0)
        z_min = self._min_z_m() + min(sink * sink / (2.0 * FLOOR_BRAKE_M_S2), 1.0)
        if ref.position_m[2] >= z_min:
            return ref
        zero_z = np.array([1.0, 1.0, 0.0])
        pos = np.array(ref.position_m, float)
        pos[2] = z_min
        return dataclasses.replace(ref, position_m=pos, velocity_m_s=np.asarray(ref.velocity_m_s, float) * zero_z,
                                   acceleration_m_s2=np.asarray(ref.acceleration_m_s2, float) * zero_z,
                                   jerk_m_s3=np.asarray(ref.jerk_m_s3, float) * zero_z)

    def _on_floor_now(self, state: VehicleState) -> bool:
        """Down on the floor: low and not moving vertically (a vehicle skidding on the floor
        under hover thrust moves sideways, so the horizontal speed is not asked)."""
        s = self.settings
        return bool(state.position_m[2] - self._floor_m() < s.landed_height_m and
                    abs(state.velocity_m_s[2]) < s.landed_speed_m_s)

    def _pushing_the_floor(self, t_s: float) -> bool:
        """On the floor in a mode flying a reference from outside, the reference at the floor,
        for disarm_land_s: stop the motors (True). Never armed on the floor pushing against it."""
        s = self.settings
        st, ref = self.last_state, self.last_reference
        if s.disarm_land_s < 0 or self.mode not in self.FLOORED_MODES or self._settling or st is None \
                or ref is None or (self.mode is Mode.OFFBOARD and self._offboard_ref is None):
            self._t_on_floor = None
            return False
        if not (self._on_floor_now(st) and ref.position_m[2] - self._floor_m() < s.landed_height_m):
            self._t_on_floor = None
            return False
        if self._t_on_floor is None:
            self._t_on_floor = t_s
        if t_s - self._t_on_floor < s.disarm_land_s:
            return False
        self._t_on_floor = None
        # short: a STATUSTEXT carries 50 characters
        self._stop_motors(t_s, f"on the floor {s.disarm_land_s:g} s in {self.mode.value}: motors stopped", "warning")
        return True

    def _control(self, state: VehicleState, ref: Reference) -> Action:
        # What the vehicle broadcasts as its plan (its POSITION_TARGET_LOCAL_NED, the others'
        # feed-forward a_L) is guidance's reference BEFORE the separation guard and the
        # avoidance: one vehicle's evasive manoeuvre fed forward into another's reference
        # cancelled that one's own avoidance (docs/formation.md §3.2).
        ref = self._floored(ref, state)
        self.planned_reference = ref
        if self.team is not None:
            # A follower yields (the avoidance on its actual state); the head — a vehicle that
            # follows nobody — has right of way and keeps only the set-point guard (§3.2).
            ref = self.team.guard_reference(ref, state.position_m, state.t_s, state.velocity_m_s,
                                            yielding=self.follower is not None)
        cmd = self.controller.compute(state, ref)
        if self._blend_from is not None:
            old, t0 = self._blend_from
            w = (state.t_s - t0) / CONTROLLER_BLEND_S
            if w >= 1.0:
                self._blend_from = None
            else:
                w = max(w, 0.0)
                prev = old.compute(state, ref)
                cmd = Command(thrust_n=w * cmd.thrust_n + (1.0 - w) * prev.thrust_n,
                              torque_body_nm=w * np.asarray(cmd.torque_body_nm) + (1.0 - w) * np.asarray(prev.torque_body_nm),
                              desired_quaternion=cmd.desired_quaternion,
                              desired_angular_velocity_rad_s=cmd.desired_angular_velocity_rad_s)
        self.last_state, self.last_reference, self.last_command = state, ref, cmd
        return Action("control", cmd)

    # -- controller switching ------------------------------------------------------------
    def controller_switch_refusal(self, controller, allow_in_air: bool = False) -> str | None:
        """None when `switch_controller(controller, allow_in_air)` would be accepted now,
        else why not. On the floor any law may take over; in the air only when allowed and
        bumpless: the thrust (df) and largest torque (dtau) the new law commands for the
        present state and reference within BUMPLESS_THRUST_N, BUMPLESS_TORQUE_NM of the
        active law's. Changes nothing."""
        if self.mode not in AIRBORNE_MODES:
            return "vehicle link lost" if self.mode is Mode.LINK_LOST else None
        if not allow_in_air:
            return "in the air (TDM_CTRL_AIRSW is 0)"
        if self._blend_from is not None:
            return "the previous switch is still blending"
        if self.last_command is None or self.last_state is None or self.last_reference is None:
            return "no control step flown yet"
        trial = controller.compute(self.last_state, self.last_reference)
        controller.reset()
        d_f = abs(trial.thrust_n - self.last_command.thrust_n)
        d_tau = float(np.max(np.abs(np.asarray(trial.torque_body_nm) - np.asarray(self.last_command.torque_body_nm))))
        if not (d_f <= BUMPLESS_THRUST_N and d_tau <= BUMPLESS_TORQUE_NM):
            # short: it travels in a 50-byte STATUSTEXT behind the parameter's name
            return f"not bumpless: df {d_f:.2f} N, dtau {d_tau:.3f} Nm"
        return None

    def switch_controller(self, controller, allow_in_air: bool = False) -> None:
        """Fly `controller` from the next control step; FlightCommandError(reason) and no
        change when controller_switch_refusal says so. In the air the old law's command
        fades into the new one's over CONTROLLER_BLEND_S."""
        why = self.controller_switch_refusal(controller, allow_in_air)
        if why is not None:
            raise FlightCommandError(f"controller switch refused: {why}")
        t_s = self._t_last_step or 0.0
        airborne = self.mode in AIRBORNE_MODES
        controller.reset()
        self._blend_from = (self.controller, t_s) if airborne else None
        self.controller = controller
        self.events.append(Event(t_s, "info", f"controller {controller.name!r}" +
                                 (f" (bumpless, blended over {CONTROLLER_BLEND_S:g} s)" if airborne else "")))

    def command_mode_refusal(self, mode: str, allow_in_air: bool = False) -> str | None:
        """None when `switch_command_mode(mode, allow_in_air)` would be accepted now, else why
        not: on the floor always; in the air only when allowed (TDM_CTRL_AIRSW, the rule of
        TDM_CTRL) and bumpless — the attitude within BUMPLESS_ATTITUDE_RAD of the law's q_d
        and the body rates below BUMPLESS_RATE_RAD_S. Changes nothing."""
        if mode not in ("thrust-torque", "attitude"):
            return f"unknown command mode {mode!r}"
        if mode == self.command_mode:
            return None
        if self.mode not in AIRBORNE_MODES:
            return "vehicle link lost" if self.mode is Mode.LINK_LOST else None
        if not allow_in_air:
            return "in the air (TDM_CTRL_AIRSW is 0)"
        st, cmd = self.last_state, self.last_command
        if st is None or cmd is None:
            return "no control step flown yet"
        q_d = cmd.desired_quaternion
        if q_d is None and self.last_reference is not None:
            q_d = self.last_reference.quaternion
        if q_d is None:
            return "the law gives no desired attitude"
        e = quat.error(np.asarray(q_d, float), np.asarray(st.quaternion, float))
        angle = 2.0 * math.atan2(float(np.linalg.norm(e[1:])), abs(float(e[0])))
        rate = float(np.linalg.norm(st.angular_velocity_rad_s))
        if angle > BUMPLESS_ATTITUDE_RAD or rate > BUMPLESS_RATE_RAD_S:
            return f"not bumpless: attitude error {math.degrees(angle):.1f} deg, rate {rate:.2f} rad/s"
        return None

    def switch_command_mode(self, mode: str, allow_in_air: bool = False) -> None:
        """Send `mode`'s packets from the next control step; FlightCommandError(reason) and no
        change when command_mode_refusal says so."""
        why = self.command_mode_refusal(mode, allow_in_air)
        if why is not None:
            raise FlightCommandError(f"command mode switch refused: {why}")
        if mode != self.command_mode:
            self.command_mode = mode
            self.events.append(Event(self._t_last_step or 0.0, "info", f"command mode {mode!r}"))

    def _fly(self, t_s: float, state: VehicleState) -> list[Action]:
        s = self.settings
        if self._transit:
            if not self._move.done(t_s):
                return [self._control(state, self._move.reference(t_s))]
            self._transit = False
            self.path_t0_s = t_s
            self.events.append(Event(t_s, "info", f"at the start: flying path {self.path.name!r}"))
        tp = t_s - self.path_t0_s
        if tp >= self.path.duration_s:
            self.events.append(Event(t_s, "info", "path complete: settling on the floor" if s.land_at_end
                                     else "path complete: holding the final point"))
            tp = self.path.duration_s
            end = self.path.reference(tp)
            end.position_m = end.position_m + self.path_offset_m
            if s.land_at_end and self._landed(state):
                self._stop_motors(t_s, "landed: motors stopped")
                return [Action("motors", start=False)]
            self._start_hold(t_s, None, point=end.position_m, yaw=end.yaw_rad)
            self._settling = s.land_at_end
            return [self._control(state, end)]
        ref = self.path.reference(tp)
        o0, o1, o2 = self.path_offset_m.tolist()       # not .any(): ~10x its cost, every tick
        if o0 or o1 or o2:
            ref.position_m = ref.position_m + self.path_offset_m
        return [self._control(state, ref)]

    def _fly_offboard(self, t_s: float, state: VehicleState) -> list[Action]:
        s = self.settings
        silent = self.offboard_silence_s(t_s)
        if silent > s.offboard_loss_s:
            self._start_hold(t_s, f"offboard set-points lost ({silent:.2f} s): holding", "warning")
            return self._guided(t_s)
        sp = self._offboard
        dt = self._step_dt_s()
        if sp.quaternion is not None:                 # attitude set-point: the attitude law
            ref = Reference(t_s=t_s, quaternion=np.asarray(sp.quaternion, float))
            torque = (self.descent_controller.compute(state, ref).torque_body_nm
                      if self.descent_controller is not None else np.zeros(3))
            thrust = float(np.clip(sp.thrust if sp.thrust is not None else 0.0, 0.0, 1.0)) * self.airframe.max_thrust_n
            cmd = Command(thrust_n=thrust, torque_body_nm=torque)
            self.last_state, self.last_reference, self.last_command = state, ref, cmd
            self.planned_reference = ref
            self._offboard_ref = None
            return [Action("control", command=cmd)]
        prev = self._offboard_ref
        p_prev = prev.position_m if prev is not None else state.position_m.copy()
        yaw_prev = prev.yaw_rad if prev is not None else self._yaw(state)
        vel = np.zeros(3) if sp.velocity_m_s is None else np.nan_to_num(np.asarray(sp.velocity_m_s, float))
        if sp.position_m is not None:
            # a component left uncommanded (NaN) follows the integrated velocity
            pos = np.asarray(sp.position_m, float)
            pos = np.where(np.isnan(pos), p_prev + vel * dt, pos)
        else:                                          # velocity only: integrate the set-point
            pos = p_prev + vel * dt
            lag = pos - state.position_m
            if np.linalg.norm(lag) > 1.0:              # never run away from the vehicle
                pos = state.position_m + lag / np.linalg.norm(lag)
        yaw_rate = sp.yaw_rate_rad_s if sp.yaw_rate_rad_s is not None else 0.0
        yaw = sp.yaw_rad if sp.yaw_rad is not None else yaw_prev + yaw_rate * dt
        acc = np.zeros(3) if sp.acceleration_m_s2 is None else np.nan_to_num(np.asarray(sp.acceleration_m_s2, float))
        ref = _with_yaw(Reference(t_s=t_s, position_m=pos, velocity_m_s=vel, acceleration_m_s2=acc), yaw, yaw_rate)
        self._offboard_ref = ref
        return [self._control(state, ref)]

    # -- missions ------------------------------------------------------------------------
    def _begin_mission(self, t_s: float) -> None:
        self._set_mode(t_s, Mode.MISSION, "info", f"mission: {len(self.mission)} items")
        state = self.estimator.estimate(t_s)
        if self._on_floor(t_s) and self.mission[self.mission_index].kind not in ("takeoff",):
            # From the floor PX4 climbs to the take-off altitude first; so does Tandem.
            self.controller.reset()
            self._move = self._vertical_move(t_s, state, self.home_m[2] + self.settings.takeoff_altitude_m)
            self._step_t0, self._step_arrived = t_s, None
            self._implicit_takeoff = True
            return
        self._implicit_takeoff = False
        self._enter_step(t_s, state)

    def _enter_step(self, t_s: float, state: VehicleState) -> None:
        s = self.settings
        while True:
            if self.mission_index >= len(self.mission):
                self.mission_finished = True
                self._start_hold(t_s, "mission complete: holding")
                return
            step = self.mission[self.mission_index]
            if step.kind == "change_speed":
                if step.speed_m_s is not None and step.speed_m_s > 0:
                    self._speed_m_s = min(step.speed_m_s, 2.0)
                self._reached(step)
                continue
            if step.kind == "jump":
                left = self._jumps_left.setdefault(self.mission_index, step.repeat)
                if left > 0 and 0 <= step.jump_to < len(self.mission):
                    self._jumps_left[self.mission_index] = left - 1
                    self.mission_index = step.jump_to
                else:
                    self.mission_index += 1
                continue
            break
        self._step_t0, self._step_arrived = t_s, None
        start = self._reference_start(state)
        yaw = step.yaw_rad if step.yaw_rad is not None else self._yaw(state)
        if step.kind == "waypoint" or (step.kind == "loiter_time" and step.position_m is not None):
            traj = SegmentTrajectory("leg", start, self._speed_m_s, s.max_accel_m_s2, s.vertical_speed_m_s)
            target = np.array(step.position_m, float)
            if s.min_altitude_m > 0.0 and self._cleared_min_alt and target[2] < self._min_z_m():
                # the floor of references from outside: the leg ends at the minimum altitude
                target[2] = self._min_z_m()
                self.events.append(Event(t_s, "warning", f"mission item {step.seq} below TDM_FOL_MIN_ALT: "
                                         f"at {s.min_altitude_m:g} m"))
            self._move = _Move(traj.line_to(target), t_s, yaw)
        elif step.kind == "takeoff":
            alt = step.position_m[2] if step.position_m is not None else self.home_m[2] + s.takeoff_altitude_m
            if self._on_floor(t_s):
                self.controller.reset()
            self._move = self._vertical_move(t_s, state, alt, yaw)
        elif step.kind in ("loiter_time", "delay"):
            self._move = _Move(SegmentTrajectory("stay", start).hold(0.0), t_s, yaw)
        elif step.kind == "land":
            self._reached(step)
            self.mission_finished = self.mission_index >= len(self.mission)
            self._start_landing(t_s, Mode.LANDING, f"mission item {step.seq}: landing")
        elif step.kind == "rtl":
            self._reached(step)
            self.mission_finished = self.mission_index >= len(self.mission)
            self.return_home(t_s)
        else:                                                   # validated by the autopilot
            self.events.append(Event(t_s, "warning", f"mission item {step.seq}: {step.kind} skipped"))
            self.mission_index += 1
            self._enter_step(t_s, state)

    def _mission_reference(self, t_s: float, state: VehicleState) -> Reference:
        ref = self._move.reference(t_s)
        if self._implicit_takeoff:
            if self._move.done(t_s):
                self._implicit_takeoff = False
                self._enter_step(t_s, state)
            return ref
        step = self.mission[self.mission_index]
        if not self._move.done(t_s):
            return ref
        radius = step.acceptance_radius_m or self.settings.acceptance_radius_m
        if self._step_arrived is None:
            if step.kind in ("waypoint", "loiter_time", "takeoff") and \
                    np.linalg.norm(state.position_m - self._move.end_m) > max(radius, 0.05) and \
                    t_s - self._step_t0 < self._move.trajectory.duration_s + 5.0:
                return ref                                     # not there yet (5 s grace)
            self._step_arrived = t_s
        if t_s - self._step_arrived >= step.hold_s:
            self._reached(step)
            self._enter_step(t_s, state)
            if self.mode is Mode.MISSION:
                return self._move.reference(t_s)
        return ref

    def _reached(self, step: MissionStep) -> None:
        self.mission_reached.append(step.seq)
        self.mission_index += 1

    @property
    def mission_current_seq(self) -> int:
        if not self.mission:
            return 0
        i = min(self.mission_index, len(self.mission) - 1)
        return self.mission[i].seq

    # -- transitions ---------------------------------------------------------------------
    def _begin_path(self, t_s: float) -> None:
        s = self.settings
        state = self.estimator.estimate(t_s)
        start = self.path.reference(0.0).position_m + self.path_offset_m
        here = self._reference_start(state)
        if self.mode is Mode.ARMED:
            self.controller.reset()
        self.path_t0_s = None
        if np.linalg.norm(start - here) <= s.path_start_tolerance_m:
            self._transit = False
            self.path_t0_s = t_s
            self._set_mode(t_s, Mode.FLYING, "info", f"flying path {self.path.name!r}")
            return
        traj = SegmentTrajectory("to the start", here, s.cruise_speed_m_s, s.max_accel_m_s2, s.vertical_speed_m_s)
        if self.mode is Mode.ARMED and start[2] > here[2] + 0.3:
            traj.line_to([here[0], here[1], start[2]], "climb", s.vertical_speed_m_s)
        self._move = _Move(traj.line_to(start, "to the start").hold(1.0), t_s, 0.0)
        self._transit = True
        self._set_mode(t_s, Mode.FLYING, "info", f"moving to the start of path {self.path.name!r}")

    def _start_takeoff(self, t_s: float, altitude_m: float) -> None:
        state = self.estimator.estimate(t_s)
        self.controller.reset()
        self._move = self._vertical_move(t_s, state, self.home_m[2] + altitude_m)
        self._set_mode(t_s, Mode.TAKEOFF, "info", f"taking off to {altitude_m:.2f} m")

    def _vertical_move(self, t_s: float, state: VehicleState, z_m: float, yaw: float | None = None) -> _Move:
        s = self.settings
        start = self._reference_start(state)
        traj = SegmentTrajectory("take-off", start, s.cruise_speed_m_s, s.max_accel_m_s2, s.vertical_speed_m_s)
        traj.line_to([start[0], start[1], z_m], "take-off", s.vertical_speed_m_s).hold(0.5)
        return _Move(traj, t_s, self._yaw(state) if yaw is None else yaw)

    def _landing_move(self, t_s: float, state: VehicleState) -> _Move:
        s = self.settings
        start = self._reference_start(state)
        floor = self.home_m[2] if self.home_m is not None else 0.0
        traj = SegmentTrajectory("landing", start, s.cruise_speed_m_s, s.max_accel_m_s2, s.vertical_speed_m_s,
                                 s.landing_speed_m_s)
        # to 5 cm below the floor: the vehicle rests on it with less than hover thrust
        traj.line_to([start[0], start[1], floor - 0.05], "landing", s.landing_speed_m_s)
        return _Move(traj, t_s, self._yaw(state))

    def _start_landing(self, t_s: float, mode: Mode, text: str, severity: str = "info") -> None:
        state = self.estimator.estimate(t_s)
        self._move = self._landing_move(t_s, state)
        self._set_mode(t_s, mode, severity, text)

    def _start_hold(self, t_s: float, text: str | None, severity: str = "info", point=None, yaw=None) -> None:
        state = self.estimator.estimate(t_s)
        if point is None:
            # stop where a constant deceleration at max_accel would: no lurch back
            v = state.velocity_m_s
            brake = v * (np.linalg.norm(v) / (2.0 * self.settings.max_accel_m_s2))
            n = np.linalg.norm(brake)
            point = state.position_m + (brake if n < 1.0 else brake / n)
            if self.settings.min_altitude_m > 0.0 and self._cleared_min_alt:
                point[2] = max(point[2], self._min_z_m())     # a hold is at a safe altitude
        self._move = None
        self._hold_m = np.asarray(point, float).copy()
        self._hold_yaw = self._yaw(state) if yaw is None else yaw
        self._set_mode(t_s, Mode.HOLDING, severity, text)

    def _stop_motors(self, t_s: float, text: str, severity: str = "info", sent: bool = True) -> None:
        """Into LANDED. `sent`: the caller returns the stop action itself in this step; else
        (a pilot command between steps) the next step sends it."""
        self._t_last_motor_cmd = t_s if sent else -np.inf
        self._move = None
        self._settling = False
        self._set_mode(t_s, Mode.LANDED, severity, text)

    def _descend(self, t_s: float) -> list[Action]:
        s = self.settings
        a = self.airframe
        state = self.estimator.estimate(t_s)
        tel = self.telemetry
        if tel.height_m is not None and tel.height_m < s.landed_height_m and \
                abs(tel.climb_rate_m_s or 0.0) < s.landed_speed_m_s:
            self._stop_motors(t_s, "landed after mocap loss: motors stopped")
            return [Action("motors", start=False)]
        # Level attitude, keep the heading: q_d from the yaw of the propagated attitude.
        yaw = quat.to_euler(state.quaternion)[2]
        ref = Reference(t_s=t_s, quaternion=quat.from_euler(0.0, 0.0, yaw))
        climb = tel.climb_rate_m_s if tel.climb_rate_m_s is not None else state.velocity_m_s[2]
        r33 = quat.rotation_matrix(state.quaternion)[2, 2]
        thrust = a.mass_kg * (a.gravity_m_s2 + s.descent_gain_1_s * (-s.descent_speed_m_s - climb)) / max(r33, 0.5)
        torque = (self.descent_controller.compute(state, ref).torque_body_nm
                  if self.descent_controller is not None else np.zeros(3))
        cmd = Command(thrust_n=float(np.clip(thrust, 0.0, a.max_thrust_n)), torque_body_nm=torque)
        self.last_state, self.last_reference, self.last_command = state, ref, cmd
        self.planned_reference = ref
        return [Action("control", command=cmd)]

    # -- helpers -------------------------------------------------------------------------
    def _reference_start(self, state: VehicleState) -> np.ndarray:
        """Where a new move starts: the reference being flown when the vehicle is close to
        it (no jump in the set-point), else the estimate."""
        ref = self.last_reference
        if ref is not None and self.mode in GUIDED_MODES and \
                np.linalg.norm(ref.position_m - state.position_m) < 0.3:
            return ref.position_m.copy()
        return state.position_m.copy()

    def _yaw(self, state: VehicleState) -> float:
        return float(quat.to_euler(state.quaternion)[2])

    def _floor_m(self) -> float:
        return float(self.home_m[2]) if self.home_m is not None else 0.0

    def _on_floor(self, t_s: float) -> bool:
        if self.mode in (Mode.ARMED, Mode.STARTING):
            return True
        return self._landed(self.estimator.estimate(t_s))

    def _landed(self, state: VehicleState) -> bool:
        s = self.settings
        return bool(state.position_m[2] - self._floor_m() < s.landed_height_m and
                    np.linalg.norm(state.velocity_m_s) < s.landed_speed_m_s)

    def _set_mode(self, t_s: float, mode: Mode, severity: str, text: str | None) -> None:
        if mode is self.mode:
            if text:
                self.events.append(Event(t_s, severity, text))
            return
        if self._rejoin_follow and mode is not Mode.FOLLOWING:
            self._rejoin_follow = False          # a pilot's command ends the wait for the leader
        if mode is not Mode.FOLLOWING:
            self._following_landing = False
        self.mode = mode
        self._t_mode = t_s
        if mode is not Mode.HOLDING:
            self._settling = False
        if text:
            self.events.append(Event(t_s, severity, text))

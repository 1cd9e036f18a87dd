"""The onboard flight logic: modes, guidance, control and failsafes — no I/O, no clock.

`FlightCore.step(t_s)` is called at the control rate by a thin wrapper (the `onboard`
process, or the in-process simulator) that feeds it decoded telemetry and mocap frames
through the estimator and carries its actions to the vehicle link. The same object flies
in both, which is what makes the in-process and `--processes` runs comparable.

Modes::

    WAITING ──telemetry+mocap──▶ STARTING ──motors running──▶ FLYING ──path done──▶ HOLDING
                                                               │   (ground path) ─▶ LANDED
    any airborne mode ──mocap lost──▶ MOCAP_LOST_DESCENT ──on ground──▶ LANDED
    any mode ──vehicle link silent──▶ LINK_LOST (the vehicle's own failsafe descends it)

Failsafe choices (documented in onboard/README.md):

* Motion capture lost (no frame for `mocap_timeout_s`): position is unknown, so hold the
  attitude level (gyro-propagated attitude), descend at `descent_speed_m_s` using the
  HLP's barometric climb rate, stop the motors on touch-down.
* Vehicle link lost (no telemetry for `link_timeout_s`): nothing sent would arrive; stop
  commanding so that the HLP's 300 ms command timeout hands the vehicle to the LLP's level
  1 m/s emergency descent, and say so. The mode is latched: a link that comes back does not
  resume the path (a pilot decides that).
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from onboard.control.types import Command, Reference, VehicleState
from onboard.estimation.estimator import StateEstimator
from onboard.model import quaternion as quat
from onboard.model.airframe import Airframe


class Mode(enum.Enum):
    WAITING = "waiting"
    STARTING = "starting"
    FLYING = "flying"
    HOLDING = "holding"
    MOCAP_LOST_DESCENT = "mocap_lost_descent"
    LINK_LOST = "link_lost"
    LANDED = "landed"


AIRBORNE_MODES = (Mode.FLYING, Mode.HOLDING, Mode.MOCAP_LOST_DESCENT)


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


@dataclasses.dataclass
class Telemetry:
    """What the HLP reports, in SI (decoded by the link layer)."""
    motors_running: bool = False
    height_m: float | None = None
    climb_rate_m_s: float | None = None
    attitude_quaternion: np.ndarray | None = None  # the LLP's own fusion


@dataclasses.dataclass
class Action:
    """One thing to send to the vehicle. kind: 'control', 'motors', 'subscribe'."""
    kind: str
    command: Command | None = None
    start: bool | None = None


@dataclasses.dataclass
class Event:
    t_s: float
    severity: str        # "info", "warning", "critical"
    text: str


class FlightCore:
    def __init__(self, airframe: Airframe, controller, path, estimator: StateEstimator,
                 settings: FlightSettings = FlightSettings(), descent_controller=None):
        """`descent_controller` is an attitude law used level-only in the mocap-loss descent
        (its thrust is replaced by the climb-rate loop); without one the torque is zero."""
        self.airframe = airframe
        self.controller = controller
        self.descent_controller = descent_controller
        self.path = path
        self.estimator = estimator
        self.settings = settings
        self.mode = Mode.WAITING
        self.telemetry = Telemetry()
        self.events: list[Event] = []
        self.path_t0_s: float | None = None
        self.t_last_telemetry: float | None = None
        self._t_last_resend = -np.inf          # subscription retries
        self._t_last_motor_cmd = -np.inf       # motor start/stop retries (their own timer)
        self.last_command: Command | None = None
        self.last_reference: Reference | None = None
        self.last_state: VehicleState | None = None

    # -- inputs from the link layer ----------------------------------------------------
    def on_telemetry(self, t_s: float) -> None:
        """Any valid frame from the vehicle: the link is alive."""
        self.t_last_telemetry = t_s

    # -- the control step ----------------------------------------------------------------
    def step(self, t_s: float) -> list[Action]:
        s = self.settings
        actions: list[Action] = []
        link_age = np.inf if self.t_last_telemetry is None else t_s - self.t_last_telemetry

        if self.mode not in (Mode.WAITING, Mode.LINK_LOST, Mode.LANDED) and link_age > s.link_timeout_s:
            self._set_mode(t_s, Mode.LINK_LOST, "critical",
                           f"vehicle link lost ({link_age * 1000:.0f} ms without telemetry): "
                           "not commanding; the vehicle's own failsafe descends it")
            return actions

        if self.mode is Mode.WAITING:
            if t_s - self._t_last_resend >= s.resend_s:
                self._t_last_resend = t_s
                actions.append(Action("subscribe"))
            if link_age <= s.link_timeout_s and self.estimator.initialised:
                self._set_mode(t_s, Mode.STARTING, "info", "telemetry and mocap present")
        if self.mode is Mode.STARTING:
            if self.telemetry.motors_running:
                self.path_t0_s = t_s
                self._set_mode(t_s, Mode.FLYING, "info", f"motors running: flying path {self.path.name!r}")
            elif t_s - self._t_last_motor_cmd >= s.resend_s:
                self._t_last_motor_cmd = t_s
                actions.append(Action("motors", start=True))
                return actions
            else:
                return actions

        if self.mode in (Mode.FLYING, Mode.HOLDING):
            if self.estimator.mocap_age_s(t_s) > s.mocap_timeout_s:
                self._set_mode(t_s, Mode.MOCAP_LOST_DESCENT, "critical",
                               f"mocap lost ({self.estimator.mocap_age_s(t_s) * 1000:.0f} ms without a frame): "
                               f"descending level at {s.descent_speed_m_s:g} m/s")
            else:
                actions.extend(self._fly(t_s))
        if self.mode is Mode.MOCAP_LOST_DESCENT:
            actions.extend(self._descend(t_s))
        if self.mode is Mode.LANDED and self.telemetry.motors_running and \
                t_s - self._t_last_motor_cmd >= s.resend_s:
            # A stop frame can be lost on the radio: repeat it until STATUS says stopped.
            self._t_last_motor_cmd = t_s
            actions.append(Action("motors", start=False))
        return actions

    def path_time_s(self, t_s: float) -> float | None:
        return None if self.path_t0_s is None else t_s - self.path_t0_s

    # -- modes ------------------------------------------------------------------------
    def _fly(self, t_s: float) -> list[Action]:
        s = self.settings
        tp = t_s - self.path_t0_s
        state = self.estimator.estimate(t_s)
        if tp >= self.path.duration_s:
            if self.mode is Mode.FLYING:
                if s.land_at_end:
                    self._set_mode(t_s, Mode.HOLDING, "info", "path complete: settling on the floor")
                else:
                    self._set_mode(t_s, Mode.HOLDING, "info", "path complete: holding the final point")
            tp = self.path.duration_s
            if s.land_at_end and self._landed(state):
                self._set_mode(t_s, Mode.LANDED, "info", "landed: motors stopped")
                self._t_last_motor_cmd = t_s
                return [Action("motors", start=False)]
        ref = self.path.reference(tp)
        cmd = self.controller.compute(state, ref)
        self.last_state, self.last_reference, self.last_command = state, ref, cmd
        return [Action("control", command=cmd)]

    def _descend(self, t_s: float) -> list[Action]:
        s = self.settings
        a = self.airframe
        state = self.estimator.estimate(t_s)
        tel = self.telemetry
        if tel.height_m is not None and tel.height_m < s.landed_height_m and \
                abs(tel.climb_rate_m_s or 0.0) < s.landed_speed_m_s:
            self._set_mode(t_s, Mode.LANDED, "info", "landed after mocap loss: motors stopped")
            self._t_last_motor_cmd = t_s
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
        return [Action("control", command=cmd)]

    def _landed(self, state: VehicleState) -> bool:
        s = self.settings
        return bool(state.position_m[2] < s.landed_height_m and np.linalg.norm(state.velocity_m_s) < s.landed_speed_m_s)

    def _set_mode(self, t_s: float, mode: Mode, severity: str, text: str) -> None:
        if mode is self.mode:
            return
        self.mode = mode
        self.events.append(Event(t_s, severity, text))

"""`OnboardNode`: the onboard software of one vehicle between its byte streams.

Bytes from the vehicle link and datagrams from the mocap stream go in, with their arrival
time; uplink bytes come out of `tick()`. Inside: the AscTec link codec, the estimator and
the `FlightCore`. No sockets and no clock — the `onboard` process (onboard/process.py)
and the in-process simulator (sim_vehicle/flights/runner.py) supply both, so the two run exactly
this code.
"""

from __future__ import annotations

import math

import numpy as np

from onboard.control.attitude_mode import AttitudeCommander, AttitudeSetpoint
from onboard.flight import Action, FlightCore, FlightSettings, Mode
from onboard.flightlog import CsvLog
from onboard.estimation.estimator import EstimatorSettings, StateEstimator
from onboard.links.asctec import protocol as hl
from onboard.links.asctec.protocol import Imu
from onboard.links.vicon import ViconError, ViconFrame, ViconObject, decode_pose, encode_frame

LOG_COLUMNS = ["t_s", "wall_s", "path_t_s", "mode",
               "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "q0", "q1", "q2", "q3",
               "wx_rad_s", "wy_rad_s", "wz_rad_s", "ref_x_m", "ref_y_m", "ref_z_m",
               "thrust_n", "tau_x_nm", "tau_y_nm", "tau_z_nm", "ref_yaw_rad"]


def _floats(v) -> list[float]:
    """A log row's floats of a vector: tolist() where it is an array (the same values as
    float() of each element, without a numpy scalar per element)."""
    return v.tolist() if type(v) is np.ndarray else [float(x) for x in v]


def mocap_object_name(vehicle_id: int) -> str:
    """The Vicon object name of a vehicle: `hummingbird1`, `hummingbird2`, ..."""
    return f"hummingbird{vehicle_id}"


class OnboardNode:
    def __init__(self, vehicle_id: int, airframe, controller, path, *,
                 flight_settings: FlightSettings = FlightSettings(),
                 estimator_settings: EstimatorSettings | None = None,
                 descent_controller=None, mocap_object: str | None = None,
                 log_path: str | None = None, team=None, follower=None):
        self.vehicle_id = vehicle_id
        self.airframe = airframe
        self.mocap_object = mocap_object or mocap_object_name(vehicle_id)
        self.estimator = StateEstimator(estimator_settings or EstimatorSettings(gravity_m_s2=airframe.gravity_m_s2))
        self.core = FlightCore(airframe, controller, path, self.estimator, flight_settings,
                               descent_controller=descent_controller, team=team, follower=follower)
        self.parser = hl.FrameParser("downlink")
        self.control_rate_hz = flight_settings.control_rate_hz
        self.frames_sent = 0
        self.mocap_frames_bad = 0
        self.mocap_frames_without_object = 0
        self.last_status: hl.Status | None = None
        self.deadline_misses = 0
        self._sequence = 0
        self.attitude_commander = AttitudeCommander()   # the `attitude` command mode's mapping
        self.last_attitude_setpoint = None              # what the last CONTROL_LL carried
        self._pending: list[bytes] = []
        self._log = CsvLog(log_path, LOG_COLUMNS) if log_path else None

    # -- inputs --------------------------------------------------------------------------
    def receive_vehicle(self, data: bytes, t_s: float) -> None:
        frames = self.parser.feed_frames(data)
        if not frames:
            return
        core = self.core
        core.on_telemetry(t_s)           # once for the frames of one read: they share its time
        for pkt, _ in frames:
            if type(pkt) is Imu:         # the parser builds exactly its classes: cheaper than isinstance
                self.estimator.on_imu(t_s, pkt.angular_velocity_body_rad_s, pkt.specific_force_body_m_s2,
                                      pkt.rotor_speed_rad_s)
                tel = core.telemetry
                tel.height_m = pkt.height_m
                tel.climb_rate_m_s = pkt.climb_rate_m_s
            elif isinstance(pkt, hl.Status):
                self.last_status = pkt
                self.core.telemetry.motors_running = pkt.motors == hl.MotorState.RUNNING
            elif isinstance(pkt, hl.TimeSync) and pkt.ts1_us == 0:
                # The HLP's clock-sync request (every 2 s): answer with our time (ETH sdk.c).
                self._pending.append(hl.encode_uplink(hl.TimeSync(pkt.tc1_us, int(t_s * 1e6))))

    def receive_mocap(self, datagram: bytes, t_s: float) -> None:
        try:
            pose = decode_pose(datagram, self.mocap_object)
        except ViconError:
            self.mocap_frames_bad += 1
            return
        if pose is None:
            self.mocap_frames_without_object += 1
            return
        self.estimator.on_mocap(t_s, pose[0], pose[1])

    # -- the control instant ---------------------------------------------------------------
    def tick(self, t_s: float, wall_time_s: float | None = None) -> bytes:
        out = self._pending
        self._pending = []
        for action in self.core.step(t_s):
            out.append(self._encode(action))
        self.frames_sent += len(out)
        if self._log is not None:
            self._write_log(t_s, wall_time_s)
        return b"".join(out)

    def _encode(self, action: Action) -> bytes:
        kind = action.kind
        if kind == "control":
            core = self.core
            if core.command_mode == "attitude":
                # CONTROL_LL (stock ETH firmware): the law's q_d and f for the LLP's own attitude
                # controller; no Tandem extension packet goes up in this mode.
                state, ref, cmd = core.last_state, core.last_reference, action.command
                if state is None or cmd.thrust_n <= 0.0:
                    # idle on the floor (ARMED): level, no yaw rate, minimum thrust
                    sp = AttitudeSetpoint(0.0, 0.0, 0.0, 0.0)
                else:
                    sp = self.attitude_commander.from_command(cmd, state, None if ref is None else ref.quaternion)
                self.last_attitude_setpoint = sp
                return hl.encode_uplink(sp.packet())
            cmd = action.command
            self._sequence = (self._sequence + 1) & 0xFFFF
            tau = cmd.torque_body_nm
            tx, ty, tz = tau.tolist() if type(tau) is np.ndarray else [float(v) for v in tau]
            return hl.encode_control_thrust_torque(self._sequence, float(cmd.thrust_n), tx, ty, tz)
        if kind == "motors":
            return hl.encode_uplink(hl.Motors(start=bool(action.start)), ack=True)
        if kind == "subscribe":
            s = self.core.settings
            return hl.encode_uplink(hl.Subscription(imu_period_ms=s.imu_period_ms, rc_period_ms=0,
                                                    debug_period_ms=0, gps_period_ms=0,
                                                    status_period_ms=s.status_period_ms), ack=True)
        raise ValueError(f"unknown action {kind!r}")

    def _write_log(self, t_s: float, wall_time_s: float | None) -> None:
        core = self.core
        st, ref, cmd = core.last_state, core.last_reference, core.last_command
        nan3, nan4 = [math.nan] * 3, [math.nan] * 4
        row = [t_s, wall_time_s if wall_time_s is not None else math.nan,
               core.path_time_s(t_s) if core.path_t0_s is not None else math.nan, core.mode.value]
        row += _floats(st.position_m) + _floats(st.velocity_m_s) + _floats(st.quaternion) \
            + _floats(st.angular_velocity_rad_s) if st is not None else nan3 + nan3 + nan4 + nan3
        row += _floats(ref.position_m) if ref is not None else nan3
        row += [float(cmd.thrust_n)] + _floats(cmd.torque_body_nm) if cmd is not None else [math.nan] + nan3
        row.append(float(ref.yaw_rad) if ref is not None else math.nan)
        self._log.write(row)

    def warm_up(self) -> None:
        """Run every compiled kernel once before the links open: a first call that compiles
        or loads numba code must not land in flight and miss the HLP's 300 ms timeout."""
        from onboard.control.types import Reference, VehicleState
        state = VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
        ref = self.core.path.reference(0.0)
        self.core.controller.compute(state, ref)
        if self.core.descent_controller is not None:
            self.core.descent_controller.compute(state, Reference(t_s=0.0))
        self.core.controller.reset()
        scratch = StateEstimator(self.estimator.settings)
        scratch.on_imu(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, self.airframe.gravity_m_s2))
        scratch.on_mocap(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        scratch.estimate(0.01)
        here = ViconObject(self.mocap_object, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        decode_pose(encode_frame(ViconFrame(0, (here,))), self.mocap_object)
        hl.FrameParser("downlink").feed(hl.encode_downlink(hl.Imu()))
        hl.encode_uplink(self.attitude_commander.setpoint(state.quaternion, state.quaternion, 1.0).packet())

    # -- reporting ---------------------------------------------------------------------------
    def idle(self) -> None:
        """The driver has finished a control step (the uplink written, the autopilot served)
        and waits for the next input: nothing here; a wrapper does its background work now
        (onboard/recording/wrappers.py kicks its writer thread)."""

    def finished(self, t_s: float, duration_s: float) -> bool:
        """The flight is over: the path ran for `duration_s`, or the vehicle is down."""
        core = self.core
        if core.mode in (Mode.LANDED, Mode.LINK_LOST) and core.path_t0_s is not None:
            return True
        return core.path_t0_s is not None and t_s - core.path_t0_s >= duration_s

    def link_stats(self) -> dict:
        st = self.last_status
        return {
            "frames_sent": self.frames_sent,
            "frames_bad_downlink": self.parser.bad_crc + self.parser.bad_length + self.parser.unknown_type
            + self.parser.bad_value,
            "frames_bad_uplink": 0 if st is None else st.rx_bad_crc + st.rx_bad_length + st.rx_unknown_type
            + st.rx_bad_value,
            "command_timeouts": 0 if st is None else st.command_timeouts,
        }

    def summary_line(self) -> str:
        s = self.link_stats()
        return (f"mode {self.core.mode.value}, frames sent {s['frames_sent']}, bad frames "
                f"down/up {s['frames_bad_downlink']}/{s['frames_bad_uplink']}, "
                f"command timeouts {s['command_timeouts']}, mocap frames {self.estimator.mocap_frames}")

    def close(self) -> None:
        if self._log is not None:
            self._log.close()

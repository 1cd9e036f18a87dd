"""The emulated HLP user firmware (ETH asctec_hl style, plus Tandem's thrust/torque mode).

Modelled on ETH ``asctec_hl_firmware/sdk.c`` (SDK_mainloop at 1 kHz) and ``uart.c``:

* uplink bytes are parsed with the one codec (onboard.links.asctec.protocol); every frame
  is counted (rx_packets / rx_packets_good as in ETH's STATUS), ACKs echo the flag byte;
* MOTORS runs ETH's start/stop sequence: stick (thrust 0, full yaw) to the LLP until the
  LLP reports the new motor state, at most 1.5 s, then neutral;
* SUBSCRIPTION sets the IMU / STATUS periods; TIMESYNC filters the clock offset;
* CONTROL_LL is passed to the LLP's attitude controller; CONTROL_THRUST_TORQUE is mixed
  into rotor speeds (onboard.model.mixer) and sent as direct motor bytes;
* command loss: control is dropped when no control packet came for more than
  command_timeout_s (the LLP then flies its emergency descent) and taken back after
  resume_after_s of packets with no gap longer than resume_max_gap_s.

Time is an integer 1 ms tick; bytes that arrive between ticks are parsed at the next one.
"""

from __future__ import annotations

import numpy as np

from onboard.links.asctec import protocol as proto
from onboard.model.airframe import Airframe
from onboard.model.mixer import mixer_for
from sim_vehicle.vehicle.firmware.llp import LlCommand, Llp
from sim_vehicle.vehicle.firmware.settings import HlpSettings, seconds_to_ticks

_RAD_S_TO_RPM = proto.RPM_PER_RAD_S
_STARTING, _STOPPING = proto.MotorState.STARTING, proto.MotorState.STOPPING
_RUNNING, _OFF = proto.MotorState.RUNNING, proto.MotorState.OFF
_SRC_THRUST_TORQUE, _SRC_CONTROL_LL = proto.ControlSource.THRUST_TORQUE, proto.ControlSource.CONTROL_LL
_NEVER = 1 << 62          # "no such tick" of the next-tick rules (an int, compared with ticks)


class Hlp:
    def __init__(self, airframe: Airframe, llp: Llp, settings: HlpSettings | None = None, *,
                 in_control: bool = False, hover_command: bool = False):
        self.airframe = airframe
        self.llp = llp
        self.settings = s = settings or HlpSettings()
        self.parser = proto.FrameParser("uplink")
        self._mixer = mixer_for(airframe)
        self._rotor = np.zeros(4)
        self.command = LlCommand()
        self.imu_period_ms = s.imu_period_ms
        self.status_period_ms = s.status_period_ms
        self.timesync_period_ms = s.timesync_period_ms
        self._timeout_ticks = seconds_to_ticks(s.command_timeout_s)
        self._resume_ticks = seconds_to_ticks(s.resume_after_s)
        self._gap_ticks = seconds_to_ticks(s.resume_max_gap_s)
        self._sequence_ticks = seconds_to_ticks(s.motor_sequence_timeout_s)
        self._pending: list[tuple[int, bytes]] = []
        self.in_control = in_control
        self.control_source = proto.ControlSource.NONE
        self._last_control_tick: int | None = 0 if in_control else None
        self._streak_start: int | None = 0 if in_control else None
        self.last_control_sequence = 0
        self.command_timeouts = 0
        self.control_packets = 0
        self.motor_state = proto.MotorState.RUNNING if llp.motors_on else proto.MotorState.OFF
        self._sequence_start = 0
        self._control_ll_counts = (0, 0, 0, 0)
        self._direct_bytes = (0, 0, 0, 0)
        self._direct_speeds: np.ndarray | None = None
        self.clock_offset_us = 0          # HLP clock = tick·1000 µs + offset
        self.timesync_offset_us = 0
        self.packets_by_type: dict[int, int] = {}
        # injected CRC errors (HlpSettings.fault_crc_error_rate): their own seeded stream
        self._fault_rng = np.random.default_rng(0x0BAD) if s.fault_crc_error_rate > 0.0 else None
        self.frames_corrupted = 0
        if in_control and hover_command:
            # airborne start: hold a hover command until the ground's first packet
            self._set_thrust_torque(0, airframe.mass_kg * airframe.gravity_m_s2, (0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ input

    def receive(self, data: bytes, tick: int) -> None:
        """Uplink bytes arriving at `tick` (parsed by the mainloop of that tick)."""
        if data:
            self._pending.append((tick, bytes(data)))

    def clock_us(self, tick: int) -> int:
        return tick * 1000 + self.clock_offset_us

    @property
    def rx_packets(self) -> int:
        return self.parser.frames_seen

    @property
    def rx_packets_good(self) -> int:
        return self.parser.frames_crc_ok

    # ------------------------------------------------------------------ mainloop

    def update(self, tick: int, x: np.ndarray, specific_force) -> bytes:
        """HLP mainloop at `tick`; writes the LLP command, returns the downlink bytes."""
        out: list[bytes] = []
        # 1. parse what has arrived
        if self._pending:
            rest = []
            for k, data in self._pending:
                if k <= tick:
                    for pkt, flag in self.parser.feed_frames(data):
                        self._handle(pkt, flag, tick, out)
                else:
                    rest.append((k, data))
            self._pending = rest
        # 2. command loss
        if self.in_control and tick - self._last_control_tick > self._timeout_ticks:
            self.in_control = False
            # Counted while the motors run under serial control: that is the loss the LLP's
            # emergency descent covers. An onboard that stops commanding once it has asked for
            # the motors to stop (landed, disarmed: the HLP sends the stop stick sequence itself)
            # ends its flight; counting that made every landed flight report one timeout.
            if self.llp.motors_on and self.motor_state == _RUNNING:
                self.command_timeouts += 1
        # 3. motor sequence / normal operation -> LLP command
        self._write_llp_command(tick)
        return self.telemetry(tick, x, specific_force, out)

    def telemetry(self, tick: int, x: np.ndarray, specific_force, out: list[bytes]) -> bytes:
        """Step 4 of the mainloop: the frames due at `tick` after `out` (the mainloop's ACKs),
        as sent. Changes nothing the mainloop reads, so it is also the whole HLP mainloop of a
        tick before next_change_tick (AutopilotBoard.step)."""
        p = self.imu_period_ms
        if p and tick % p == 0:
            # the IMU frame, encoded straight from the LLP's fusion values
            roll, pitch, yaw, wx, wy, wz, ax, ay, az, h, climb, m0, m1, m2, m3 = \
                self.llp.imu_values(x, specific_force)
            if self.settings.fault_swap_roll_pitch:
                roll, pitch, wx, wy = pitch, roll, wy, wx
            out.append(proto.encode_imu(self.clock_us(tick), ax, ay, az, wx, wy, wz, roll, pitch, yaw,
                                        h, climb, m0, m1, m2, m3))
        p = self.status_period_ms
        if p and (tick + 20) % p == 0:
            out.append(proto.encode_downlink(self.status(tick)))
        p = self.timesync_period_ms
        if p and tick % p == 0 and tick > 0:
            out.append(proto.encode_downlink(proto.TimeSync(self.clock_us(tick), 0)))
        if not out:
            return b""
        if self._fault_rng is not None:
            out = [self._corrupt(f) for f in out]
        return out[0] if len(out) == 1 else b"".join(out)

    def _corrupt(self, frame: bytes) -> bytes:
        """With probability fault_crc_error_rate, the frame with its CRC's low byte flipped."""
        if self._fault_rng.random() >= self.settings.fault_crc_error_rate:
            return frame
        self.frames_corrupted += 1
        return frame[:-2] + bytes((frame[-2] ^ 0xFF,)) + frame[-1:]

    # The next-tick rules below hold their answer for every tick from `tick` up to it (each
    # term is a fixed tick or tick + 1): AutopilotBoard keeps them until the state changes.
    # Called on every event of a simulation (the hot path): plain comparisons, no min()/max().

    def next_change_tick(self, tick: int) -> int:
        """The first tick after `tick` at which this HLP's mainloop may change its state or
        its LLP command (motor sequence, command timeout, bytes to parse); _NEVER if none."""
        ms = self.motor_state
        if ms == _STARTING or ms == _STOPPING:
            return tick + 1
        nxt = _NEVER
        if self.in_control:
            nxt = self._last_control_tick + self._timeout_ticks + 1
            if nxt <= tick:
                nxt = tick + 1
        for k, _ in self._pending:
            if k <= tick:
                k = tick + 1
            if k < nxt:
                nxt = k
        return nxt

    def next_telemetry_tick(self, tick: int) -> int:
        """The first tick after `tick` at which telemetry is due; _NEVER if none."""
        nxt = _NEVER
        p = self.imu_period_ms
        if p:
            nxt = (tick // p + 1) * p
        p = self.status_period_ms
        if p:
            k = ((tick + 20) // p + 1) * p - 20    # smallest k > tick with (k + 20) % p == 0
            if k < nxt:
                nxt = k
        p = self.timesync_period_ms
        if p:
            k = (tick // p + 1) * p
            if k < nxt:
                nxt = k
        return nxt

    # ------------------------------------------------------------------ packets

    def _handle(self, pkt, flag: int, tick: int, out: list[bytes]) -> None:
        t = pkt.TYPE
        self.packets_by_type[t] = self.packets_by_type.get(t, 0) + 1
        if flag & proto.ACK_REQUEST:
            out.append(proto.encode_downlink(proto.Ack(flag)))
        if t == proto.TYPE_CONTROL_THRUST_TORQUE:
            if self._control_packet(tick):
                self._set_thrust_torque(pkt.sequence, pkt.thrust_n, pkt.torque_body_nm)
        elif t == proto.TYPE_CONTROL_LL:
            if self._control_packet(tick):
                self.control_source = proto.ControlSource.CONTROL_LL
                self._control_ll_counts = pkt.counts()
        elif t == proto.TYPE_MOTORS:
            self.motor_state = proto.MotorState.STARTING if pkt.start else proto.MotorState.STOPPING
            self._sequence_start = tick
        elif t == proto.TYPE_SUBSCRIPTION:
            if not self.settings.fault_ignore_imu_subscription:
                self.imu_period_ms = pkt.imu_period_ms
            if pkt.status_period_ms is not None:
                self.status_period_ms = pkt.status_period_ms
        elif t == proto.TYPE_TIMESYNC:
            self._timesync(pkt, tick)
        # POSITION_UPDATE and BAUDRATE: counted (and acknowledged), not used

    def _control_packet(self, tick: int) -> bool:
        """Book-keeping of one control packet; False when the serial switch is off."""
        self.control_packets += 1
        if not self.llp.settings.serial_switch_on:
            return False
        if self._last_control_tick is None or tick - self._last_control_tick > self._gap_ticks:
            self._streak_start = tick
        self._last_control_tick = tick
        if not self.in_control and tick - self._streak_start >= self._resume_ticks:
            self.in_control = True
        return True

    def _set_thrust_torque(self, seq: int, thrust_n: float, torque) -> None:
        self.control_source = proto.ControlSource.THRUST_TORQUE
        self.last_control_sequence = seq
        w = self._mixer.mix(thrust_n, torque, self._rotor)
        to_byte = proto.motor_byte_from_rpm
        w0, w1, w2, w3 = w.tolist()
        self._direct_bytes = (to_byte(w0 * _RAD_S_TO_RPM), to_byte(w1 * _RAD_S_TO_RPM),
                              to_byte(w2 * _RAD_S_TO_RPM), to_byte(w3 * _RAD_S_TO_RPM))
        # quantised: the LLP turns the bytes back into rpm; otherwise it gets the exact speeds
        self._direct_speeds = None if self.settings.quantize_motor_commands else w.copy()

    def _timesync(self, pkt: proto.TimeSync, tick: int) -> None:
        # sdk.c synchronizeTime: offset ≈ ts1 − (tc1 + t_rx)/2, low-passed (0.1 per packet);
        # a jump over 100 ms resets the clock to the ground's time.
        now = self.clock_us(tick)
        est = pkt.ts1_us - (pkt.tc1_us + now) // 2
        if abs(est) > 100_000:
            self.clock_offset_us += pkt.ts1_us - now
            self.timesync_offset_us = 0
        else:
            self.timesync_offset_us = (9 * self.timesync_offset_us + est) // 10
            self.clock_offset_us += est // 10

    # ------------------------------------------------------------------ LLP command

    def _write_llp_command(self, tick: int) -> None:
        cmd = self.command
        llp = self.llp
        ms = self.motor_state
        if ms == _STARTING or ms == _STOPPING:
            starting = ms == _STARTING
            done = llp.motors_on if starting else not llp.motors_on
            if tick - self._sequence_start >= self._sequence_ticks or done:
                cmd.set_attitude(0, 0, 0, 0)     # neutral
                self.motor_state = (proto.MotorState.RUNNING if llp.motors_on else proto.MotorState.OFF)
            else:
                sign = llp.settings.start_sign if starting else llp.settings.stop_sign
                cmd.set_attitude(0, 0, sign * proto.STICK_MAX, 0)
            return
        self.motor_state = _RUNNING if llp.motors_on else _OFF
        if not self.in_control:
            cmd.disable()
        elif self.control_source == _SRC_THRUST_TORQUE:
            cmd.set_direct(self._direct_bytes, self._direct_speeds)
        elif self.control_source == _SRC_CONTROL_LL:
            cmd.set_attitude(*self._control_ll_counts)
        else:
            cmd.disable()

    # ------------------------------------------------------------------ telemetry

    def status(self, tick: int) -> proto.Status:
        p = self.parser
        llp = self.llp
        return proto.Status(
            timestamp_us=self.clock_us(tick), battery_v=llp.settings.battery_v,
            flight_mode=llp.flight_mode, flight_time_s=llp.flight_time_s,
            cpu_load_percent=self.settings.cpu_load_percent, motors=self.motor_state,
            rx_packets=p.frames_seen, rx_packets_good=p.frames_crc_ok,
            timesync_offset_us=self.timesync_offset_us, rx_bad_crc=p.bad_crc,
            rx_bad_length=p.bad_length, rx_unknown_type=p.unknown_type, rx_bad_value=p.bad_value,
            command_timeouts=self.command_timeouts,
            control_source=self.control_source if self.in_control else proto.ControlSource.NONE,
            llp_mode=int(llp.mode), last_control_sequence=self.last_control_sequence)

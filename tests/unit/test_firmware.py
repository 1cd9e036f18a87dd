"""Emulated HLP and LLP firmware (sim_vehicle/vehicle/firmware), on a frozen truth state.

The plant is not needed here: the firmware sees a state vector we hold fixed (hovering at
2 m, or resting on the ground), which makes the timing rules exact to the tick.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.links.asctec import protocol as P
from onboard.model.airframe import RPM_TO_RAD_S, load_airframe
from sim_vehicle.vehicle.firmware import (AutopilotBoard, FirmwareSettings, HlpSettings, LlCommand, Llp,
                                  LlpMode, LlpSettings, SensorSettings)


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def state(z=2.0, rotors=0.0):
    x = np.zeros(17)
    x[2] = z
    x[6] = 1.0
    x[13:17] = rotors
    return x


G = np.array([0.0, 0.0, 9.81])


class Bench:
    """Drives a board tick by tick (skipping to events like the vehicle does)."""

    def __init__(self, board, x):
        self.board = board
        self.x = x
        self.tick = 0
        self.downlink = P.FrameParser("downlink")
        self.packets: list[tuple[int, object]] = []
        self.rotor_log: list[tuple[int, np.ndarray]] = []

    def send(self, pkt, *, ack=False, flag=0, at=None):
        self.board.receive(P.encode_uplink(pkt, ack=ack, flag=flag), self.tick if at is None else at)

    def send_raw(self, data):
        self.board.receive(data, self.tick)

    def run_to(self, k_end, every_tick=False):
        while self.tick < k_end:
            k = self.tick
            out = self.board.update(k, self.x, G)
            for p in self.downlink.feed(out):
                self.packets.append((k, p))
            self.rotor_log.append((k, self.board.rotor_command_rad_s.copy()))
            nxt = k + 1 if every_tick else self.board.next_event_tick(k)
            self.tick = min(nxt, k_end)

    def of_type(self, cls):
        return [(k, p) for k, p in self.packets if isinstance(p, cls)]


def airborne(af, **kw):
    """In flight at 2 m, frozen while sinking at 1 m/s (so that the emergency descent
    never sees a touchdown and the LLP stays in EMERGENCY)."""
    settings = FirmwareSettings(sensors=SensorSettings.noiseless(), **kw)
    x = state(2.0, af.hover_rotor_speed_rad_s)
    x[5] = -1.0
    return Bench(AutopilotBoard(af, settings, airborne=True, boot_height_m=0.0), x)


def on_ground(af, **kw):
    settings = FirmwareSettings(sensors=SensorSettings.noiseless(), **kw)
    return Bench(AutopilotBoard(af, settings, airborne=False), state(0.0))


def thrust_torque(af, seq=0, torque=(0.0, 0.0, 0.0)):
    return P.ControlThrustTorque(seq, af.mass_kg * af.gravity_m_s2, torque)


# ------------------------------------------------------------------ command timeout

def test_command_timeout_not_before_300_ms_and_by_301(af):
    b = airborne(af)
    for i in range(10):                       # packets at 0, 20, ..., 180 ms
        b.run_to(20 * i)
        b.send(thrust_torque(af, i))
    last = 180
    b.run_to(last + 300)
    b.run_to(last + 301)                      # the mainloop of tick 480 has run
    hlp, llp = b.board.hlp, b.board.llp
    assert hlp.in_control and llp.mode == LlpMode.DIRECT and hlp.command_timeouts == 0
    b.run_to(last + 302)                      # ... and now the one of tick 481
    assert not hlp.in_control and hlp.command_timeouts == 1
    assert llp.mode == LlpMode.EMERGENCY and llp.motors_on


def test_airborne_start_times_out_without_any_packet(af):
    b = airborne(af)
    b.run_to(301)
    assert b.board.hlp.in_control
    b.run_to(302)
    assert not b.board.hlp.in_control and b.board.llp.mode == LlpMode.EMERGENCY


def test_resume_needs_300_ms_of_good_packets(af):
    b = airborne(af)
    b.run_to(400)
    assert b.board.llp.mode == LlpMode.EMERGENCY
    start = 1000
    for k in range(start, start + 281, 20):   # 1000 .. 1280: 280 ms of packets
        b.run_to(k)
        b.send(thrust_torque(af, k))
    b.run_to(start + 299)
    b.send(thrust_torque(af, 1))              # 299 ms after the first: not yet
    b.run_to(start + 300)
    assert not b.board.hlp.in_control and b.board.llp.mode == LlpMode.EMERGENCY
    b.send(thrust_torque(af, 1))              # 300 ms after the first
    b.run_to(start + 301)
    assert b.board.hlp.in_control and b.board.llp.mode == LlpMode.DIRECT


def test_a_gap_restarts_the_resume_streak(af):
    b = airborne(af)
    b.run_to(400)
    for k in (1000, 1050, 1100, 1150, 1300, 1350, 1400, 1450, 1500, 1550):   # 150 ms gap at 1150
        b.run_to(k)
        b.send(thrust_torque(af))
    b.run_to(1551)
    assert not b.board.hlp.in_control         # only 250 ms since the gap
    b.run_to(1600)
    b.send(thrust_torque(af))
    b.run_to(1601)
    assert b.board.hlp.in_control


def test_corrupted_control_packets_do_not_keep_control(af):
    b = airborne(af)
    frame = bytearray(P.encode_uplink(thrust_torque(af)))
    frame[-1] ^= 0xFF
    for k in range(0, 600, 20):
        b.run_to(k)
        b.send_raw(bytes(frame))
    b.run_to(600)
    assert not b.board.hlp.in_control and b.board.hlp.parser.bad_crc == 30


# ------------------------------------------------------------------ stick rule (LLP)

def _hold(llp, k0, ticks, yaw, thrust=0):
    cmd = LlCommand()
    x = state(0.0)
    for k in range(k0, k0 + ticks):
        cmd.set_attitude(0, 0, yaw, thrust)
        llp.update(k, cmd, x, G)
    cmd.set_attitude(0, 0, 0, 0)
    llp.update(k0 + ticks, cmd, x, G)
    return k0 + ticks + 1


def test_stick_rule_0_4_s_does_nothing_0_5_s_starts(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless())
    k = _hold(llp, 0, 400, +2047)
    assert not llp.motors_on and llp.mode == LlpMode.OFF
    k = _hold(llp, k, 501, +2047)
    assert llp.motors_on and llp.mode == LlpMode.IDLE
    np.testing.assert_allclose(llp.rotor_command_rad_s, af.rotor_speed_idle_rad_s)


def test_stick_rule_exact_tick(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless())
    cmd = LlCommand()
    x = state(0.0)
    for k in range(500):                     # ticks 0..499: 499 ms held
        cmd.set_attitude(0, 0, 2047, 0)
        llp.update(k, cmd, x, G)
    assert not llp.motors_on
    llp.update(500, cmd, x, G)               # 500 ms after the first tick
    assert llp.motors_on


def test_stick_rule_direction_threshold_and_neutral(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless())
    k = _hold(llp, 0, 600, -2047)            # full right: not the default start direction
    assert not llp.motors_on
    k = _hold(llp, k, 600, +1700)            # ETH's clamped command: not "full"
    assert not llp.motors_on
    k = _hold(llp, k, 600, +2047, thrust=500)   # thrust not at minimum
    assert not llp.motors_on
    # holding on after the start does not stop again: neutral must come first
    cmd = LlCommand()
    x = state(0.0)
    for kk in range(k, k + 1500):
        cmd.set_attitude(0, 0, 2047, 0)
        llp.update(kk, cmd, x, G)
    assert llp.motors_on and llp.motor_starts == 1
    k = _hold(llp, k + 1500, 1, 0)
    k = _hold(llp, k, 501, +2047)            # default: the same direction stops
    assert not llp.motors_on and llp.motor_stops == 1


def test_stick_direction_is_configurable(af):
    llp = Llp(af, LlpSettings(stick_start_yaw="right", stick_stop_yaw="left"), SensorSettings.noiseless())
    k = _hold(llp, 0, 600, +2047)
    assert not llp.motors_on
    k = _hold(llp, k, 600, -2047)
    assert llp.motors_on
    k = _hold(llp, k, 600, -2047)
    assert llp.motors_on
    k = _hold(llp, k, 600, +2047)
    assert not llp.motors_on
    with pytest.raises(ValueError):
        LlpSettings(stick_start_yaw="up")


# ------------------------------------------------------------------ motors through the HLP

def test_motors_packet_starts_and_stops_via_the_stick(af):
    b = on_ground(af)
    b.send(P.Motors(True), ack=True, flag=0x31)
    b.run_to(499)
    assert not b.board.llp.motors_on          # the LLP needs 0.5 s of stick
    b.run_to(502)
    assert b.board.llp.motors_on
    assert b.board.hlp.motor_state == P.MotorState.RUNNING
    acks = b.of_type(P.Ack)
    assert [a.flag for _, a in acks] == [0x31]
    b.run_to(1000)
    status = b.of_type(P.Status)[-1][1]
    assert status.motors == P.MotorState.RUNNING and status.llp_mode == LlpMode.IDLE
    # idle on the ground without commands stays idle (no emergency, motors stay on)
    b.run_to(5000)
    assert b.board.llp.motors_on and b.board.llp.mode == LlpMode.IDLE
    b.send(P.Motors(False))
    b.run_to(5600)
    assert not b.board.llp.motors_on and b.board.hlp.motor_state == P.MotorState.OFF


def test_thrust_torque_needs_started_motors(af):
    b = on_ground(af)
    for k in range(0, 1000, 20):
        b.run_to(k)
        b.send(thrust_torque(af))
    b.run_to(1000)
    assert b.board.hlp.in_control and not b.board.llp.motors_on
    assert all(np.all(r == 0.0) for _, r in b.rotor_log)


def test_random_uplink_bytes_never_move_a_motor(af):
    b = on_ground(af)
    rng = np.random.default_rng(11)
    data = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    for i, k in enumerate(range(0, 35_000, 7)):        # 200k bytes at ≈ 5.7 kB/s
        b.run_to(k)
        b.send_raw(data[i * 40:(i + 1) * 40])
    b.run_to(36_000)
    assert b.board.llp.motor_starts == 0 and not b.board.llp.motors_on
    assert all(np.all(r == 0.0) for _, r in b.rotor_log)
    assert b.board.hlp.parser.bytes_skipped > 190_000


# ------------------------------------------------------------------ mixing and motor bytes

def test_thrust_torque_is_mixed_into_direct_motor_bytes(af):
    b = airborne(af)
    b.send(P.ControlThrustTorque(7, af.mass_kg * af.gravity_m_s2, (0.0, 0.0, 0.0)))
    b.run_to(1)
    hover_rpm = af.hover_rotor_speed_rad_s / RPM_TO_RAD_S
    byte = P.motor_byte_from_rpm(hover_rpm)
    assert b.board.hlp.command.motor_bytes == (byte,) * 4
    np.testing.assert_allclose(b.board.rotor_command_rad_s, P.rpm_from_motor_byte(byte) * RPM_TO_RAD_S)
    # positive roll torque raises the left side: motor 4 (y = +l) faster than motor 2
    b.send(P.ControlThrustTorque(8, 5.0, (0.05, 0.0, 0.0)))
    b.run_to(2)
    m = b.board.hlp.command.motor_bytes
    assert m[3] > m[1] and m[0] == m[2]
    assert b.board.hlp.last_control_sequence == 8


def test_unquantised_mode_passes_exact_speeds(af):
    b = airborne(af, hlp=HlpSettings(quantize_motor_commands=False))
    b.send(P.ControlThrustTorque(1, 5.0, (0.0, 0.01, 0.0)))
    b.run_to(1)
    from onboard.model.mixer import mix
    np.testing.assert_allclose(b.board.rotor_command_rad_s, mix(5.0, (0.0, 0.01, 0.0), af))


def test_direct_bytes_map_to_rpm_in_the_llp(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless(), motors_on=True)
    cmd = LlCommand()
    cmd.set_direct((1, 50, 100, 200))
    llp.update(0, cmd, state(), G)
    expect = [(301 * b + 8600) / 8 * RPM_TO_RAD_S for b in (1, 50, 100, 200)]
    np.testing.assert_allclose(llp.rotor_command_rad_s, expect)


def test_direct_commands_follow_bytes_and_exact_speeds(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless(), motors_on=True)
    cmd = LlCommand()
    b = (1, 50, 100, 200)
    cmd.set_direct(b)
    llp.update(0, cmd, state(), G)
    from_bytes = llp.rotor_command_rad_s.copy()
    exact = np.full(4, 500.0)
    cmd.set_direct(b, exact)
    llp.update(1, cmd, state(), G)
    np.testing.assert_array_equal(llp.rotor_command_rad_s, exact)
    cmd.set_direct(b)                           # the same byte tuple again: its speeds, not the exact ones
    llp.update(2, cmd, state(), G)
    np.testing.assert_array_equal(llp.rotor_command_rad_s, from_bytes)
    assert llp.mode == LlpMode.DIRECT


def test_control_ll_runs_the_llp_attitude_controller(af):
    b = airborne(af)
    for k in range(0, 400, 20):
        b.run_to(k)
        b.send(P.ControlLL(roll_rad=0.1, pitch_rad=0.0, yaw_rate_rad_s=0.0, thrust_n=4.9))
    b.run_to(400)
    llp = b.board.llp
    assert llp.mode == LlpMode.ATTITUDE and b.board.next_event_tick(400) == 401
    w = llp.rotor_command_rad_s
    assert w[3] > w[1]                         # roll right-hand about x: left side up


# ------------------------------------------------------------------ telemetry

def test_default_periods_and_subscription(af):
    b = airborne(af)
    for k in range(0, 2000, 50):               # keep control
        b.run_to(k)
        b.send(thrust_torque(af))
    b.run_to(2000)
    imu = b.of_type(P.Imu)
    status = b.of_type(P.Status)
    assert [k for k, _ in imu][:3] == [0, 20, 40] and len(imu) == 100
    assert [k for k, _ in status] == [480, 980, 1480, 1980]
    b.send(P.Subscription(imu_period_ms=10, status_period_ms=0), ack=True)
    for k in range(2000, 3000, 50):
        b.run_to(k)
        b.send(thrust_torque(af))
    b.run_to(3000)
    assert len([1 for k, _ in b.of_type(P.Imu) if k >= 2000]) == 100
    assert not [1 for k, _ in b.of_type(P.Status) if k >= 2000]
    assert b.of_type(P.Ack)


def test_event_skipping_in_direct_mode(af):
    b = airborne(af)
    b.send(thrust_torque(af))
    b.run_to(1)
    assert b.board.next_event_tick(1) == 20         # next IMU, nothing in between


@pytest.mark.parametrize("mode", ["direct", "attitude"])
def test_step_sends_what_full_mainloops_send(af, mode):
    """AutopilotBoard.step runs only the telemetry and the LLP (in direct mode its clock) at
    the ticks before the HLP's next change: at every tick the bytes (noise, and STATUS's
    flight time read before the tick counts, included) and the rotor command are a full
    mainloop's."""
    sub = P.encode_uplink(P.Subscription(imu_period_ms=10, status_period_ms=20))   # STATUS at 1000

    def packet(k):
        if mode == "direct":
            return P.encode_uplink(thrust_torque(af, k // 20, (0.0, 0.001 * (k % 7), 0.0)))
        return P.encode_uplink(P.ControlLL(roll_rad=0.01 * (k % 5), pitch_rad=0.0, yaw_rate_rad_s=0.1,
                                           thrust_n=af.mass_kg * af.gravity_m_s2))

    x = state(2.0, af.hover_rotor_speed_rad_s)
    full = AutopilotBoard(af, FirmwareSettings(), seed=3, airborne=True)
    stepped = AutopilotBoard(af, FirmwareSettings(), seed=3, airborne=True)
    end = 2100
    sent, rotors = {}, {}
    for k in range(end):
        if k % 20 == 5:                           # between the STATUS ticks
            full.receive(sub if k == 5 else packet(k), k)
        sent[k] = full.update(k, x, G)
        rotors[k] = full.rotor_command_rad_s.copy()
    k = 0
    while k < end:
        if k % 20 == 5:
            stepped.receive(sub if k == 5 else packet(k), k)
        data, nxt = stepped.step(k, x, G)
        assert data == sent.pop(k), k
        assert np.array_equal(stepped.rotor_command_rad_s, rotors[k]), k
        # a runner also stops between events (a Vicon frame, a control instant)
        k = min(nxt, k + 20 - (k - 5) % 20, k + 7 if k % 3 else nxt, end)
    assert not any(sent.values())                 # the ticks step skipped send nothing
    assert full.counters() == stepped.counters()
    assert stepped.llp.mode == (LlpMode.DIRECT if mode == "direct" else LlpMode.ATTITUDE)


def test_imu_content_is_the_fused_truth(af):
    board = AutopilotBoard(af, FirmwareSettings(sensors=SensorSettings.noiseless()), airborne=True)
    b = Bench(board, state(2.0, af.hover_rotor_speed_rad_s))
    from onboard.model import quaternion as quat
    b.x[6:10] = quat.from_euler(0.1, -0.2, 0.3)
    b.x[10:13] = (0.01, 0.02, -0.03)
    b.x[5] = -0.5
    b.run_to(1)
    (k, imu), = b.of_type(P.Imu)
    assert imu.roll_rad == pytest.approx(0.1, abs=2e-4) and imu.pitch_rad == pytest.approx(-0.2, abs=2e-4)
    assert imu.yaw_rad == pytest.approx(0.3, abs=2e-4)
    assert imu.angular_velocity_body_rad_s == pytest.approx((0.01, 0.02, -0.03), abs=3e-4)
    assert imu.specific_force_body_m_s2 == pytest.approx((0, 0, 9.81), abs=1e-2)
    assert imu.height_m == pytest.approx(2.0) and imu.climb_rate_m_s == pytest.approx(-0.5)
    assert imu.rotor_speed_rad_s == pytest.approx((af.hover_rotor_speed_rad_s,) * 4, abs=2.1)


def test_sensor_noise_and_bias_are_seeded(af):
    sens = SensorSettings(gyro_noise_rad_s=0.01, gyro_bias_rad_s=(0.05, 0.0, 0.0))

    def samples(seed):
        llp = Llp(af, LlpSettings(), sens, rng=np.random.default_rng(seed))
        return np.array([llp.fusion(state(), G).rates for _ in range(4000)])
    a, b2 = samples(1), samples(1)
    np.testing.assert_array_equal(a, b2)
    assert np.mean(a[:, 0]) == pytest.approx(0.05, abs=0.001)
    assert np.std(a[:, 1]) == pytest.approx(0.01, rel=0.05)
    assert not np.array_equal(a, samples(2))


def test_fusion_noise_is_the_generators_stream_in_order(af):
    # 11 variates per sample, in the Generator's order, however many the LLP draws at a time
    llp = Llp(af, LlpSettings(), SensorSettings(gyro_noise_rad_s=0.01), rng=np.random.default_rng(3))
    z = np.random.default_rng(3).standard_normal((150, 11))
    rates = np.array([llp.fusion(state(), G).rates for _ in range(150)])
    np.testing.assert_array_equal(rates, 0.01 * z[:, 3:6])


def test_fusion_and_attitude_kernels_are_their_formulas(af):
    """The LLP's kernels (one work array) compute the fusion sample and the attitude torque
    with the float operations written out here, to the bit, on random states and noise."""
    sens = SensorSettings(angle_noise_rad=0.01, gyro_noise_rad_s=0.02, accel_noise_m_s2=0.1,
                          angle_bias_rad=(0.01, -0.02, 0.03), gyro_bias_rad_s=(0.001, 0.002, -0.003),
                          accel_bias_m_s2=(0.1, -0.2, 0.05), height_bias_m=0.3, height_noise_m=0.02,
                          climb_rate_noise_m_s=0.05)
    llp = Llp(af, LlpSettings(), sens, rng=np.random.default_rng(11), boot_height_m=0.4)
    z = np.random.default_rng(11).standard_normal((3000, 11))
    rng = np.random.default_rng(5)
    s = LlpSettings()
    wn, zeta, j = s.attitude_natural_frequency_rad_s, s.attitude_damping, af.inertia_kg_m2
    kp, kd = wn * wn, 2.0 * zeta * wn
    for i in range(3000):
        x = rng.normal(size=17)
        x[6:10] /= np.linalg.norm(x[6:10])
        sf = rng.normal(size=3)
        n = z[i]
        q0, q1, q2, q3 = (float(v) for v in x[6:10])
        e0 = math.atan2(2.0 * (q0 * q1 + q2 * q3), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
        e1 = math.asin(min(1.0, max(-1.0, 2.0 * (q0 * q2 - q1 * q3))))
        e2 = math.atan2(2.0 * (q0 * q3 + q1 * q2), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)
        yaw = e2 + sens.angle_bias_rad[2] + sens.angle_noise_rad * n[2]
        want = [e0 + sens.angle_bias_rad[0] + sens.angle_noise_rad * n[0],
                e1 + sens.angle_bias_rad[1] + sens.angle_noise_rad * n[1],
                math.atan2(math.sin(yaw), math.cos(yaw))]
        want += [x[10 + k] + sens.gyro_bias_rad_s[k] + sens.gyro_noise_rad_s * n[3 + k] for k in range(3)]
        want += [sf[k] + sens.accel_bias_m_s2[k] + sens.accel_noise_m_s2 * n[6 + k] for k in range(3)]
        want += [x[2] - 0.4 + sens.height_bias_m + sens.height_noise_m * n[9],
                 x[5] + sens.climb_rate_noise_m_s * n[10]]
        if i % 2:
            got = llp.imu_values(x, sf)
            assert got[:11] == tuple(want) and got[11:] == tuple(x[13:17]), i
        else:
            roll_d, pitch_d, yaw_rate_d = rng.normal(size=3)
            llp._attitude_control(roll_d, pitch_d, yaw_rate_d, 0.0, x, sf)
            tau = (float(j[0]) * (kp * (roll_d - want[0]) - kd * want[3]),
                   float(j[1]) * (kp * (pitch_d - want[1]) - kd * want[4]),
                   float(j[2]) * s.yaw_rate_gain_1_s * (yaw_rate_d - want[5]))
            assert tuple(llp._torque) == tau, i


def test_commands_ending_after_the_motors_stopped_are_no_timeout(af):
    # the end of a flight: the onboard asks for the motors to stop and commands no more; the HLP
    # lets go of serial control as after any gap, but counts a timeout only while the motors
    # run under serial control, not during its own stop sequence
    b = airborne(af)
    hlp, llp = b.board.hlp, b.board.llp
    b.send(thrust_torque(af))
    b.send(P.Motors(False))                     # the onboard's landed stop: no command after it
    b.run_to(3000)
    assert not llp.motors_on and not hlp.in_control
    assert hlp.command_timeouts == 0
    # the same silence with the motors running is a timeout
    b2 = airborne(af)
    b2.send(thrust_torque(af))
    b2.run_to(1000)
    assert not b2.board.hlp.in_control and b2.board.hlp.command_timeouts == 1


def test_status_counts_packets_and_timeouts(af):
    b = airborne(af)
    bad = bytearray(P.encode_uplink(thrust_torque(af)))
    bad[-2] ^= 1
    b.send(thrust_torque(af))
    b.send_raw(bytes(bad))
    b.send_raw(b"a*>" + bytes([3, P.TYPE_MOTORS, 0, 1, 2, 3, 0, 0]))   # bad length
    b.run_to(1000)
    st = b.of_type(P.Status)[-1][1]
    assert b.of_type(P.Status)[-1][0] == 980
    assert st.rx_packets == 2 and st.rx_packets_good == 1
    assert st.rx_bad_crc == 1 and st.rx_bad_length == 1
    assert st.command_timeouts == 1 and st.flight_mode & P.FlightMode.EMERGENCY
    assert st.control_source == P.ControlSource.NONE


def test_timesync(af):
    b = airborne(af)
    b.run_to(2001)
    (k, ts), = b.of_type(P.TimeSync)
    assert k == 2000 and ts.tc1_us == 2_000_000 and ts.ts1_us == 0
    ground_us = 1_700_000_000_000_000
    b.send(P.TimeSync(ts.tc1_us, ground_us))
    b.run_to(2010)
    assert abs(b.board.hlp.clock_us(2001) - ground_us) < 2000     # jumped to the ground's time
    b.run_to(2021)
    imu = b.of_type(P.Imu)[-1]
    assert imu[1].timestamp_us == b.board.hlp.clock_us(imu[0])


def test_serial_switch_off_ignores_control(af):
    b = airborne(af, llp=LlpSettings(serial_switch_on=False))
    for k in range(0, 1000, 20):
        b.run_to(k)
        b.send(thrust_torque(af))
    b.run_to(1000)
    assert not b.board.hlp.in_control
    assert not b.board.llp.flight_mode & P.FlightMode.SERIAL_ENABLED


def test_settings_are_validated():
    with pytest.raises(ValueError):
        HlpSettings(imu_period_ms=-1)
    with pytest.raises(ValueError):
        HlpSettings(command_timeout_s=0.0)
    with pytest.raises(ValueError):
        SensorSettings(gyro_noise_rad_s=-1.0)
    with pytest.raises(ValueError):
        LlpSettings(emergency_descent_m_s=math.nan)


def test_emergency_on_the_ground_switches_the_motors_off_after_0_5_s(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless(), motors_on=True)
    cmd = LlCommand()
    cmd.set_direct((100, 100, 100, 100))
    llp.update(0, cmd, state(1.0), G)
    cmd.disable()
    ground = state(0.0)                       # frozen: the vehicle cannot descend
    k = 1
    while llp.motors_on and k < 3000:
        llp.update(k, cmd, ground, G)
        k += 1
    assert llp.touchdowns == 1 and llp.mode == LlpMode.OFF
    assert 500 <= k <= 700
    assert np.all(llp.rotor_command_rad_s == 0.0)


def test_emergency_while_descending_keeps_flying(af):
    llp = Llp(af, LlpSettings(), SensorSettings.noiseless(), motors_on=True)
    cmd = LlCommand()
    cmd.set_direct((100, 100, 100, 100))
    llp.update(0, cmd, state(1.0), G)
    cmd.disable()
    falling = state(1.0)
    falling[5] = -1.0
    for k in range(1, 3000):
        llp.update(k, cmd, falling, G)
    assert llp.motors_on and llp.mode == LlpMode.EMERGENCY and llp.touchdowns == 0


def test_the_llp_reads_direct_motor_bytes_as_rotor_speeds_it_computed_before():
    # the LLP looks direct-command bytes up in the codec's table instead of converting each
    from onboard.links.asctec import protocol as proto
    from onboard.model.airframe import RPM_TO_RAD_S
    assert all(proto.MOTOR_BYTE_RAD_S[b] == proto.rpm_from_motor_byte(b) * RPM_TO_RAD_S for b in range(256))

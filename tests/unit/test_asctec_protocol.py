"""The HLP ground-link codec (onboard/links/asctec/protocol.py, asctec_protocol.md §2, §5)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from onboard.links.asctec import protocol as P


# ------------------------------------------------------------------ CRC

def test_crc_check_values():
    assert P.crc16(b"123456789") == 0x9DB8
    assert P.crc16(bytes(16)) == 0xBA19


def test_crc_table_equals_bitwise_formula():
    rng = np.random.default_rng(1)
    for n in (0, 1, 2, 7, 64, 300):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert P.crc16(data) == P.crc16_bitwise(data)
    for init in (0, 0xFF, 0x1234, 0xFFFF):
        assert P.crc16(b"\x00\x7f\xff", init) == P.crc16_bitwise(b"\x00\x7f\xff", init)


def test_crc_running_equals_one_shot():
    assert P.crc16(b"456789", P.crc16(b"123")) == P.crc16(b"123456789")


# ------------------------------------------------------------------ framing

START_MOTORS = bytes.fromhex("61 2A 3E 01 09 00 01 64 4B")


def test_start_motors_example_frame():
    # length byte = payload length (1): reproduces the published frame byte for byte
    assert P.encode_uplink(P.Motors(start=True)) == START_MOTORS
    parser = P.FrameParser("uplink")
    assert parser.feed_frames(START_MOTORS) == [(P.Motors(start=True), 0)]
    assert parser.frames_good == 1


def test_length_convention_is_payload_only():
    frame = P.encode_uplink(P.ControlThrustTorque(1, 5.0, (0.1, 0.2, 0.3)))
    assert frame[3] == 18 and len(frame) == 18 + 8
    assert P.frame_length(P.ControlThrustTorque(), "uplink") == 26


def test_ack_flag_and_crc_cover_flag():
    f0 = P.encode_uplink(P.Motors(False))
    f1 = P.encode_uplink(P.Motors(False), ack=True, flag=0x54)
    assert f0[5] == 0 and f1[5] == 0x55
    assert f0[-2:] != f1[-2:]          # the flag is inside the CRC
    assert P.FrameParser("uplink").feed_frames(f1) == [(P.Motors(False), 0x55)]


def test_downlink_frame_layout():
    frame = P.encode_downlink(P.Ack(0x55))
    assert frame[:2] == b"\xff\x09" and frame[2] == 1 and frame[3] == 0x11 and frame[4] == 0x55
    assert struct.unpack("<H", frame[5:7])[0] == P.crc16(bytes([0x11, 0x55]))


def test_imu_frame_is_44_bytes_with_38_byte_payload():
    frame = P.encode_downlink(P.Imu())
    assert len(frame) == 44 and frame[2] == 38


def test_direction_is_enforced():
    with pytest.raises(TypeError):
        P.encode_uplink(P.Imu())
    with pytest.raises(TypeError):
        P.encode_downlink(P.Motors(True))
    with pytest.raises(ValueError):
        P.FrameParser("sideways")


# ------------------------------------------------------------------ round trips

UPLINK_SAMPLES = [
    P.ControlLL.from_counts(100, -200, 300, 2000),
    P.PositionUpdate((1.234, -2.5, 0.75), -1.0, (0.1, -0.2, 0.3), 1, (100, 90, 80, 70, 60, 50), 7),
    P.Motors(True), P.Motors(False),
    P.Baudrate(1, 57600),
    P.TimeSync(-123456789012, 987654321098765),
    P.Subscription(10, 0, 0, 0, 0, 0, 250),
    P.Subscription(10, 100, 200, 200, 0, 0, None),
    P.ControlThrustTorque(65535, 4.905, (0.01, -0.02, 0.0005)),
]


@pytest.mark.parametrize("pkt", UPLINK_SAMPLES, ids=lambda p: type(p).__name__)
def test_uplink_round_trip(pkt):
    out = P.FrameParser("uplink").feed(P.encode_uplink(pkt))
    assert len(out) == 1
    got = out[0]
    assert type(got) is type(pkt)
    if isinstance(pkt, P.ControlThrustTorque):   # float32 on the wire
        assert got.sequence == pkt.sequence
        assert got.thrust_n == pytest.approx(pkt.thrust_n, rel=1e-7)
        assert got.torque_body_nm == pytest.approx(pkt.torque_body_nm, rel=1e-6)
    elif isinstance(pkt, P.PositionUpdate):
        assert got.position_m == pytest.approx(pkt.position_m, abs=1e-3)
        assert got.velocity_m_s == pytest.approx(pkt.velocity_m_s, abs=1e-3)
        assert got.heading_rad == pytest.approx(pkt.heading_rad, abs=1e-4)
        assert (got.bitfield, got.quality, got.count) == (pkt.bitfield, pkt.quality, pkt.count)
    elif isinstance(pkt, P.ControlLL):
        # ETH's encoder truncates the float32 of the value toward zero, so a value exactly on
        # a count may come back one count nearer zero (tests/unit/test_attitude_mode.py)
        assert all(abs(a - b) <= 1 and abs(a) <= abs(b) for a, b in zip(got.counts(), pkt.counts())) or \
            got.counts() == pkt.counts()
        assert got.roll_rad == pytest.approx(pkt.roll_rad, abs=1.01 * P.STICK_ANGLE_RAD_PER_COUNT)
        assert got.thrust_n == pytest.approx(pkt.thrust_n, abs=1.01 * P.THRUST_N_PER_COUNT)
    else:
        assert got == pkt


DOWNLINK_SAMPLES = [
    P.Imu(1_700_000_000_123_456, (0.5, -0.25, 9.81), (0.1, -0.2, 0.3), 0.2, -0.1, -2.5, 1.5, -0.75,
          (400.0, 450.0, 500.0, 860.0)),
    P.Status(123, 11.1, 1, 0x10, 0x61, 42, 20, -5, 6, P.MotorState.RUNNING, 1000, 990, 0, -321,
             3, 4, 5, 6, 7, P.ControlSource.THRUST_TORQUE, 2, 4242),
    P.TimeSync(1, 2),
    P.Ack(0x55),
]


@pytest.mark.parametrize("pkt", DOWNLINK_SAMPLES, ids=lambda p: type(p).__name__)
def test_downlink_round_trip(pkt):
    out = P.FrameParser("downlink").feed(P.encode_downlink(pkt))
    assert len(out) == 1
    got = out[0]
    assert type(got) is type(pkt)
    if isinstance(pkt, P.Imu):
        assert got.timestamp_us == pkt.timestamp_us
        assert got.specific_force_body_m_s2 == pytest.approx(pkt.specific_force_body_m_s2, abs=5e-3)
        assert got.angular_velocity_body_rad_s == pytest.approx(pkt.angular_velocity_body_rad_s, abs=1.4e-4)
        for a in ("roll_rad", "pitch_rad", "yaw_rad"):
            assert getattr(got, a) == pytest.approx(getattr(pkt, a), abs=1e-4)
        assert got.height_m == pytest.approx(pkt.height_m, abs=1e-3)
        assert got.climb_rate_m_s == pytest.approx(pkt.climb_rate_m_s, abs=1e-3)
        # direct-command scale: 37.6 rpm = 3.9 rad/s steps
        assert got.rotor_speed_rad_s == pytest.approx(pkt.rotor_speed_rad_s, abs=2.1)
    else:
        assert got == pkt


def test_imu_wire_units_and_signs():
    pkt = P.Imu(0, (0.0, 0.0, 9.81), (math.radians(1.5), 0.0, 0.0), math.radians(1.0), 0.0,
                math.radians(-90.0), 2.0, 0.5, (0.0, 0.0, 0.0, 0.0))
    payload = P.encode_downlink(pkt)[4:-2]
    ts, ax, ay, az, p, q, r, roll, pitch, yaw, h, dh, *motors = struct.unpack("<q3h3h2hHih6B", payload)
    assert az == 1000                       # +1 g up at rest, mg
    assert p == 100                         # 1.5 °/s / 0.015
    assert roll == 100                      # 1° in 0.01°
    assert yaw == 27000                     # −90° → 270.00°, 0..36000
    assert (h, dh) == (2000, 500)
    assert motors == [0] * 6


def _imu_frame_reference(ts, a, w, roll, pitch, yaw, h, dh, m):
    """IMU frame from the wire spec, written plainly: clamped counts, crc16_bitwise."""
    def count(v, k, lo, hi):
        return max(lo, min(hi, round(v * k)))
    i16, i32 = (-32768, 32767), (-2 ** 31, 2 ** 31 - 1)
    k_acc, k_w, k_ang = 1.0 / P.G_PER_MG_M_S2, 1.0 / P.RATE_RAD_S_PER_COUNT, 1.0 / P.ANGLE_RAD_PER_COUNT
    motors = [P.motor_byte_from_rpm(v * P.RPM_PER_RAD_S) if v * P.RPM_PER_RAD_S >= 1000.0 else 0
              for v in m]
    payload = struct.pack("<q3h3h2hHih6B", ts, *(count(v, k_acc, *i16) for v in a),
                          *(count(v, k_w, *i16) for v in w), count(roll, k_ang, *i16),
                          count(pitch, k_ang, *i16), round(yaw * k_ang) % 36000,
                          count(h, 1000.0, *i32), count(dh, 1000.0, *i16), *motors, 0, 0)
    body = bytes((P.TYPE_IMU,)) + payload
    return b"\xff\x09" + bytes((38,)) + body + struct.pack("<H", P.crc16_bitwise(body))


def test_imu_encoder_matches_the_wire_spec_on_random_and_edge_values():
    # encode_imu (the HLP's path), encode_downlink(Imu) and Imu.payload are one encoder:
    # byte for byte the plain reference above, also at the count limits and beyond them.
    rng = np.random.default_rng(7)
    edges = [0.0, -0.0, 5e-324, -5e-324, 0.5, -0.5, 1.5, -2.5, math.pi, -math.pi, 2 * math.pi,
             1e20, -1e20, 3.4e38, -1e300, 1e300, 1.7e308, 104.7, 104.8, 900.0]
    for k in (1.0 / P.G_PER_MG_M_S2, 1.0 / P.RATE_RAD_S_PER_COUNT, 1.0 / P.ANGLE_RAD_PER_COUNT, 1000.0):
        for c in (32767, 32767.5, 32768, -32768, -32768.5, -32769, 35999.5, 36000,
                  2 ** 31 - 1, 2 ** 31, -2 ** 31, -2 ** 31 - 1):
            edges += [c / k, math.nextafter(c / k, math.inf), math.nextafter(c / k, -math.inf)]
    edges += [P.rpm_from_motor_byte(b) / P.RPM_PER_RAD_S for b in range(202)]

    def value():
        u = rng.random()
        return (float(rng.choice(edges)) if u < 0.4 else float(rng.uniform(-50.0, 50.0)) if u < 0.7
                else float(rng.uniform(-1e5, 1e5)) if u < 0.85 else float(10.0 ** rng.uniform(-8, 40)))

    def outcome(f, *args):
        # a finite value whose count is no float (1.7e308 m/s²) fails in round(), everywhere
        try:
            return f(*args)
        except OverflowError:
            return OverflowError

    for i in range(20000):
        ts = int(rng.choice([0, 1, 2 ** 63 - 1, -2 ** 63, int(rng.integers(0, 2 ** 62))]))
        v = [value() for _ in range(11)]
        m = [abs(value()) if i % 2 else float(rng.uniform(0.0, 1000.0)) for _ in range(4)]
        pkt = P.Imu(ts, tuple(v[0:3]), tuple(v[3:6]), *v[6:11], tuple(m))
        want = outcome(_imu_frame_reference, ts, v[0:3], v[3:6], *v[6:11], m)
        assert outcome(P.encode_imu, ts, *v, *m) == want, (ts, v, m)
        assert outcome(P.encode_downlink, pkt) == want
        if want is not OverflowError:
            assert pkt.payload() == want[4:-2]


def test_imu_encoder_kernel_path_is_the_reference_on_in_range_counts():
    # counts within their fields come from imu_kernel.imu_telemetry_counts: on counts near
    # and at halves (round half to even), every sign, and values that are no Python float
    rng = np.random.default_rng(8)
    scale = np.array([P.G_PER_MG_M_S2] * 3 + [P.RATE_RAD_S_PER_COUNT] * 3 + [P.ANGLE_RAD_PER_COUNT] * 3
                     + [1e-3, 1e-3])
    limit = np.array([32767] * 8 + [2 ** 40, 2 ** 31 - 1, 32767])
    for i in range(50_000):
        counts = rng.integers(-limit, limit + 1) + rng.choice([0.0, 0.5, -0.5, 0.25, 0.4999999])
        v = [float(x) for x in counts * scale]
        if i % 3 == 0:
            v = [math.nextafter(x, math.inf if rng.random() < 0.5 else -math.inf) for x in v]
        m = [float(x) for x in rng.uniform(0.0, 1000.0, 4)]
        ts = int(rng.integers(-2 ** 63, 2 ** 63 - 1))
        assert P.encode_imu(ts, *v, *m) == _imu_frame_reference(ts, v[0:3], v[3:6], *v[6:11], m), (ts, v, m)
    for v in ([1, -2, 9, 0, 0, 1, 0, 0, 3, 1, 0], [np.float32(0.1)] * 11, [np.float64(-0.5)] * 11,
              [True] * 11, [10 ** 30] + [0.0] * 10):
        assert P.encode_imu(7, *v, 400, 500.0, 0, 700.0) == \
            _imu_frame_reference(7, v[0:3], v[3:6], *v[6:11], [400, 500.0, 0, 700.0]), v


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_imu_encoder_refuses_non_finite_values(bad):
    for k in range(11):
        v = [0.0, 0.0, 9.81, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]
        v[k] = bad
        pkt = P.Imu(5, tuple(v[0:3]), tuple(v[3:6]), *v[6:11], (400.0,) * 4)
        with pytest.raises(ValueError) as direct:
            P.encode_imu(5, *v, 400.0, 400.0, 400.0, 400.0)
        with pytest.raises(ValueError) as via_packet:
            P.encode_downlink(pkt)
        assert str(direct.value) == str(via_packet.value) == f"IMU values must be finite: {pkt}"
    if not bad > 0.0:
        # a rotor speed that is NaN or -inf reads as below 1000 rpm: motor byte 0
        frame = P.encode_imu(5, 0.0, 0.0, 9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                             bad, 400.0, 0.0, 0.0)
        assert frame[4 + 32] == 0 and frame[4 + 33] > 0


def test_control_ll_scaling_and_clamping():
    c = P.ControlLL(roll_rad=math.radians(51.175), pitch_rad=-math.radians(10.0),
                    yaw_rate_rad_s=math.radians(1000.0), thrust_n=10.0)
    pitch, roll, yaw, thrust = c.counts()
    assert roll == 2047 and pitch in (-400, -399)     # ETH truncates the float32 toward zero
    assert yaw == P.STICK_YAW_CMD_MAX            # clamped: a command cannot toggle the motors
    assert thrust == 2048                         # ETH: z·4096, 20 N full scale
    assert P.ControlLL(thrust_n=50.0).counts()[3] == 4096
    assert P.ControlLL(thrust_n=-1.0).counts()[3] == 0
    with pytest.raises(ValueError):
        P.ControlLL(thrust_n=float("nan")).payload()


def test_thrust_torque_refuses_bad_values_on_encode():
    for bad in (P.ControlThrustTorque(0, float("nan")), P.ControlThrustTorque(0, -1.0),
                P.ControlThrustTorque(0, 1.0, (float("inf"), 0.0, 0.0)),
                P.ControlThrustTorque(0, 1e39)):
        with pytest.raises(ValueError):
            P.encode_uplink(bad)


def test_eth_12_byte_subscription_and_46_byte_status_accepted():
    frame = P.encode_uplink(P.Subscription(10, 100, 200, 200, 0, 0, None))
    assert frame[3] == 12
    eth_status = P.Status(1, 12.0, motors=P.MotorState.OFF).payload()[:46]
    body = bytes([P.TYPE_STATUS]) + eth_status
    frame = b"\xff\x09" + bytes([46]) + body + struct.pack("<H", P.crc16(body))
    (got,) = P.FrameParser("downlink").feed(frame)
    assert got.battery_v == pytest.approx(12.0) and got.rx_bad_crc == 0


# ------------------------------------------------------------------ motor byte mapping

def test_motor_byte_rpm_mapping():
    assert P.rpm_from_motor_byte(0) == 0.0
    assert P.rpm_from_motor_byte(1) == pytest.approx(1112.625)
    assert P.rpm_from_motor_byte(200) == pytest.approx(8600.0)
    assert P.motor_byte_from_rpm(8600.0) == 200
    assert P.motor_byte_from_rpm(20000.0) == 200
    assert P.motor_byte_from_rpm(0.0) == 1          # a command is never "off"
    assert P.motor_byte_from_rpm(float("nan")) == 1
    for b in range(1, 201):
        assert P.motor_byte_from_rpm(P.rpm_from_motor_byte(b)) == b
    # byte = (8·rpm − 8600)/301
    assert P.motor_byte_from_rpm(4480.0) == round((8 * 4480 - 8600) / 301)


# ------------------------------------------------------------------ robustness

def _frame_with_crc(frame: bytes, crc: int) -> bytes:
    return frame[:-2] + struct.pack("<H", crc)


def test_bad_crc_is_counted_and_dropped():
    good = P.encode_uplink(P.Motors(True))
    bad = _frame_with_crc(good, P.crc16(good[4:-2]) ^ 0x0001)
    p = P.FrameParser("uplink")
    assert p.feed(bad) == []
    assert p.bad_crc == 1 and p.frames_good == 0
    assert p.feed(good) == [P.Motors(True)]          # and the parser is back in sync


def test_bad_length_is_counted_and_dropped():
    body = bytes([P.TYPE_MOTORS, 0, 1, 0])
    frame = b"a*>" + bytes([2]) + body + struct.pack("<H", P.crc16(body))   # MOTORS is 1 byte
    p = P.FrameParser("uplink")
    assert p.feed(frame) == []
    assert p.bad_length == 1
    zero = b"a*>" + bytes([0, P.TYPE_MOTORS, 0]) + struct.pack("<H", P.crc16(bytes([P.TYPE_MOTORS, 0])))
    assert p.feed(zero) == [] and p.bad_length == 2


def test_unknown_type_is_counted_and_dropped():
    body = bytes([0x07, 0]) + bytes(30)            # ETH CONTROL_HL: not handled by Tandem
    frame = b"a*>" + bytes([30]) + body + struct.pack("<H", P.crc16(body))
    p = P.FrameParser("uplink")
    assert p.feed(frame + START_MOTORS) == [P.Motors(True)]
    assert p.unknown_type == 1 and p.frames_good == 1 and p.bytes_skipped == 0
    # a downlink type arriving on the uplink is unknown there
    d = P.encode_downlink(P.Ack(1))
    q = P.FrameParser("downlink")
    body = bytes([P.TYPE_MOTORS]) + b"\x01"
    q.feed(b"\xff\x09\x01" + body + struct.pack("<H", P.crc16(body)))
    assert q.unknown_type == 1
    assert q.feed(d) == [P.Ack(1)]


def test_bad_value_is_counted_and_dropped():
    body = bytes([P.TYPE_MOTORS, 0, 7])
    frame = b"a*>" + bytes([1]) + body + struct.pack("<H", P.crc16(body))
    p = P.FrameParser("uplink")
    assert p.feed(frame) == [] and p.bad_value == 1
    payload = struct.pack("<Hffff", 1, float("nan"), 0, 0, 0)
    body = bytes([P.TYPE_CONTROL_THRUST_TORQUE, 0]) + payload
    frame = b"a*>" + bytes([18]) + body + struct.pack("<H", P.crc16(body))
    assert p.feed(frame) == [] and p.bad_value == 2
    payload = struct.pack("<hhhh", 0, 0, 0, 5000)                       # thrust > 4095
    body = bytes([P.TYPE_CONTROL_LL, 0]) + payload
    frame = b"a*>" + bytes([8]) + body + struct.pack("<H", P.crc16(body))
    assert p.feed(frame) == [] and p.bad_value == 3


def test_resync_after_garbage_and_split_frames():
    frames = [P.encode_uplink(P.ControlThrustTorque(i, 5.0, (0.0, 0.0, 0.01 * i))) for i in range(20)]
    garbage = b"a*>\x12\x30\x00junk" + b"\x61\x2a" + bytes(range(256))
    stream = b"".join(garbage + f for f in frames)
    for chunk in (1, 3, 17, len(stream)):
        p = P.FrameParser("uplink")
        got = []
        for i in range(0, len(stream), chunk):
            got += p.feed(stream[i:i + chunk])
        assert [g.sequence for g in got] == list(range(20)), chunk
        assert p.bytes_skipped > 0


def test_frame_hidden_behind_false_header_is_found():
    # a false header whose length field swallows the real frame that follows
    real = P.encode_uplink(P.Motors(True))
    fake = b"a*>" + bytes([18, P.TYPE_CONTROL_THRUST_TORQUE, 0])
    p = P.FrameParser("uplink")
    assert p.feed(fake + real + bytes(40)) == [P.Motors(True)]
    assert p.bad_crc == 1


def _some_frames(direction, rng):
    """Valid frames of every type of a direction, and the same frames damaged one way each."""
    if direction == "downlink":
        good = [P.encode_downlink(P.Imu(int(rng.integers(0, 2 ** 40)), tuple(rng.normal(0, 9, 3)),
                                        tuple(rng.normal(0, 2, 3)), *rng.normal(0, 1, 3), *rng.normal(0, 5, 2),
                                        tuple(rng.uniform(0, 1000, 4)))),
                P.encode_downlink(P.Status(int(rng.integers(0, 2 ** 40)), motors=int(rng.integers(-1, 3)))),
                P.encode_downlink(P.TimeSync(int(rng.integers(0, 2 ** 40)), 0)), P.encode_downlink(P.Ack(3))]
        bad_value = P._signed(*P._downlink_prefix(P.TYPE_IMU, 38), bytes(24) + struct.pack("<H", 36000) + bytes(12))
        unknown = P._signed(*P._downlink_prefix(0x05, 4), bytes(4))
    else:
        good = [P.encode_control_thrust_torque(int(rng.integers(0, 2 ** 16)), abs(rng.normal(5, 2)),
                                               *rng.normal(0, 0.1, 3)),
                P.encode_uplink(P.ControlLL(*rng.normal(0, 0.3, 3), 5.0), ack=bool(rng.integers(2))),
                P.encode_uplink(P.Motors(True), ack=True), P.encode_uplink(P.Subscription()),
                P.encode_uplink(P.TimeSync(1, 2))]
        bad_value = P._signed(*P._uplink_prefix(P.TYPE_MOTORS, 0, 1), b"\x02")
        unknown = P._signed(*P._uplink_prefix(0x05, 0, 4), bytes(4))
    frames = good + [bad_value, unknown]
    for f in good:
        i = int(rng.integers(len(f)))
        frames += [f[:-1] + bytes([f[-1] ^ 1]), f[:i] + bytes([f[i] ^ (1 << int(rng.integers(8)))]) + f[i + 1:],
                   f[:-3], f + f[:5], f[1:], b"\x00" + f]
    return frames


@pytest.mark.parametrize("direction", ["uplink", "downlink"])
def test_whole_frame_chunks_parse_as_the_general_loop_parses_them(direction):
    # A chunk of bytes that is one whole frame is parsed on a short path; a bytearray takes the
    # general loop: the two must give the same packets, counters, last error and kept bytes.
    rng = np.random.default_rng(11)
    fast, loop = P.FrameParser(direction), P.FrameParser(direction)
    for _ in range(400):
        for f in _some_frames(direction, rng):
            assert fast.feed_frames(f) == loop.feed_frames(bytearray(f))
            assert (fast.stats(), fast.last_error, fast._buf) == (loop.stats(), loop.last_error, loop._buf)
        fast.reset()
        loop.reset()
    assert fast.frames_good > 1000 and fast.bad_value > 100 and fast.bad_crc > 1000


def test_whole_frame_chunk_is_good_for_its_crc_only():
    # the short path's CRC test (0 over body and CRC) holds for the right CRC and no other
    frame = P.encode_downlink(P.Imu(123, (0.1, 0.2, 9.8)))
    right = struct.unpack_from("<H", frame, len(frame) - 2)[0]
    good = [crc for crc in range(65536) if P.FrameParser("downlink").feed(_frame_with_crc(frame, crc))]
    assert good == [right]


@pytest.mark.parametrize("direction", ["uplink", "downlink"])
def test_random_bytes_never_raise(direction):
    rng = np.random.default_rng(2024)
    data = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    # sprinkle headers to exercise the length/CRC paths
    data = bytearray(data)
    hdr = P.UPLINK_HEADER if direction == "uplink" else P.DOWNLINK_HEADER
    for pos in rng.integers(0, len(data) - 8, 2000):
        data[pos:pos + len(hdr)] = hdr
    p = P.FrameParser(direction)
    pos = 0
    total = []
    while pos < len(data):
        n = int(rng.integers(1, 600))
        total += p.feed(bytes(data[pos:pos + n]))
        pos += n
    # 2000 headers, each rejected on length, CRC or type; a random CRC match is ~2000/65536
    rejected = p.bad_crc + p.bad_length + p.unknown_type + p.bad_value
    assert rejected >= 1900
    assert len(total) <= 2
    assert p.bytes_skipped > 150_000


def test_codec_speed_is_reasonable():
    # not a benchmark (see the report): a sanity bound so that a 10x regression is noticed
    import time
    imu = DOWNLINK_SAMPLES[0]
    parser = P.FrameParser("downlink")
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        parser.feed(P.encode_downlink(imu))
    per_frame_us = (time.perf_counter() - t0) / n * 1e6
    assert parser.frames_good == n
    assert per_frame_us < 500

"""Properties of the AscTec HLP link codec (onboard/links/asctec/protocol.py), for every
packet type in both directions, over the whole range of each field (hypothesis).

Each packet's decode(encode(p)) is p up to the wire's quantum, and a second trip through the
wire is exact (quantisation is idempotent); any stream of frames parses to the same packets
whatever the chunks it arrives in."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings, strategies as st

from onboard.links.asctec import protocol as proto

SETTINGS = settings(max_examples=150, deadline=None)

finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
angle = st.floats(-3.14159, 3.14159, allow_nan=False)
small = st.floats(-30.0, 30.0, allow_nan=False)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i64 = st.integers(-2 ** 63, 2 ** 63 - 1)


def packets_up():
    return st.one_of(
        st.builds(proto.ControlLL, st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(-4.0, 4.0),
                  st.floats(0.0, 20.0)),
        st.builds(proto.PositionUpdate, st.tuples(small, small, small), angle,
                  st.tuples(*[st.floats(-30.0, 30.0)] * 3), u16,
                  st.tuples(*[st.integers(0, 255)] * 6), st.integers(0, 255)),
        st.builds(proto.Motors, st.booleans()),
        st.builds(proto.Baudrate, u32, u32),
        st.builds(proto.TimeSync, i64, i64),
        st.builds(proto.Subscription, u16, u16, u16, u16, u16, u16, st.one_of(st.none(), u16)),
        st.builds(proto.ControlThrustTorque, u16, st.floats(0.0, 1e30).map(lambda f: struct.unpack('<f', struct.pack('<f', f))[0]),
                  st.tuples(finite, finite, finite)),
    )


def packets_down():
    rotor = st.one_of(st.just(0.0), st.floats(120.0, 1100.0))
    return st.one_of(
        st.builds(proto.Imu, st.integers(0, 2 ** 62), st.tuples(*[st.floats(-300.0, 300.0)] * 3),
                  st.tuples(*[st.floats(-8.0, 8.0)] * 3), st.floats(-3.0, 3.0), st.floats(-1.5, 1.5),
                  angle, st.floats(-100.0, 100.0), st.floats(-30.0, 30.0),
                  st.tuples(rotor, rotor, rotor, rotor)),
        st.builds(proto.Status, timestamp_us=i64, battery_v=st.floats(0.0, 30.0),
                  flight_mode=u16, motors=st.integers(-1, 2), rx_packets=u32,
                  rx_bad_crc=u32, command_timeouts=u16, control_source=st.integers(0, 2),
                  llp_mode=st.integers(0, 255), last_control_sequence=u16),
        st.builds(proto.TimeSync, i64, i64),
        st.builds(proto.Ack, st.integers(0, 255)),
    )


def _trip(pkt, direction: str):
    frame = proto.encode_uplink(pkt) if direction == "uplink" else proto.encode_downlink(pkt)
    parser = proto.FrameParser(direction)
    got = parser.feed(frame)
    assert parser.stats()["frames_good"] == 1 and len(got) == 1, parser.stats()
    assert type(got[0]) is type(pkt)
    return got[0], frame


@SETTINGS
@given(packets_up())
def test_every_uplink_packet_round_trips(pkt):
    once, frame = _trip(pkt, "uplink")
    twice, frame2 = _trip(once, "uplink")
    if isinstance(pkt, proto.ControlLL):
        # ETH's truncation toward zero, reproduced to the byte (tests/unit/test_attitude_mode.py),
        # can take a decoded count c to c − 1 when c·k/k lands a rounding error below c: the
        # quantum is idempotent to within one count, toward zero, and nothing else
        for c1, c2 in zip(once.counts(), twice.counts()):
            assert abs(c2) <= abs(c1) and abs(c1 - c2) <= 1, (once.counts(), twice.counts())
    else:
        assert frame2 == frame and twice == once          # the wire quantum is idempotent
    if isinstance(pkt, (proto.Motors, proto.Baudrate, proto.TimeSync, proto.Subscription)):
        assert once == pkt                              # integer packets: exact
    if isinstance(pkt, proto.ControlThrustTorque):
        assert once.sequence == pkt.sequence and once.thrust_n == pkt.thrust_n  # f32 in, f32 out
    if isinstance(pkt, proto.ControlLL):
        # truncation toward zero, as ETH's asctec_hl_interface sends it: within one count,
        # never further from zero than asked; an angle beyond the wire's ±2047 counts
        # (±51.2°, inside the ±0.9 rad generated) saturates there
        limit = proto.STICK_MAX * proto.STICK_ANGLE_RAD_PER_COUNT
        roll = max(-limit, min(limit, pkt.roll_rad))
        assert abs(once.roll_rad - roll) < proto.STICK_ANGLE_RAD_PER_COUNT * (1 + 1e-6)
        assert abs(once.thrust_n - pkt.thrust_n) < proto.THRUST_N_PER_COUNT * (1 + 1e-6)
        assert abs(once.roll_rad) <= abs(pkt.roll_rad) + 1e-9 and once.thrust_n <= pkt.thrust_n + 1e-9


@SETTINGS
@given(packets_down())
def test_every_downlink_packet_round_trips(pkt):
    once, frame = _trip(pkt, "downlink")
    twice, frame2 = _trip(once, "downlink")
    assert frame2 == frame and twice == once
    if isinstance(pkt, (proto.TimeSync, proto.Ack)):
        assert once == pkt
    if isinstance(pkt, proto.Imu):
        assert once.timestamp_us == pkt.timestamp_us
        assert abs(once.roll_rad - pkt.roll_rad) <= proto.ANGLE_RAD_PER_COUNT / 2 + 1e-12
        dyaw = (once.yaw_rad - pkt.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) <= proto.ANGLE_RAD_PER_COUNT / 2 + 1e-9


@SETTINGS
@given(st.lists(packets_down(), min_size=1, max_size=8),
       st.binary(max_size=40).filter(lambda g: b"\xff\x09" not in g),  # no false header: it could wait for bytes
       st.lists(st.integers(1, 50), min_size=1, max_size=20))
def test_a_stream_parses_the_same_in_any_chunks(pkts, garbage, cuts):
    stream = garbage + b"".join(proto.encode_downlink(p) for p in pkts)
    whole = proto.FrameParser("downlink")
    expected = whole.feed(stream)
    parser, got, i, k = proto.FrameParser("downlink"), [], 0, 0
    while i < len(stream):
        n = cuts[k % len(cuts)]
        got += parser.feed(stream[i:i + n])
        i, k = i + n, k + 1
    assert got == expected and parser.stats() == whole.stats()
    # the packets sent after the garbage are all found, in order, at the end of the list
    tail = [_trip(p, "downlink")[0] for p in pkts]
    assert got[len(got) - len(tail):] == tail

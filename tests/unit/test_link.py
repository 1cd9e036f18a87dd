"""Link emulation (sim_vehicle/links/serial_link.py) and the onboard transports over it."""

from __future__ import annotations

import select
import time

import pytest
import serial

from onboard.links import transport as T
from onboard.links.asctec import protocol as P
from sim_vehicle.links.serial_link import BytePipe, LinkPair, LinkParams, PtyEndpoint, UdpEndpoint


def test_byte_rate_1000_bytes_at_57600():
    pipe = BytePipe(LinkParams(baud=57600, buffer_bytes=4096))
    pipe.write(bytes(1000), 0.0)
    assert pipe.last_delivery_s() == pytest.approx(1000 / 5760)          # 0.1736 s
    assert len(pipe.read(0.0865)) == 498                                # one byte per 173.6 µs
    assert len(pipe.read(0.1735)) == 1000 - 498 - 1
    assert len(pipe.read(0.1737)) == 1
    assert pipe.read(10.0) == b""


def test_bytes_leave_one_after_another_and_keep_order():
    pipe = BytePipe(LinkParams(buffer_bytes=4096))
    pipe.write(b"abc", 0.0)
    pipe.write(b"def", 0.0001)                 # queued behind abc
    timed = pipe.read_timed(1.0)
    assert b"".join(d for _, d in timed) == b"abcdef"
    assert timed[1][0] == pytest.approx(6 / 5760)
    pipe.write(b"g", 2.0)                      # idle line: starts at once
    assert pipe.next_delivery_s() == pytest.approx(2.0 + 1 / 5760)


def test_latency_is_added():
    pipe = BytePipe(LinkParams(latency_s=0.02))
    pipe.write(b"x", 1.0)
    assert pipe.read(1.0 + 1 / 5760 + 0.0199) == b""
    assert pipe.read(1.0 + 1 / 5760 + 0.0201) == b"x"


def test_chunk_loss_statistics():
    pipe = BytePipe(LinkParams(loss=0.1, loss_mode="chunk", buffer_bytes=10_000), seed=3)
    frame = P.encode_uplink(P.ControlThrustTorque(0, 5.0, (0, 0, 0)))
    got = 0
    parser = P.FrameParser("uplink")
    for i in range(5000):
        pipe.write(frame, i * 0.01)
        got += len(parser.feed(pipe.read(i * 0.01 + 0.009)))
    assert 0.085 < 1 - got / 5000 < 0.115
    assert pipe.chunks_lost == 5000 - got
    assert parser.bad_crc == 0               # whole frames vanish, none are cut


def test_byte_loss_statistics():
    pipe = BytePipe(LinkParams(loss=0.05, loss_mode="byte", buffer_bytes=100_000), seed=4)
    n = 50_000
    pipe.write(bytes(n), 0.0)
    out = pipe.read(100.0)
    assert 0.045 < 1 - len(out) / n < 0.055
    assert pipe.bytes_lost == n - len(out)


def test_loss_is_seeded():
    def run(seed):
        pipe = BytePipe(LinkParams(loss=0.5), seed=seed)
        for i in range(100):
            pipe.write(bytes([i]), i * 0.01)
        return pipe.read(10.0)
    assert run(1) == run(1) and run(1) != run(2)


def test_buffer_overflow_drops_and_counts():
    pipe = BytePipe(LinkParams(buffer_bytes=100))
    assert pipe.write(bytes(150), 0.0) == 100
    assert pipe.bytes_dropped_overflow == 50
    assert pipe.buffered_bytes(0.0) == 100
    # after 50 byte times half the buffer is free again
    t = 50 / 5760
    assert pipe.write(bytes(80), t + 1e-9) == 50
    assert pipe.bytes_dropped_overflow == 80
    assert len(pipe.read(1.0)) == 150


def test_last_arrival_is_the_last_delivery_after_every_write():
    # what the runner reads after each write: the last byte's arrival, kept by write
    pipe = BytePipe(LinkParams(latency_s=0.002, buffer_bytes=64, loss=0.2), seed=3)
    assert pipe.last_delivery_s() is None
    t = 0.0
    for i in range(500):
        t += (i % 7) * 0.003
        pipe.write(bytes(1 + i % 50), t)
        assert pipe.last_arrival_s == pipe.last_delivery_s() == pipe._line_free_s + 0.002
        pipe.read_chunks(t + (i % 3) * 0.004)


def test_time_must_not_go_backwards():
    pipe = BytePipe()
    pipe.write(b"a", 1.0)
    with pytest.raises(ValueError):
        pipe.write(b"b", 0.5)
    with pytest.raises(ValueError):
        LinkParams(loss=1.5)
    with pytest.raises(ValueError):
        LinkParams(loss_mode="burst")


def test_imu_at_100_hz_uses_76_percent_of_57600():
    pipe = BytePipe(LinkParams(buffer_bytes=4096))
    frame = P.encode_downlink(P.Imu())
    for i in range(100):
        pipe.write(frame, i * 0.01)
    busy = len(frame) * 100 / 5760
    assert busy == pytest.approx(0.764, abs=0.001)
    assert pipe.buffered_bytes(0.999) < len(frame)          # keeps up, barely


def test_link_pair_directions_are_independent():
    pair = LinkPair(LinkParams(loss=0.5), seed=9)
    for i in range(200):
        pair.uplink.write(bytes([1]), i * 0.001)
        pair.downlink.write(bytes([2]), i * 0.001)
    up, down = pair.uplink.read(1.0), pair.downlink.read(1.0)
    assert set(up) == {1} and set(down) == {2}
    assert pair.uplink.chunks_lost != pair.downlink.chunks_lost or up != down


def _wait_read(tr, n, timeout=2.0):
    deadline = time.monotonic() + timeout
    data = b""
    while len(data) < n and time.monotonic() < deadline:
        select.select([tr.fileno()], [], [], 0.01)
        data += tr.read()
    return data


def test_pty_round_trip_with_pyserial():
    ep = PtyEndpoint(LinkParams(latency_s=0.0))
    try:
        tr = T.open_transport(ep.spec)
        assert isinstance(tr, T.SerialTransport)
        frame = P.encode_uplink(P.Motors(True))
        tr.write(frame)
        got = b""
        deadline = time.monotonic() + 2.0
        while len(got) < len(frame) and time.monotonic() < deadline:
            time.sleep(0.002)
            got += ep.poll()
        assert got == frame
        reply = P.encode_downlink(P.Ack(1)) * 3
        ep.send(reply)
        deadline = time.monotonic() + 2.0
        back = b""
        while len(back) < len(reply) and time.monotonic() < deadline:
            ep.flush()
            back += tr.read()
            time.sleep(0.001)
        assert back == reply                     # raw mode: no echo, no CR/LF mangling
        assert tr.read() == b""                  # non-blocking
        tr.close()
    finally:
        ep.close()


def test_pty_applies_the_byte_rate_in_wall_clock_a_whole_frame_at_a_time():
    clock = [0.0]
    ep = PtyEndpoint(LinkParams(buffer_bytes=4096), clock=lambda: clock[0])
    try:
        port = serial.Serial(ep.slave_path, 57600, timeout=0)
        ep.send(bytes(288))                      # two frames, 0.05 s of link time each
        ep.send(bytes(range(1, 256)) + bytes(33))
        clock[0] = 0.0501
        ep.flush()
        time.sleep(0.05)
        first = port.read(4096)
        clock[0] = 0.09                          # the second frame is 80 % across: held back
        ep.flush()
        time.sleep(0.05)
        middle = port.read(4096)
        clock[0] = 0.2
        ep.flush()
        time.sleep(0.05)
        rest = port.read(4096)
        assert first == bytes(288) and middle == b"" and rest == bytes(range(1, 256)) + bytes(33)
        port.close()
    finally:
        ep.close()


def test_udp_endpoint_round_trip():
    ep = UdpEndpoint("127.0.0.1", 0, LinkParams())
    try:
        tr = T.open_transport(ep.spec)
        assert isinstance(tr, T.UdpTransport)
        tr.write(b"hello")
        got = b""
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.002)
            got += ep.poll()
        assert got == b"hello" and ep.peer == tr.local_address[:2]
        ep.send(b"world")
        deadline = time.monotonic() + 2.0
        back = b""
        while len(back) < 5 and time.monotonic() < deadline:
            ep.flush()
            back += tr.read()
            time.sleep(0.001)
        assert back == b"world"
        tr.close()
    finally:
        ep.close()


@pytest.mark.parametrize("spec, reason", [
    ("serial", "expected"), ("serial:/dev/x", "expected"), ("serial:/dev/x:fast", "integer"),
    ("serial:/dev/x:-1", "> 0"), ("udp:host", "expected"), ("udp:h:99999", "1..65535"),
    ("tcp:h:1", "unknown transport"), ("serial:/dev/does-not-exist:57600", "cannot open"),
])
def test_transport_errors_carry_the_reason(spec, reason):
    with pytest.raises(T.TransportError, match=reason) as ei:
        T.open_transport(spec)
    assert ei.value.spec == spec and reason in ei.value.reason


def test_transport_spec_parsing():
    s = T.parse_transport_spec("serial:/dev/pts/7:57600")
    assert (s.kind, s.path, s.baud) == ("serial", "/dev/pts/7", 57600)
    u = T.parse_transport_spec("udp:127.0.0.1:14600")
    assert (u.kind, u.host, u.port) == ("udp", "127.0.0.1", 14600)


def test_udp_write_to_nobody_does_not_raise():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    tr = T.open_transport(f"udp:127.0.0.1:{port}")
    for _ in range(3):
        tr.write(b"x")
        time.sleep(0.01)
        assert tr.read() == b""
    tr.close()

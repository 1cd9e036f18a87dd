"""OnboardNode (onboard/node.py): bytes in, bytes out.

Downlink frames are built with the one codec (protocol.encode_downlink) and Vicon
datagrams with onboard.links.vicon.encode_frame; what the node sends back is decoded with
an uplink FrameParser, as the HLP does.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.cli import build_node
from onboard.flight import Mode
from onboard.flightlog import read_csv_log
from onboard.links import vicon as V
from onboard.links.asctec import protocol as P
from onboard.model.airframe import DEFAULT_AIRFRAME
from onboard.node import LOG_COLUMNS, mocap_object_name

G = 9.81


def make_node(**kw):
    return build_node(1, DEFAULT_AIRFRAME, "path1", "hinf-quat", "path1", **kw)


def imu_frame(t_s, height_m=1.0, climb=0.0, force=(0.0, 0.0, G), rates=(0.0, 0.0, 0.0)):
    return P.encode_downlink(P.Imu(timestamp_us=int(t_s * 1e6), specific_force_body_m_s2=force,
                                   angular_velocity_body_rad_s=rates, height_m=height_m,
                                   climb_rate_m_s=climb, rotor_speed_rad_s=(450.0, 450.0, 450.0, 450.0)))


def status_frame(motors, command_timeouts=0, rx_bad_crc=0):
    return P.encode_downlink(P.Status(motors=motors, command_timeouts=command_timeouts,
                                      rx_bad_crc=rx_bad_crc))


def mocap_datagram(k, position_m=(0.0, 0.5, 1.0), q=(1.0, 0.0, 0.0, 0.0), name="hummingbird1"):
    return V.encode_frame(V.ViconFrame(k, (V.object_from_pose(name, position_m, q),)))


def uplink(data):
    """(packet, flag) pairs of the node's output, decoded as the HLP would."""
    parser = P.FrameParser("uplink")
    frames = parser.feed_frames(data)
    assert parser.bad_crc == parser.bad_length == parser.unknown_type == parser.bad_value == 0
    assert parser.bytes_skipped == 0
    return frames


class Bench:
    """Delivers telemetry at 100 Hz, STATUS at 10 Hz and Vicon at 50 Hz; ticks at 50 Hz."""

    def __init__(self, node, motors=P.MotorState.OFF):
        self.node = node
        self.motors = motors
        self.t = 0.0
        self.k = 0
        self.out: list[tuple[float, list]] = []

    def run(self, t_end, mocap=True, vehicle=True):
        node = self.node
        while self.t <= t_end + 1e-9:
            t = self.t
            if vehicle:
                data = imu_frame(t)
                if self.k % 10 == 0:
                    data += status_frame(self.motors)
                node.receive_vehicle(data, t)
            if self.k % 2 == 0:
                if mocap:
                    node.receive_mocap(mocap_datagram(self.k // 2), t)
                self.out.append((t, uplink(node.tick(t))))
            self.k += 1
            self.t = round(self.k * 0.01, 9)
        return self.out


def packets(out, cls):
    return [(t, p, f) for t, frames in out for p, f in frames if isinstance(p, cls)]


# ------------------------------------------------------------------ the start-up on the wire

def test_first_tick_sends_the_subscription_with_an_ack_request():
    node = make_node(imu_period_ms=10)
    frames = uplink(node.tick(0.0))
    assert len(frames) == 1
    pkt, flag = frames[0]
    assert isinstance(pkt, P.Subscription) and flag & P.ACK_REQUEST
    assert pkt.imu_period_ms == 10 and pkt.status_period_ms == node.core.settings.status_period_ms
    assert (pkt.rc_period_ms, pkt.debug_period_ms, pkt.gps_period_ms) == (0, 0, 0)
    assert node.frames_sent == 1
    # nothing from the vehicle: no motors, no control; the subscription is repeated
    assert uplink(node.tick(0.02)) == []
    again = uplink(node.tick(0.5))
    assert [type(p) for p, _ in again] == [P.Subscription]


def test_ground_start_motors_then_control_with_increasing_sequence():
    node = make_node()
    bench = Bench(node, motors=P.MotorState.OFF)
    out = bench.run(1.2)
    assert node.core.mode is Mode.STARTING
    starts = packets(out, P.Motors)
    assert starts, "no MOTORS frame while STATUS says the motors are off"
    assert all(p.start is True and f & P.ACK_REQUEST for _, p, f in starts)
    assert not packets(out, P.ControlThrustTorque)

    bench.motors = P.MotorState.RUNNING
    out = bench.run(2.0)
    assert node.core.mode is Mode.FLYING
    ctl = packets(out, P.ControlThrustTorque)
    assert len(ctl) >= 30
    seqs = [p.sequence for _, p, _ in ctl]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))      # one per tick, no gaps
    assert seqs[0] == 1
    for _, p, f in ctl:
        assert math.isfinite(p.thrust_n) and 0.0 < p.thrust_n <= node.airframe.max_thrust_n + 1e-3
        assert all(math.isfinite(v) for v in p.torque_body_nm)
        assert f == 0                                 # control frames do not ask for an ACK
    # what went on the wire is what the controller commanded (float32 on the wire)
    last = ctl[-1][1]
    assert last.thrust_n == pytest.approx(node.core.last_command.thrust_n, rel=1e-6)
    np.testing.assert_allclose(last.torque_body_nm, node.core.last_command.torque_body_nm, rtol=1e-6, atol=1e-9)
    # once flying, the motors are not asked for again
    assert not packets(out[-20:], P.Motors)


def test_airborne_start_controls_without_asking_for_the_motors():
    node = make_node()
    out = Bench(node, motors=P.MotorState.RUNNING).run(0.5)
    assert node.core.mode is Mode.FLYING
    assert not packets(out, P.Motors)
    assert packets(out, P.ControlThrustTorque)


def test_telemetry_reaches_the_estimator_and_the_core():
    node = make_node()
    node.receive_vehicle(imu_frame(0.0, height_m=1.234, climb=-0.321, rates=(0.1, -0.2, 0.3)), 0.0)
    node.receive_mocap(mocap_datagram(1, position_m=(1.0, -2.0, 3.0)), 0.005)
    node.receive_vehicle(status_frame(P.MotorState.RUNNING), 0.006)
    tel = node.core.telemetry
    assert tel.height_m == pytest.approx(1.234) and tel.climb_rate_m_s == pytest.approx(-0.321)
    assert tel.motors_running is True
    assert node.core.t_last_telemetry == 0.006
    s = node.estimator.estimate(0.005)
    np.testing.assert_allclose(s.position_m, [1.0, -2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(s.angular_velocity_rad_s, [0.1, -0.2, 0.3], atol=math.radians(0.015))
    node.receive_vehicle(status_frame(P.MotorState.STOPPING), 0.1)
    assert tel.motors_running is False


def test_timesync_request_is_answered_with_our_clock():
    node = make_node()
    node.receive_vehicle(P.encode_downlink(P.TimeSync(tc1_us=123_456_789, ts1_us=0)), 2.5)
    frames = uplink(node.tick(2.52))
    syncs = [p for p, _ in frames if isinstance(p, P.TimeSync)]
    assert syncs == [P.TimeSync(123_456_789, 2_500_000)]
    # an answer (ts1 != 0) is not a request: no reply
    node.receive_vehicle(P.encode_downlink(P.TimeSync(tc1_us=5, ts1_us=7)), 3.0)
    assert not [p for p, _ in uplink(node.tick(3.02)) if isinstance(p, P.TimeSync)]


def test_mocap_for_another_object_is_counted_not_used():
    node = make_node()
    node.receive_mocap(mocap_datagram(1, name="hummingbird2"), 0.0)
    assert node.mocap_frames_without_object == 1 and node.estimator.mocap_frames == 0
    assert mocap_object_name(7) == "hummingbird7"
    node.receive_mocap(mocap_datagram(2), 0.02)
    assert node.estimator.mocap_frames == 1


def test_garbage_on_both_inputs_never_raises_and_is_counted():
    rng = np.random.default_rng(2024)
    node = make_node()
    n_datagrams = 300
    for i in range(n_datagrams):
        node.receive_mocap(rng.integers(0, 256, int(rng.integers(0, 600)), dtype=np.uint8).tobytes(), i * 0.01)
    assert node.mocap_frames_bad + node.mocap_frames_without_object == n_datagrams
    assert node.mocap_frames_bad > 0
    assert node.estimator.mocap_frames == 0

    total = 0
    for i in range(300):
        chunk = rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        total += len(chunk)
        node.receive_vehicle(chunk, i * 0.01)
    # with false headers mixed in
    for i in range(100):
        chunk = b"\xff\x09" + rng.integers(0, 256, 50, dtype=np.uint8).tobytes()
        total += len(chunk)
        node.receive_vehicle(chunk, 3.0 + i * 0.01)
    p = node.parser
    assert p.frames_good == 0 and node.estimator.imu_samples == 0
    assert node.core.t_last_telemetry is None           # garbage is not a live link
    assert p.bytes_skipped > 0.9 * (total - 200)
    assert p.bad_crc + p.bad_length > 0
    stats = node.link_stats()
    assert stats["frames_bad_downlink"] == p.bad_crc + p.bad_length + p.unknown_type + p.bad_value > 0
    # the stream recovers: every good frame after the garbage is found (a false header
    # may claim up to 255 bytes, so the parser may wait for that much before it resyncs)
    node.receive_vehicle(b"\x00" * 50 + b"".join(imu_frame(5.0 + 0.01 * i) for i in range(10)), 5.1)
    assert node.estimator.imu_samples == 10 and node.core.t_last_telemetry == 5.1


def test_corrupted_frames_are_dropped_and_counted():
    node = make_node()
    good = imu_frame(0.0)
    bad = bytearray(good)
    bad[10] ^= 0xFF
    node.receive_vehicle(bytes(bad) + good, 0.0)
    assert node.estimator.imu_samples == 1
    assert node.parser.bad_crc == 1 and node.link_stats()["frames_bad_downlink"] == 1


def test_link_stats_report_the_vehicle_side_counters():
    node = make_node()
    node.tick(0.0)
    node.receive_vehicle(status_frame(P.MotorState.OFF, command_timeouts=3, rx_bad_crc=2), 0.01)
    stats = node.link_stats()
    assert stats["frames_sent"] == 1
    assert stats["command_timeouts"] == 3 and stats["frames_bad_uplink"] == 2
    assert "mode" in node.summary_line()


def test_finished_after_the_duration_or_when_down():
    node = make_node()
    assert not node.finished(100.0, 10.0)               # never started: not finished
    Bench(node, motors=P.MotorState.RUNNING).run(0.2)
    t0 = node.core.path_t0_s
    assert t0 is not None
    assert not node.finished(t0 + 9.99, 10.0) and node.finished(t0 + 10.0, 10.0)
    node.core.mode = Mode.LINK_LOST
    assert node.finished(t0 + 1.0, 10.0)


def test_flight_log_has_one_row_per_tick(tmp_path):
    log = tmp_path / "log" / "onboard.csv"
    node = make_node(log_path=str(log))
    Bench(node, motors=P.MotorState.RUNNING).run(0.5)
    node.close()
    cols = read_csv_log(log)
    assert list(cols) == LOG_COLUMNS
    n = len(cols["t_s"])
    assert n == 26                                       # ticks at 0, 0.02, ..., 0.50
    flying = cols["mode"] == Mode.FLYING.value
    assert flying.any()
    assert np.all(np.isfinite(cols["thrust_n"][flying])) and np.all(np.isfinite(cols["x_m"][flying]))
    np.testing.assert_allclose(cols["ref_y_m"][flying][0], 0.5, atol=1e-9)     # path1 starts at y = 0.5

"""Vicon Tracker UDP object stream codec and emulator."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from onboard.links import vicon as V
from onboard.model import quaternion as quat
from sim_vehicle.vehicle.vicon import ViconEmulator, ViconUdpSender


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_layout_matches_the_published_offsets():
    frame = V.ViconFrame(12345, (V.ViconObject("hb1", (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)),))
    data = V.encode_frame(frame, pad_to=None)
    assert len(data) == 5 + 3 + 72
    assert struct.unpack_from("<I", data, 0)[0] == 12345
    assert data[4] == 1                      # ItemsInBlock
    assert data[5] == 0                      # ItemID: object
    assert struct.unpack_from("<H", data, 6)[0] == 72
    assert data[8:32] == b"hb1".ljust(24, b"\0")
    assert struct.unpack_from("<6d", data, 32) == (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)


def test_padding_and_round_trip_of_several_objects():
    objs = tuple(V.ViconObject(f"obj{i}", (i * 10.0, -5.0, 1e3), (0.0, -0.1 * i, 3.0)) for i in range(3))
    data = V.encode_frame(V.ViconFrame(7, objs))
    assert len(data) == 256 and data[5 + 3 * 75:] == bytes(256 - 5 - 3 * 75)
    got = V.decode_frame(data)
    assert got == V.ViconFrame(7, objs)
    assert got.find("obj2") == objs[2] and got.find("nope") is None


def test_rotation_convention_is_rx_ry_rz():
    rx, ry, rz = 0.3, -0.4, 2.0
    q = V.quaternion_from_vicon_rotation(rx, ry, rz)
    np.testing.assert_allclose(quat.rotation_matrix(q), _rx(rx) @ _ry(ry) @ _rz(rz), atol=1e-12)
    assert V.vicon_rotation_from_quaternion(q) == pytest.approx((rx, ry, rz), abs=1e-12)
    # and it is not the aviation Z-Y-X order of quaternion.from_euler
    assert not np.allclose(quat.rotation_matrix(quat.from_euler(rx, ry, rz)), _rx(rx) @ _ry(ry) @ _rz(rz))


def _random_poses(seed: int, n: int = 50):
    """n (position_m, unit quaternion) pairs, positions within ±5 m."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.standard_normal(4)
        yield rng.uniform(-5, 5, 3), q / np.linalg.norm(q)


def test_pose_helpers_round_trip():
    for p, q in _random_poses(3):
        obj = V.object_from_pose("hb", p, q)
        p2, q2 = V.pose_from_object(V.decode_frame(V.encode_frame(V.ViconFrame(1, (obj,)))).objects[0])
        np.testing.assert_allclose(p2, p, atol=1e-12)
        assert abs(abs(float(np.dot(q2, q))) - 1.0) < 1e-12       # q ≡ −q


def test_encode_pose_is_encode_frame_of_object_from_pose_byte_for_byte():
    for i, (p, q) in enumerate(_random_poses(5)):
        pad_to = (None, 256, 512)[i % 3]
        want = V.encode_frame(V.ViconFrame(i, (V.object_from_pose("hb", p, q),)), pad_to)
        assert V.encode_pose(i, "hb", (float(p[0]), float(p[1]), float(p[2])), q, pad_to) == want
        assert V.encode_pose(i, "hb", p, q, pad_to) == want
    with pytest.raises(V.ViconError):
        V.encode_pose(1, "hb", (math.nan, 0.0, 0.0), np.array([1.0, 0.0, 0.0, 0.0]))
    with pytest.raises(V.ViconError):
        V.encode_pose(1 << 32, "hb", (0.0, 0.0, 0.0), np.array([1.0, 0.0, 0.0, 0.0]))


def test_decode_pose_is_the_named_objects_pose_from_the_decoded_frame():
    rng = np.random.default_rng(4)
    for _ in range(50):
        objs = []
        for name in ("hb1", "hb2", "hb1"):            # a repeated name: the first one counts
            q = rng.standard_normal(4)
            objs.append(V.object_from_pose(name, rng.uniform(-5, 5, 3), q / np.linalg.norm(q)))
        data = V.encode_frame(V.ViconFrame(1, tuple(objs)))
        frame = V.decode_frame(data)
        for name in ("hb1", "hb2"):
            p, q = V.pose_from_object(frame.find(name))
            got_p, got_q = V.decode_pose(data, name)
            assert type(got_p) is tuple and type(got_q) is tuple
            assert got_p == tuple(p.tolist()) and got_q == tuple(q.tolist())      # the same floats
        assert V.decode_pose(data, "hb3") is None
    # a frame that decode_frame refuses is refused, even after the named object
    bad = bytearray(V.encode_frame(V.ViconFrame(1, (objs[0], objs[1])), pad_to=None))
    bad[75 + 32:75 + 40] = struct.pack("<d", float("inf"))       # the second object's x
    with pytest.raises(V.ViconError, match="non-finite"):
        V.decode_pose(bytes(bad), "hb1")


def test_malformed_datagrams_raise_vicon_error():
    good = V.encode_frame(V.ViconFrame(1, (V.ViconObject("a", (0, 0, 0), (0, 0, 0)),)), pad_to=None)
    with pytest.raises(V.ViconError, match="too short"):
        V.decode_frame(b"\x01\x00")
    with pytest.raises(V.ViconError, match="header truncated"):
        V.decode_frame(good[:6])
    with pytest.raises(V.ViconError, match="runs past"):
        V.decode_frame(good[:-1])
    small = bytearray(good)
    small[6:8] = struct.pack("<H", 10)
    with pytest.raises(V.ViconError, match="data size"):
        V.decode_frame(bytes(small))
    nan = bytearray(good)
    nan[32:40] = struct.pack("<d", float("nan"))
    with pytest.raises(V.ViconError, match="non-finite"):
        V.decode_frame(bytes(nan))
    name = bytearray(good)
    name[8] = 0xFF
    with pytest.raises(V.ViconError, match="ASCII"):
        V.decode_frame(bytes(name))
    with pytest.raises(V.ViconError):
        V.encode_frame(V.ViconFrame(1, (V.ViconObject("x" * 24, (0, 0, 0), (0, 0, 0)),)))


def test_unknown_item_ids_are_skipped():
    obj = V.ViconObject("a", (1, 2, 3), (0, 0, 0))
    body = V.encode_frame(V.ViconFrame(1, (obj,)), pad_to=None)[5:]
    other = bytes([9]) + struct.pack("<H", 4) + b"abcd"
    data = struct.pack("<IB", 3, 2) + other + body
    assert V.decode_frame(data).objects == (obj,)


def test_random_datagrams_raise_only_vicon_error():
    rng = np.random.default_rng(5)
    for _ in range(2000):
        data = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        try:
            V.decode_frame(data)
        except V.ViconError:
            pass


def _state(p, q):
    x = np.zeros(17)
    x[0:3] = p
    x[6:10] = q
    return x


def test_emulator_rate_latency_and_frame_numbers():
    emu = ViconEmulator(rate_hz=50, latency_s=0.005, seed=1, object_name="hb")
    x = _state([1.0, 2.0, 0.5], quat.from_euler(0.1, 0.0, 1.0))
    got = []
    t = 0.0
    while t < 1.0 - 1e-9:
        got += emu.sample(t, x)
        t += 0.001
    assert len(got) == 50                                       # 0.000 .. 0.980, delivered +5 ms
    times = [d for d, _ in got]
    assert times[0] == pytest.approx(0.005) and times[1] == pytest.approx(0.025)
    frames = [V.decode_frame(b) for _, b in got]
    assert [f.frame_number for f in frames] == list(range(1, 51))
    p, q = frames[0].objects[0].position_m, frames[0].objects[0].quaternion
    np.testing.assert_allclose(p, [1.0, 2.0, 0.5], atol=1e-12)
    assert abs(abs(np.dot(q, x[6:10])) - 1.0) < 1e-12
    with pytest.raises(ValueError):
        ViconEmulator(rate_hz=200)


def test_emulator_next_event_is_the_next_capture_or_delivery():
    # sample keeps the answer: the first of the next capture time and the queue's first delivery
    emu = ViconEmulator(rate_hz=50, latency_s=0.033, dropout=0.3, outage_s=(0.4, 0.5), seed=4)
    x = _state([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    assert emu.next_event_s() == 0.0
    rng = np.random.default_rng(5)
    t = 0.0
    for _ in range(300):
        t += float(rng.choice([0.0, 1e-10, 0.001, 0.007, 0.02, 0.05]))
        emu.sample(t, x)
        queue = [d for d, _ in emu._queue]
        expected = emu.capture_time_s(emu._next_k)
        if queue and queue[0] < expected:
            expected = queue[0]
        assert emu.next_event_s() == expected


def test_emulator_noise_and_dropout_statistics():
    emu = ViconEmulator(rate_hz=100, position_noise_m=0.001, rotation_noise_rad=0.002, dropout=0.2, seed=2)
    x = _state([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    out = emu.sample(20.0, x)
    n = len(out)
    assert emu.frames_captured == 2001
    assert 0.17 < 1 - n / 2001 < 0.23
    pos = np.array([V.decode_frame(b).objects[0].position_m for _, b in out])
    assert np.std(pos[:, 0]) == pytest.approx(0.001, rel=0.1)
    angles = np.array([2 * math.acos(min(1.0, abs(V.decode_frame(b).objects[0].quaternion[0]))) for _, b in out])
    # |rotation vector| of a 3-D Gaussian with σ = 2 mrad: mean = σ·sqrt(8/π) ≈ 3.19 mrad
    assert np.mean(angles) == pytest.approx(0.002 * math.sqrt(8 / math.pi), rel=0.1)
    frame_numbers = [V.decode_frame(b).frame_number for _, b in out]
    assert frame_numbers == sorted(frame_numbers) and frame_numbers[-1] - frame_numbers[0] + 1 > n


def test_udp_sender_reaches_a_socket():
    import socket
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    tx = ViconUdpSender("127.0.0.1", rx.getsockname()[1])
    data = V.encode_frame(V.ViconFrame(9, (V.ViconObject("hb", (1, 2, 3), (0, 0, 0)),)))
    tx.send(data)
    assert V.decode_frame(rx.recv(2048)).frame_number == 9
    tx.close()
    rx.close()


def _norm(v) -> float:
    """sqrt(v·v) summed term by term from 0.0, without FMA: what the kernel's written-out norms
    do, and what numpy's BLAS dot did for these short vectors on the machine the figures were
    flown on (AMD EPYC, OpenBLAS: 0 differences in 200k vectors). A BLAS that fuses the
    multiply-adds differs in the last bit in about a quarter of them (numpy 2.4.6's OpenBLAS
    0.3.31 does, on an AMD EPYC host, 2026-12-24), so the reference is this sum, not
    np.linalg.norm: the test holds the kernel to its arithmetic on every machine."""
    acc = 0.0
    for c in v:
        acc = acc + float(c) * float(c)
    return math.sqrt(acc)


def _measure_array_form(rng, x, s, rot):
    """The emulator's measurement as numpy array operations, its norms _norm: what the
    compiled kernel must reproduce to the bit."""
    n = rng.standard_normal(6 if rot > 0.0 else 3)
    p = x[0:3] + s * n[0:3]
    q = x[6:10]
    if rot > 0.0:
        rv = rot * n[3:6]
        a = _norm(rv)
        if a > 0.0:
            q = quat.multiply(q, np.concatenate(([math.cos(a / 2)], math.sin(a / 2) * rv / a)))
    return p, q / _norm(q)


@pytest.mark.parametrize("dropout", [0.0, 0.3])
@pytest.mark.parametrize("rot", [0.0, 0.001, 0.5])
def test_emulator_measurement_is_the_array_form_to_the_bit(rot, dropout):
    # the noise drawn ahead in blocks must be the per-frame stream, and the kernel's written-out
    # norms the plain sum (one in another order or with FMA differs in ~20 % of these frames)
    rng = np.random.default_rng(11)
    emu = ViconEmulator(position_noise_m=0.002, rotation_noise_rad=rot, dropout=dropout, seed=4)
    ref = np.random.default_rng(4)
    for _ in range(3000):
        x = _state(rng.uniform(-5, 5, 3), rng.standard_normal(4) * rng.uniform(0.5, 2.0))
        if dropout > 0.0:
            assert emu._rng.random() == ref.random()      # the draws alternate, as in sample()
        p, q = emu.measure(x)
        p_ref, q_ref = _measure_array_form(ref, x, 0.002, rot)
        assert p.tobytes() == p_ref.tobytes() and q.tobytes() == q_ref.tobytes()


def _vicon_rotation_array_form(q):
    # vicon_rotation_from_quaternion before its kernel: the normalisation (its norm _norm's
    # plain sum, not q.dot(q): numpy 2.4.6's OpenBLAS fuses those multiply-adds on this host,
    # and an earlier build did not), then Python floats
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = (q / _norm(q)).tolist()
    r02 = 2.0 * (q1 * q3 + q0 * q2)
    r12 = 2.0 * (q2 * q3 - q0 * q1)
    r22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    r01 = 2.0 * (q1 * q2 - q0 * q3)
    r00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    return math.atan2(-r12, r22), math.asin(max(-1.0, min(1.0, r02))), math.atan2(-r01, r00)


def test_vicon_rotation_kernel_is_the_array_form_to_the_bit():
    rng = np.random.default_rng(7)
    n = 60_000
    qs = rng.normal(size=(n, 4))
    qs[: n // 3] /= np.linalg.norm(qs[: n // 3], axis=1)[:, None]      # unit, as the emulator passes
    qs[n // 3: 2 * n // 3] *= np.exp(rng.uniform(-20, 20, size=(2 * n // 3 - n // 3, 1)))
    qs[2 * n // 3:][rng.random(size=(n - 2 * (n // 3), 4)) < 0.3] = 0.0  # zero components, gimbal lock
    qs = qs[(qs != 0.0).any(axis=1)]                                     # (q = 0 below)
    special = [(1.0, 0.0, 0.0, 0.0), (-0.0, 0.0, 0.0, 1.0), (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0),
               (math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0), (0.5, 0.5, 0.5, 0.5), (1e200, 1e200, 1e200, 1e200)]
    with np.errstate(over="ignore"):                          # q·q of 1e200s is inf: q / inf = 0
        for q in [*qs, *map(np.array, special)]:
            assert struct.pack("<3d", *V.vicon_rotation_from_quaternion(q)) == \
                struct.pack("<3d", *_vicon_rotation_array_form(q)), q
    with np.errstate(invalid="ignore", divide="ignore"):      # q = 0, q with an infinity: all NaN
        for q in [(0.0, 0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)]:
            got, want = V.vicon_rotation_from_quaternion(q), _vicon_rotation_array_form(q)
            assert [math.isnan(v) or v for v in got] == [math.isnan(v) or v for v in want], q
    with pytest.raises(ValueError):
        V.vicon_rotation_from_quaternion((1.0, 0.0, 0.0))

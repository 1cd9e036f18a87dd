"""LLP serial protocol (A): CTRL_INPUT command and the >*> telemetry framing (§3)."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.links.asctec import llp_serial as L
from onboard.links.asctec.protocol import crc16

EXAMPLE = bytes.fromhex("3E 2A 3E 64 69 00 00 00 00 00 00 20 03 0F 00 D9 AD")


def test_ctrl_input_example_frame_round_trips():
    cmd = L.CtrlInput(thrust=800, ctrl=0x0F)
    assert cmd.checksum == 0xADD9
    assert L.encode_ctrl_input(cmd) == EXAMPLE
    assert L.CommandParser().feed(EXAMPLE) == [("ctrl_input", cmd)]
    assert L.decode_ctrl_input(EXAMPLE[5:]) == cmd


def test_ctrl_input_checksum_wraps_and_handles_negatives():
    cmd = L.CtrlInput(pitch=-2047, roll=2047, yaw=-1000, thrust=4095, ctrl=0x0F)
    frame = L.encode_ctrl_input(cmd)
    assert L.decode_ctrl_input(frame[5:]) == cmd
    assert cmd.checksum == (-2047 + 2047 - 1000 + 4095 + 0x0F + 0xAAAA) & 0xFFFF


def test_ctrl_input_bad_checksum_and_range():
    bad = bytearray(EXAMPLE)
    bad[-1] ^= 0x01
    with pytest.raises(L.LlpSerialError):
        L.decode_ctrl_input(bytes(bad[5:]))
    p = L.CommandParser()
    assert p.feed(bytes(bad)) == [] and p.bad_checksum == 1
    with pytest.raises(L.LlpSerialError):
        L.encode_ctrl_input(L.CtrlInput(thrust=5000))
    with pytest.raises(L.LlpSerialError):
        L.decode_ctrl_input(EXAMPLE[5:-1])


def test_poll_command_parsing():
    p = L.CommandParser()
    stream = b"xx" + L.encode_poll(L.POLL_LL_STATUS | L.POLL_IMU_CALCDATA) + EXAMPLE[:7]
    assert p.feed(stream) == [("poll", 0x0005)]
    assert p.feed(EXAMPLE[7:]) == [("ctrl_input", L.CtrlInput(thrust=800, ctrl=0x0F))]
    assert p.bytes_skipped == 2


def test_telemetry_frame_layout_and_round_trip():
    status = L.LlStatus(11100, 11050, 0, 1000, 0, 0, 1, 1, 0x61, 42)
    frame = L.encode_telemetry(L.PD_LL_STATUS, status.payload())
    assert len(frame) == 16 + 11
    assert frame[:3] == b">*>" and frame[-3:] == b"<#<"
    assert frame[3:5] == (16).to_bytes(2, "little") and frame[5] == L.PD_LL_STATUS
    assert int.from_bytes(frame[-5:-3], "little") == crc16(status.payload())
    (desc, payload), = L.TelemetryParser().feed(frame)
    assert desc == L.PD_LL_STATUS and L.LlStatus.decode(payload) == status


def test_telemetry_parser_counts_and_resyncs():
    good = L.encode_telemetry(L.PD_LL_STATUS, L.LlStatus().payload())
    bad_crc = bytearray(good)
    bad_crc[8] ^= 0xFF
    bad_end = good[:-1] + b"?"
    p = L.TelemetryParser()
    out = []
    stream = b"noise" + bytes(bad_crc) + bytes(bad_end) + good
    for i in range(0, len(stream), 5):
        out += p.feed(stream[i:i + 5])
    assert len(out) == 1 and p.bad_crc == 1 and p.bad_end == 1 and p.frames_good == 1


def test_random_bytes_never_raise():
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    data = data.replace(b"\x00\x00", b">*>")
    t, c = L.TelemetryParser(), L.CommandParser()
    for i in range(0, len(data), 333):
        t.feed(data[i:i + 333])
        c.feed(data[i:i + 333])
    assert t.bytes_skipped > 50_000

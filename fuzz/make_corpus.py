"""Write the seed corpora of fuzz/corpus/<target>/ (committed; rerun after a format change):
``python fuzz/make_corpus.py``. Seeds are small valid inputs of each format, made with the
project's own encoders and files, so that the fuzzers start past the first checks."""

from __future__ import annotations

import hashlib
import re
import shutil
import struct
import sys
import tempfile
from pathlib import Path

import _harness  # noqa: F401  (paths)

from pymavlink.dialects.v20 import common as M

from onboard.links import capture, vicon
from onboard.links.asctec import protocol as proto

ROOT, CORPUS = _harness.ROOT, _harness.CORPUS


def _write(target: str, seeds: list[bytes]) -> None:
    d = CORPUS / target
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for s in seeds:
        (d / hashlib.sha1(s).hexdigest()[:16]).write_bytes(s)


def asctec() -> None:
    down = [proto.Imu(123456, (0.1, -0.2, 9.81), (0.01, 0.02, -0.03), 0.05, -0.04, 2.5, 1.2, 0.1,
                      (500.0, 510.0, 520.0, 530.0)),
            proto.Status(timestamp_us=99, battery_v=11.1, motors=2, rx_packets=5),
            proto.TimeSync(10, 20), proto.Ack(0x41)]
    frames = [proto.encode_downlink(p) for p in down]
    _write("asctec_downlink", [bytes((13,)) + f for f in frames]
           + [bytes((1,)) + b"\x00\xff" + b"".join(frames) + frames[0][:9]])
    up = [proto.ControlLL(0.1, -0.1, 0.5, 7.0), proto.PositionUpdate((1.0, 2.0, 3.0), 0.5),
          proto.Motors(True), proto.Baudrate(1, 57600), proto.TimeSync(5, 6),
          proto.Subscription(), proto.Subscription(status_period_ms=None),
          proto.ControlThrustTorque(7, 6.5, (0.01, -0.02, 0.003))]
    frames = [proto.encode_uplink(p, ack=i % 2 == 0) for i, p in enumerate(up)]
    _write("asctec_uplink", [bytes((17,)) + f for f in frames]
           + [bytes((2,)) + b"a*" + b"".join(frames[:4]) + b"a*>\x12"])
    # the HLP: framed chunks (wait, length, type, flag, payload) and one raw stream
    def chunk(wait: int, p, flag: int = 0) -> bytes:
        body = bytes((p.TYPE, flag)) + p.payload()
        return bytes((wait, len(body))) + body
    start = chunk(0, proto.Subscription(), 1) + chunk(3, proto.Motors(True), 1)
    fly = b"".join(chunk(2, proto.ControlThrustTorque(i, 6.5, (0.0, 0.001 * i, 0.0))) for i in range(30))
    _write("hlp", [bytes((2,)) + start + fly, bytes((3,)) + fly,
                   bytes((2,)) + chunk(1, proto.ControlLL(0.0, 0.0, 0.0, 8.0)) * 20,
                   bytes((1,)) + b"\x05" + bytes((len(frames[2]),)) + frames[2],
                   bytes((3,)) + chunk(1, proto.TimeSync(1, 10 ** 9)) + chunk(1, proto.Motors(False), 1)])


def vicon_() -> None:
    one = vicon.ViconFrame(7, (vicon.object_from_pose("hb1", (1.0, 2.0, 0.5), (1.0, 0.0, 0.0, 0.0)),))
    two = vicon.ViconFrame(8, one.objects + (vicon.object_from_pose("hb2", (0.0, -1.0, 1.5),
                                                                      (0.9, 0.1, 0.0, 0.42)),))
    other = struct.pack("<IB", 9, 2) + struct.pack("<BH", 5, 3) + b"abc" + vicon.encode_frame(one, None)[5:]
    _write("vicon", [vicon.encode_frame(one), vicon.encode_frame(two, None), other])


def capture_() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "c.tndmcap"
        w = capture.CaptureWriter(p, metadata={"vehicle": 1}, clock=lambda: 1.0,
                                  time_base=capture.TIME_BASE_SIM)
        w.write(capture.UPLINK, proto.encode_uplink(proto.Motors(True), ack=True), t_us=1000)
        w.write(capture.DOWNLINK, proto.encode_downlink(proto.TimeSync(1, 0)), t_us=2000)
        w.close()
        data = p.read_bytes()
    _write("capture", [data, data[:-3]])


def _family_sections(text: str, family: str) -> str:
    """The [family] and [family.*] tables of a gains file (the seed stays small)."""
    out, keep = [], False
    for line in text.splitlines():
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            name = m.group(1).strip()
            keep = name == family or name.startswith(family + ".")
        if keep:
            out.append(line)
    return "\n".join(out) + "\n"


def toml_files() -> None:
    scen = ROOT / "configs" / "scenarios"
    _write("scenario", [(scen / f"{n}.toml").read_bytes() for n in ("sitl", "hinf-quat-formation1",
                                                                     "lqr-attitude")])
    _write("airframe", [(ROOT / "configs" / "vehicles" / "hummingbird.toml").read_bytes()])
    _write("campaign", [f.read_bytes() for f in sorted((ROOT / "configs" / "campaigns").glob("*.toml"))])
    sys.path.insert(0, str(ROOT / "fuzz"))
    import fuzz_gains
    seeds = []
    for i, module in enumerate(fuzz_gains.MODULES):
        text = module.GAINS_FILE.read_text()
        for j, family in enumerate(module.FAMILIES[:2]):
            seeds.append(bytes((i, j)) + _family_sections(text, family).encode())
    _write("gains", seeds)
    qgc = ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1\n"
           "1\t0\t3\t22\t0\t0\t0\tnan\t47.397742\t8.545594\t1.5\t1\n"
           "2\t0\t3\t16\t2.5\t0.3\t0\t90\t47.3978\t8.5457\t2\t1\n"
           "3\t0\t2\t177\t2\t3\t0\t0\t0\t0\t0\t1\n"
           "4\t0\t1\t16\t0\t0\t0\t0\t1.5\t-2.0\t-1.0\t1\n"
           "5\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")
    toml = ('[[item]]\ncommand = "takeoff"\nup_m = 1.5\n\n[[item]]\ncommand = "waypoint"\n'
            'north_m = 3.0\neast_m = 1.0\nup_m = 2.0\nhold_s = 1.0\nyaw_deg = 45\n\n'
            '[[item]]\ncommand = "change_speed"\nspeed_m_s = 0.5\n\n[[item]]\n'
            'command = "loiter_time"\ntime_s = 4\n\n[[item]]\ncommand = "waypoint"\n'
            'lat_deg = 47.3978\nlon_deg = 8.5457\nrel_alt_m = 2.5\n\n[[item]]\ncommand = "delay"\n'
            'delay_s = 2\n\n[[item]]\ncommand = "jump"\nto_item = 2\nrepeat = 1\n\n'
            '[[item]]\ncommand = "land"\n\n[[item]]\ncommand = "rtl"\n')
    _write("mission", [b"\x00" + qgc.encode(), b"\x02" + toml.encode()])


def tlog() -> None:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0x81, 0x04040000, 4, 3),
            M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"taking off to 1.50 m"),
            M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.5, 0.0, 0.0, 0.0),
            M.MAVLink_command_ack_message(400, 0)]
    t = 1_700_000_000_000_000
    plain = b"".join(struct.pack(">Q", t + 1000 * i) + m.pack(mav) for i, m in enumerate(msgs))
    signer = M.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    signed = struct.pack(">Q", t + 9000) + msgs[0].pack(signer)
    _write("tlog", [plain, plain + signed, signed])


def autopilot() -> None:
    # Raw fuzzer bytes (no encoder to run): a few fixed seeds per start, so that the first
    # byte (the start) and the first choices (message kinds) are all represented.
    seeds = [bytes((start,)) + bytes(range(k, k + 96)) for start in range(3) for k in (0, 40, 120)]
    seeds += [bytes((1,)) + bytes([i % 25] * 4 + [0] * 28) for i in (1, 2, 5, 15, 18, 20)]
    _write("autopilot", seeds)


def recording() -> None:
    """The first instants of two golden recordings (tests/replay/golden): the session's as an
    MCAP file cut as a crash leaves one (the even form), the mocap-loss descent's as the JSON
    document (the odd form)."""
    import io
    import json

    from fuzz_recording import mcap_from_document
    from onboard.recording.reader import read_recording

    def doc(name: str, until_s: float) -> dict:
        rec = read_recording(ROOT / "tests" / "replay" / "golden" / f"{name}.mcap")
        t0 = rec.messages[0].log_time_ns
        meta = dict(rec.metadata, software="fuzz seed")
        return {"metadata": meta, "messages": [[m.topic, m.log_time_ns / 1e9, m.data] for m in rec.messages
                                               if m.log_time_ns - t0 <= until_s * 1e9]}

    session = mcap_from_document(doc("mavlink-session", 0.04), complete=False)
    descent = json.dumps(doc("mocap-loss", 0.04), separators=(",", ":")).encode()
    _write("recording", [b"\x00" + session, b"\x01" + descent])


if __name__ == "__main__":
    recording()
    asctec()
    vicon_()
    capture_()
    toml_files()
    tlog()
    autopilot()
    for d in sorted(CORPUS.iterdir()):
        files = list(d.iterdir())
        print(f"{d.name:18s} {len(files):3d} seeds {sum(f.stat().st_size for f in files):6d} bytes")

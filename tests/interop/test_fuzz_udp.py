"""UDP fuzzing of a flying vehicle's MAVLink API link: 100,000 bad datagrams change nothing.

A real `sim_vehicle run -n 1` (the module's `sitl` fixture, at 1x, on random free ports) is
armed and taken off with pymavlink (COMMAND_LONG ARM_DISARM, then NAV_TAKEOFF with param7
NaN = MIS_TAKEOFF_ALT 1.5 m) and left in Hold (AUTO.LOITER, IN_AIR, z ≈ −1.5 m). The
parameter table (PARAM_REQUEST_LIST), the mission count (MISSION_REQUEST_LIST) and the
position are recorded. Then a plain UDP socket sends N_DATAGRAMS datagrams, generated from a
seeded RNG, into the vehicle's own API port (onboard's LOCAL_PORT of
``--mavlink udp:127.0.0.1:API/LOCAL``), MAVLink 1 and 2 alike:

* random bytes (some starting with a MAVLink start byte);
* real frames packed by pymavlink (COMMAND_LONG with random commands and parameters,
  COMMAND_INT, PARAM_SET, MISSION_COUNT, MISSION_ITEM_INT, SET_POSITION_TARGET_LOCAL_NED,
  SET_MODE, SET_ATTITUDE_TARGET, REQUEST_DATA_STREAM, HEARTBEAT, PING, ...; all addressed to
  system 1), then mutated: one bit flipped, 2..8 bits flipped, truncated at a random point,
  wrong length byte;
* frames of message ids the dialect does not know, with a CRC computed with pymavlink's
  x25crc over the frame and a random crc_extra (they cannot be validated: counted
  rx_unknown and dropped);
* CRC-correct garbage: random payload bytes of a known id with its real CRC_EXTRA, which
  the vehicle parses as a valid message and must handle per protocol without harm;
* datagrams holding several of the above back to back.

Exclusion, so that the state checks stay meaningful: a valid, correctly addressed command
may legitimately change the vehicle's state, so the CRC-correct-garbage set leaves out
COMMAND_LONG, COMMAND_INT, SET_MODE, PARAM_SET, every MISSION_* message,
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, SET_ATTITUDE_TARGET and REQUEST_DATA_STREAM
(which legitimately turns telemetry streams off). Each datagram is also run through a local
pymavlink parser, as the vehicle parses it (one datagram at a time, an incomplete trailing
frame dropped); a datagram in which any of those ids would parse as valid (a mutated frame
whose CRC still matches, p ≈ 2^-16) is replaced by another one. The same local parse gives
the counts the vehicle should report (rx_bad, rx_unknown, valid messages).

Before arming, TDM_LINK_TO_S (vehicle-link silence before LINK_LOST, default 0.2 s) is set
to 0.5 s: on a loaded host a scheduling stall of both the onboard and the serve process
longer than 0.2 s starts the link-loss failsafe by itself (seen once: a 209 ms stall), which
says nothing about MAVLink fuzzing.

The test client behaves as a ground station: GCS heartbeats at 1 Hz throughout, so that
garbage HEARTBEATs of type GCS (which per protocol feed the ground-station-loss failsafe)
cannot later start it.

Asserted during and after: the onboard and serve processes stay alive; vehicle heartbeats
keep coming (no gap > 1.5 s); still armed, AUTO.LOITER, IN_AIR, every position sample within
0.25 m of where it was and the mean afterwards within 0.1 m; parameters and mission count unchanged; a real NAV_LAND still works (lands,
disarms). At the end the launcher is SIGTERMed and the onboard summary JSON gives the
counters, printed as "rx_bad B rx_unknown U ... of N sent".
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import socket
import struct
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from tests.support.sitl_run import alive, start_sitl, stop_sitl

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    """conftest.py's vehicle at 1x, not its 4x: the fuzz rate (BURST, BURST_PAUSE_S) was chosen
    against a vehicle at 1x so that no socket buffer overflows, and this long test (`make
    test-slow`) has not been re-checked at 4x."""
    s = start_sitl(tmp_path_factory.mktemp("sitl"))
    try:
        yield s
    finally:
        stop_sitl(s)

SEED = 0x7A9D3
N_DATAGRAMS = 100_000
BURST = 100                      # datagrams per burst ...
BURST_PAUSE_S = 0.035            # ... then a pause (≈ 2,500 datagrams/s: no socket-buffer overflow)
HOLD_MODE = 50593792             # AUTO.LOITER
TAKEOFF_ALT_M = 1.5
CLIENT_SYSID, CLIENT_COMPID = 250, 190
LINK_TIMEOUT_S = 0.5             # TDM_LINK_TO_S for this test (default 0.2 s)

EXCLUDED = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED",
            "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "REQUEST_DATA_STREAM"}


def _excluded(name: str) -> bool:
    return name in EXCLUDED or name.startswith("MISSION_")


GARBAGE_IDS = sorted(i for i, cls in M.mavlink_map.items() if not _excluded(cls.msgname))
GARBAGE_IDS_V1 = [i for i in GARBAGE_IDS if i < 256]
UNKNOWN_IDS_V2 = [i for i in range(0, 2 ** 24, 997) if i not in M.mavlink_map]
UNKNOWN_IDS_V1 = [i for i in range(256) if i not in M.mavlink_map]


# ------------------------------------------------------------------------------ generation

def _frame(rng: random.Random, msg_id: int, payload: bytes, crc_extra: int, v1: bool) -> bytes:
    """A MAVLink frame with a correct x25 CRC for `crc_extra`."""
    seq, sysid, compid = rng.randrange(256), rng.randrange(256), rng.randrange(256)
    if v1:
        header = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, msg_id)
    else:
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid,
                             msg_id & 0xFFFF, msg_id >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _rfloat(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.1:
        return float("nan")
    if r < 0.15:
        return rng.choice([float("inf"), -float("inf"), 0.0, -0.0, 1.0, 21196.0, 3.4e38])
    return rng.uniform(-1e4, 1e4) if r < 0.6 else float(rng.randrange(-10, 600))


def _real_message(rng: random.Random):
    """A real pymavlink message of one of many types, addressed to system 1."""
    f = lambda: _rfloat(rng)                       # noqa: E731
    u8, u16 = (lambda: rng.randrange(256)), (lambda: rng.randrange(65536))  # noqa: E731
    i32 = lambda: rng.randrange(-2 ** 31, 2 ** 31)  # noqa: E731
    comp = rng.choice([1, 0, 1, 190])
    kind = rng.randrange(13)
    if kind <= 2:
        cmd = rng.choice([400, 22, 21, 20, 176, 300, 192, 178, 179, 511, 512, 520, 31010,
                          rng.randrange(65536)])
        return M.MAVLink_command_long_message(1, comp, cmd, u8(), f(), f(), f(), f(), f(), f(), f())
    if kind == 3:
        return M.MAVLink_command_int_message(1, comp, rng.randrange(32), rng.choice([21, 192, 179, u16()]),
                                             0, 0, f(), f(), f(), f(), i32(), i32(), f())
    if kind == 4:
        name = rng.choice(["MIS_TAKEOFF_ALT", "MAV_SYS_ID", "COM_DL_LOSS_T", "HINF_KP_XY", "TDM_PATH", "XYZ"])
        return M.MAVLink_param_set_message(1, comp, name.encode(), f(), rng.randrange(1, 11))
    if kind == 5:
        return M.MAVLink_mission_count_message(1, comp, u16(), rng.randrange(3))
    if kind == 6:
        return M.MAVLink_mission_item_int_message(1, comp, u16(), u8(), u16(), u8(), u8(), f(), f(), f(), f(),
                                                  i32(), i32(), f(), 0)
    if kind == 7:
        return M.MAVLink_set_position_target_local_ned_message(u16(), 1, comp, u8(), u16(), f(), f(), f(), f(),
                                                               f(), f(), f(), f(), f(), f(), f())
    if kind == 8:
        return M.MAVLink_set_mode_message(1, u8(), rng.choice([65536, 50593792, 100925440, 393216, i32() & 0xFFFFFFFF]))
    if kind == 9:
        return M.MAVLink_set_attitude_target_message(u16(), 1, comp, u8(), [f(), f(), f(), f()], f(), f(), f(), f())
    if kind == 10:
        return M.MAVLink_request_data_stream_message(1, comp, u8(), u16(), u8())
    if kind == 11:
        return M.MAVLink_heartbeat_message(u8(), u8(), u8(), i32() & 0xFFFFFFFF, u8(), 3)
    return rng.choice([
        lambda: M.MAVLink_ping_message(rng.randrange(2 ** 63), i32() & 0xFFFFFFFF, 0, 0),
        lambda: M.MAVLink_timesync_message(0, rng.randrange(2 ** 62)),
        lambda: M.MAVLink_param_request_read_message(1, comp, b"MIS_TAKEOFF_ALT", rng.randrange(-1, 300)),
        lambda: M.MAVLink_mission_request_list_message(1, comp, 0),
        lambda: M.MAVLink_mission_clear_all_message(1, comp, 0),
    ])()


class _Packer:
    def __init__(self, rng):
        self.rng = rng
        self.mav = M.MAVLink(None, srcSystem=77, srcComponent=1)

    def pack(self, msg) -> bytes:
        v1 = msg.id < 256 and self.rng.random() < 0.3
        self.mav.srcSystem, self.mav.srcComponent = self.rng.randrange(1, 256), self.rng.randrange(256)
        self.mav.seq = self.rng.randrange(256)
        return bytes(msg.pack(self.mav, force_mavlink1=v1))


def _mutate(rng: random.Random, frame: bytes) -> tuple[str, bytes]:
    b = bytearray(frame)
    how = rng.choice(["flip1", "flipN", "flipN", "truncate", "length"])
    if how == "flip1":
        i = rng.randrange(len(b) * 8)
        b[i // 8] ^= 1 << (i % 8)
    elif how == "flipN":
        for i in rng.sample(range(len(b) * 8), rng.randrange(2, min(9, len(b) * 8))):
            b[i // 8] ^= 1 << (i % 8)
    elif how == "truncate":
        b = b[:rng.randrange(1, len(b))]
    else:
        old = b[1]
        b[1] = rng.choice([x for x in (old + 1, old - 1, rng.randrange(256), 0, 255) if 0 <= x <= 255 and x != old])
    return how, bytes(b)


def _one(rng: random.Random, packer: _Packer) -> tuple[str, bytes]:
    r = rng.random()
    if r < 0.15:
        n = rng.randrange(1, 300)
        data = bytearray(rng.randbytes(n))
        if rng.random() < 0.5:
            data[0] = rng.choice([0xFD, 0xFE])
        return "random", bytes(data)
    if r < 0.60:
        return _mutate(rng, packer.pack(_real_message(rng)))
    if r < 0.72:
        v1 = rng.random() < 0.3
        msg_id = rng.choice(UNKNOWN_IDS_V1 if v1 else UNKNOWN_IDS_V2)
        return "unknown_id", _frame(rng, msg_id, rng.randbytes(rng.randrange(0 if v1 else 1, 256)),
                                    rng.randrange(256), v1)
    v1 = rng.random() < 0.3
    msg_id = rng.choice(GARBAGE_IDS_V1 if v1 else GARBAGE_IDS)
    cls = M.mavlink_map[msg_id]
    size = cls.unpacker.size
    n = size if v1 or rng.random() < 0.5 else rng.randrange(1, min(255, size + 8) + 1)
    return "garbage", _frame(rng, msg_id, rng.randbytes(n), cls.crc_extra, v1)


class _Predictor:
    """Parses datagrams exactly as onboard/links/mavlink/endpoints.py does (UDP)."""

    def __init__(self):
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True

    def parse(self, data: bytes) -> list:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            msgs = [M.MAVLink_bad_data(bytearray(data), "parser raised")]
            self._reset()
        if self.mav.buf_len() > 0:
            msgs = msgs + [M.MAVLink_bad_data(bytearray(), "incomplete")]
            self._reset()
        return msgs

    def _reset(self):
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = M.HEADER_LEN_V1 + 2


def generate(seed: int, n: int):
    """(datagrams, predicted counters, counts per kind)."""
    rng = random.Random(seed)
    packer = _Packer(rng)
    pred = _Predictor()
    out: list[bytes] = []
    counts = {"bad": 0, "unknown": 0, "valid": 0, "replaced": 0}
    kinds: dict[str, int] = {}
    valid_types: dict[str, int] = {}
    while len(out) < n:
        if rng.random() < 0.05:
            parts = [_one(rng, packer) for _ in range(rng.randrange(2, 5))]
            kind, data = "several", b"".join(p[1] for p in parts)
        else:
            kind, data = _one(rng, packer)
        msgs = pred.parse(data)
        good = [m for m in msgs if not isinstance(m, (M.MAVLink_bad_data, M.MAVLink_unknown))]
        if any(_excluded(m.get_type()) for m in good):
            counts["replaced"] += 1
            continue
        out.append(data)
        kinds[kind] = kinds.get(kind, 0) + 1
        counts["bad"] += sum(isinstance(m, M.MAVLink_bad_data) for m in msgs)
        counts["unknown"] += sum(isinstance(m, M.MAVLink_unknown) for m in msgs)
        counts["valid"] += len(good)
        for m in good:
            valid_types[m.get_type()] = valid_types.get(m.get_type(), 0) + 1
    return out, counts, kinds, valid_types


# ---------------------------------------------------------------------------------- client

def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (0 when it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (FileNotFoundError, ProcessLookupError):
        return 0.0


def _steal_s() -> float:
    """Seconds of CPU time stolen from this (virtual) machine so far (/proc/stat)."""
    with open("/proc/stat") as fh:
        fields = fh.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


class Client:
    """A pymavlink ground-station-like client on the vehicle's API port."""

    def __init__(self, api_port: int, sysid: int, pids: list[int]):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=CLIENT_SYSID,
                                               source_component=CLIENT_COMPID, dialect="common")
        self.sysid = sysid
        self.pids = pids
        self.last: dict[str, object] = {}
        self.hb_times: list[float] = []
        self.positions: list[tuple[float, float, float]] = []
        self.collect: list = []
        self._collect_types: set[str] = set()
        self._next_gcs_hb = 0.0
        self.dead: list[int] = []

    def pump(self, seconds: float, until=None) -> bool:
        """Receive for up to `seconds` (GCS heartbeat every second); True as soon as until()."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= self._next_gcs_hb:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
                self._next_gcs_hb = now + 1.0
                self.dead += [p for p in self.pids if not alive(p) and p not in self.dead]
            if until is not None and until():
                return True
            if now >= end:
                return False
            m = self.conn.recv_match(blocking=True, timeout=min(0.05, max(0.0, end - now)))
            while m is not None:
                self._on(m)
                m = self.conn.recv_match(blocking=False)

    def _on(self, m) -> None:
        if m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
            return
        t = m.get_type()
        self.last[t] = m
        if t == "HEARTBEAT":
            self.hb_times.append(time.monotonic())
        elif t == "LOCAL_POSITION_NED":
            self.positions.append((m.x, m.y, m.z))
        if t in self._collect_types:
            self.collect.append(m)

    # -- state
    def mode(self) -> int | None:
        hb = self.last.get("HEARTBEAT")
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def landed_state(self) -> int | None:
        es = self.last.get("EXTENDED_SYS_STATE")
        return None if es is None else es.landed_state

    def z(self) -> float | None:
        p = self.last.get("LOCAL_POSITION_NED")
        return None if p is None else p.z

    def max_hb_gap(self, since: float) -> float:
        ts = [since] + [t for t in self.hb_times if t >= since] + [time.monotonic()]
        return max(b - a for a, b in zip(ts, ts[1:]))

    def mean_position(self, seconds: float) -> tuple[float, float, float]:
        self.positions = []
        self.pump(seconds)
        assert self.positions, "no LOCAL_POSITION_NED"
        n = len(self.positions)
        return tuple(sum(p[i] for p in self.positions) / n for i in range(3))

    # -- requests
    def command(self, cmd: int, *params: float, timeout: float = 3.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.last.pop("COMMAND_ACK", None)
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        ok = self.pump(timeout, lambda: getattr(self.last.get("COMMAND_ACK"), "command", None) == cmd)
        return self.last["COMMAND_ACK"].result if ok else None

    def params(self, timeout: float = 15.0) -> dict[str, float]:
        self.collect, self._collect_types = [], {"PARAM_VALUE"}
        got: dict[int, tuple[str, float]] = {}
        count = [None]

        def done():
            for m in self.collect:
                got[m.param_index] = (m.param_id, m.param_value)
                count[0] = m.param_count
            self.collect.clear()
            return count[0] is not None and len(got) >= count[0]

        self.conn.mav.param_request_list_send(self.sysid, 1)
        t_end = time.monotonic() + timeout
        while not self.pump(1.0, done) and time.monotonic() < t_end:
            if count[0] is not None:            # re-read what was missed, by index
                for i in range(count[0]):
                    if i not in got:
                        self.conn.mav.param_request_read_send(self.sysid, 1, b"", i)
        self._collect_types = set()
        assert count[0] and len(got) == count[0], (count[0], len(got))
        return {name: value for name, value in got.values()}

    def set_param(self, name: str, value: float) -> float:
        """PARAM_SET (REAL32); the echoed value."""
        self.last.pop("PARAM_VALUE", None)
        self.conn.mav.param_set_send(self.sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        assert self.pump(3.0, lambda: getattr(self.last.get("PARAM_VALUE"), "param_id", None) == name), name
        return self.last["PARAM_VALUE"].param_value

    def mission_count(self) -> int:
        self.last.pop("MISSION_COUNT", None)
        self.conn.mav.mission_request_list_send(self.sysid, 1, 0)
        assert self.pump(3.0, lambda: "MISSION_COUNT" in self.last), "no MISSION_COUNT"
        n = self.last["MISSION_COUNT"].count
        if n:
            self.conn.mav.mission_ack_send(self.sysid, 1, M.MAV_MISSION_ACCEPTED, 0)
        return n

    def close(self):
        self.conn.close()


def _holding(c: Client) -> bool:
    return (c.mode() == HOLD_MODE and c.armed() and c.landed_state() == M.MAV_LANDED_STATE_IN_AIR
            and c.z() is not None and abs(c.z() + TAKEOFF_ALT_M) < 0.05)


def _local_port(sitl) -> int:
    for cmd in sitl.children.values():
        m = re.search(rf"--mavlink udp:127\.0\.0\.1:{sitl.api_port}/(\d+)", cmd)
        if m:
            return int(m.group(1))
    raise AssertionError(f"no onboard --mavlink udp:127.0.0.1:{sitl.api_port}/LOCAL in {sitl.children}")


# ------------------------------------------------------------------------------------ test

@pytest.mark.slow
@pytest.mark.timeout(180)
def test_100k_bad_datagrams_change_nothing(sitl):
    t_start = time.monotonic()
    port = _local_port(sitl)
    pids = [p for p, cmd in sitl.children.items() if "onboard.cli" in cmd or "sim_vehicle.cli serve" in cmd]
    assert len(pids) == 2, sitl.children
    datagrams, predicted, kinds, valid_types = generate(SEED, N_DATAGRAMS)
    print(f"generated {len(datagrams)} datagrams in {time.monotonic() - t_start:.1f} s: {kinds}; "
          f"predicted {predicted}; parsing as valid: {valid_types}")

    c = Client(sitl.api_port, sitl.sysid, pids)
    try:
        assert c.pump(10.0, lambda: "HEARTBEAT" in c.last and "SYS_STATUS" in c.last), sitl.logs()
        # A host stall of both SITL processes > TDM_LINK_TO_S starts the vehicle-link-loss
        # failsafe (seen once on a 2-core host shared with other SITLs: 209 ms): not what this
        # test is about, so the timeout is raised (and then checked unchanged like the rest).
        assert abs(c.set_param("TDM_LINK_TO_S", LINK_TIMEOUT_S) - LINK_TIMEOUT_S) < 1e-6
        # arm (retried until the estimator is ready), then take off to MIS_TAKEOFF_ALT
        t0 = time.monotonic()
        while c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() - t0 < 20.0, sitl.logs()
            c.pump(0.5)
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) \
            == M.MAV_RESULT_ACCEPTED, sitl.logs()
        assert c.pump(30.0, lambda: _holding(c)), (c.mode(), c.landed_state(), c.z(), sitl.logs())
        c.pump(1.0)                                          # settle
        print(f"holding at z={c.z():.3f} m {time.monotonic() - t_start:.1f} s after the start")
        params_before = c.params()
        missions_before = c.mission_count()
        pos_before = c.mean_position(1.0)
        assert _holding(c)

        # -- fuzz: a sender thread, while this thread watches the telemetry
        sent = [0]
        errors: list[BaseException] = []

        def fuzz():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(True)
            try:
                for i in range(0, len(datagrams), BURST):
                    for d in datagrams[i:i + BURST]:
                        s.sendto(d, ("127.0.0.1", port))
                        sent[0] += 1
                    time.sleep(BURST_PAUSE_S)
            except BaseException as exc:       # noqa: BLE001 - reported by the main thread
                errors.append(exc)
            finally:
                s.close()

        cpu0 = {p: _cpu_s(p) for p in pids + [os.getpid()]}
        steal0 = _steal_s()
        t_fuzz = time.monotonic()
        hb_mark = len(c.hb_times)
        c.positions = []
        thread = threading.Thread(target=fuzz, daemon=True)
        thread.start()
        changed = []

        def watch():
            if not changed and not (c.mode() == HOLD_MODE and c.armed()
                                    and c.landed_state() == M.MAV_LANDED_STATE_IN_AIR):
                changed.append((time.monotonic() - t_fuzz, c.mode(), c.armed(), c.landed_state()))
            return not thread.is_alive()
        c.pump(120.0, watch)
        thread.join(5.0)
        fuzz_s = time.monotonic() - t_fuzz
        cpu = {("test" if p == os.getpid() else sitl.children[p].split()[2]): f"{(_cpu_s(p) - c0) / fuzz_s:.0%}"
               for p, c0 in cpu0.items()}
        print(f"CPU during the fuzz: {cpu}; stolen {(_steal_s() - steal0) / fuzz_s:.0%}; "
              f"load average {os.getloadavg()}")
        assert not errors, errors
        assert sent[0] == len(datagrams)
        c.pump(1.0)                                            # let the last ones be handled
        worst = max(math.dist(pos_before, p) for p in c.positions)
        gap = c.max_hb_gap(t_fuzz)
        n_hb = len(c.hb_times) - hb_mark
        print(f"sent {sent[0]} datagrams in {fuzz_s:.1f} s ({sent[0] / fuzz_s:.0f}/s); {n_hb} heartbeats, "
              f"largest gap {gap:.2f} s; {len(c.positions)} positions, farthest {worst:.3f} m from the hold point")

        assert c.dead == [], f"died during the fuzz: {c.dead}\n{sitl.logs()}"
        assert all(alive(p) for p in pids), sitl.logs()
        assert gap <= 1.5, (gap, sitl.logs())
        assert n_hb >= 0.8 * fuzz_s, (n_hb, fuzz_s)
        # 0.25 m: a host stall of the simulator (not the fuzz) can push the vehicle 0.1-0.2 m
        # off its point and back (seen once in CI-like runs, 0.18 m); a lost hold drifts metres
        assert worst <= 0.25, (worst, sitl.logs())
        assert changed == [], (changed, sitl.logs())
        assert c.mode() == HOLD_MODE and c.armed() and c.landed_state() == M.MAV_LANDED_STATE_IN_AIR, sitl.logs()
        # the hold is intact when, the fuzz over, the vehicle settles back on its point (a
        # last excursion from the load may still be decaying: 3 s to settle, then 1 s mean)
        c.pump(3.0)
        pos_after = c.mean_position(1.0)
        drift = math.dist(pos_before, pos_after)
        print(f"position before {pos_before}, after {pos_after}: moved {drift:.3f} m")
        assert drift <= 0.1
        assert c.params() == params_before
        assert c.mission_count() == missions_before

        # a real command still works
        assert c.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED, sitl.logs()
        assert c.pump(30.0, lambda: c.landed_state() == M.MAV_LANDED_STATE_ON_GROUND and not c.armed()), \
            (c.mode(), c.armed(), c.landed_state(), sitl.logs())
        assert all(alive(p) for p in pids), sitl.logs()
    finally:
        c.close()

    # -- stop, then read the onboard's counters
    sitl.proc.send_signal(signal.SIGTERM)
    assert sitl.proc.wait(20) == 0, sitl.logs()
    summary = json.loads((sitl.work / f"onboard{sitl.sysid}.json").read_text())
    links = summary["mavlink"]["links"]
    api = next(v for v in links.values() if v["url"].endswith(f"/{port}"))
    received = api["rx_bad"] + api["rx_unknown"]
    print(f"rx_bad {api['rx_bad']} rx_unknown {api['rx_unknown']} rx_packets {api['rx_packets']} "
          f"of {len(datagrams)} sent (predicted rx_bad {predicted['bad']} rx_unknown {predicted['unknown']} "
          f"valid {predicted['valid']}); autopilot messages_in {summary['mavlink']['messages_in']}; "
          f"deadline misses {summary['deadline_misses']}; total run {time.monotonic() - t_start:.1f} s")
    # Nothing the vehicle counts can exceed what was sent (the client's own traffic is valid);
    # the loopback buffer may drop a few datagrams, never most of them.
    assert api["rx_bad"] <= predicted["bad"] and api["rx_unknown"] <= predicted["unknown"]
    assert api["rx_packets"] >= 0.9 * predicted["valid"]
    assert received >= 0.9 * (predicted["bad"] + predicted["unknown"]), (api, predicted)

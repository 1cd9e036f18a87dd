"""Client side of the MAVLink micro-services of ``gcs`` against a scripted vehicle.

The peer is built from pymavlink (the MAVLink 2 ``common`` codec) over a real loopback UDP
socket and sends to the GCS's ``udpin`` port, as a Tandem / PX4 SITL vehicle sends to 14550.
Each test scripts the vehicle's answers (dropped packets, refusals) and checks both what
the client returns and what it put on the wire.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs import GcsError, Team
from onboard.links.mavlink.missions import MissionItem, MissionService
from onboard.links.mavlink.params import decode_int32, encode_int32, float32

M = mavlink2
LOITER = (4 << 16) | (3 << 24)


class ScriptedVehicle:
    """A MAVLink endpoint on 127.0.0.1 that sends to ``gcs_port`` and answers via handlers.

    ``on(kind, fn)``: ``fn(peer, msg)`` for every received message of type ``kind``.
    ``received``: every (t_monotonic, msg) received. Heartbeats at ``heartbeat_hz``.
    """

    def __init__(self, gcs_port: int, sysid: int = 1, compid: int = 1, *,
                 autopilot=M.MAV_AUTOPILOT_PX4, mav_type=M.MAV_TYPE_QUADROTOR,
                 heartbeat_hz: float = 5.0, custom_mode: int = LOITER, base_mode: int = 1 | 4 | 8 | 16):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self.mav = mavlink2.MAVLink(self, sysid, compid)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.sysid, self.compid = sysid, compid
        self.autopilot, self.mav_type = autopilot, mav_type
        self.custom_mode, self.base_mode = custom_mode, base_mode
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.handlers: dict[str, list] = {}
        self.tickers: list = []
        self.received: list = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # pymavlink calls write() from MAVLink.send
    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.gcs_addr)

    def send(self, msg) -> None:
        with self.lock:
            self.mav.send(msg)

    def on(self, kind: str, fn) -> None:
        self.handlers.setdefault(kind, []).append(fn)

    def of(self, kind: str) -> list:
        return [m for _, m in list(self.received) if m.get_type() == kind]

    def statustext(self, text: str, severity=M.MAV_SEVERITY_WARNING) -> None:
        self.send(M.MAVLink_statustext_message(severity, text.encode(), 0, 0))

    def _run(self) -> None:
        t_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= t_hb:
                self.send(M.MAVLink_heartbeat_message(self.mav_type, self.autopilot,
                                                      self.base_mode, self.custom_mode,
                                                      M.MAV_STATE_STANDBY, 3))
                t_hb = now + self.heartbeat_period
            for fn in list(self.tickers):
                fn(self, now)
            r, _, _ = select.select([self.sock], [], [], 0.01)
            if not r:
                continue
            try:
                data, _ = self.sock.recvfrom(65535)
            except OSError:
                continue
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                self.received.append((time.monotonic(), msg))
                for fn in self.handlers.get(msg.get_type(), []):
                    fn(self, msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


@pytest.fixture
def team():
    t = Team(["udpin:127.0.0.1:0"], heartbeat_hz=5.0).open()
    yield t
    t.close()


@pytest.fixture
def peers():
    made = []
    yield made
    for p in made:
        p.close()


def connect(team, peers, **kw):
    port = team.local_addresses()[0][1]
    peer = ScriptedVehicle(port, **kw)
    peers.append(peer)
    sysid = kw.get("sysid", 1)
    return peer, team.wait_for_vehicles([sysid], timeout_s=3.0)[0]


def eventually(fn, timeout_s=2.0):
    t_end = time.monotonic() + timeout_s
    while not fn():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.01)
    return True


def ack(peer, msg, result, command=None):
    peer.send(M.MAVLink_command_ack_message(command if command is not None else msg.command,
                                            result, 0, 0, msg.get_srcSystem(),
                                            msg.get_srcComponent()))


# --------------------------------------------------------------------------------------
# discovery and heartbeat

def test_discovery_counts_autopilots_only_and_gcs_heartbeat_reaches_vehicle(team, peers):
    port = team.local_addresses()[0][1]
    peers.append(ScriptedVehicle(port, sysid=200, autopilot=M.MAV_AUTOPILOT_INVALID,
                                 mav_type=M.MAV_TYPE_GCS))
    peers.append(ScriptedVehicle(port, sysid=7, compid=100))          # a camera, not comp 1
    peer, v = connect(team, peers, sysid=3)
    found = team.wait_for_vehicles(None, timeout_s=1.5, settle_s=0.8)
    assert [x.sysid for x in found] == [3]
    assert v.mode == "LOITER" and v.in_hold and not v.armed
    time.sleep(0.5)
    hbs = [m for m in peer.of("HEARTBEAT")]
    assert hbs, "the GCS sends heartbeats to the vehicle"
    hb = hbs[-1]
    assert (hb.type, hb.autopilot, hb.get_srcSystem()) == (M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 255)


def test_wait_for_missing_vehicle_names_it(team, peers):
    connect(team, peers, sysid=1)
    with pytest.raises(GcsError) as e:
        team.wait_for_vehicles([1, 9], timeout_s=0.5)
    assert e.value.code == "TIMEOUT" and "9" in e.value.reason


def test_two_vehicles_on_one_port_get_only_their_own_packets(team, peers):
    p1, v1 = connect(team, peers, sysid=1)
    p2, v2 = connect(team, peers, sysid=2)
    for p in (p1, p2):
        p.on("COMMAND_LONG", lambda peer, m: ack(peer, m, M.MAV_RESULT_ACCEPTED))
    v2.arm()
    assert eventually(lambda: p2.of("COMMAND_LONG"))
    assert [m.target_system for m in p2.of("COMMAND_LONG")] == [2]
    assert p1.of("COMMAND_LONG") == []          # routed to vehicle 2's address only


# --------------------------------------------------------------------------------------
# commands

def test_command_is_resent_with_incrementing_confirmation_until_acked(team, peers):
    peer, v = connect(team, peers)
    seen = []

    def handler(p, m):
        seen.append((time.monotonic(), m.confirmation))
        if len(seen) == 3:
            ack(p, m, M.MAV_RESULT_ACCEPTED)
    peer.on("COMMAND_LONG", handler)
    result = v.arm()
    assert result.result == M.MAV_RESULT_ACCEPTED
    assert [c for _, c in seen] == [0, 1, 2]
    gaps = [b[0] - a[0] for a, b in zip(seen, seen[1:])]
    assert all(0.4 <= g <= 0.8 for g in gaps), gaps
    cmd = peer.of("COMMAND_LONG")[0]
    assert (cmd.command, cmd.param1, cmd.target_system, cmd.target_component) == \
        (M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1, 1)


def test_command_times_out_after_three_retries(team, peers):
    peer, v = connect(team, peers)
    t0 = time.monotonic()
    with pytest.raises(GcsError) as e:
        v.land()
    assert e.value.code == "TIMEOUT" and e.value.sysid == 1
    assert [m.confirmation for m in peer.of("COMMAND_LONG")] == [0, 1, 2, 3]
    assert 1.8 <= time.monotonic() - t0 <= 3.0


def test_refusal_carries_the_statustext_and_ignores_other_acks(team, peers):
    peer, v = connect(team, peers)

    def handler(p, m):
        ack(p, m, M.MAV_RESULT_ACCEPTED, command=M.MAV_CMD_NAV_LAND)   # not ours
        p.send(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, 42, 1))
        ack(p, m, M.MAV_RESULT_DENIED)
        time.sleep(0.05)
        p.statustext("Arming denied: not in a safe mode")
    peer.on("COMMAND_LONG", handler)
    with pytest.raises(GcsError) as e:
        v.arm()
    assert e.value.code == "DENIED"
    assert e.value.reason == "Arming denied: not in a safe mode"
    assert len(peer.of("COMMAND_LONG")) == 1        # a refusal is final: no resend


def test_in_progress_waits_for_the_final_ack_without_resending(team, peers):
    peer, v = connect(team, peers)

    def handler(p, m):
        ack(p, m, M.MAV_RESULT_IN_PROGRESS)
        threading.Timer(1.2, lambda: ack(p, m, M.MAV_RESULT_ACCEPTED)).start()
    peer.on("COMMAND_LONG", handler)
    v.rtl()
    assert len(peer.of("COMMAND_LONG")) == 1


def test_takeoff_default_altitude_is_nan_hold_and_fly_encodings(team, peers):
    peer, v = connect(team, peers)

    def on_cmd(p, m):
        ack(p, m, M.MAV_RESULT_ACCEPTED)
        if m.command == M.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 242:
            p.send(M.MAVLink_home_position_message(473977000, 85456000, 488250, 0, 0, 0,
                                                   [1, 0, 0, 0], 0, 0, 0))
    peer.on("COMMAND_LONG", on_cmd)
    v.takeoff()
    v.takeoff(2.5)
    v.hold()
    v.fly_path(6)
    v.disarm(force=True)
    c = [m for m in peer.of("COMMAND_LONG") if m.command != M.MAV_CMD_REQUEST_MESSAGE]
    assert c[0].command == M.MAV_CMD_NAV_TAKEOFF and math.isnan(c[0].param7)
    # PX4 reads NAV_TAKEOFF param7 as AMSL: 2.5 m above a home at 488.25 m
    assert c[1].param7 == pytest.approx(488.25 + 2.5, abs=1e-3)
    assert (c[2].command, c[2].param1, c[2].param2, c[2].param3) == (M.MAV_CMD_DO_SET_MODE, 1, 4, 3)
    assert (c[3].command, c[3].param1) == (31010, 6.0)
    assert (c[4].command, c[4].param1, c[4].param2) == (M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)


def test_wait_takeoff_needs_altitude_and_loiter(team, peers):
    peer, v = connect(team, peers)
    peer.custom_mode = (4 << 16) | (2 << 24)        # AUTO.TAKEOFF
    alt = [0.0]

    def tick(p, now):
        alt[0] = min(1.5, alt[0] + 0.02)
        if alt[0] >= 1.5:
            p.custom_mode = LOITER
        if int(now * 50) % 2 == 0:
            p.send(M.MAVLink_global_position_int_message(0, 0, 0, 0, int(alt[0] * 1000),
                                                         0, 0, 0, 0))
    peer.tickers.append(tick)
    seen = []
    v.wait_takeoff(1.5, timeout_s=10, progress=seen.append)
    assert v.in_hold and abs(v.relative_alt_m - 1.5) <= 0.2
    assert any("TAKEOFF" in s for s in seen)


# --------------------------------------------------------------------------------------
# parameters

class ParamPeer:
    """name, MAV_PARAM_TYPE, value; drops the first stream's PARAM_VALUE of ``drop`` and
    the first READ of each index in ``drop_reads``."""

    def __init__(self, peer, params, drop=(), drop_reads=(), refuse=None):
        self.peer, self.params = peer, [list(p) for p in params]
        self.drop, self.drop_reads, self.refuse = set(drop), set(drop_reads), refuse or {}
        self.lists = 0
        self.reads: list = []
        for kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            peer.on(kind, getattr(self, "_" + kind.lower()))

    def value(self, i):
        name, t, v = self.params[i]
        wire = encode_int32(v) if t == M.MAV_PARAM_TYPE_INT32 else v
        return M.MAVLink_param_value_message(name.encode(), wire, t, len(self.params), i)

    def _param_request_list(self, p, m):
        self.lists += 1
        for i in range(len(self.params)):
            if self.lists == 1 and i in self.drop:
                continue
            p.send(self.value(i))
            time.sleep(0.002)

    def _param_request_read(self, p, m):
        name = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id.decode()
        self.reads.append((m.param_index, name))
        if m.param_index >= 0:
            i = m.param_index
            if i in self.drop_reads:
                self.drop_reads.discard(i)
                return
        else:
            names = [q[0] for q in self.params]
            if name not in names:
                p.statustext(f"[pm] unknown param: {name}", M.MAV_SEVERITY_INFO)
                return
            i = names.index(name)
        p.send(self.value(i))

    def _param_set(self, p, m):
        name = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id.decode()
        i = [q[0] for q in self.params].index(name)
        t = self.params[i][1]
        v = decode_int32(m.param_value) if t == M.MAV_PARAM_TYPE_INT32 else float32(m.param_value)
        if m.param_type != t or name in self.refuse:
            p.send(self.value(i))
            p.statustext(self.refuse.get(name, "wrong type"))
            return
        self.params[i][2] = v
        p.send(self.value(i))


PARAMS = [("MAV_SYS_ID", M.MAV_PARAM_TYPE_INT32, 1),
          ("MIS_TAKEOFF_ALT", M.MAV_PARAM_TYPE_REAL32, float32(1.5))] + \
         [(f"P{i:02d}", M.MAV_PARAM_TYPE_REAL32 if i % 2 else M.MAV_PARAM_TYPE_INT32,
           float32(i * 0.1) if i % 2 else 21196 + i) for i in range(2, 12)]


def test_param_list_re_requests_exactly_the_missing_indices(team, peers):
    peer, v = connect(team, peers)
    pp = ParamPeer(peer, PARAMS, drop={3, 7, 11}, drop_reads={7})
    progress = []
    got = v.param_list(progress=lambda n, total: progress.append((n, total)))
    assert [p.name for p in got] == [p[0] for p in PARAMS]
    assert [p.value for p in got] == [p[2] for p in PARAMS]       # INT32 decoded byte-wise
    assert got[4].value == 21196 + 4 and got[4].type_name == "INT32"
    assert pp.lists == 1
    by_index = sorted(i for i, _ in pp.reads)
    assert by_index == [3, 7, 7, 11]       # 7's first read was lost, so asked twice
    assert progress[-1] == (len(PARAMS), len(PARAMS))


def test_param_get_and_unknown_name_reason(team, peers):
    peer, v = connect(team, peers)
    ParamPeer(peer, PARAMS)
    p = v.param_get("MIS_TAKEOFF_ALT")
    assert (p.value, p.type_name, p.index) == (float32(1.5), "REAL32", 1)
    with pytest.raises(GcsError) as e:
        v.param_get("NOPE")
    assert e.value.code == "TIMEOUT" and "[pm] unknown param: NOPE" in e.value.reason


def test_param_set_int32_bytewise_and_refusal(team, peers):
    peer, v = connect(team, peers)
    pp = ParamPeer(peer, PARAMS, refuse={"MIS_TAKEOFF_ALT": "MIS_TAKEOFF_ALT=50 out of range [0.3, 10] m"})
    p = v.param_set("MAV_SYS_ID", "7")
    assert (p.value, p.type_name) == (7, "INT32")
    sets = peer.of("PARAM_SET")
    assert sets[-1].param_type == M.MAV_PARAM_TYPE_INT32
    assert decode_int32(sets[-1].param_value) == 7          # byte-wise, not 7.0
    assert pp.params[0][2] == 7
    with pytest.raises(GcsError) as e:
        v.param_set("MIS_TAKEOFF_ALT", 50)
    assert e.value.code == "REJECTED"
    assert e.value.reason == "MIS_TAKEOFF_ALT=50 out of range [0.3, 10] m"
    with pytest.raises(GcsError) as e:
        v.param_set("MAV_SYS_ID", "1.5")
    assert e.value.code == "USAGE"


# --------------------------------------------------------------------------------------
# missions

def mission_peer(peer, drop_first_count=False, drop_items=(), svc=None):
    svc = svc or MissionService(peer.sysid)
    state = {"counts": 0, "dropped": set()}

    def handle(p, m):
        if m.get_type() == "MISSION_COUNT":
            state["counts"] += 1
            if drop_first_count and state["counts"] == 1:
                return
        if m.get_type() == "MISSION_ITEM_INT" and m.seq in drop_items and m.seq not in state["dropped"]:
            state["dropped"].add(m.seq)
            return
        for out in svc.handle(m, time.monotonic()):
            p.send(out)
    for kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                 "MISSION_ACK", "MISSION_CLEAR_ALL"):
        peer.on(kind, handle)

    def tick(p, now):
        for out in svc.tick(now):
            p.send(out)
    peer.tickers.append(tick)
    return svc, state


def items_fixture():
    G = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return [MissionItem(0, G, M.MAV_CMD_NAV_TAKEOFF, z=1.5, x=473977000, y=85456000),
            MissionItem(1, G, M.MAV_CMD_NAV_WAYPOINT, x=473978000, y=85457000, z=2.0,
                        param4=math.nan),
            MissionItem(2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP, param1=1, param2=2),
            MissionItem(3, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]


def same_items(a, b):
    def key(it):
        return (it.seq, it.frame, it.command, it.autocontinue,
                *(("nan" if math.isnan(x) else x) for x in (it.param1, it.param2, it.param3, it.param4)),
                it.x, it.y, it.z)
    return [key(x) for x in a] == [key(x) for x in b]


def test_mission_upload_survives_lost_count_and_lost_item(team, peers):
    peer, v = connect(team, peers)
    svc, state = mission_peer(peer, drop_first_count=True, drop_items={2})
    items = items_fixture()
    progress = []
    t0 = time.monotonic()
    v.mission_upload(items, progress=lambda n, total: progress.append((n, total)))
    assert state["counts"] == 2                     # resent after the 1.5 s timeout
    assert 1.3 <= time.monotonic() - t0 <= 4.0
    assert same_items(svc.items, items)
    assert progress[-1] == (4, 4)
    sent = peer.of("MISSION_ITEM_INT")
    assert [m.seq for m in sent].count(2) == 2      # the dropped item was re-requested
    assert all(m.target_system == 1 and m.target_component == 1 for m in sent)


def test_mission_upload_refusal_is_an_error_with_the_result_name(team, peers):
    peer, v = connect(team, peers)
    svc, _ = mission_peer(peer)
    svc._replace(tuple(items_fixture()[:1]))
    bad = [MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_SET_SERVO)]
    with pytest.raises(GcsError) as e:
        v.mission_upload(bad)
    assert e.value.code == "UNSUPPORTED"
    assert len(svc.items) == 1                      # old mission kept


def test_mission_upload_resends_last_item_when_final_ack_is_lost(team, peers):
    peer, v = connect(team, peers)
    svc, _ = mission_peer(peer)
    acks = {"n": 0}
    real_send = peer.send

    def lossy_send(msg):
        if msg.get_type() == "MISSION_ACK":
            acks["n"] += 1
            if acks["n"] == 1:
                return
        real_send(msg)
    peer.send = lossy_send
    v.mission_upload(items_fixture())
    assert acks["n"] == 2 and same_items(svc.items, items_fixture())


def test_mission_download_and_clear(team, peers):
    peer, v = connect(team, peers)
    svc, _ = mission_peer(peer)
    svc._replace(tuple(items_fixture()))
    got = v.mission_download()
    assert same_items(got, items_fixture())
    assert eventually(lambda: peer.of("MISSION_ACK"))
    assert peer.of("MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED
    v.mission_clear()
    assert svc.items == ()


def test_toml_mission_relative_to_home_requests_home_position(team, peers, tmp_path):
    from gcs.mission_file import load_mission
    peer, v = connect(team, peers)
    svc, _ = mission_peer(peer)

    def on_cmd(p, m):
        ack(p, m, M.MAV_RESULT_ACCEPTED)
        if m.command == M.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 242:
            p.send(M.MAVLink_home_position_message(473977000, 85456000, 488000, 0, 0, 0,
                                                   [1, 0, 0, 0], 0, 0, 0))
    peer.on("COMMAND_LONG", on_cmd)
    f = tmp_path / "m.toml"
    f.write_text('[[item]]\ncommand = "takeoff"\nup_m = 1.5\n'
                 '[[item]]\ncommand = "waypoint"\nnorth_m = 10.0\neast_m = -5.0\nup_m = 2.0\n'
                 '[[item]]\ncommand = "land"\n')
    plan = load_mission(f)
    home = v.home_position()
    v.mission_upload(plan.resolve(home.lat_deg, home.lon_deg, home.alt_amsl_m))
    assert [c.param1 for c in peer.of("COMMAND_LONG")] == [242.0]
    wp = svc.items[1]
    assert wp.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and wp.z == 2.0
    north = math.radians((wp.x - 473977000) / 1e7) * 6378137.0
    east = math.radians((wp.y - 85456000) / 1e7) * 6378137.0 * math.cos(math.radians(47.3977))
    assert north == pytest.approx(10.0, abs=0.02) and east == pytest.approx(-5.0, abs=0.02)
    assert (svc.items[0].x, svc.items[0].y) == (473977000, 85456000)     # take-off above home
    assert (svc.items[2].x, svc.items[2].y) == (wp.x, wp.y)               # land where it was

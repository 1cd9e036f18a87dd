"""MAVLink endpoints (onboard.links.mavlink.endpoints) on real loopback sockets and a pty.
Everything binds 127.0.0.1 and every socket / port is closed."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.endpoints import EndpointError, open_endpoint
from onboard.links.mavlink.tlog import TlogWriter
from sim_vehicle.links.ports import free_udp_port as free_port

M = mavlink2
KEY = bytes(range(1, 33))


def hb(mode=0):
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, mode, 3, 3)


def read_until(ep, n=1, timeout_s=2.0):
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += ep.read()
        time.sleep(0.002)
    return out


class Peer:
    """A plain UDP socket speaking MAVLink through pymavlink."""

    def __init__(self, sysid=255):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.addr = self.sock.getsockname()

    def send(self, msg, to):
        self.sock.sendto(msg.pack(self.mav), to)

    def recv(self, timeout_s=1.0):
        out, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                if out:
                    break
                continue
            out += self.mav.parse_buffer(data) or []
        return out

    def close(self):
        self.sock.close()


@pytest.fixture
def closing():
    items = []
    yield items.append
    for x in reversed(items):
        x.close()


def test_two_endpoints_talk(closing):
    pa, pb = free_port(), free_port()
    a = open_endpoint(f"udp:127.0.0.1:{pb}/{pa}", 0, sysid=1)
    closing(a)
    b = open_endpoint(f"udp:127.0.0.1:{pa}/{pb}", 0, sysid=2, compid=1)
    closing(b)
    assert a.local_address == ("127.0.0.1", pa)
    assert a.send([hb(1), hb(2), hb(3)]) > 0
    got = read_until(b, 3)
    assert [m.custom_mode for m in got] == [1, 2, 3]
    assert [m.get_seq() for m in got] == [0, 1, 2]              # per-link sequence
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in got)
    assert b.stats["rx_packets"] == 3 and b.stats["remote"] == ("127.0.0.1", pa)
    b.send(hb(9))
    (back,) = read_until(a, 1)
    assert back.get_srcSystem() == 2 and back.custom_mode == 9
    assert a.stats["tx_packets"] == 3 and a.stats["tx_errors"] == 0


def test_with_pymavlink_udpin(closing):
    port = free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    closing(gcs)
    ep = open_endpoint(f"udp:127.0.0.1:{port}", 1, sysid=3)
    closing(ep)
    ep.send(hb(7))
    m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    assert m is not None and m.get_srcSystem() == 3 and m.custom_mode == 7
    gcs.mav.ping_send(123, 4, 0, 0)                               # pymavlink answers last sender
    (ping,) = read_until(ep, 1)
    assert ping.get_type() == "PING" and ping.seq == 4 and ping.get_srcSystem() == 255
    # MAVLink 1 from the client is accepted too
    gcs.write(hb(5).pack(gcs.mav, force_mavlink1=True))
    (v1,) = read_until(ep, 1)
    assert v1.custom_mode == 5


def test_last_writer_rule(closing):
    fixed, b, c = Peer(), Peer(200), Peer(201)
    for p in (fixed, b, c):
        closing(p)
    ep = open_endpoint(f"udp:127.0.0.1:{fixed.addr[1]}", 0, sysid=1)
    closing(ep)
    ep.send(hb(1))
    assert [m.custom_mode for m in fixed.recv()] == [1]
    b.send(hb(), ep.local_address)
    read_until(ep, 1)
    assert ep.stats["remote"] == b.addr
    ep.send(hb(2))
    assert [m.custom_mode for m in fixed.recv()] == [2]
    assert [m.custom_mode for m in b.recv()] == [2]
    c.send(hb(), ep.local_address)
    read_until(ep, 1)
    ep.send(hb(3))
    assert [m.custom_mode for m in c.recv()] == [3]
    assert [m.custom_mode for m in fixed.recv()] == [3]
    assert b.recv(0.2) == []                                     # no longer the last writer
    # garbage from a new address does not make it the last writer
    junk = Peer()
    closing(junk)
    junk.sock.sendto(b"\x00" * 40, ep.local_address)
    time.sleep(0.05)
    ep.read()
    assert ep.stats["remote"] == c.addr


def test_udpin_replies_to_last_writer(closing):
    ep = open_endpoint(f"udpin:127.0.0.1:{free_port()}", 0, sysid=1)
    closing(ep)
    assert ep.send(hb(1)) == 0 and ep.stats["tx_dropped"] == 1  # nobody to talk to yet
    peer = Peer()
    closing(peer)
    peer.send(hb(), ep.local_address)
    read_until(ep, 1)
    assert ep.send(hb(2)) > 0
    assert [m.custom_mode for m in peer.recv()] == [2]


@pytest.mark.parametrize("recverr", [False, True])
def test_closed_port_never_raises(closing, recverr):
    ep = open_endpoint(f"udp:127.0.0.1:{free_port()}", 0, sysid=1)   # nobody listens
    closing(ep)
    if recverr:
        # Linux passes ICMP errors to an unconnected UDP socket only with IP_RECVERR
        # (connected sockets always); force it so the ConnectionRefusedError path runs.
        ep._sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_RECVERR", 11), 1)
    for _ in range(5):
        assert ep.send(hb()) > 0
        time.sleep(0.02)
        assert ep.read() == []
        ep.send(hb())                                   # a pending error on send, too
    assert ep.stats["tx_packets"] == 10
    if recverr:
        assert ep.stats["icmp_refused"] >= 1 and ep.stats["tx_errors"] >= 1


def test_garbage_counted_not_raised(closing):
    ep = open_endpoint(f"udpin:127.0.0.1:{free_port()}", 0, sysid=1)
    closing(ep)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    closing(tx)
    rng = np.random.default_rng(12345)
    mav = M.MAVLink(None, srcSystem=9, srcComponent=1)
    valid = bytes(hb(4).pack(mav))
    got = []
    for i in range(10_000):
        tx.sendto(rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes(),
                  ep.local_address)
        if i % 10 == 0:
            got += ep.read()                                     # keep the socket drained
    for cut in (1, 5, 11, len(valid) - 1):                       # truncated real frames
        tx.sendto(valid[:cut], ep.local_address)
    tx.sendto(valid, ep.local_address)                           # then one good frame
    time.sleep(0.1)
    got += read_until(ep, 1, 1.0)
    assert ep.stats["rx_bad"] >= 10_000
    real = [m for m in got if m.get_srcSystem() == 9 and m.get_type() == "HEARTBEAT"]
    assert len(real) == 1 and real[0].custom_mode == 4
    assert len(got) == 1 and ep.stats["rx_packets"] == 1          # no garbage passed as valid


def test_serial_over_pty(closing):
    master, slave = os.openpty()
    closing(type("F", (), {"close": lambda self: os.close(master)})())
    device = os.ttyname(slave)
    ep = open_endpoint(f"serial:{device}:57600", 2, sysid=4)
    closing(ep)
    os.close(slave)
    other = M.MAVLink(None, srcSystem=255, srcComponent=190)
    # frames split across writes arrive whole
    buf = hb(6).pack(other) + M.MAVLink_ping_message(1, 2, 0, 0).pack(other)
    os.write(master, buf[:7])
    time.sleep(0.02)
    first = ep.read()
    os.write(master, buf[7:])
    got = first + read_until(ep, 2 - len(first))
    assert [m.get_type() for m in got] == ["HEARTBEAT", "PING"]
    assert ep.stats["remote"] == device and ep.stats["rx_packets"] == 2
    ep.send([hb(8), hb(9)])
    rx, deadline = [], time.monotonic() + 2.0
    os.set_blocking(master, False)
    while len(rx) < 2 and time.monotonic() < deadline:
        try:
            rx += other.parse_buffer(os.read(master, 4096)) or []
        except BlockingIOError:
            time.sleep(0.005)
    assert [m.custom_mode for m in rx] == [8, 9]
    assert [m.get_srcSystem() for m in rx] == [4, 4]


def test_tlog_both_directions(tmp_path, closing):
    path = tmp_path / "link.tlog"
    tlog = TlogWriter(path)
    peer = Peer()
    closing(peer)
    ep = open_endpoint(f"udp:127.0.0.1:{peer.addr[1]}", 0, sysid=1, tlog=tlog)
    ep.send(hb(1))
    peer.recv()
    peer.send(M.MAVLink_ping_message(77, 1, 0, 0), ep.local_address)
    read_until(ep, 1)
    ep.close()
    tlog.close()
    conn = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append(m)
    conn.close()
    assert [(m.get_type(), m.get_srcSystem()) for m in msgs] == [("HEARTBEAT", 1),
                                                                ("PING", 255)]
    assert all(abs(m._timestamp - time.time()) < 60 for m in msgs)


def test_signing(tmp_path, closing):
    pa, pb = free_port(), free_port()
    tlog = TlogWriter(tmp_path / "s.tlog")
    closing(tlog)
    a = open_endpoint(f"udp:127.0.0.1:{pb}/{pa}", 5, sysid=1, signing_key=KEY, tlog=tlog)
    closing(a)
    b = open_endpoint(f"udp:127.0.0.1:{pa}/{pb}", 6, sysid=2, signing_key=KEY)
    closing(b)
    a.send(M.MAVLink_ping_message(1, 1, 0, 0))
    (m,) = read_until(b, 1)
    assert m.get_type() == "PING" and m.get_signed() and m.get_link_id() == 5
    # unsigned traffic: only HEARTBEAT / RADIO_STATUS get through
    plain = Peer()
    closing(plain)
    plain.send(M.MAVLink_ping_message(1, 2, 0, 0), ("127.0.0.1", pb))
    plain.send(M.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
               ("127.0.0.1", pb))
    plain.send(hb(3), ("127.0.0.1", pb))
    time.sleep(0.05)
    got = read_until(b, 1)
    assert [x.get_type() for x in got] == ["HEARTBEAT"] and not got[0].get_signed()
    # refused for the signature: counted apart from corrupt frames, their ids kept
    assert b.stats["rx_rejected"] == 2 and b.stats["rx_bad"] == 0 and b.stats["rx_unsigned"] == 1
    assert b.take_refused() == [M.MAVLINK_MSG_ID_PING, M.MAVLINK_MSG_ID_COMMAND_LONG]
    assert b.take_refused() == []
    # wrong key: rejected
    c = open_endpoint(f"udp:127.0.0.1:{pb}", 7, sysid=3, signing_key=bytes(32))
    closing(c)
    c.send(M.MAVLink_ping_message(1, 3, 0, 0))
    time.sleep(0.05)
    assert b.read() == [] and b.stats["rx_rejected"] == 3 and b.stats["rx_bad"] == 0
    with pytest.raises(EndpointError, match="32 bytes"):
        open_endpoint("udp:127.0.0.1:14550", 0, sysid=1, signing_key=b"short")
    # the tlog holds the sent packet unsigned
    tlog.close()
    raw = (tmp_path / "s.tlog").read_bytes()
    assert raw[8] == 0xFD and raw[8 + 2] & 1 == 0


@pytest.mark.parametrize("url", ["tcp:127.0.0.1:5760", "udp:14550", "udp:127.0.0.1:x",
                                 "udpin:127.0.0.1", "serial:/dev/nonexistent-tandem:57600",
                                 "serial:/dev/ttyS0:fast", "nonsense", "udp:127.0.0.1:0",
                                 "udp:127.0.0.1:14550/99999"])
def test_bad_urls(url):
    with pytest.raises(EndpointError) as e:
        open_endpoint(url, 0, sysid=1)
    assert e.value.reason


def test_port_taken(closing):
    ep = open_endpoint(f"udpin:127.0.0.1:{free_port()}", 0, sysid=1)
    closing(ep)
    with pytest.raises(EndpointError, match="bind"):
        open_endpoint(f"udpin:127.0.0.1:{ep.local_address[1]}", 1, sysid=1)


def test_a_coalescing_endpoint_sends_a_list_as_one_datagram_of_several_frames():
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(1.0)
    ep = open_endpoint(f"udp:127.0.0.1:{raw.getsockname()[1]}", 3, sysid=7)
    try:
        ep.coalesce = True
        ep.send([hb(1), hb(2)])
        data = raw.recv(65535)
        msgs = M.MAVLink(None).parse_buffer(data)
        assert [m.custom_mode for m in msgs] == [1, 2]                 # both frames, in order
        assert [m.get_seq() for m in msgs] == [0, 1] and ep.stats["tx_packets"] == 2
        ep.coalesce = False                                            # the default: a datagram each
        ep.send([hb(3), hb(4)])
        assert [m.custom_mode for m in M.MAVLink(None).parse_buffer(raw.recv(65535))] == [3]
        assert [m.custom_mode for m in M.MAVLink(None).parse_buffer(raw.recv(65535))] == [4]
    finally:
        ep.close()
        raw.close()

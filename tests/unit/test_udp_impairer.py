"""The impairing UDP relay (sim_vehicle/links/udp_impairer.py) on real loopback sockets. Every
port comes from the OS (bind port 0); every relay, socket and process is stopped/closed."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.endpoints import open_endpoint
from sim_vehicle.links.impairment import Impairment
from sim_vehicle.links.udp_impairer import UdpImpairer, main, parse_hostport

M = mavlink2
LOOP = ("127.0.0.1", 0)
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def udp():
    """Factory of loopback UDP sockets with a short timeout, all closed at the end."""
    socks = []

    def make():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(LOOP)
        s.settimeout(0.02)
        socks.append(s)
        return s
    yield make
    for s in socks:
        s.close()


@pytest.fixture
def relays():
    made = []

    def make(*a, **kw):
        r = UdpImpairer(*a, **kw)
        made.append(r)
        return r.start()
    yield make
    for r in made:
        r.stop()


def recv_all(sock, n, timeout_s=2.0):
    """Up to n datagrams as (arrival monotonic time, data, source)."""
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        out.append((time.monotonic(), data, addr))
    return out


def test_delay_both_directions_and_reply_path(udp, relays):
    a, b = udp(), udp()
    delay_s = 0.08
    r = relays(LOOP, b.getsockname(), Impairment(delay_ms=delay_s * 1000), seed=1)
    assert r.address_a[1] != 0 and r.address_b[1] != 0
    sent = {}
    for i in range(5):
        sent[i] = time.monotonic()
        a.sendto(b"a%d" % i, r.address_a)
        time.sleep(0.01)
    got = recv_all(b, 5)
    assert [d for _, d, _ in got] == [b"a%d" % i for i in range(5)]
    for k, (t, _, src) in enumerate(got):
        assert src == r.address_b                       # B only ever sees the relay
        assert delay_s - 0.002 <= t - sent[k] <= delay_s + 0.1
    # B answers the address it heard from; the relay returns it to A's last address.
    t0 = time.monotonic()
    b.sendto(b"reply", got[-1][2])
    back = recv_all(a, 1)
    assert [d for _, d, _ in back] == [b"reply"] and back[0][2] == r.address_a
    assert delay_s - 0.002 <= back[0][0] - t0 <= delay_s + 0.1
    st = r.stats()
    assert st["a_to_b"]["delivered"] == 5 and st["b_to_a"]["delivered"] == 1
    assert tuple(st["peer_a"]) == a.getsockname()


def test_loss_one_drops_everything_one_way_only(udp, relays):
    a, b = udp(), udp()
    r = relays(LOOP, b.getsockname(), Impairment(loss=1.0), seed=2,
               impairment_ba=Impairment.none())
    for i in range(20):
        a.sendto(b"x", r.address_a)
    assert recv_all(b, 1, timeout_s=0.3) == []
    # B→A is not impaired: a reply to the relay's B address reaches A (A spoke first).
    b.sendto(b"up", r.address_b)
    assert [d for _, d, _ in recv_all(a, 1)] == [b"up"]
    st = r.stats()
    assert st["a_to_b"]["sent"] == 20 and st["a_to_b"]["dropped_loss"] == 20
    assert st["a_to_b"]["delivered"] == 0


def test_b_before_a_has_no_peer(udp, relays):
    a, b = udp(), udp()
    r = relays(LOOP, b.getsockname(), Impairment.none(), seed=3)
    b.sendto(b"early", r.address_b)
    deadline = time.monotonic() + 2.0
    while r.stats()["no_peer"] == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert r.stats()["no_peer"] == 1
    assert recv_all(a, 1, timeout_s=0.1) == []


def test_mavlink_endpoints_through_relay(relays):
    """The wiring of the module docstring: A = ``udp:127.0.0.1:PA`` (speaks first), B =
    ``udpin:`` listening; both ends are Tandem's own MAVLink endpoints."""
    b = open_endpoint("udpin:127.0.0.1:0", 0, sysid=255, compid=190)
    r = relays(LOOP, b.local_address, Impairment(delay_ms=30, jitter_ms=10), seed=4)
    a = open_endpoint(f"udp:127.0.0.1:{r.address_a[1]}", 0, sysid=1)
    try:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, 3, 3)
        a.send(hb)
        got_b = _read(b, 1)
        assert [m.get_srcSystem() for m in got_b] == [1]
        assert b.stats["remote"] == r.address_b
        b.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        got_a = _read(a, 1)
        assert [m.get_srcSystem() for m in got_a] == [255]
        assert a.stats["rx_bad"] == 0 and b.stats["rx_bad"] == 0
    finally:
        a.close()
        b.close()


def _read(ep, n, timeout_s=2.0):
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += ep.read()
        time.sleep(0.002)
    return out


def test_stops_cleanly(udp):
    b = udp()
    r = UdpImpairer(LOOP, b.getsockname(), Impairment(delay_ms=500), seed=5).start()
    assert r.running
    c = udp()
    c.sendto(b"in flight", r.address_a)
    deadline = time.monotonic() + 2.0
    while r.stats()["a_to_b"]["sent"] == 0 and time.monotonic() < deadline:
        time.sleep(0.002)
    t0 = time.monotonic()
    r.stop()
    assert time.monotonic() - t0 < 0.5               # woken at once, not after the 500 ms
    assert not r.running and r.sock_a.fileno() == -1 and r.sock_b.fileno() == -1
    assert r.stats()["a_to_b"]["in_flight"] == 1
    r.stop()                                          # idempotent
    with pytest.raises(RuntimeError):
        r.start()
    assert recv_all(b, 1, timeout_s=0.6) == []


def test_never_started_relay_closes_its_sockets(udp):
    r = UdpImpairer(LOOP, udp().getsockname())
    r.stop()
    assert r.sock_a.fileno() == -1 and not r.running


def test_parse_hostport_and_cli_errors(capsys):
    assert parse_hostport("127.0.0.1:0") == ("127.0.0.1", 0)
    for bad in ("nohost", ":5", "h:x", "h:70000"):
        with pytest.raises(ValueError):
            parse_hostport(bad)
    with pytest.raises(SystemExit):
        main(["--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--loss", "2"])
    assert "loss must be a probability" in capsys.readouterr().err


def test_standalone_process_prints_port_and_counters_on_sigterm(udp):
    a, b = udp(), udp()
    fport = b.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.links.udp_impairer", "--listen", "127.0.0.1:0",
         "--forward", f"127.0.0.1:{fport}", "--delay-ms", "20", "--seed", "3"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        words = proc.stdout.readline().split()
        assert words[0] == "LISTEN" and words[2] == "FORWARD" and words[4] == "VIA"
        host, port = parse_hostport(words[1])
        assert words[3] == f"127.0.0.1:{fport}" and port != 0
        a.sendto(b"hello", (host, port))
        assert [d for _, d, _ in recv_all(b, 1)] == [b"hello"]
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["a_to_b"]["delivered"] == 1 and stats["impairment"]["delay_ms"] == 20.0

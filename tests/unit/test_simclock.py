"""The lock-step clock's codec (onboard/links/simclock.py) and master (sim_vehicle/flights/lockstep.py)
with participants on real Unix sockets, in threads."""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import numpy as np
import pytest

from onboard.links.simclock import (ClockClient, FencedSocket, LineReader, SimClockError, encode, parse_clock,
                                    parse_speedup)
from sim_vehicle.flights.lockstep import ClockMaster, LockstepError


def test_times_travel_as_exact_float64():
    rng = np.random.default_rng(3)
    values = list(rng.uniform(0, 1e4, 500)) + [0.1 + 0.2, 1e-300, 40.120000000000005, math.pi * 1e9]
    a, b = socket.socketpair()
    a.sendall(encode({"op": "done", "inputs": [["v", float(v), 7] for v in values]}))
    r = LineReader(b)
    while not r.pending():
        assert r.feed()
    got = [t for _, t, _ in r.take()["inputs"]]
    assert got == [float(v) for v in values]          # bit for bit, not approximately
    a.close()
    b.close()


def test_a_malformed_clock_message_is_refused_with_the_reason():
    a, b = socket.socketpair()
    a.sendall(b"{not json\n[1, 2]\n")
    r = LineReader(b)
    r.feed()
    with pytest.raises(SimClockError, match="malformed"):
        r.take()
    with pytest.raises(SimClockError, match="without an op"):
        r.take()


@pytest.mark.parametrize("text, expect", [("wall", ("wall", None)), ("lockstep:/tmp/c.sock", ("lockstep", "/tmp/c.sock"))])
def test_parse_clock(text, expect):
    assert parse_clock(text) == expect


@pytest.mark.parametrize("text", ["lockstep", "lockstep:", "sundial", "wall:x", ""])
def test_parse_clock_refuses(text):
    with pytest.raises(ValueError, match="--clock"):
        parse_clock(text)


def test_parse_speedup():
    assert parse_speedup("max") is None and parse_speedup("MAX") is None
    assert parse_speedup("4") == 4.0 and parse_speedup("0.5") == 0.5
    for bad in ("0", "-1", "nan", "inf", "fast", ""):
        with pytest.raises(ValueError, match="--speedup"):
            parse_speedup(bad)


def _participant(address, role, vid, behave):
    c = ClockClient(address, role, vid, timeout_s=5)
    try:
        behave(c)
    finally:
        c.close()


def _pair(tmp_path, onboard_behave, *, max_stall_s=30.0, warn_after_s=2.0, rounds_to_end=5):
    """A master and one fake vehicle pair: the serve answers each grant at once; the onboard
    as `onboard_behave` says. Returns (master, log lines, error or None)."""
    address = str(tmp_path / "c.sock")
    lines = []
    master = ClockMaster(address, max_stall_s=max_stall_s, warn_after_s=warn_after_s, log=lines.append)

    def serve(c):
        while True:
            m = c.receive()
            if m["op"] == "stop":
                return
            c.send({"op": "done", "t_s": m["t_s"], "inputs": [["v", m["t_s"], 3]], "t_before_s": None})

    threads = [threading.Thread(target=_participant, args=(address, "vehicle", 1, serve), daemon=True),
               threading.Thread(target=_participant, args=(address, "onboard", 1, onboard_behave), daemon=True)]
    for t in threads:
        t.start()
    master.accept({("vehicle", 1), ("onboard", 1)}, 10.0)
    err = None
    try:
        master.run()
    except LockstepError as exc:
        err = exc
    finally:
        master.close()
    for t in threads:
        t.join(5)
    return master, lines, err


def test_the_master_runs_to_the_end_the_onboard_reports(tmp_path):
    seen = []

    def onboard(c):
        k = 0
        while True:
            m = c.receive()
            if m["op"] == "stop":
                return
            seen.append((m["t_s"], m["inputs"]))
            k += 1
            c.send({"op": "done", "t_s": m["t_s"], "uplink": [], "next_s": k * 0.02, "t_end_s": 0.1})
    master, _, err = _pair(tmp_path, onboard)
    assert err is None
    # ticks 0, 0.02, ... 0.1: the in-process loop's last step is the first tick at or past t_end
    assert [t for t, _ in seen] == [k * 0.02 for k in range(6)]
    assert all(inputs == [["v", t, 3]] for t, inputs in seen)   # the serve's fences, passed on
    assert master.stats()["rounds"] == 6


def test_a_participant_that_dies_is_named(tmp_path):
    def onboard(c):
        c.receive()
        c.sock.close()              # EOF on its connection, as when the process dies
    _, _, err = _pair(tmp_path, onboard)
    assert isinstance(err, LockstepError) and "onboard of vehicle 1" in str(err) and "died" in str(err)


def test_a_silent_participant_pauses_time_warns_then_aborts(tmp_path):
    release = threading.Event()

    def onboard(c):
        c.receive()
        release.wait(5)             # stopped: no answer
    _, lines, err = _pair(tmp_path, onboard, max_stall_s=0.8, warn_after_s=0.2)
    release.set()
    assert any("simulated time is paused" in line for line in lines), lines
    assert isinstance(err, LockstepError) and "--max-stall-s" in str(err) and "onboard of vehicle 1" in str(err)


def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


@pytest.fixture
def udp3():
    """(the fenced receiver, non-blocking; the run's sender; an outsider): loopback UDP sockets."""
    socks = [_udp() for _ in range(3)]
    socks[0].setblocking(False)
    yield socks
    for s in socks:
        s.close()


def test_a_fenced_socket_reads_only_its_senders_datagrams(udp3):
    """A process outside the run writing into a lock-step port cannot take a fenced datagram's
    place: what it sent before the sender was known is dropped and counted, and once the socket
    is connected to the sender the kernel turns it away; the run's are read in order."""
    rx, run, outsider = udp3
    fenced = FencedSocket(rx, "test team link")
    dest = rx.getsockname()
    outsider.sendto(b"forged-1", dest)
    run.sendto(b"first", dest)
    outsider.sendto(b"forged", dest)      # the same length as the next fenced one
    fenced.sender = run.getsockname()
    outsider.sendto(b"forge", dest)       # after the connect: never queued
    run.sendto(b"secnd", dest)
    assert fenced.recv(5, 2.0) == b"first"
    assert fenced.recv(5, 2.0) == b"secnd"
    assert fenced.foreign == 2
    with pytest.raises(SimClockError, match="did not arrive"):
        fenced.recv(5, 0.05)
    run.sendto(b"longer!", dest)
    with pytest.raises(SimClockError, match="7-byte datagram where the fence says 5"):
        fenced.recv(5, 2.0)


def test_a_fenced_socket_without_a_sender_keeps_the_first(udp3):
    """Until the master names the serve's Vicon socket, the first fenced datagram's sender is
    taken for the run's, and only its datagrams are read after it."""
    rx, vicon, outsider = udp3
    fenced = FencedSocket(rx, "test mocap")
    vicon.sendto(b"frame-1", rx.getsockname())
    assert fenced.recv(7, 2.0) == b"frame-1"
    assert fenced.sender == vicon.getsockname()
    outsider.sendto(b"frame-x", rx.getsockname())
    vicon.sendto(b"frame-2", rx.getsockname())
    assert fenced.recv(7, 2.0) == b"frame-2"
    fenced.drain()
    assert fenced.foreign == 0 and fenced.held == 0      # frame-x never reached the socket


def test_a_connected_fenced_socket_is_not_flooded(udp3):
    """Once the sender is known, a flood of many times the kernel's buffer from elsewhere does
    not push the run's next datagram out: the kernel drops the flood before it queues."""
    rx, vicon, outsider = udp3
    fenced = FencedSocket(rx, "test mocap", sender=vicon.getsockname())
    for _ in range(20000):                   # more than even a 4 MiB buffer holds
        outsider.sendto(b"forged!", rx.getsockname())
    vicon.sendto(b"frame-1", rx.getsockname())
    assert fenced.recv(7, 2.0) == b"frame-1"


def test_a_flood_before_the_sender_is_known_does_not_push_out_the_runs_datagram(udp3):
    """A process outside the run floods the port with many times what the kernel's buffer holds
    while the participant waits for its first grant (drain, as ClockClient.receive_any does);
    then the serve's frame comes, and the first grant names its sender: the fence reads it,
    and the flood is dropped and counted."""
    rx, vicon, outsider = udp3
    fenced = FencedSocket(rx, "test mocap")
    dest = rx.getsockname()
    sent = 0
    for _ in range(40):                     # 40 waits of 100 forged frames: 4,000 in all
        for _ in range(100):
            outsider.sendto(b"forged!", dest)
            sent += 1
        fenced.drain()
    vicon.sendto(b"frame-1", dest)
    fenced.drain()
    fenced.sender = vicon.getsockname()      # the first grant's mocap_from
    assert fenced.recv(7, 2.0) == b"frame-1"
    assert fenced.foreign == sent
    with pytest.raises(SimClockError, match="did not arrive"):
        fenced.recv(7, 0.05)


def test_a_full_hold_drops_the_oldest_of_the_address_holding_the_most(monkeypatch, udp3):
    monkeypatch.setattr(FencedSocket, "MAX_HELD", 8)
    rx, vicon, outsider = udp3
    fenced = FencedSocket(rx, "test mocap")
    dest = rx.getsockname()
    vicon.sendto(b"frame-1", dest)
    for i in range(20):
        outsider.sendto(b"forged%d" % (i % 10), dest)
        if i % 4 == 3:
            fenced.drain()
    fenced.drain()
    assert fenced.foreign == 13                   # 21 read, 8 held: the first 13 forged dropped
    # no sender named: the first datagram held names it, as in recv
    assert fenced.recv(7, 2.0) == b"frame-1"
    assert fenced.sender == vicon.getsockname() and fenced.foreign == 20


def test_a_participant_drains_its_fenced_sockets_while_it_waits_for_a_grant(tmp_path, udp3):
    """ClockClient.receive_any(drain=...) reads the fenced sockets whenever they have
    datagrams and returns on the master's message."""
    rx, _, outsider = udp3
    fenced = FencedSocket(rx, "test mocap")       # no sender yet: the wait before the first grant
    got = {}

    def participant(address):
        c = ClockClient(address, "onboard", 1)
        got["msg"] = c.receive_any(drain=[fenced])[0]
        c.close()

    server, conn, th = _master_with_one_participant(tmp_path, participant)
    try:
        conn.recv(4096)                           # the hello
        # 20 batches of 100: `held` counts what the waiting participant has read
        deadline = time.monotonic() + 10.0
        for batch in range(1, 21):
            for _ in range(100):
                outsider.sendto(b"forged!", rx.getsockname())
            while fenced.held < 100 * batch and time.monotonic() < deadline:
                time.sleep(0.001)
        assert fenced.held == 2000 and "msg" not in got
        conn.sendall(encode({"op": "grant", "t_s": 0.02}))
        th.join(5)
        assert got["msg"]["op"] == "grant"
        fenced.sender = ("127.0.0.1", 9)          # the grant's mocap_from: none of them was its
        assert fenced.held == 0 and fenced.foreign == 2000
    finally:
        conn.close()
        server.close()


def _master_with_one_participant(tmp_path, participant):
    """A clock master's listening socket, `participant(address)` started on a thread, and the
    master's end of its connection: (server, conn, thread)."""
    address = str(tmp_path / "master.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(address)
    server.listen(1)
    th = threading.Thread(target=participant, args=(address,), daemon=True)
    th.start()
    conn, _ = server.accept()
    return server, conn, th


def test_a_pair_channel_is_handed_over_and_answers_go_where_grants_came_from(tmp_path):
    # the master's end: hand the participant one end of a socket pair, keep the other as the
    # "serve"; grants then come over either, each answered on its own channel
    got = []

    def onboard(address):
        c = ClockClient(address, "onboard", 1, timeout_s=5, pair=True)
        try:
            while True:
                msg, via_pair = c.receive_any()
                if msg["op"] == "stop":
                    got.append(("stop", via_pair))
                    return
                got.append((msg["t_s"], via_pair))
                c.reply(via_pair, {"op": "done", "t_s": msg["t_s"], "via_pair": via_pair})
        finally:
            c.close()

    server, conn, th = _master_with_one_participant(tmp_path, onboard)
    master_r = LineReader(conn)
    while not master_r.pending():
        assert master_r.feed()
    hello = master_r.take()
    assert hello["op"] == "hello" and hello["pair"] is True
    mine, theirs = socket.socketpair()
    socket.send_fds(conn, [encode({"op": "pair"})], [theirs.fileno()])
    theirs.close()
    pair_r = LineReader(mine)
    mine.sendall(encode({"op": "grant", "t_s": 0.02}))
    while not pair_r.pending():
        assert pair_r.feed()
    assert pair_r.take() == {"op": "done", "t_s": 0.02, "via_pair": True}
    conn.sendall(encode({"op": "grant", "t_s": 0.04}))
    while not master_r.pending():
        assert master_r.feed()
    assert master_r.take() == {"op": "done", "t_s": 0.04, "via_pair": False}
    mine.close()                      # the serve died: the participant waits for the master's word
    conn.sendall(encode({"op": "stop"}))
    th.join(5)
    assert got == [(0.02, True), (0.04, False), ("stop", False)]
    conn.close()
    server.close()


def test_a_pair_message_without_its_descriptor_is_refused(tmp_path):
    errors = []

    def onboard(address):
        c = ClockClient(address, "onboard", 1, timeout_s=5, pair=True)
        try:
            c.receive_any()
        except SimClockError as exc:
            errors.append(str(exc))
        finally:
            c.close()

    server, conn, th = _master_with_one_participant(tmp_path, onboard)
    conn.sendall(encode({"op": "pair"}))
    th.join(5)
    assert errors and "descriptor" in errors[0]
    conn.close()
    server.close()

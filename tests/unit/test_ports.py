"""sim_vehicle/links/ports.py: free ports a later bind gets, outside the ephemeral range."""

from __future__ import annotations

import socket

from sim_vehicle.links import ports


def test_a_free_port_is_below_the_ephemeral_range_and_bindable():
    low = ports.ephemeral_low()
    got = {ports.free_udp_port() for _ in range(20)}
    assert all(ports.LOWEST_PORT <= p < low for p in got), (low, got)
    assert len(got) > 10                               # random picks, not one port handed to all
    for p in got:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", p))


def test_a_port_in_use_is_not_given_and_no_room_falls_back_to_the_os(monkeypatch):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", ports.LOWEST_PORT))
        monkeypatch.setattr(ports, "ephemeral_low", lambda: ports.LOWEST_PORT + 1)   # room for one port only
        p = ports.free_udp_port()
        assert p != ports.LOWEST_PORT and p >= 1024       # the OS's own pick

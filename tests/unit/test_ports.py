"""sim_vehicle/links/ports.py: free ports a later bind gets, outside the ephemeral range."""

from __future__ import annotations

import socket

import pytest

from sim_vehicle.links import ports


@pytest.fixture(autouse=True)
def _no_port_range(monkeypatch):
    """The suite's workers each have a TANDEM_PORT_RANGE (tests/conftest.py); these tests set
    their own."""
    monkeypatch.delenv("TANDEM_PORT_RANGE", raising=False)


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


def test_a_port_range_in_the_environment_is_where_ports_are_picked(monkeypatch):
    monkeypatch.setenv("TANDEM_PORT_RANGE", "21000-23000")
    assert ports.port_range() == (21000, 23000)
    got = {ports.free_udp_port() for _ in range(30)}
    assert all(21000 <= p < 23000 for p in got) and len(got) > 10, got


@pytest.mark.parametrize("text", ["21000", "a-b", "21100-21000", "80-2000", "21000-70000", "1-2-3"])
def test_a_malformed_port_range_is_refused_naming_the_variable(monkeypatch, text):
    monkeypatch.setenv("TANDEM_PORT_RANGE", text)
    with pytest.raises(ValueError, match="TANDEM_PORT_RANGE"):
        ports.free_udp_port()


def test_a_block_of_ports_is_free_in_a_row_and_clear_of_those_handed_out():
    taken: set[int] = set()
    a = ports.free_udp_base(5, taken=taken)
    b = ports.free_udp_base(5, taken=taken)
    assert not set(range(a, a + 5)) & set(range(b, b + 5))
    assert taken == set(range(a, a + 5)) | set(range(b, b + 5))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(10)]
    try:
        for s, p in zip(socks, sorted(taken)):
            s.bind(("127.0.0.1", p))                    # every one of them bindable
    finally:
        for s in socks:
            s.close()


def test_a_port_range_with_no_free_port_is_refused_not_left(monkeypatch):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        p = busy.getsockname()[1]
        monkeypatch.setenv("TANDEM_PORT_RANGE", f"{p}-{p + 1}")
        with pytest.raises(OSError, match="no free UDP port on 127.0.0.1"):
            ports.free_udp_port()

"""`sim_vehicle serve --vehicle-id ID --position-m=X,Y,Z --speedup K`, the options `sim_vehicle
run` starts each vehicle with: a real serve process, its pty poked so the clock starts,
its Vicon stream read back."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest

from onboard.links import vicon as vc
from sim_vehicle.flights.supervisor import read_endpoints, stop_process

pytestmark = pytest.mark.processes


def _serve(tmp_path, *args: str):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    port = sock.getsockname()[1]
    summary = tmp_path / "vehicle.json"
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "serve", "sitl", "--mocap-port", str(port),
                             "--summary", str(summary), *args], stdout=subprocess.PIPE,
                            stderr=open(tmp_path / "serve.err", "wb"))
    return proc, sock, summary


def _poke(link: str) -> int:
    """Open the vehicle's pty and write one byte: the first uplink byte starts its clock."""
    fd = os.open(link.split(":")[1], os.O_RDWR | os.O_NOCTTY)
    os.write(fd, b"\x00")
    return fd


def _frames(sock, n: int) -> list[vc.ViconFrame]:
    return [vc.decode_frame(sock.recv(65535)) for _ in range(n)]


def test_vehicle_id_names_the_vicon_object_and_position_places_it(tmp_path):
    proc, sock, summary = _serve(tmp_path, "--vehicle-id", "3", "--position-m=-1.5,-4,0", "--duration-s", "2")
    fd = None
    try:
        endpoints = read_endpoints(proc, 60.0)
        fd = _poke(endpoints["LINK"])
        frames = _frames(sock, 20)
        assert proc.wait(20) == 0
    finally:
        stop_process(proc)
        sock.close()
        if fd is not None:
            os.close(fd)
    for frame in frames:
        assert [o.name for o in frame.objects] == ["hummingbird3"]
        p = frame.find("hummingbird3").position_m
        assert abs(p[0] + 1.5) < 0.005 and abs(p[1] + 4.0) < 0.005 and abs(p[2]) < 0.005, p
    counters = json.loads(summary.read_text())
    assert counters["vehicle_id"] == 3 and "speedup" not in counters


def test_speedup_runs_sim_time_faster_than_the_wall_clock(tmp_path):
    proc, sock, summary = _serve(tmp_path, "--speedup", "4", "--duration-s", "8")
    fd = None
    try:
        endpoints = read_endpoints(proc, 60.0)
        fd = _poke(endpoints["LINK"])
        t0 = time.monotonic()
        frames = _frames(sock, 50)
        assert proc.wait(20) == 0
        wall = time.monotonic() - t0
    finally:
        stop_process(proc)
        sock.close()
        if fd is not None:
            os.close(fd)
    counters = json.loads(summary.read_text())
    print(f"8 s of sim time in {wall:.2f} s wall; late ticks {counters['late_ticks']}")
    assert counters["speedup"] == 4.0 and counters["t_s"] >= 8.0
    assert wall < 5.0, wall                        # 2 s at 4x; a real-time run would take 8 s
    assert frames[0].objects[0].name == "hummingbird1"
    # Vicon frames are stamped at 50 Hz of sim time: 50 frames = 1 s of sim time.
    assert frames[-1].frame_number - frames[0].frame_number == 49

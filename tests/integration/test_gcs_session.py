"""`gcs session start|status|stop` with real processes and loopback UDP: a vehicle (a pymavlink
socket that speaks as a PX4 autopilot, system 7) hears the session's heartbeat the whole time,
one-shot `gcs` commands given no --connect go through the session (the vehicle answers an arm
command that arrives byte for byte from the command's own system id), and `stop` ends the
session by its pid and removes its file."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from sim_vehicle.links.ports import free_udp_port

pytestmark = pytest.mark.processes


class FakeVehicle:
    """System 7: HEARTBEAT at 5 Hz to the ground-station port; ACCEPTED to every COMMAND_LONG."""

    def __init__(self, gcs_port: int, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dest = ("127.0.0.1", gcs_port)
        self.mav = M.MAVLink(None, srcSystem=7, srcComponent=1)
        self.parser = M.MAVLink(None)
        self.gcs_heartbeats: list[float] = []
        self.signed: list[bool] = []             # per GCS heartbeat and command: it carried a valid signature
        self.commands: list = []
        if key is not None:                      # a signed vehicle: signs, and checks what it hears
            for m in (self.mav, self.parser):
                m.signing.secret_key = key
                m.signing.link_id = 0
                m.signing.timestamp = int((time.time() - 1420070400) * 100000)
            self.mav.signing.sign_outgoing = True
            self.parser.signing.allow_unsigned_callback = lambda mav, msg_id: True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def _run(self) -> None:
        t_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() - t_hb >= 0.2:
                t_hb = time.monotonic()
                self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0,
                                                       M.MAV_STATE_STANDBY, 3))
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and msg.type == M.MAV_TYPE_GCS:
                    self.gcs_heartbeats.append(time.monotonic())
                    self.signed.append(msg.get_signed())
                elif msg.get_type() == "COMMAND_LONG" and msg.target_system == 7:
                    self.commands.append((msg.get_srcSystem(), msg.command))
                    self.signed.append(msg.get_signed())
                    self._send(M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_ACCEPTED, 0, 0,
                                                            msg.get_srcSystem(), msg.get_srcComponent()))

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def gcs(env, *args, timeout=30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_a_session_keeps_the_heartbeat_and_carries_the_one_shot_commands(tmp_path):
    port = free_udp_port()
    env = dict(os.environ, TANDEM_GCS_SESSION=str(tmp_path / "session.json"))
    with FakeVehicle(port) as vehicle:
        p = gcs(env, "--connect", f"udpin:127.0.0.1:{port}", "session", "start")
        assert p.returncode == 0, p.stdout + p.stderr
        pid = json.loads((tmp_path / "session.json").read_text())["pid"]
        try:
            assert f"gcs session: pid {pid}" in p.stdout
            again = gcs(env, "--connect", f"udpin:127.0.0.1:{port}", "session", "start")
            assert again.returncode == 1 and "already running" in again.stderr
            # a command with no --connect: through the session (the session holds the port)
            arm = gcs(env, "--sysid", "7", "arm")
            assert arm.returncode == 0, arm.stdout + arm.stderr
            assert (255, M.MAV_CMD_COMPONENT_ARM_DISARM) in vehicle.commands
            # between commands the session's heartbeat goes on
            n = len(vehicle.gcs_heartbeats)
            time.sleep(2.5)
            assert len(vehicle.gcs_heartbeats) - n >= 2
            st = gcs(env, "session", "status")
            assert st.returncode == 0 and f"pid {pid}" in st.stdout and "vehicle 7: heartbeat" in st.stdout, st.stdout
        finally:
            stop = gcs(env, "session", "stop")
        assert stop.returncode == 0 and f"stopped (pid {pid})" in stop.stdout, stop.stdout + stop.stderr
        assert not (tmp_path / "session.json").exists()
        assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] in "ZX"
        n = len(vehicle.gcs_heartbeats)
        time.sleep(1.5)
        assert len(vehicle.gcs_heartbeats) == n                 # stopped: no more heartbeats
    st = gcs(env, "session", "status")
    assert st.returncode == 1 and "none running" in st.stdout


def test_a_session_with_a_key_signs_its_heartbeat_and_what_it_carries(tmp_path):
    """`gcs --signing-key F session start`: the heartbeat that keeps a signed vehicle's
    ground-station failsafe quiet must be signed (an unsigned one no longer counts,
    docs/signing.md), and so must the one-shot commands it carries."""
    from onboard.links.mavlink.signing import load_key_file
    port = free_udp_port()
    env = dict(os.environ, TANDEM_GCS_SESSION=str(tmp_path / "session.json"))
    keyfile = tmp_path / "team.key"
    made = gcs(env, "signing", "keygen", str(keyfile))
    assert made.returncode == 0, made.stdout + made.stderr
    key = load_key_file(keyfile).secret()
    with FakeVehicle(port, key=key) as vehicle:
        p = gcs(env, "--signing-key", str(keyfile), "--connect", f"udpin:127.0.0.1:{port}", "session", "start")
        assert p.returncode == 0, p.stdout + p.stderr
        try:
            arm = gcs(env, "--signing-key", str(keyfile), "--sysid", "7", "arm")
            assert arm.returncode == 0, arm.stdout + arm.stderr
            time.sleep(2.5)
        finally:
            stop = gcs(env, "session", "stop")
        assert stop.returncode == 0, stop.stdout + stop.stderr
        assert len(vehicle.gcs_heartbeats) >= 2 and (255, M.MAV_CMD_COMPONENT_ARM_DISARM) in vehicle.commands
        assert all(vehicle.signed), vehicle.signed

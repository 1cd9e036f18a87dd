"""MAVProxy, non-interactive, as a ground station on the SITL vehicle's GCS port.

MAVProxy runs as a subprocess (`--daemon --non-interactive`, stdin from /dev/null, its
state, tlog and mav.parm in a temporary directory, HOME there too) for as long as it needs
to download the parameters by itself (plus a little), then is stopped by pid. The test
reads its console output, the mav.parm it saved and the tlog it wrote.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from onboard.guidance.paths import PATHS
from onboard.links.mavlink.params import tandem_parameters
from sim_vehicle.flights.supervisor import children_of

pytestmark = pytest.mark.processes

RUN_MAX_S = 22.0         # MAVProxy is stopped at the latest after this, else as soon as it has
LINGER_S = 2.0           # reported the parameters and sent a REQUEST_DATA_STREAM (it does every
                         # 15 s, and at start-up when the vehicle is already known) + LINGER_S


def _mavproxy() -> list[str]:
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return [sys.executable, str(exe)]
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("MAVProxy is not installed (pip install -e '.[test]')")
    return [sys.executable, found]


def _children(pid: int) -> list[int]:
    return list(children_of(pid))


def _stop_mavproxy(proc: subprocess.Popen, children: set[int], grace_s: float = 10.0) -> None:
    """SIGTERM to MAVProxy (SIGKILL after `grace_s`), then SIGKILL to every child it was seen
    with: its module processes outlive it otherwise."""
    children.update(_children(proc.pid))
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    for pid in children:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _sent_by_gcs(tlog: Path, kind: str) -> bool:
    """Whether the tlog (as far as written) holds a `kind` message from MAVProxy (system 255)."""
    if not tlog.exists():
        return False
    mlog = mavutil.mavlink_connection(str(tlog))
    try:
        while True:
            m = mlog.recv_match(type=kind)
            if m is None:
                return False
            if m.get_srcSystem() == 255:
                return True
    finally:
        mlog.close()


@pytest.fixture(scope="module")
def mavproxy_run(sitl, tmp_path_factory):
    """Run MAVProxy once against the vehicle; (console output, work dir, tlog path, seconds
    until it had every parameter)."""
    work = tmp_path_factory.mktemp("mavproxy")
    tlog = work / "mav.tlog"
    out_path = work / "mavproxy.out"
    n_params = len(tandem_parameters())
    cmd = [*_mavproxy(), f"--master=udpin:127.0.0.1:{sitl.gcs_port}", f"--state-basedir={work}",
           f"--logfile={tlog}", "--daemon", "--non-interactive", "--streamrate=4"]
    env = dict(os.environ, HOME=str(work))
    t0 = time.monotonic()
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                cwd=work, env=env)
    children: set[int] = set()
    params_s = None
    try:
        streams_at = None
        while time.monotonic() - t0 < RUN_MAX_S and proc.poll() is None:
            time.sleep(0.25)
            children.update(_children(proc.pid))
            if params_s is None and f"Received {n_params} parameters" in out_path.read_text(errors="replace"):
                params_s = time.monotonic() - t0
            if streams_at is None and _sent_by_gcs(tlog, "REQUEST_DATA_STREAM"):
                streams_at = time.monotonic()
            if params_s is not None and streams_at is not None and time.monotonic() - streams_at >= LINGER_S:
                break
    finally:
        _stop_mavproxy(proc, children)
    text = out_path.read_text(errors="replace")
    print(f"MAVProxy ran {time.monotonic() - t0:.1f} s, had the parameters after {params_s} s:\n{text}")
    return text, work, tlog, params_s


def test_mavproxy_sees_the_vehicle_and_its_px4_mode(mavproxy_run, sitl):
    text, _, _, _ = mavproxy_run
    assert f"Detected vehicle {sitl.sysid}:1 on link 0" in text, text
    assert f"online system {sitl.sysid}" in text, text
    # MAVProxy prints pymavlink's name of the PX4 mode: AUTO.LOITER (Hold) on the floor
    _, main, sub = mavutil.px4_map["LOITER"]
    name = mavutil.interpret_px4_mode(0, (main << 16) | (sub << 24))
    assert f"Mode {name}" in text, text
    assert "GPS lock" in text, text


def test_mavproxy_announces_no_fence_breach(mavproxy_run, sitl):
    """MAVProxy's fence module says "fence breach" when SYS_STATUS's GEOFENCE health bit is
    clear; Tandem has no fence and so no breach: the bit is set, present and enabled are not."""
    text, _, tlog, _ = mavproxy_run
    assert "fence breach" not in text, text
    assert "fence present" not in text and "fence enabled" not in text, text
    mlog = mavutil.mavlink_connection(str(tlog))
    statuses = []
    try:
        while True:
            m = mlog.recv_match(type="SYS_STATUS")
            if m is None:
                break
            if m.get_srcSystem() == sitl.sysid:
                statuses.append(m)
    finally:
        mlog.close()
    assert statuses
    fence = M.MAV_SYS_STATUS_GEOFENCE
    for m in statuses:
        assert m.onboard_control_sensors_health & fence
        assert not m.onboard_control_sensors_present & fence


def test_mavproxy_downloads_every_parameter_quickly(mavproxy_run, sitl):
    text, work, _, params_s = mavproxy_run
    table = tandem_parameters()
    assert f"Received {len(table)} parameters" in text, text
    # MAVProxy first asks for @PARAM/param.pck by MAVLink FTP; the vehicle must NAK it at
    # once (it has no files) so that the PARAM_REQUEST_LIST fallback starts without a wait
    assert params_s is not None and params_s < 8.0, f"parameters took {params_s} s"
    parm = work / "mav.parm"
    assert parm.exists(), list(work.iterdir())
    values = {}
    for line in parm.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, value = line.split()[:2]
            values[name] = float(value)
    assert set(values) == set(table.names)
    # INT32 decoded byte-wise (PX4 identity), REAL32 as is
    assert values["MAV_SYS_ID"] == sitl.sysid
    assert values["TDM_PATH"].is_integer() and 0 <= values["TDM_PATH"] < len(PATHS)
    assert values["MIS_TAKEOFF_ALT"] == pytest.approx(table.get("MIS_TAKEOFF_ALT"))


def test_mavproxy_tlog_reads_back_in_pymavlink(mavproxy_run, sitl):
    _, _, tlog, _ = mavproxy_run
    assert tlog.exists() and tlog.stat().st_size > 0
    mlog = mavutil.mavlink_connection(str(tlog))
    heartbeats, param_indices, from_gcs, from_vehicle = [], set(), {}, {}
    param_count = None
    times = []
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        times.append(m._timestamp)
        kind, src = m.get_type(), m.get_srcSystem()
        if src == 255:
            from_gcs[kind] = from_gcs.get(kind, 0) + 1
        elif src == sitl.sysid:
            from_vehicle[kind] = from_vehicle.get(kind, 0) + 1
            if kind == "HEARTBEAT":
                heartbeats.append(m)
            elif kind == "PARAM_VALUE":
                param_indices.add(m.param_index)
                param_count = m.param_count
    assert len(heartbeats) >= 3, "1 Hz heartbeats from system 1"
    hb = heartbeats[-1]
    assert (hb.get_srcComponent(), hb.autopilot, hb.type) == (1, M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)
    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert param_count == len(tandem_parameters())
    assert param_indices == set(range(param_count))
    # what MAVProxy sent: its own heartbeats, a stream request, the parameter request (after
    # the vehicle NAKed the FTP download of @PARAM/param.pck)
    assert from_gcs.get("HEARTBEAT", 0) >= 3, from_gcs
    assert from_gcs.get("REQUEST_DATA_STREAM", 0) >= 1, from_gcs
    assert from_gcs.get("PARAM_REQUEST_LIST", 0) >= 1, from_gcs
    assert from_vehicle.get("FILE_TRANSFER_PROTOCOL", 0) >= 1, from_vehicle
    # tlog time stamps: Unix time, in order, covering the run
    assert times == sorted(times)
    assert abs(times[-1] - time.time()) < 120.0

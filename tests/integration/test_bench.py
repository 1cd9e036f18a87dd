"""`onboard --bench` against `sim_vehicle serve`: real processes, a pseudo-terminal, the Vicon
stream on a free UDP port. The check passes on a healthy vehicle and fails, naming the fault,
on each injected one (`serve --fault`); the scripted hand (`serve --hand-tilt`) is the operator
of the sign test. The motors are never started: asserted on the vehicle's side (the HLP took
no MOTORS and no control packet; the LLP never started the motors).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim_vehicle.flights.supervisor import read_endpoints, stop_process
from sim_vehicle.links.ports import free_udp_port

pytestmark = pytest.mark.processes


def _stop(serve, proc=None) -> None:
    """Stop a bench check's processes (the onboard killed: its check is abandoned)."""
    if proc is not None:
        proc.kill()
        proc.communicate()
    stop_process(serve)
    serve.stdout.close()


def start_bench(tmp_path, faults=(), signs=True):
    """`serve --hand-tilt` and `onboard --bench` against it, running: (serve, onboard, summary)."""
    port = free_udp_port()
    summary = tmp_path / "vehicle.json"
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "serve", "sitl", "--mocap-port", str(port),
           "--summary", str(summary), "--hand-tilt"]
    for f in faults:
        cmd += ["--fault", f]
    serve = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(tmp_path / "serve.err", "wb"))
    try:
        link = read_endpoints(serve, 60.0)["LINK"]
        argv = [sys.executable, "-m", "onboard.cli", "--vehicle", link, "--mocap", f"udp:127.0.0.1:{port}", "--bench"]
        if not signs:
            argv.append("--bench-no-signs")
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    except BaseException:
        _stop(serve)
        raise
    return serve, proc, summary


def finish_bench(serve, proc, summary):
    """Until the bench check is done: (its CompletedProcess, {row: (verdict, detail)}, the vehicle's counters)."""
    try:
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
    finally:
        _stop(serve)
    proc = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    counters = json.loads(summary.read_text())
    # never started: no MOTORS packet reached the HLP, no control packet, no motor start
    assert counters["motors_packets"] == 0 and counters["control_packets"] == 0, counters
    assert counters["motor_starts"] == 0, counters
    rows = {}
    for line in proc.stdout.splitlines():
        for verdict in ("PASS", "FAIL"):
            name, sep, detail = line.partition(f"  {verdict}  ")
            if sep and not line.startswith("bench check"):
                rows[name.strip()] = (verdict, detail.strip())
    return proc, rows, counters


def bench(tmp_path, faults=(), signs=True):
    return finish_bench(*start_bench(tmp_path, faults, signs))


@pytest.fixture(scope="module")
def benches(tmp_path_factory):
    """The healthy vehicle's and the swapped axis' bench checks, run side by side: each is 16 s
    of the scripted hand in real time from the link's set-up, mostly waiting; each test below
    reads its own."""
    started = {}
    try:
        for name, faults in (("healthy", ()), ("swapped", ("swap-roll-pitch",))):
            started[name] = start_bench(tmp_path_factory.mktemp(name), faults)
    except BaseException:
        for serve, proc, _ in started.values():
            _stop(serve, proc)
        raise
    done = {}
    for name in list(started):
        done[name] = finish_bench(*started.pop(name))
    return done


def test_a_healthy_vehicle_passes_every_check(benches):
    proc, rows, _ = benches["healthy"]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "bench check: PASS" in proc.stdout
    names = {"link: BAUDRATE acknowledged", "link: SUBSCRIPTION acknowledged", "link: IMU rate",
             "link: STATUS rate", "link: downlink CRC errors", "link: uplink CRC errors", "link: timesync offset",
             "motors: off", "Vicon object", "Vicon rate", "IMU roll sign", "IMU pitch sign", "IMU yaw sign"}
    assert names <= set(rows), rows
    assert all(v == "PASS" for v, _ in rows.values()), rows
    assert "Vicon" in rows["IMU roll sign"][1]          # judged against the Vicon pose
    assert ">>> IMU roll sign: tilt the vehicle RIGHT side down" in proc.stdout


def test_a_swapped_axis_fails_the_sign_test_naming_the_axes(benches):
    proc, rows, _ = benches["swapped"]
    assert proc.returncode == 1
    assert rows["IMU roll sign"][0] == "FAIL" and "swapped (roll/pitch)" in rows["IMU roll sign"][1]
    assert rows["IMU pitch sign"][0] == "FAIL"
    assert rows["IMU yaw sign"][0] == "PASS" and rows["link: IMU rate"][0] == "PASS"


@pytest.mark.parametrize("fault, row, words", [
    ("vicon-name=quad7", "Vicon object", "no object 'hummingbird1' in the stream (seen: quad7)"),
    ("crc-errors=0.1", "link: downlink CRC errors", "at most 1 %"),
    ("no-imu-subscription", "link: IMU rate", "the IMU subscription was not taken"),
])
@pytest.mark.slow
def test_each_injected_link_fault_fails_its_row(tmp_path, fault, row, words):
    proc, rows, counters = bench(tmp_path, [fault], signs=False)
    assert proc.returncode == 1, proc.stdout
    assert rows[row][0] == "FAIL" and words in rows[row][1], rows
    failed = {name for name, (v, _) in rows.items() if v == "FAIL"}
    assert failed <= {row, "Vicon rate"}, rows        # the fault, and nothing else
    if fault.startswith("crc-errors"):
        got = float(rows[row][1].split("(")[1].split(" %")[0])
        assert 5.0 <= got <= 15.0 and counters["downlink_frames_corrupted"] > 0


def test_bench_refuses_a_link_that_does_not_open(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "--vehicle", f"serial:{tmp_path}/nope:57600",
                           "--bench"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "onboard:" in proc.stderr and "Traceback" not in proc.stderr

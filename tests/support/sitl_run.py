"""Start `sim_vehicle run -n N` for a test on free loopback ports, and stop it by pid.

The launcher gets a parent-death signal, so that even a test process that dies without
its teardown (a native crash, a SIGKILL) leaves no SITL behind: the launcher then stops
its own children, which have one too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from sim_vehicle.flights.supervisor import children_of, parent_death_preexec
from sim_vehicle.links.ports import free_udp_base

READY_TIMEOUT_S = 60.0
# The test machines are shared 2-core VMs that deschedule a process for 200+ ms now and
# then (measured: docs/results.md); the simulator then truly sends nothing for that long.
# The hardware defaults (0.2 s / 0.25 s) would declare the link or the mocap lost; the
# tests are about MAVLink, not about the host, so their vehicles wait 0.5 s.
SITL_PARAMS = ("--param", "TDM_LINK_TO_S=0.5", "--param", "TDM_MOCAP_TO_S=0.5")
# Tests of behaviour (what a client sees the vehicle do) run the lock-step vehicle at 4x wall
# time: a take-off, a mission or a landing takes a quarter of the wall time, and the clients
# still see a vehicle paced on the wall (MAVSDK, pymavlink and MAVProxy time their waits in
# wall seconds; the link-loss failsafes of wall-paced clients judge wall seconds at a speed-up,
# docs/mavlink.md "Time"). A loaded host only makes the vehicle run slower than 4x, never
# stalls its control. Tests about pacing itself (1x, tests/interop/test_mavlink_time.py)
# start their vehicle without it.
SPEEDUP_4X = ("--speedup", "4")
# At 4x the vehicle's own timers run 4x faster in wall time too, as PX4's do at a speed factor:
# COM_DISARM_PRFLT (10 s armed on the floor without a take-off, then disarm) is 2.5 s of wall,
# shorter than the gap between a test's arm and its take-off when each is its own `gcs`
# process (~4 s apart: start-up and the discovery window) or a scripted MAVProxy pause. Those
# tests give it its maximum, 60 s (15 s of wall at 4x).
SLOW_ARMING = ("--param", "COM_DISARM_PRFLT=60")


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (FileNotFoundError, ProcessLookupError):
        return False


@dataclasses.dataclass
class Sitl:
    proc: subprocess.Popen
    n: int
    work: Path
    err_path: Path
    lines: list[str]
    mavlink_base: int            # vehicle i's API link talks to this + i (MAVSDK's udpin port)
    gcs_port: int                # every vehicle's ground-station link talks here
    children: dict[int, str]
    sysid: int = 1               # the first vehicle's system id

    @property
    def api_port(self) -> int:
        return self.mavlink_base

    @property
    def gcs_url(self) -> str:
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def api_url(self, i: int = 0) -> str:
        return f"udpin:127.0.0.1:{self.mavlink_base + i}"

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def logs(self) -> str:
        """The launcher's stderr and the tail of every child log, for assertion messages."""
        out = [f"--- launcher stderr\n{self.stderr()[-3000:]}"]
        for p in sorted(self.work.glob("*.log")):
            out.append(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}")
        return "\n".join(out)


# `sim_vehicle run`'s port options and how many consecutive ports each takes for n vehicles
PORT_OPTIONS = (("--mocap-base-port", "n"), ("--mavlink-base-port", "n"), ("--mavlink-local-base-port", "n"),
                ("--gcs-port", 1), ("--gcs-local-base-port", "n"))


def free_ports(n: int) -> dict[str, int]:
    """Each of PORT_OPTIONS → a base port with its ports free on loopback, none shared."""
    taken: set[int] = set()
    return {opt: free_udp_base(n if k == "n" else k, taken=taken) for opt, k in PORT_OPTIONS}


def port_args(n: int, ports: dict[str, int] | None = None) -> list[str]:
    """`sim_vehicle run -n n` options putting every link on free loopback ports (`ports`, or new ones)."""
    return [a for opt, port in (ports or free_ports(n)).items() for a in (opt, str(port))]


def start_sitl(tmp: Path, n: int = 1, *extra: str) -> Sitl:
    ports = free_ports(n)
    api, gcs = ports["--mavlink-base-port"], ports["--gcs-port"]
    work, err_path = tmp / "run", tmp / "launcher.err"
    tmp.mkdir(parents=True, exist_ok=True)
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicle.cli", "run", "-n", str(n), "--work-dir", str(work),
             *port_args(n, ports), *SITL_PARAMS, *extra],
            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, stderr=err, preexec_fn=parent_death_preexec())
    lines: list[str] = []
    buf = b""
    fd = proc.stdout.fileno()
    t0 = time.monotonic()
    while time.monotonic() - t0 < READY_TIMEOUT_S and "READY" not in lines:
        if not select.select([fd], [], [], 0.1)[0]:
            if proc.poll() is not None:
                break
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        buf += chunk
        *done, buf = buf.split(b"\n")
        lines += [line.decode() for line in done]
    sitl = Sitl(proc, n, work, err_path, lines, api, gcs, children_of(proc.pid))
    if "READY" not in lines:
        stop_sitl(sitl)
        raise RuntimeError(f"sim_vehicle run did not become READY: {lines}\n{sitl.logs()}")
    fields = next(line.split() for line in lines if line.startswith("VEHICLE "))
    sitl.sysid = int(fields[1])
    kv = dict(zip(fields[2::2], fields[3::2]))
    assert kv["mavlink"] == f"udp:127.0.0.1:{api}" and kv["gcs"] == f"udp:127.0.0.1:{gcs}", lines
    return sitl


def stop_sitl(sitl: Sitl) -> None:
    """SIGTERM the launcher (it stops its children by pid); SIGKILL whatever is left."""
    if sitl.proc.poll() is None:
        sitl.proc.send_signal(signal.SIGTERM)
        try:
            sitl.proc.wait(20)
        except subprocess.TimeoutExpired:
            pass
    for pid in [sitl.proc.pid, *sitl.children]:
        if alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    try:
        sitl.proc.wait(10)
    except subprocess.TimeoutExpired:
        pass
    sitl.proc.stdout.close()


@contextlib.contextmanager
def sitl(n: int = 1, *extra: str, tmp: Path | None = None):
    import tempfile
    with contextlib.ExitStack() as stack:
        if tmp is None:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="tandem-sitl-")))
        s = start_sitl(tmp, n, *extra)
        try:
            yield s
        finally:
            stop_sitl(s)

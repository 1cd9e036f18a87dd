"""Start `sim_vehicle run -n N` for a test on free loopback ports, and stop it by pid.

The launcher gets a parent-death signal, so that even a test process that dies without
its teardown (a native crash, a SIGKILL) leaves no SITL behind: the launcher then stops
its own children, which have one too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from sim_vehicle.flights.supervisor import parent_death_preexec
from sim_vehicle.links.ports import port_range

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


def free_base(n: int, taken: set[int]) -> int:
    """A base port P with P..P+n-1 free on 127.0.0.1 (UDP) and clear of `taken`."""
    low, high = port_range()         # this worker's slice, below the ephemeral range (conftest.py)
    for _ in range(200):
        base = random.randrange(low, high - n)
        ports = range(base, base + n)
        if taken.intersection(ports):
            continue
        socks = []
        try:
            for port in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        taken.update(ports)
        return base
    raise RuntimeError("no free UDP ports")


def children_of(pid: int) -> dict[int, str]:
    """pid → command line of every process whose parent is `pid` (/proc)."""
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            with open(f"/proc/{name}/cmdline", "rb") as fh:
                out[int(name)] = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
            continue
    return out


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


def start_sitl(tmp: Path, n: int = 1, *extra: str) -> Sitl:
    taken: set[int] = set()
    mocap, api, api_local = free_base(n, taken), free_base(n, taken), free_base(n, taken)
    gcs, gcs_local = free_base(1, taken), free_base(n, taken)
    work, err_path = tmp / "run", tmp / "launcher.err"
    tmp.mkdir(parents=True, exist_ok=True)
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicle.cli", "run", "-n", str(n), "--work-dir", str(work),
             "--mocap-base-port", str(mocap), "--mavlink-base-port", str(api), "--mavlink-local-base-port",
             str(api_local), "--gcs-port", str(gcs), "--gcs-local-base-port", str(gcs_local), *SITL_PARAMS,
             *extra],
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

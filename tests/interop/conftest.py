"""Interop tests: real MAVLink clients (MAVSDK, pymavlink, MAVProxy) against a real
`sim_vehicle run -n 1`.

`sitl` is module-scoped: each test module gets its own launcher (vehicle on the ground,
disarmed, fresh parameters), on its own random free UDP ports, and the launcher and every
child it started are stopped by pid at the end (SIGTERM, then SIGKILL if still alive).
"""

from __future__ import annotations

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

import pytest

READY_TIMEOUT_S = 60.0


@dataclasses.dataclass
class Sitl:
    proc: subprocess.Popen
    work: Path
    err_path: Path
    lines: list[str]
    sysid: int
    api_port: int          # the vehicle sends to 127.0.0.1:api_port (MAVSDK's udpin port)
    gcs_port: int          # ... and to 127.0.0.1:gcs_port (a ground station's)
    children: dict[int, str]

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def logs(self) -> str:
        """The launcher's stderr and the tail of every child log, for assertion messages."""
        out = [f"--- launcher stderr\n{self.stderr()[-3000:]}"]
        for p in sorted(self.work.glob("*.log")):
            out.append(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}")
        return "\n".join(out)


def _free_base(n: int, taken: set[int]) -> int:
    """A base port P with P..P+n-1 free on 127.0.0.1 (UDP) and clear of `taken`."""
    for _ in range(200):
        base = random.randrange(20000, 60000)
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


def _children(pid: int) -> dict[int, str]:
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


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (FileNotFoundError, ProcessLookupError):
        return False


def start_sitl(tmp: Path) -> Sitl:
    taken: set[int] = set()
    api, gcs = _free_base(1, taken), _free_base(1, taken)
    args = ["--mocap-base-port", str(_free_base(1, taken)), "--mavlink-base-port", str(api),
            "--mavlink-local-base-port", str(_free_base(1, taken)), "--gcs-port", str(gcs),
            "--gcs-local-base-port", str(_free_base(1, taken))]
    work = tmp / "run"
    err_path = tmp / "launcher.err"
    env = dict(os.environ)
    env.pop("TANDEM_RUN_ONBOARD_LEGACY", None)
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "run", "-n", "1",
                             "--work-dir", str(work), *args],
                            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            stderr=open(err_path, "wb"), env=env)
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
    sitl = Sitl(proc, work, err_path, lines, 1, api, gcs, _children(proc.pid))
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
        if _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    try:
        sitl.proc.wait(10)
    except subprocess.TimeoutExpired:
        pass
    sitl.proc.stdout.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = start_sitl(tmp_path_factory.mktemp("sitl"))
    try:
        yield s
    finally:
        stop_sitl(s)

"""Start `sim_vehicle run -n N` on free loopback ports for a test, and stop it by pid."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time

READY_TIMEOUT_S = 60.0


def free_base(n: int, taken: set[int]) -> int:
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


@dataclasses.dataclass
class Sitl:
    proc: subprocess.Popen
    n: int
    mocap_base: int
    mavlink_base: int            # vehicle i's API link talks to this + i (MAVSDK's udpin port)
    mavlink_local_base: int      # ... from the vehicle's own port this + i
    gcs_port: int                # every vehicle's ground-station link talks here
    gcs_local_base: int
    lines: list[str]

    @property
    def gcs_url(self) -> str:
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def api_url(self, i: int = 0) -> str:
        return f"udpin:127.0.0.1:{self.mavlink_base + i}"


@contextlib.contextmanager
def sitl(n: int = 1, *extra: str):
    taken: set[int] = set()
    ports = dict(mocap_base=free_base(n, taken), mavlink_base=free_base(n, taken),
                 mavlink_local_base=free_base(n, taken), gcs_port=free_base(1, taken),
                 gcs_local_base=free_base(n, taken))
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "run", "-n", str(n),
           "--mocap-base-port", str(ports["mocap_base"]), "--mavlink-base-port", str(ports["mavlink_base"]),
           "--mavlink-local-base-port", str(ports["mavlink_local_base"]), "--gcs-port", str(ports["gcs_port"]),
           "--gcs-local-base-port", str(ports["gcs_local_base"]), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    lines: list[str] = []
    q: queue.Queue = queue.Queue()
    # a thread reads stdout: select() cannot see lines already in the pipe's Python buffer
    threading.Thread(target=lambda: [q.put(line.strip()) for line in proc.stdout], daemon=True).start()
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline and "READY" not in lines:
            try:
                lines.append(q.get(timeout=0.5))
            except queue.Empty:
                if proc.poll() is not None:
                    break
        if "READY" not in lines:
            raise RuntimeError(f"sim_vehicle run did not become ready: {lines}")
        yield Sitl(proc, n, lines=lines, **ports)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)

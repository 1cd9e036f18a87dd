"""Free UDP ports for the processes of a run, picked so that nothing else takes them meanwhile.

A port found by binding port 0 and releasing it is in the kernel's ephemeral range, which the
kernel hands out again to the next socket bound to port 0 anywhere on the host — another
vehicle's, another test's — before the process it was meant for binds it ("Address already
in use": the team hub's member ports, the mocap and ground-station ports of a run). A random
port below that range, checked free, is taken only by an explicit bind to that very port.

Several runs started at once on one host (a lab's SITL sets, the test suite's workers) can
still pick the same port between the check and the bind; ``TANDEM_PORT_RANGE=LOW-HIGH`` gives
each its own slice to pick from (tests/conftest.py gives every pytest-xdist worker one).
"""

from __future__ import annotations

import os
import random
import socket

LOWEST_PORT = 10000               # below: registered services more often
_DEFAULT_EPHEMERAL_LOW = 32768    # Linux's default ip_local_port_range starts here (IANA's at 49152)
_TRIES = 64


def ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (Linux: /proc; elsewhere 32768)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return _DEFAULT_EPHEMERAL_LOW


def port_range() -> tuple[int, int]:
    """[low, high) the ports are picked from: TANDEM_PORT_RANGE if set, else LOWEST_PORT up to
    the ephemeral range. ValueError naming the variable for a malformed one."""
    text = os.environ.get("TANDEM_PORT_RANGE")
    if not text:
        return LOWEST_PORT, ephemeral_low()
    try:
        low, high = (int(part) for part in text.split("-"))
    except ValueError:
        raise ValueError(f"TANDEM_PORT_RANGE={text!r}: expected LOW-HIGH, e.g. 20000-25000") from None
    if not 1024 <= low < high <= 65536:
        raise ValueError(f"TANDEM_PORT_RANGE={text!r}: expected 1024 <= LOW < HIGH <= 65536")
    return low, high


def free_udp_base(n: int = 1, host: str = "127.0.0.1", taken: set[int] | None = None) -> int:
    """A port P with P..P+n-1 free on `host` now, from `port_range()` (outside the ephemeral range,
    see above) and none of them in `taken` (ports already handed out and not yet bound; the n
    are added to it). For one port, the OS's own pick (bound and released) if the default range
    has no free port left; OSError when TANDEM_PORT_RANGE has none."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    low, high = port_range()
    taken = set() if taken is None else taken
    rng = random.SystemRandom()
    for _ in range(_TRIES if high - low >= n else 0):
        base = rng.randrange(low, high - n + 1)
        ports = range(base, base + n)
        if taken.intersection(ports):
            continue
        socks = [socket.socket(family, socket.SOCK_DGRAM) for _ in ports]
        try:
            for sock, port in zip(socks, ports):
                sock.bind((host, port))
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
        taken.update(ports)
        return base
    from_env = bool(os.environ.get("TANDEM_PORT_RANGE"))
    if n == 1 and not from_env:
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            sock.bind((host, 0))
            return sock.getsockname()[1]
    what = "port" if n == 1 else f"block of {n} ports"
    raise OSError(f"no free UDP {what} on {host} in {low}-{high}" + (" (TANDEM_PORT_RANGE)" if from_env else ""))


def free_udp_port(host: str = "127.0.0.1") -> int:
    """One free UDP port on `host` for a process that binds it later (`free_udp_base`)."""
    return free_udp_base(1, host)

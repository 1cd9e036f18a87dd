"""Options of the whole suite.

``--replay-dir DIR``: every ``*.mcap`` recording in DIR (a lab's own flights, recorded with
``onboard ... --record``) becomes a test of tests/replay/test_replay.py, replayed through the
code under test like the golden recordings (docs/recording.md).
"""

from __future__ import annotations


def pytest_addoption(parser):
    parser.addoption("--replay-dir", action="append", default=[], metavar="DIR",
                     help="also replay every *.mcap recording in DIR as a regression test (repeatable)")


def _cgroup_cpu_quota() -> float | None:
    """CPUs of this container's cgroup CPU quota (v2 cpu.max, else v1), None when unlimited."""
    def read(path):
        try:
            with open(path) as f:
                return f.read().split()
        except OSError:
            return None
    v2 = read("/sys/fs/cgroup/cpu.max")
    quota, period = (v2[0], v2[1]) if v2 else ((read("/sys/fs/cgroup/cpu/cpu.cfs_quota_us") or ["max"])[0],
                                              (read("/sys/fs/cgroup/cpu/cpu.cfs_period_us") or ["1"])[0])
    try:
        return float(quota) / float(period) if quota not in ("max", "-1") and float(period) > 0 else None
    except ValueError:
        return None


def pytest_xdist_auto_num_workers(config):
    """`-n auto` (make test): one worker per CPU this process may really use, its affinity mask
    capped by a cgroup CPU quota (a CI container of 2 CPUs on a large host sees the host's CPUs
    in os.cpu_count), and one more: the process-level tests spend much of their time waiting
    on paced simulated time or on a real-time client, and the extra worker runs another test
    file meanwhile (measured on 2 cores: 2 workers kept 1.5 cores busy, 373 s; 3 workers 1.8,
    343 s). The lock-step flights do not mind the extra load: their time only pauses."""
    import math
    import os
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    quota = _cgroup_cpu_quota()
    if quota is not None:
        cpus = min(cpus, math.ceil(quota))
    return max(1, cpus) + 1


def pytest_configure(config):
    """Each pytest-xdist worker picks its UDP ports from its own slice of the range below the
    ephemeral ports (TANDEM_PORT_RANGE, sim_vehicle/links/ports.py; inherited by every SITL,
    onboard and gcs process it starts): two workers' runs starting at the same moment could
    otherwise pick the same port between its check and its bind ("Address already in use")."""
    import os
    worker, count = os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if worker is None or count is None or "TANDEM_PORT_RANGE" in os.environ:
        return
    from sim_vehicle.links.ports import LOWEST_PORT, ephemeral_low
    i, n = int(worker.removeprefix("gw")), int(count)
    width = (ephemeral_low() - LOWEST_PORT) // n
    os.environ["TANDEM_PORT_RANGE"] = f"{LOWEST_PORT + i * width}-{LOWEST_PORT + (i + 1) * width}"

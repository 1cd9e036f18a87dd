"""Interop tests: real MAVLink clients (MAVSDK, pymavlink, MAVProxy) against a real
`sim_vehicle run -n 1`.

`sitl` is module-scoped: each test module gets its own launcher (vehicle on the ground,
disarmed, fresh parameters), on its own random free UDP ports, and the launcher and every
child it started are stopped by pid at the end (SIGTERM, then SIGKILL if still alive).
The vehicle runs lock-step at 4x wall time (tests/support/sitl_run.py, SPEEDUP_4X).
"""

from __future__ import annotations

import pytest

from tests.support.sitl_run import SPEEDUP_4X, start_sitl, stop_sitl


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = start_sitl(tmp_path_factory.mktemp("sitl"), 1, *SPEEDUP_4X)
    try:
        yield s
    finally:
        stop_sitl(s)

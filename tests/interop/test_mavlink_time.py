"""The vehicle's time as ground stations read it, with pymavlink on a real `sim_vehicle run`
(docs/mavlink.md, "Time"): the QGroundControl-style connection probe (a heartbeat, then
SYSTEM_TIME), `time_boot_ms` on the vehicle's clock at 1x and at `--speedup 4`, TIMESYNC on
the same clock, MAVProxy's `takeoff 2` (param7 = 2 m AMSL, below home) flown as PX4 flies it
(behaviour, not pacing: on the 4x vehicle), and the ground-station failsafe at `--speedup 4`:
silent with a live 1 Hz ground station, on time once it stops.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from onboard.links.mavlink.params import tandem_parameters
from tests.support.sitl_run import sitl as sitl_run

pytestmark = pytest.mark.processes

GCS_SYSID, GCS_COMPID = 245, 190


def _connect(sitl):
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}", source_system=GCS_SYSID,
                                   source_component=GCS_COMPID, dialect="common")
    hb = c.wait_heartbeat(timeout=10)
    assert hb is not None, sitl.logs()
    c.target_system, c.target_component = hb.get_srcSystem(), hb.get_srcComponent()
    return c


def _gcs_heartbeat(c) -> None:
    c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def _until(c, kind: str, timeout_s: float, cond=lambda m: True, heartbeat: bool = True):
    """The first `kind` message meeting `cond` within `timeout_s` of wall time (sending our
    ground-station heartbeat each second while waiting, unless told not to)."""
    deadline = time.monotonic() + timeout_s
    next_hb = 0.0
    while time.monotonic() < deadline:
        if heartbeat and time.monotonic() >= next_hb:
            _gcs_heartbeat(c)
            next_hb = time.monotonic() + 1.0
        m = c.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def _system_times(c, wall_s: float) -> list[tuple[float, int, int]]:
    """(wall time received, time_boot_ms, time_unix_usec) of every SYSTEM_TIME for `wall_s`."""
    out = []
    end = time.monotonic() + wall_s
    next_hb = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_hb:
            _gcs_heartbeat(c)
            next_hb = time.monotonic() + 1.0
        m = c.recv_match(type="SYSTEM_TIME", blocking=True, timeout=0.2)
        if m is not None:
            out.append((time.monotonic(), m.time_boot_ms, m.time_unix_usec))
    return out


def _rate(samples) -> float:
    """time_boot_ms seconds per wall second, fitted over the samples (least squares)."""
    import numpy as np
    wall = np.array([s[0] for s in samples])
    boot = np.array([s[1] for s in samples]) * 1e-3
    return float(np.polyfit(wall - wall[0], boot - boot[0], 1)[0])


def _paced_rate(samples, span_s: float = 1.0) -> float:
    """The rate the lock-step pacer holds: the median over every stretch of at least `span_s`
    of wall time. A paced run that fell behind (a busy host) runs unslept until it has caught
    up (ArduPilot's SIM_SPEEDUP sleep debt, sim_vehicle/flights/lockstep.py), so a fit over a
    few seconds that hold a catch-up reads above K; the stretches on schedule read K."""
    import statistics
    rates = []
    for i, (w0, b0, _) in enumerate(samples):
        for w1, b1, _ in samples[i + 1:]:
            if w1 - w0 >= span_s:
                rates.append((b1 - b0) * 1e-3 / (w1 - w0))
                break
    return statistics.median(rates)


def _in_mode(c, name: str, timeout_s: float) -> bool:
    """Whether the vehicle's heartbeat shows PX4 mode `name` within `timeout_s` (pymavlink's
    names: TAKEOFF, LOITER = Hold, ...)."""
    return _until(c, "HEARTBEAT", timeout_s, lambda m: m.get_srcSystem() == c.target_system
                  and mavutil.mode_string_v10(m) == name) is not None


def _skip_if_the_host_stalled(sitl) -> None:
    """Until `sim_vehicle run` runs lock-step (issue 12's core), its processes run on the wall
    clock, and on a host whose CPUs stand still for hundreds of ms at a time the vehicle loses
    its serial link (the HLP's command timeout, more so at --speedup 4): a failsafe that is not
    what these tests measure. Such a run is skipped, saying so, rather than failed."""
    logs = sitl.logs()
    if "vehicle link lost" in logs or "mocap lost" in logs:
        pytest.skip("the wall-clock SITL lost its vehicle link to a host stall (see issue 12)")


def _command(c, command: int, *params) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, command, 0, *p)


def _ack(c, command: int, timeout_s: float = 3.0):
    return _until(c, "COMMAND_ACK", timeout_s, lambda m: m.command == command)


@pytest.fixture(scope="module")
def run_1x(tmp_path_factory):
    with sitl_run(1, tmp=tmp_path_factory.mktemp("sitl1x")) as s:
        yield s


@pytest.fixture(scope="module")
def run_4x(tmp_path_factory):
    # the ground-station failsafe on: hold, then land (NAV_DLL_ACT = 1, where the vehicle has
    # the team-safety parameter that turns it off by default)
    on = ("--param", "NAV_DLL_ACT=1") if "NAV_DLL_ACT" in tandem_parameters() else ()
    with sitl_run(1, "--speedup", "4", *on, tmp=tmp_path_factory.mktemp("sitl4x")) as s:
        yield s


def test_connection_probe_finds_system_time_on_the_vehicle_clock(run_1x):
    c = _connect(run_1x)
    try:
        st = c.recv_match(type="SYSTEM_TIME", blocking=True, timeout=3)
        assert st is not None, "no SYSTEM_TIME within 3 s of the heartbeat (streamed at 1 Hz)"
        assert st.get_srcSystem() == run_1x.sysid and st.get_srcComponent() == 1
        att = c.recv_match(type="ATTITUDE", blocking=True, timeout=10)
        assert att is not None, run_1x.logs()
        # one clock: time_boot_ms of SYSTEM_TIME and of the other messages agree
        assert abs(att.time_boot_ms - st.time_boot_ms) < 1500, (att.time_boot_ms, st.time_boot_ms)
        # at 1x the vehicle's UTC is the host's (as PX4 SITL's), and it runs with time_boot_ms
        assert abs(st.time_unix_usec * 1e-6 - time.time()) < 5.0, st
        samples = _system_times(c, 6.0)
        assert len(samples) >= 5, samples
        rate = _rate(samples)
        print(f"\nSYSTEM_TIME at 1x: time_boot_ms runs {rate:.4f} x wall over {len(samples)} messages")
        assert rate == pytest.approx(1.0, rel=0.05), rate
        for (_, b0, u0), (_, b1, u1) in zip(samples, samples[1:]):
            assert b1 > b0 and abs((u1 - u0) * 1e-3 - (b1 - b0)) <= 1.0
    finally:
        c.close()


def test_timesync_answers_on_the_clock_of_time_boot_ms(run_1x):
    c = _connect(run_1x)
    try:
        ts1 = time.monotonic_ns()
        c.mav.timesync_send(0, ts1)
        reply = _until(c, "TIMESYNC", 3.0, lambda m: m.ts1 == ts1 and m.tc1 != 0)
        assert reply is not None, "no TIMESYNC answer"
        att = c.recv_match(type="ATTITUDE", blocking=True, timeout=10)
        assert att is not None, run_1x.logs()
        assert abs(reply.tc1 * 1e-6 - att.time_boot_ms) < 1500, (reply.tc1, att.time_boot_ms)
    finally:
        c.close()


def test_mavproxy_takeoff_2_flies_to_the_minimum_takeoff_altitude(run_4x):
    """MAVProxy's `takeoff 2` is COMMAND_LONG NAV_TAKEOFF with params 1–6 zero and param7 = 2
    (its mavproxy_cmdlong.cmd_takeoff); PX4 reads param7 as AMSL, far below a home at 488 m,
    so it takes off to home + MIS_TAKEOFF_ALT, saying "Using minimum takeoff altitude".
    (Behaviour, not pacing: flown on the 4x vehicle, which this client keeps alive with its
    1 Hz heartbeat while it waits.)"""
    c = _connect(run_4x)
    minimum = tandem_parameters().get("MIS_TAKEOFF_ALT")
    try:
        assert _until(c, "HOME_POSITION", 10.0) is not None
        _command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert _ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        _command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)
        ack = _ack(c, M.MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        text = _until(c, "STATUSTEXT", 3.0, lambda m: m.text.startswith("Using minimum takeoff altitude"))
        assert text is not None and f"{minimum:.2f}" in text.text
        assert text.severity == M.MAV_SEVERITY_CRITICAL
        if not (_in_mode(c, "TAKEOFF", 5.0) and _in_mode(c, "LOITER", 25.0)):
            _skip_if_the_host_stalled(run_4x)
            raise AssertionError(run_4x.logs())
        pos = _until(c, "GLOBAL_POSITION_INT", 3.0)
        assert abs(pos.relative_alt * 1e-3 - minimum) < 0.15, pos
        c.set_mode("LAND")
        landed = _until(c, "HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == c.target_system and
                        not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert landed is not None
    finally:
        c.close()


def test_time_boot_ms_runs_at_the_speedup(run_4x):
    c = _connect(run_4x)
    try:
        samples = _system_times(c, 6.0)
        assert len(samples) >= 18, samples          # 1 Hz of vehicle time = 4 a wall second
        rate, fitted = _paced_rate(samples), _rate(samples)
        print(f"\nSYSTEM_TIME at --speedup 4: time_boot_ms runs {rate:.4f} x wall on schedule "
              f"({fitted:.4f} x fitted over all {len(samples)} messages)")
        assert rate == pytest.approx(4.0, rel=0.05), (rate, fitted)
    finally:
        c.close()


def _set_param(c, name: str, value: float) -> float | None:
    c.mav.param_set_send(c.target_system, c.target_component, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    pv = _until(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    return None if pv is None else pv.param_value


# Shorter than the default 5 s: what is tested is the clock it is judged on, not its value. 3 s is
# still 3 beats of a 1 Hz ground station in wall time, but less than one gap between two beats in
# the 4x vehicle's time (4 s), so a timer judged on the vehicle's clock would fire while it beats.
LOSS_T_S = 3.0


def test_gcs_failsafe_at_speedup_4_silent_with_a_live_gcs_on_time_without(run_4x):
    """At --speedup 4 a 1 Hz ground-station heartbeat is 4 s of vehicle time apart: no hold
    while it beats; once it stops, the hold comes after COM_DL_LOSS_T of wall time."""
    c = _connect(run_4x)
    try:
        assert _set_param(c, "COM_DL_LOSS_T", LOSS_T_S) == LOSS_T_S
        assert _until(c, "HOME_POSITION", 10.0) is not None
        _command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert _ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        _command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        assert _ack(c, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
        if not (_in_mode(c, "TAKEOFF", 5.0) and _in_mode(c, "LOITER", 15.0)):
            _skip_if_the_host_stalled(run_4x)
            raise AssertionError(run_4x.logs())
        # twice COM_DL_LOSS_T of wall time (24 s of the vehicle's) with the ground station beating at 1 Hz
        lost = _until(c, "STATUSTEXT", 2 * LOSS_T_S, lambda m: "ground station lost" in m.text)
        assert lost is None, lost.text
        _skip_if_the_host_stalled(run_4x)          # no longer in the air: nothing to hold
        # then it stops: the hold comes after COM_DL_LOSS_T of wall time
        _gcs_heartbeat(c)
        t_last = time.monotonic()
        lost = _until(c, "STATUSTEXT", LOSS_T_S + 7.0, lambda m: "ground station lost" in m.text, heartbeat=False)
        if lost is None:
            _skip_if_the_host_stalled(run_4x)
        assert lost is not None, run_4x.logs()
        waited = time.monotonic() - t_last
        print(f"\n--speedup 4: ground station lost after {waited:.2f} s of wall time: {lost.text!r}")
        assert LOSS_T_S <= waited <= LOSS_T_S + 1.5, waited
        assert "holding" in lost.text
        c.set_mode("LAND")
        assert _until(c, "HEARTBEAT", 30.0, lambda m: m.get_srcSystem() == c.target_system and
                      not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    finally:
        c.close()

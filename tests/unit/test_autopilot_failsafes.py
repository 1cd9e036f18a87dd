"""Failsafe timings of MavlinkAutopilot on the in-process simulator, asserted both ways with
one control period (0.02 s) as the tolerance: the mode is sampled at every control step."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from onboard.guidance.paths import PATHS
from tests.support.inprocess_autopilot import Sim
from tests.support.speed_clock import Clock, max_speed
from onboard.links.mavlink.params import encode_int32
from tests.unit.test_autopilot import ACCEPTED, local_ned_sp, mode_cmd, set_param, stream

PERIOD = 0.02
EPS = 1e-6
MEASURED: dict[str, float] = {}       # printed with -s: the measured delays


def sample_modes(s: Sim, seconds: float, stop=None) -> list[tuple[float, Mode]]:
    """(t, mode) after every control step."""
    seen: list[tuple[float, Mode]] = []
    last_ctrl = [None]

    def rec(s):
        if s._next_ctrl != last_ctrl[0]:
            last_ctrl[0] = s._next_ctrl
            seen.append((s.t, s.core.mode))
        return stop is not None and stop(s)
    s.run(seconds, until=rec)
    return seen


def first(seen, mode: Mode) -> float | None:
    return next((t for t, m in seen if m is mode), None)


def enter_offboard(s: Sim) -> np.ndarray:
    s.fly_to_hold()
    p = s.position_m.copy()
    sp = local_ned_sp(s, n=p[0], e=-p[1], d=-p[2])
    stream(s, sp, 0.5)
    assert mode_cmd(s, 6)[0] == ACCEPTED and s.core.mode is Mode.OFFBOARD
    stream(s, sp, 1.0)
    return sp


def test_offboard_loss_holds_at_com_of_loss_t():
    s = Sim()
    sp = enter_offboard(s)
    s.send(sp)
    t_last = s.t
    seen = sample_modes(s, 1.5)
    t_hold = first(seen, Mode.HOLDING)
    assert t_hold is not None
    assert all(m is Mode.OFFBOARD for t, m in seen if t - t_last < 1.0 - EPS)
    assert 1.0 - EPS <= t_hold - t_last <= 1.0 + PERIOD + EPS, t_hold - t_last
    MEASURED["offboard loss → HOLDING"] = t_hold - t_last
    assert any("offboard set-points lost" in x for x in s.texts())
    # a different COM_OF_LOSS_T is honoured
    s.run(1.0)
    set_param(s, "COM_OF_LOSS_T", 0.5)
    stream(s, sp, 0.5)
    assert mode_cmd(s, 6)[0] == ACCEPTED
    stream(s, sp, 0.5)
    s.send(sp)
    t_last = s.t
    seen = sample_modes(s, 1.0)
    t_hold = first(seen, Mode.HOLDING)
    assert 0.5 - EPS <= t_hold - t_last <= 0.5 + PERIOD + EPS, t_hold - t_last


def silence_gcs(s: Sim) -> float:
    """Stop the ground station right after one of its heartbeats; the time of that one."""
    t0 = s.ap.gcs_heartbeat_wall_s
    assert s.run(1.5, until=lambda s: s.ap.gcs_heartbeat_wall_s != t0)
    s.gcs_heartbeat_s = None
    return s.ap.gcs_heartbeat_wall_s


def enable_gcs_failsafe(s: Sim, action: int = 1) -> None:
    """NAV_DLL_ACT (off by default, as PX4 and ArduPilot ship it): 1 = hold, then land."""
    pv, texts = set_param(s, "NAV_DLL_ACT", encode_int32(action), M.MAV_PARAM_TYPE_INT32)
    assert pv and pv[0].param_value == encode_int32(action), texts
    assert s.core.settings is not None and s.ap.params.get("NAV_DLL_ACT") == action


def test_gcs_heartbeat_loss_is_off_by_default():
    """PX4 ships NAV_DLL_ACT = 0 and ArduPilot FS_GCS_ENABLE = 0: a silent ground station
    (a CLI between two commands) changes nothing, with the hold / land timers as they are."""
    s = Sim()
    assert s.ap.params.get("NAV_DLL_ACT") == 0
    assert s.ap.params.get("COM_DL_LOSS_T") == 5.0 and s.ap.params.get("TDM_DL_LAND_T") == 15.0
    s.fly_to_hold()
    z = s.position_m[2]
    silence_gcs(s)
    seen = sample_modes(s, 20.0)
    assert all(m is Mode.HOLDING for _, m in seen)
    assert not any("ground station lost" in x for x in s.texts())
    assert abs(s.position_m[2] - z) < 0.05
    assert s.next_msg("HEARTBEAT").system_status == M.MAV_STATE_ACTIVE


def test_gcs_heartbeat_loss_holds_then_lands():
    s = Sim()
    enable_gcs_failsafe(s)
    s.fly_to_hold()
    assert s.ack(31010, list(PATHS).index("path1"))[0] == ACCEPTED      # 40 s: hold is visible
    s.run(1.0)
    t_last = silence_gcs(s)
    seen = sample_modes(s, 15.5)
    t_hold, t_land = first(seen, Mode.HOLDING), first(seen, Mode.LANDING)
    assert t_hold is not None and t_land is not None
    assert all(m is Mode.FLYING for t, m in seen if t - t_last < 5.0 - EPS)
    assert 5.0 - EPS <= t_hold - t_last <= 5.0 + PERIOD + EPS, t_hold - t_last
    assert all(m is Mode.HOLDING for t, m in seen if t_hold <= t < t_last + 15.0 - EPS)
    assert 15.0 - EPS <= t_land - t_last <= 15.0 + PERIOD + EPS, t_land - t_last
    MEASURED["GCS loss → HOLDING"] = t_hold - t_last
    MEASURED["GCS loss → LANDING"] = t_land - t_last
    texts = s.texts()
    assert any("ground station lost" in x and "holding" in x for x in texts)
    assert any("ground station lost" in x and "landing" in x for x in texts)
    assert s.next_msg("HEARTBEAT").system_status == M.MAV_STATE_CRITICAL
    # the ground station comes back: said so, status no longer critical
    s.gcs_heartbeat_s = 1.0
    s._next_hb = s.t
    s.run(0.1)
    assert any("heartbeat back" in x for x in s.texts())
    assert s.next_msg("HEARTBEAT").system_status == M.MAV_STATE_ACTIVE


def test_gcs_heartbeat_loss_disabled_with_minus_one():
    s = Sim()
    enable_gcs_failsafe(s)
    s.fly_to_hold()
    pv, texts = set_param(s, "COM_DL_LOSS_T", -1.0)
    assert pv[0].param_value == -1.0, texts
    pv, texts = set_param(s, "TDM_DL_LAND_T", -1.0)
    assert pv[0].param_value == -1.0, texts
    assert s.ack(31010, list(PATHS).index("path1"))[0] == ACCEPTED
    s.run(0.5)
    silence_gcs(s)
    seen = sample_modes(s, 20.0)
    assert all(m is Mode.FLYING for _, m in seen)
    assert not any("ground station lost" in x for x in s.texts())


@pytest.mark.parametrize("action, mode", [(2, Mode.RETURNING), (3, Mode.LANDING)])
def test_gcs_heartbeat_loss_return_or_land_at_com_dl_loss_t(action, mode):
    s = Sim()
    enable_gcs_failsafe(s, action)
    s.fly_to_hold()
    s.run(1.0)
    t_last = silence_gcs(s)
    seen = sample_modes(s, 5.5)
    t_act = first(seen, mode)
    assert t_act is not None, seen[-1]
    assert 5.0 - EPS <= t_act - t_last <= 5.0 + PERIOD + EPS, t_act - t_last
    assert any("ground station lost" in x for x in s.texts())


def test_gcs_loss_on_the_floor_does_nothing():
    s = Sim()
    enable_gcs_failsafe(s)
    s.run(1.5)
    silence_gcs(s)
    seen = sample_modes(s, 16.0)
    assert all(m is Mode.ON_GROUND for _, m in seen)


def test_mocap_loss_descends_after_the_timeout():
    s = Sim()
    s.fly_to_hold()
    deliveries = []
    real = s.node.receive_mocap

    def spy(datagram, t):
        deliveries.append(t)
        return real(datagram, t)
    s.node.receive_mocap = spy
    s.vicon.outage_s = (s.t + 0.3, 1e9)
    seen = sample_modes(s, 1.5)
    t_last = deliveries[-1]
    t_desc = first(seen, Mode.MOCAP_LOST_DESCENT)
    assert t_desc is not None
    timeout = s.core.settings.mocap_timeout_s
    assert timeout == pytest.approx(0.25)
    assert all(m is Mode.HOLDING for t, m in seen if t - t_last < timeout - EPS)
    assert timeout - EPS <= t_desc - t_last <= timeout + PERIOD + EPS, t_desc - t_last
    MEASURED["mocap loss → MOCAP_LOST_DESCENT"] = t_desc - t_last
    assert any("mocap lost" in x for x in s.texts())
    hb = s.next_msg("HEARTBEAT")
    assert hb.system_status == M.MAV_STATE_CRITICAL and hb.custom_mode == 100925440   # AUTO.LAND
    # the pilot cannot take it out of the failsafe; it comes down level and stops
    res, text = mode_cmd(s, 4, 3)
    assert res != ACCEPTED and text and s.core.mode is Mode.MOCAP_LOST_DESCENT
    assert s.run(8.0, until=lambda s: not s.core.armed)
    assert s.position_m[2] < 0.1


# -- wall-paced clients at a speed factor (liveness.py; docs/mavlink.md "Time") ---------------
# The Sim's wall clock as a function of its simulated clock: the ground station's heartbeats
# and the offboard stream are paced on it, as a real client's are. Per speed: the GCS
# heartbeat period, COM_DL_LOSS_T, TDM_DL_LAND_T and the live window (wall seconds), and
# COM_OF_LOSS_T with the offboard stream's length (wall seconds): shortened from the defaults
# (5 s, 15 s; 1 s) so that the tests do not fly hundreds of simulated seconds at "max".
SPEEDS = {"1x": [(10_000.0, 1.0)], "4x": [(10_000.0, 4.0)], "max": max_speed(10_000)}
GCS_AT = {"1x": (1.0, 2.0, 4.0, 8.0), "4x": (1.0, 2.0, 4.0, 8.0), "max": (0.1, 0.5, 1.0, 1.0)}
OF_AT = {"1x": (1.0, 3.0), "4x": (1.0, 3.0), "max": (0.3, 0.5)}


def sample_wall(s: Sim, seconds: float, stop=None) -> list[tuple[float, float, Mode, int]]:
    """(t, wall, mode, ground-station failsafe stage) after every control step."""
    seen: list = []
    last_ctrl = [None]

    def rec(s):
        if s._next_ctrl != last_ctrl[0]:
            last_ctrl[0] = s._next_ctrl
            seen.append((s.t, s.wall, s.core.mode, s.ap._gcs_stage))
        return stop is not None and stop(s)
    s.run(seconds, until=rec)
    return seen


def at_speed(speed: str) -> tuple[Sim, Clock]:
    s = Sim()
    if "NAV_DLL_ACT" in s.ap.params:           # team safety: off by default; 1 = hold, then land
        s.ap.params.set("NAV_DLL_ACT", 1)
    clock = Clock(SPEEDS[speed])
    s.wall_of = clock.wall
    return s, clock


def stream_wall(s: Sim, msg, wall_seconds: float, rate_hz: float = 20.0) -> None:
    """Send `msg` at `rate_hz` of wall time (MAVSDK's offboard stream), for `wall_seconds`."""
    end = s.wall + wall_seconds
    while s.wall < end:
        s.send(msg)
        due = s.wall + 1.0 / rate_hz
        s.run(1e9, until=lambda s: s.wall >= due)


@pytest.mark.parametrize("speed", list(SPEEDS))
def test_gcs_loss_at_a_speed_factor_judged_on_wall_time(speed):
    """A live ground station is never lost, however far apart its heartbeats are in vehicle
    time (at "max" 2–10 s for a 0.1 s heartbeat, against a 0.5 s timeout); one that stops is
    lost after COM_DL_LOSS_T and TDM_DL_LAND_T of wall time, within one control period."""
    s, clock = at_speed(speed)
    period, hold_s, land_s, live_s = GCS_AT[speed]
    s.gcs_heartbeat_s = period
    s.fly_to_hold()
    for name, value in (("COM_DL_LOSS_T", hold_s), ("TDM_DL_LAND_T", land_s)):
        assert set_param(s, name, value)[0][0].param_value == pytest.approx(value)
    live = sample_wall(s, 1e6, stop=lambda s, end=s.wall + live_s: s.wall >= end)
    assert all(stage == 0 and m is Mode.HOLDING for _, _, m, stage in live), live[-1]
    assert not any("ground station lost" in x for x in s.texts())
    assert s.run(1e6, until=lambda s: s.ap.gcs_heartbeat_wall_s is not None
                 and s.wall - s.ap.gcs_heartbeat_wall_s < 1e-9)
    s.gcs_heartbeat_s = None
    last_wall = s.ap.gcs_heartbeat_wall_s
    seen = sample_wall(s, 1e6, stop=lambda s: s.core.mode is Mode.LANDING)
    held = next((wall for t, wall, m, stage in seen if stage >= 1), None)
    landed = next((wall for t, wall, m, stage in seen if m is Mode.LANDING), None)
    assert held is not None and landed is not None
    tick_wall = PERIOD / min(clock.factors) + EPS
    assert hold_s < held - last_wall <= hold_s + tick_wall, held - last_wall
    assert land_s < landed - last_wall <= land_s + tick_wall, landed - last_wall
    MEASURED[f"GCS loss → hold, {speed}, wall s"] = held - last_wall
    assert any("ground station lost" in x and "holding" in x for x in s.texts())


@pytest.mark.parametrize("speed", list(SPEEDS))
def test_offboard_loss_at_a_speed_factor_judged_on_wall_time(speed):
    """MAVSDK's 20 Hz set-point stream paced on the wall: OFFBOARD is entered and kept at any
    speed (at "max" the set-points are 1–5 s of vehicle time apart, against COM_OF_LOSS_T =
    0.3 s), and a stream that stops holds after COM_OF_LOSS_T of wall time."""
    s, clock = at_speed(speed)
    loss_s, stream_s = OF_AT[speed]
    s.fly_to_hold()
    assert set_param(s, "COM_OF_LOSS_T", loss_s)[0][0].param_value == pytest.approx(loss_s)
    p = s.position_m.copy()
    sp = local_ned_sp(s, n=p[0], e=-p[1], d=-p[2])
    stream_wall(s, sp, 0.3)
    assert mode_cmd(s, 6)[0] == ACCEPTED and s.core.mode is Mode.OFFBOARD
    t0 = s.t
    stream_wall(s, sp, stream_s)
    assert s.core.mode is Mode.OFFBOARD, (s.core.mode, s.texts()[-3:])
    assert s.t - t0 > 0.9 * stream_s * min(clock.factors)
    s.send(sp)
    last_wall = s.wall
    seen = sample_wall(s, 1e6, stop=lambda s: s.core.mode is Mode.HOLDING)
    held = next(wall for t, wall, m, _ in seen if m is Mode.HOLDING)
    # the core steps before the driver's next wall reading reaches the autopilot: up to two
    # control periods of wall time
    assert loss_s < held - last_wall <= loss_s + 2 * PERIOD / min(clock.factors) + EPS, held - last_wall
    MEASURED[f"offboard loss → hold, {speed}, wall s"] = held - last_wall
    assert any("offboard set-points lost" in x for x in s.texts())


@pytest.mark.parametrize("pause_s", [3.0, 20.0])
def test_a_paused_lock_step_run_trips_no_failsafe(pause_s):
    """The run stands still (a stopped process, a stalled host) while the ground station and
    the offboard client send on; afterwards the control steps come before what waited in the
    socket is read. Judged on the wall clock alone, 20 s would be a ground-station loss
    (hold at 5 s, land at 15 s) and both an offboard loss."""
    s = Sim()
    if "NAV_DLL_ACT" in s.ap.params:           # team safety: off by default; 1 = hold, then land
        s.ap.params.set("NAV_DLL_ACT", 1)
    s.fly_to_hold()
    p = s.position_m.copy()
    sp = local_ned_sp(s, n=p[0], e=-p[1], d=-p[2])
    stream(s, sp, 0.5)
    assert mode_cmd(s, 6)[0] == ACCEPTED
    stream(s, sp, 1.0)
    t_pause = s.t + 0.01
    clock = Clock([(t_pause, 1.0), (pause_s, 0), (1e4, 1.0)])
    s.wall_of = clock.wall
    s.gcs_heartbeat_s = None                   # nothing read during the first steps after it
    s.send(sp)
    seen = sample_wall(s, 0.1)
    assert any(wall - t > pause_s - EPS for t, wall, _, _ in seen)          # the pause happened
    assert all(m is Mode.OFFBOARD and stage == 0 for _, _, m, stage in seen), seen
    s.gcs_heartbeat_s = 1.0
    s._next_hb = s.wall
    stream(s, sp, 2.0)
    assert s.core.mode is Mode.OFFBOARD
    assert not any("lost" in x for x in s.texts()), s.texts()


def test_report_measured_timings():
    print("\nmeasured failsafe delays:", {k: round(v, 4) for k, v in MEASURED.items()})

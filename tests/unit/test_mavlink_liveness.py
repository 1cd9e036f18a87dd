"""The silence rule of wall-paced peers (onboard/links/mavlink/liveness.py), on its own: a
client sending on the wall clock, a vehicle ticking at 50 Hz on its control clock, the two
related by a speed factor of 1, 4, or "max" (20–100x, varying), or by a pause."""

from __future__ import annotations

import math

import pytest

from onboard.links.mavlink.liveness import PeerSilence
from tests.support.speed_clock import Clock, max_speed

PERIOD_S = 0.02            # the vehicle's control period (control clock)


def fly(clock: Clock, timeout_s: float, send_period_wall_s: float, stop_wall_s: float = math.inf,
        read_before_tick: bool = True):
    """Tick at every control period; the client sends every `send_period_wall_s` of wall time
    until `stop_wall_s`; what it sent is read at the next control instant (before or after
    that instant's failsafe check). Returns (control time, wall time) of the first loss, the
    last message heard (t, wall), or None."""
    peer = PeerSilence()
    next_send = 0.0
    pending = False
    n = int(round(clock.end_s / PERIOD_S))
    for k in range(n + 1):
        t = k * PERIOD_S
        wall = clock.wall(t)
        while next_send <= wall and next_send <= stop_wall_s:
            pending = True                            # sent; sits in the socket until read
            next_send += send_period_wall_s
        if pending and read_before_tick:
            peer.hear(t, wall)
            pending = False
        if peer.heard and peer.silence_s(t, wall) > timeout_s:
            return (t, wall), (peer.heard_t_s, peer.heard_wall_s)
        if pending:
            peer.hear(t, wall)
            pending = False
    return None


SPEEDS = {"1x": [(120.0, 1.0)], "4x": [(480.0, 4.0)], "max": max_speed(1500.0)}


@pytest.mark.parametrize("speed", list(SPEEDS))
@pytest.mark.parametrize("timeout_s, period_s", [(5.0, 1.0), (1.0, 0.05)])   # GCS 1 Hz; offboard 20 Hz
def test_a_live_client_is_never_lost(speed, timeout_s, period_s):
    assert fly(Clock(SPEEDS[speed]), timeout_s, period_s) is None


@pytest.mark.parametrize("speed", list(SPEEDS))
@pytest.mark.parametrize("timeout_s, period_s", [(5.0, 1.0), (1.0, 0.05)])
def test_a_client_that_goes_away_is_lost_after_the_timeout_of_wall_time(speed, timeout_s, period_s):
    clock = Clock(SPEEDS[speed])
    stop = 10.0                                       # wall seconds
    lost = fly(clock, timeout_s, period_s, stop_wall_s=stop)
    assert lost is not None
    (t, wall), (t_heard, wall_heard) = lost
    assert wall_heard <= stop + PERIOD_S / min(clock.factors) + 1e-9    # read at the next instant
    # at a speed-up >= 1 the wall silence is the lesser: lost after the timeout of wall time,
    # as PX4 gets by multiplying its timeouts by the speed factor; at most one control period
    # (of wall time) late
    factor = max(f for f in clock.factors if math.isfinite(f))
    assert timeout_s < wall - wall_heard <= timeout_s + PERIOD_S / min(clock.factors) + 1e-9
    assert t - t_heard >= (wall - wall_heard) * min(clock.factors) - 1e-9
    assert t - t_heard <= (timeout_s + PERIOD_S) * factor + PERIOD_S


@pytest.mark.parametrize("read_before_tick", [True, False])
@pytest.mark.parametrize("pause_s", [0.5, 3.0, 10.0, 60.0])
def test_a_pause_of_the_run_is_no_silence(pause_s, read_before_tick):
    """A lock-step run stands still (a stopped process, a stalled host) while the client
    sends on: nothing is lost, whichever comes first after the pause, the failsafe check or
    reading what waited in the socket. Judged on the wall clock alone a 10 s pause would be
    10 s of silence."""
    for base in (1.0, 4.0, 50.0):
        clock = Clock([(20.0, base), (pause_s, 0), (20.0, base)])
        for timeout_s, period_s in [(5.0, 1.0), (1.0, 0.05)]:
            assert fly(clock, timeout_s, period_s, read_before_tick=read_before_tick) is None


def test_a_slow_vehicle_loses_a_silent_client_after_the_timeout_of_its_own_time():
    """The vehicle's clock slower than the wall (a loaded host at 1x): the control-clock
    silence is the lesser, so the vehicle lives through the whole timeout before it acts."""
    clock = Clock([(60.0, 0.25)])
    (t, wall), (t_heard, wall_heard) = fly(clock, 5.0, 1.0, stop_wall_s=40.0)
    assert 5.0 < t - t_heard <= 5.0 + PERIOD_S + 1e-9
    assert wall - wall_heard > 5.0


def test_between_readings_the_control_clock_carries_the_silence_on():
    peer = PeerSilence()
    assert peer.silence_s(3.0) == math.inf and not peer.heard
    peer.hear(10.0, 100.0)
    peer.now(10.02, 100.005)                          # 4x: the latest pair of readings
    # a control step at 10.04, before the driver's next wall reading: the silence at the last
    # readings (0.005 s) + the control time since (0.02 s) at the last interval's rate (1/4)
    assert peer.silence_s(10.04) == pytest.approx(0.01)
    assert peer.silence_s(10.04, 100.01) == pytest.approx(0.01)
    # an older control instant changes nothing, a wall clock read backwards adds nothing
    assert peer.silence_s(9.0, 50.0) == pytest.approx(0.01)
    assert peer.silence_s(10.06, 99.0) == pytest.approx(0.01)
    assert peer.silence_s(10.08, 100.02) == pytest.approx(0.02)
    peer.hear(10.1, 100.03)
    assert peer.silence_s(10.1) == 0.0

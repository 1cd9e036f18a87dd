"""The bench check's hand-tilt sign test (onboard/bench.py's BenchCheck, no I/O) on synthetic
streams: an operator who does each tilt as prompted (the 25° motion of `serve --hand-tilt`,
0.3 s after the prompt), seen through an IMU at 100 Hz and a Vicon stream at 50 Hz, each with
its own delay — what a loaded host, or a real network and serial link, gives the check.
"""

from __future__ import annotations

import pytest

from onboard.bench import SIGN_STEPS, BenchCheck, BenchSettings
from onboard.links.asctec import protocol as hl
from onboard.links.vicon import ViconFrame, encode_frame, object_from_pose
from onboard.model import quaternion as quat
from sim_vehicle.flights.serve import hand_pose

REACTION_S = 0.3


def _imu_frame(t_s: float, script, hand_t_s: float, swap: bool) -> bytes:
    q, w = hand_pose(hand_t_s, script)
    roll, pitch, yaw = (float(a) for a in quat.to_euler(q))
    p, qq, r = (float(v) for v in w)
    if swap:                                   # the fault of `serve --fault swap-roll-pitch`
        roll, pitch, p, qq = pitch, roll, qq, p
    return hl.encode_imu(int(t_s * 1e6), 0.0, 0.0, 9.81, p, qq, r, roll, pitch, yaw,
                         0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _vicon_datagram(n: int, script, hand_t_s: float) -> bytes:
    q, _ = hand_pose(hand_t_s, script)
    return encode_frame(ViconFrame(n, (object_from_pose("hummingbird1", (0.0, 0.0, 0.0), q),)))


def _run(imu_delay_s: float, vicon_delay_s: float, moving_at_start: bool = False, swap: bool = False):
    """(the sign rows, the prompts) of a check whose IMU and Vicon pose reach it `imu_delay_s`
    and `vicon_delay_s` late; `moving_at_start`: the operator is still bringing the vehicle
    back from a roll when the check starts (the hand's last 1.5 s of a tilt)."""
    check = BenchCheck(BenchSettings(), mocap_object="hummingbird1")
    script = [(-1.5, 0)] if moving_at_start else []
    answered = 0
    names = [name for name, _, _ in SIGN_STEPS]
    ms, n = 0, 0
    while ms < 40_000 and not all(name in check.rows for name in names):
        t = ms * 1e-3
        if ms % 10 == 0 and t >= imu_delay_s:
            check.receive_vehicle(_imu_frame(t, script, t - imu_delay_s, swap), t)
        if ms % 20 == 0 and t >= vicon_delay_s:
            n += 1
            check.receive_mocap(_vicon_datagram(n, script, t - vicon_delay_s), t)
        if ms % 20 == 0:
            check.tick(t)
            for prompt in check.prompts[answered:]:
                for name, axis, _ in SIGN_STEPS:
                    if prompt.startswith(f"{name}:"):
                        script.append((t + REACTION_S, axis))
            answered = len(check.prompts)
        ms += 1
    return {name: check.rows.get(name) for name in names}, check.prompts


@pytest.mark.parametrize("imu_delay_s, vicon_delay_s", [(0.0, 0.0), (0.0, 0.15), (0.15, 0.0)])
def test_the_sign_test_passes_whatever_the_streams_delays(imu_delay_s, vicon_delay_s):
    # at the hand's 39 deg/s, 0.15 s apart is 6 deg between the two streams at any one
    # instant: beyond the 5 deg agreement, unless the check compares the held peaks
    rows, _ = _run(imu_delay_s, vicon_delay_s)
    assert all(r is not None and r.ok for r in rows.values()), rows
    for r in rows.values():
        assert "IMU" in r.detail and "Vicon +25.0 deg" in r.detail, r


def test_a_check_started_mid_motion_takes_its_zero_once_the_vehicle_is_still():
    # a zero taken at once would be the roll on its way back (up to 25 deg off level), and
    # every angle of the first step off by as much
    rows, prompts = _run(0.0, 0.05, moving_at_start=True)
    assert all(r is not None and r.ok for r in rows.values()), rows
    assert prompts[0] == "hold the vehicle still and level", prompts
    assert prompts[1].startswith("IMU roll sign: tilt the vehicle RIGHT side down"), prompts


def test_swapped_imu_axes_are_named_whatever_the_delay():
    rows, _ = _run(0.0, 0.15, swap=True)
    assert not rows["IMU roll sign"].ok and "IMU axes swapped (roll/pitch)" in rows["IMU roll sign"].detail
    assert not rows["IMU pitch sign"].ok and "IMU axes swapped (pitch/roll)" in rows["IMU pitch sign"].detail
    assert rows["IMU yaw sign"].ok, rows

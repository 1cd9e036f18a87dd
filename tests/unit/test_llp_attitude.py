"""The emulated LLP's own attitude controller (sim_vehicle/vehicle/firmware/llp.py; docs/control.md,
"Command modes"): what the attitude command mode hands the vehicle to. Its figures, flown on
the full plant (rotor lag K_m = 20 1/s included) through the real HLP codec path:

* roll/pitch: PD in angular-acceleration form, ω_n = 8 rad/s, ζ = 0.8 — a 10° step overshoots
  1.5 % in theory (exp(−ζπ/√(1−ζ²))) and settles to 2 % in 4/(ζω_n) ≈ 0.63 s; the rotor lag
  stretches that;
* yaw rate: P with 4 1/s — a first-order response, time constant 0.25 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.links.asctec import protocol as P
from onboard.model import quaternion as quat
from onboard.model.airframe import DEFAULT_AIRFRAME, load_airframe
from sim_vehicle.vehicle.firmware import FirmwareSettings
from sim_vehicle.vehicle.firmware.settings import LlpSettings, SensorSettings
from sim_vehicle.vehicle.plant import initial_state
from sim_vehicle.vehicle.hummingbird import SimulatedHummingbird


def fly_step(roll_deg=10.0, pitch_deg=0.0, yaw_rate=0.5, seconds=2.0):
    af = load_airframe(DEFAULT_AIRFRAME)
    x0 = initial_state(af, position_m=(0.0, 0.0, 5.0), quaternion=(1.0, 0.0, 0.0, 0.0), rotors="hover")
    v = SimulatedHummingbird(af, x0, firmware_settings=FirmwareSettings(sensors=SensorSettings.noiseless()),
                             ground_z_m=None)
    hover = af.mass_kg * af.gravity_m_s2
    log = []
    for k in range(0, int(seconds * 1000), 20):          # CONTROL_LL at 50 Hz, as the onboard sends it
        t = k / 1000
        on = t >= 0.5
        tilt = math.cos(math.radians(roll_deg)) * math.cos(math.radians(pitch_deg)) if on else 1.0
        v.receive(P.encode_uplink(P.ControlLL(roll_rad=math.radians(roll_deg) if on else 0.0,
                                              pitch_rad=math.radians(pitch_deg) if on else 0.0,
                                              yaw_rate_rad_s=yaw_rate if on else 0.0, thrust_n=hover / tilt)), t)
        for j in range(20):
            v.advance_to(t + (j + 1) / 1000)
            x = v.plant.x
            r, p, _ = quat.to_euler(x[6:10])
            log.append((t + (j + 1) / 1000 - 0.5, math.degrees(r), math.degrees(p), x[12]))
    a = np.array(log)
    return a[a[:, 0] >= 0.0]


def test_the_gains_are_the_documented_ones():
    s = LlpSettings()
    assert (s.attitude_natural_frequency_rad_s, s.attitude_damping, s.yaw_rate_gain_1_s) == (8.0, 0.8, 4.0)


def test_a_10_degree_roll_step_overshoots_little_and_settles_within_a_second():
    a = fly_step(yaw_rate=0.0)
    t, roll = a[:, 0], a[:, 1]
    overshoot = (roll.max() - 10.0) / 10.0
    assert 0.0 < overshoot < 0.04                         # theory 1.5 %, the rotor lag adds a little
    t90 = t[np.argmax(roll >= 9.0)]
    assert 0.2 < t90 < 0.45
    outside = np.where(np.abs(roll - 10.0) > 0.2)[0]
    assert t[outside[-1]] < 1.0                          # 2 % band: theory 0.63 s + rotor lag
    assert np.abs(a[:, 2]).max() < 0.5                   # no pitch coupling worth the name


def test_the_yaw_rate_loop_is_first_order_with_a_quarter_second():
    a = fly_step(roll_deg=0.0, yaw_rate=0.5)
    t, r = a[:, 0], a[:, 3]
    t63 = t[np.argmax(r >= 0.63 * 0.5)]
    assert 0.2 < t63 < 0.35                              # τ = 1/(4 1/s) = 0.25 s (+ rotor lag)
    assert r[-1] == pytest.approx(0.5, rel=0.02)


def test_pitch_has_the_same_figures_and_the_signs_of_the_body_frame():
    a = fly_step(roll_deg=0.0, pitch_deg=-8.0, yaw_rate=0.0)
    assert a[-1, 2] == pytest.approx(-8.0, abs=0.2)      # nose up (negative pitch) as commanded
    assert (a[:, 2].min() + 8.0) / -8.0 < 0.04

"""SimulatedHummingbird: plant + emulated firmware, end to end on the AscTec codec."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.links.asctec import protocol as P
from onboard.model import quaternion as quat
from onboard.model.airframe import load_airframe
from sim_vehicle.vehicle.firmware import LlpMode
from sim_vehicle.links.serial_link import LinkPair, LinkParams
from sim_vehicle.vehicle.plant import initial_state
from sim_vehicle.vehicle.hummingbird import SimulatedHummingbird


@pytest.fixture(scope="module")
def af():
    return load_airframe()


class Ground:
    """A minimal ground side: PD hover controller on the truth, sending thrust/torque."""

    def __init__(self, af, hb, z_ref=2.0):
        self.af, self.hb, self.z_ref = af, hb, z_ref
        self.parser = P.FrameParser("downlink")
        self.seq = 0

    def command(self, x):
        af = self.af
        ez, evz = self.z_ref - x[2], -x[5]
        thrust = af.mass_kg * (af.gravity_m_s2 + 4.0 * ez + 3.0 * evz)
        e = quat.to_euler(x[6:10])
        j = af.inertia_kg_m2
        tau = (-j[0] * (64 * e[0] + 13 * x[10]), -j[1] * (64 * e[1] + 13 * x[11]), -j[2] * (4 * e[2] + 4 * x[12]))
        self.seq += 1
        return P.ControlThrustTorque(self.seq & 0xFFFF, max(thrust, 0.0), tau)

    def fly(self, t_end, dt=0.01, send=True, log=None):
        hb = self.hb
        t = hb.t_s
        while t < t_end - 1e-9:
            if send:
                hb.receive(P.encode_uplink(self.command(hb.x)), t)
            t = round(t + dt, 6)
            for _, data in hb.advance_to(t):
                self.parser.feed(data)
            if log is not None:
                log.append((t, hb.x, hb.motors_on, hb.llp_mode, hb.on_ground))


def test_hover_then_command_loss_descends_level_at_1_m_s_and_stops_on_the_ground(af):
    x0 = initial_state(af, position_m=(0.0, 0.0, 2.0), rotors="hover")
    hb = SimulatedHummingbird(af, x0, seed=1)
    g = Ground(af, hb, z_ref=3.0)
    g.fly(3.0)                                   # climb to 3 m under ground control
    assert hb.hlp_in_control and hb.llp_mode == LlpMode.DIRECT
    assert hb.x[2] == pytest.approx(3.0, abs=0.2)
    log = []
    g.fly(10.0, send=False, log=log)             # commands stop at t = 3 s
    t = np.array([r[0] for r in log])
    xs = np.array([r[1] for r in log])
    modes = [r[3] for r in log]
    # emergency starts 300 ms after the last packet (sent at 2.99 s), not before
    first_emergency = t[[m == LlpMode.EMERGENCY for m in modes].index(True)]
    assert 3.29 < first_emergency <= 3.31
    # steady descent (well after the transient, before the ground): ≈ 1 m/s, level
    descending = (t > 4.3) & (xs[:, 2] > 0.3)
    vz = xs[descending, 5]
    assert descending.sum() > 50
    assert np.mean(vz) == pytest.approx(-1.0, abs=0.1)
    assert np.all(np.abs(vz + 1.0) < 0.25)
    tilt = [math.degrees(math.acos(min(1.0, 1 - 2 * (q[1] ** 2 + q[2] ** 2)))) for q in xs[t > 3.3, 6:10]]
    assert max(tilt) < 5.0
    assert np.max(np.abs(xs[t > 3.3, 0:2])) < 0.2        # no drift worth the name
    # touchdown, then motors off while resting
    assert hb.on_ground and not hb.motors_on and hb.llp_mode == LlpMode.OFF
    td_t, td_v = hb.plant.touchdowns[0]          # (a few mm-s re-contacts may follow)
    assert td_v == pytest.approx(-1.0, abs=0.25)
    off_t = t[[not r[2] for r in log].index(True)]
    assert td_t < off_t < td_t + 1.5
    assert hb.counters["command_timeouts"] == 1 and hb.counters["touchdowns"] == 1
    assert g.parser.frames_good > 0 and g.parser.bad_crc == 0


def test_ground_start_motor_start_take_off_through_a_link(af):
    x0 = initial_state(af, position_m=(0.0, 0.0, 0.0), rotors="off")
    hb = SimulatedHummingbird(af, x0, seed=2)
    assert not hb.motors_on and hb.on_ground
    link = LinkPair(LinkParams(latency_s=0.003, buffer_bytes=2048), seed=5)
    ground = P.FrameParser("downlink")
    g = Ground(af, hb, z_ref=1.0)
    t = 0.0
    link.uplink.write(P.encode_uplink(P.Motors(True), ack=True, flag=0x11), t)
    acks, statuses, imus = [], [], []
    while t < 4.0 - 1e-9:
        if t >= 1.0:                               # motors should be running by now
            link.uplink.write(P.encode_uplink(g.command(hb.x)), t)
        t = round(t + 0.01, 6)
        for t_arr, data in link.uplink.read_timed(t):
            hb.receive(data, t_arr)
        for t_emit, data in hb.advance_to(t):
            link.downlink.write(data, t_emit)
        for p in ground.feed(link.downlink.read(t)):
            (acks if isinstance(p, P.Ack) else statuses if isinstance(p, P.Status) else imus).append(p)
        if t == 1.0:
            assert hb.motors_on and hb.on_ground and hb.llp_mode == LlpMode.IDLE
    assert [a.flag for a in acks] == [0x11]
    assert hb.hlp_in_control and hb.x[2] == pytest.approx(1.0, abs=0.15)
    assert statuses[-1].motors == P.MotorState.RUNNING
    assert statuses[-1].control_source == P.ControlSource.THRUST_TORQUE
    assert len(imus) == pytest.approx(4.0 / 0.02, abs=3)
    assert imus[-1].height_m == pytest.approx(hb.x[2], abs=0.1)


def test_random_uplink_bytes_on_the_ground_never_spin_a_rotor(af):
    hb = SimulatedHummingbird(af, initial_state(af, rotors="off"), seed=3)
    rng = np.random.default_rng(99)
    data = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    t = 0.0
    peak = 0.0
    for i in range(0, len(data), 58):               # ≈ 5.8 kB/s, like a saturated link
        hb.receive(data[i:i + 58], t)
        t = round(t + 0.01, 6)
        hb.advance_to(t)
        peak = max(peak, float(np.max(hb.x[13:17])))
    assert peak == 0.0 and hb.counters["motor_starts"] == 0 and hb.on_ground


def test_advance_to_returns_timed_downlink_and_keeps_tick_time(af):
    hb = SimulatedHummingbird(af, initial_state(af, position_m=(0, 0, 1), rotors="hover"))
    out = hb.advance_to(0.1)
    assert [t for t, _ in out] == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08])
    assert hb.t_s == pytest.approx(0.1) and hb.plant.t_s == pytest.approx(0.1)
    assert hb.next_event_s() == pytest.approx(0.12)            # the next IMU frame

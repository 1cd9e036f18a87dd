"""One simulated Hummingbird, its OnboardNode and a MavlinkAutopilot in one process, on a
simulated clock: the autopilot's logic against the real plant, firmware and estimator,
fast. Messages go in and out as pymavlink objects, packed and parsed through real MAVLink
bytes so that what a test sends is what a client would send.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.cli import build_node
from onboard.links.mavlink.autopilot import MavlinkAutopilot
from onboard.links.mavlink import frames
from sim_vehicle.links.serial_link import LinkPair
from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.vehicle.world import link_params, make_vehicle, make_vicon, seeds, vehicle_setup

GCS_SYSID = 255


class Sim:
    def __init__(self, scenario: str = "sitl", sysid: int = 1, step_s: float = 0.002):
        sc = load_scenario(scenario)
        spec = sc.vehicles[0]
        cond = sc.condition("nominal")
        sd = seeds(sc, spec.id, None)
        self.vehicle = make_vehicle(vehicle_setup(sc, cond, spec), sd["firmware"])
        self.vicon = make_vicon(sc, spec, sd["vicon"])
        self.link = LinkPair(link_params(sc), seed=sd["link"])
        self.node = build_node(spec.id, spec.airframe_path, sc.path, spec.controller, spec.gains,
                               auto_start=False)
        self.core = self.node.core
        self.ap = MavlinkAutopilot(self.core, sysid=sysid)
        self.ap.add_link(0)
        self.t = 0.0
        self.step_s = step_s
        self.period = 1.0 / sc.control_rate_hz
        self._next_ctrl = 0.0
        self.gcs = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=190)
        self.rx = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
        self.received: list = []          # (t, msg) everything the autopilot sent
        self.gcs_heartbeat_s: float | None = 1.0   # period of our GCS heartbeat; None = silent
        self._next_hb = 0.0

    # -- the clock
    def run(self, seconds: float, until=None) -> bool:
        end = self.t + seconds
        while self.t < end - 1e-12:
            self._step()
            if until is not None and until(self):
                return True
        return until is None

    def _step(self) -> None:
        t = self.t = round(self.t + self.step_s, 9)
        for t_emit, data in self.vehicle.advance_to(t):
            self.link.downlink.write(data, t_emit)
        self.node.receive_vehicle(self.link.downlink.read(t), t)
        self.vehicle.receive(self.link.uplink.read(t), t)
        for t_deliver, datagram in self.vicon.sample(t, self.vehicle.plant.x_view):
            self.node.receive_mocap(datagram, t_deliver)
        if self.gcs_heartbeat_s is not None and t >= self._next_hb:
            self._next_hb = t + self.gcs_heartbeat_s
            self.send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                                         0, 0, 0, 3))
        if t >= self._next_ctrl - 1e-12:
            self._next_ctrl += self.period
            out = self.node.tick(t)
            if out:
                self.link.uplink.write(out, t)
            self._deliver(self.ap.tick(t, t))

    # -- MAVLink in and out
    def send(self, msg) -> list:
        """Pack with the GCS's identity, parse back, hand to the autopilot; returns the answers."""
        wire = msg.pack(self.gcs)
        parsed = self.rx.parse_buffer(wire)
        out = []
        for m in parsed or []:
            out += self.ap.handle(m, 0, self.t, self.t)
        self._deliver(out)
        return [m for _, m in out]

    def _deliver(self, pairs) -> None:
        for _, m in pairs:
            wire = m.pack(mavlink2.MAVLink(None, srcSystem=self.ap.sysid, srcComponent=1))
            for back in self.rx.parse_buffer(wire) or []:
                self.received.append((self.t, back))

    def command(self, command: int, *params, confirmation: int = 0) -> list:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(mavlink2.MAVLink_command_long_message(self.ap.sysid, 1, command, confirmation, *p))

    def ack(self, command: int, *params) -> tuple[int, str]:
        """(MAV_RESULT, the STATUSTEXT that came with it or '')."""
        out = self.command(command, *params)
        acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, out
        texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
        return acks[0].result, (texts[0] if texts else "")

    def last(self, kind: str):
        for _, m in reversed(self.received):
            if m.get_type() == kind:
                return m
        return None

    def texts(self) -> list[str]:
        return [m.text for _, m in self.received if m.get_type() == "STATUSTEXT"]

    # -- truth
    @property
    def position_m(self) -> np.ndarray:
        return np.array(self.vehicle.plant.x_view[0:3])

    def local_ned(self) -> np.ndarray:
        return frames.position_ned_m(self.position_m)

    # -- conveniences for the autopilot tests (tests/unit/test_autopilot*.py)
    def fly_to_hold(self, wait_s: float = 12.0) -> None:
        """Arm, take off to MIS_TAKEOFF_ALT and wait until HOLDING."""
        from onboard.flight import Mode
        self.run(1.0)
        assert self.ack(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == mavlink2.MAV_RESULT_ACCEPTED
        assert self.ack(mavlink2.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7)[0] == mavlink2.MAV_RESULT_ACCEPTED
        assert self.run(wait_s, until=lambda s: s.core.mode is Mode.HOLDING), self.core.mode
        self.run(1.0)

    def next_msg(self, kind: str, timeout_s: float = 3.0):
        """Run until the vehicle sends a new `kind` message; return it (None on time-out)."""
        n = len(self.received)
        found = []

        def seen(s):
            for _, m in s.received[n:]:
                if m.get_type() == kind:
                    found.append(m)
                    return True
            return False
        self.run(timeout_s, until=seen)
        return found[0] if found else None

    def upload_mission(self, items) -> int:
        """The mission protocol: MISSION_COUNT, answer each MISSION_REQUEST_INT with the
        MISSION_ITEM_INT of that seq; returns the MISSION_ACK type."""
        out = self.send(mavlink2.MAVLink_mission_count_message(self.ap.sysid, 1, len(items), 0))
        for _ in range(len(items) + 2):
            acks = [m for m in out if m.get_type() == "MISSION_ACK"]
            if acks:
                return acks[0].type
            reqs = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
            assert reqs, out
            out = self.send(items[reqs[0].seq])
        raise AssertionError("mission upload did not end")

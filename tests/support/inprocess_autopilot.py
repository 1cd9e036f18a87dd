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
from onboard.links.mavlink.endpoints import Endpoint
from onboard.links.mavlink.signing import signing_timestamp
from sim_vehicle.links.serial_link import LinkPair
from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.vehicle.world import link_params, make_vehicle, make_vicon, seeds, vehicle_setup

GCS_SYSID = 255


class InjectedEndpoint(Endpoint):
    """The autopilot's real Endpoint (parsing, signature checks, counters) with datagrams
    handed in by the test instead of a socket."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._pending: list[bytes] = []
        self.sent: list[bytes] = []

    def inject(self, datagram: bytes) -> None:
        self._pending.append(bytes(datagram))

    def fileno(self) -> int:
        return -1

    def _chunks(self):
        while self._pending:
            yield self._pending.pop(0), ("127.0.0.1", 14550)

    def _transmit(self, buf: bytes) -> int:
        self.sent.append(bytes(buf))
        return len(buf)

    def _end_of_chunk(self) -> None:
        if self.mav.buf_len() > 0:
            self.stats["rx_bad"] += 1
            self._reset_parser()


class Sim:
    def __init__(self, scenario: str = "sitl", sysid: int = 1, step_s: float = 0.002, signing_key=None,
                 signing_streams: dict | None = None, initial_timestamp: int | None = None):
        """`signing_key` (a SigningKey): the GCS link is signed — what the test sends goes
        through a real signed Endpoint, the GCS codec signs with the key (link id 0)."""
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
        self.ap.add_link(0, signed=signing_key is not None)
        self.endpoint = None
        if signing_key is not None:
            self.endpoint = InjectedEndpoint("inproc:gcs", 0, sysid=sysid, signing_key=signing_key,
                                             signing_streams=signing_streams,
                                             initial_timestamp=initial_timestamp)
        self.t = 0.0
        self.step_s = step_s
        self.period = 1.0 / sc.control_rate_hz
        self._next_ctrl = 0.0
        self.gcs = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=190)
        if signing_key is not None:
            sg = self.gcs.signing
            sg.secret_key, sg.sign_outgoing, sg.link_id = signing_key.secret(), True, 0
            sg.timestamp = signing_timestamp()
        self.rx = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
        self.received: list = []          # (t, msg) everything the autopilot sent
        self.gcs_heartbeat_s: float | None = 1.0   # period of our GCS heartbeat; None = silent
        self._next_hb = 0.0
        # The wall clock the driver reads, as a function of the simulated time (a lock-step
        # run at a speed factor, or paused): the ground station's heartbeats are paced on it.
        # None: the wall clock is the simulated clock (1x).
        self.wall_of = None

    @property
    def wall(self) -> float:
        return self.t if self.wall_of is None else float(self.wall_of(self.t))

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
        wall = self.wall
        if self.gcs_heartbeat_s is not None and wall >= self._next_hb:
            # one per step at most: what a client sent while the simulation stood still waits
            # in the socket and is read at the next instant
            self._next_hb = wall + self.gcs_heartbeat_s
            self.send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                                         0, 0, 0, 3))
        if t >= self._next_ctrl - 1e-12:
            self._next_ctrl += self.period
            out = self.node.tick(t)
            if out:
                self.link.uplink.write(out, t)
            self._deliver(self.ap.tick(t, self.wall))

    # -- MAVLink in and out
    def send(self, msg) -> list:
        """Pack with the GCS's identity, parse back, hand to the autopilot; returns the answers."""
        return self.send_wire(msg.pack(self.gcs))

    def send_wire(self, wire: bytes) -> list:
        """Raw bytes from the GCS side (a forged or replayed packet) to the autopilot."""
        out = []
        if self.endpoint is not None:
            self.endpoint.inject(wire)
            for m in self.endpoint.read():
                out += self.ap.handle(m, 0, self.t, self.wall)
            out += self.ap.signing_refused(0, self.endpoint.take_refused(), self.t)
        else:
            for m in self.rx.parse_buffer(wire) or []:
                out += self.ap.handle(m, 0, self.t, self.wall)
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

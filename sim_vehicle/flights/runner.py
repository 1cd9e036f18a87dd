"""In-process flights: the real plant, firmware, codecs and onboard node on a simulated clock.

Everything a `--processes` flight runs is here too — the same `SimulatedHummingbird`, the
same byte-level link emulation (57600 baud, latency, loss), the same Vicon encoder, the
same `OnboardNode` — joined by in-memory pipes instead of a pseudo-terminal and UDP, and
driven by an event loop that jumps from one instant something happens to the next
(firmware events, link deliveries, Vicon frames, control ticks). Deterministic for a seed,
as fast as the machine allows.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from onboard.cli import build_node
from onboard.flight import Mode
from onboard.model import quaternion as quat
from sim_vehicle.experiments import metrics
from sim_vehicle.links.serial_link import LinkPair
from sim_vehicle.experiments.metrics import FlightRecord, FlightRecordBuilder
from sim_vehicle.experiments.scenario import Scenario
from sim_vehicle.vehicle.world import link_params, make_vehicle, make_vicon, seeds, vehicle_setup

START_TIMEOUT_S = 10.0     # the onboard node must be flying its path by then
RECORDED_MODES = (Mode.FLYING, Mode.FOLLOWING, Mode.HOLDING)


class FlightError(RuntimeError):
    """A flight could not be run to the end; carries the reason."""


@dataclasses.dataclass
class VehicleResult:
    vehicle_id: int
    record: FlightRecord
    link: dict
    events: list
    path_t0_s: float
    deadline_misses: int = 0
    role: str | None = None                  # "leader" / "follower" in a formation
    formation: dict | None = None            # a follower's formation figures (sim_vehicle/flights/team.py)
    control_step_ms: dict | None = None      # --processes: compute time per control step (onboard summary)
    late_ticks_s: list | None = None         # --processes: (due, ran, cpu) of each missed deadline
    deadline_misses_host_stall: int | None = None   # of those, how many a stall of the host accounts for
    path_t0_wall_s: float | None = None      # --processes: the path's t = 0 on the wall clock
    onboard_scheduling: str | None = None    # --processes: "SCHED_FIFO 10" or "normal"

    @property
    def shared_t0_s(self) -> float:
        """The path's t = 0 on a clock every vehicle of the flight shares, to set records side by
        side: the simulated clock in process; with processes the wall clock (path_t0_s is on
        each vehicle's own plant clock there, which starts at its first uplink byte)."""
        return self.path_t0_s if self.path_t0_wall_s is None else self.path_t0_wall_s


@dataclasses.dataclass
class FlightResult:
    scenario: Scenario
    condition: str
    vehicles: list[VehicleResult]
    wall_s: float
    mode: str                # "in-process" or "processes"
    host_stalls: dict | None = None          # --processes: the stall probe's summary (sim_vehicle/flights/stall_probe.py)
    clock: dict | None = None                # --processes on the lock-step clock: its figures (flights/lockstep.py)

    def attribute_deadline_misses(self, probe: dict | None) -> None:
        """Set each vehicle's deadline_misses_host_stall and host_stalls from the probe's JSON."""
        from sim_vehicle.flights import stall_probe
        self.host_stalls = stall_probe.summary(probe)
        if probe is None:
            return
        period_s = 1.0 / self.scenario.control_rate_hz
        for v in self.vehicles:
            if v.late_ticks_s is not None:
                v.deadline_misses_host_stall = stall_probe.explained_by_stalls(v.late_ticks_s, probe, period_s)

    def to_json(self) -> dict:
        sc = self.scenario
        v0 = self.vehicles[0]
        out = {
            "scenario": sc.name,
            "condition": self.condition,
            "controller": sc.controller,
            "gains": sc.gains,
            "duration_s": sc.duration_s,
            "capture_s": sc.capture_s,
            "caught_s": metrics.caught_time_s(v0.record, sc.kind),
            "wall_s": self.wall_s,
            "realtime_factor": sc.duration_s / self.wall_s if self.wall_s > 0 else float("inf"),
            "vehicles": {},
            "run": self.mode,
            "command_mode": sc.command_mode,
        }
        if sc.iterations is not None:
            out["iterations"] = sc.iterations
        cond = sc.condition(self.condition)
        for v in self.vehicles:
            spec = next(s for s in sc.vehicles if s.id == v.vehicle_id)
            entry = {"role": v.role or ("single" if len(self.vehicles) == 1 else "vehicle"),
                     "controller": spec.controller, "gains": spec.gains,
                     "command_mode": sc.command_mode_for(spec)}
            if v.formation is not None:
                entry["formation"] = v.formation
            entry.update(metrics.summary(v.record, sc.capture_s, yaw=metrics.is_euler_form(spec.controller)))
            entry["link"] = {k: v.link[k] for k in ("frames_sent", "frames_bad", "command_timeouts")}
            entry["caught_s"] = metrics.caught_time_s(v.record, sc.kind)
            if cond.force_pulses and sc.kind == "path" and cond.acts_on(v.vehicle_id):
                # Pulses are timed on the plant's clock; the record on the path's.
                pulses = [dataclasses.replace(p, start_s=p.start_s - v.path_t0_s) for p in cond.force_pulses]
                entry["disturbance_recovery"] = metrics.disturbance_recovery(v.record, pulses)
            entry["deadline_misses"] = v.deadline_misses
            if v.deadline_misses_host_stall is not None:
                entry["deadline_misses_host_stall"] = v.deadline_misses_host_stall
            if v.onboard_scheduling is not None:
                entry["onboard_scheduling"] = v.onboard_scheduling
            if v.control_step_ms is not None:
                entry["control_step_ms"] = v.control_step_ms
            entry["events"] = [f"{e.t_s:.3f} {e.severity}: {e.text}" for e in v.events]
            out["vehicles"][str(v.vehicle_id)] = entry
        if self.host_stalls is not None:
            out["host_stalls"] = self.host_stalls
        if self.clock is not None:
            out.update(self.clock)
        elif self.mode == "processes":
            out["clock"] = "wall"
            out["speedup_requested"] = 1.0
        return out


def reference_position(scenario: Scenario, ref) -> np.ndarray:
    """Attitude runs do not control position: their x, y, z errors are the drift from the
    start point (docs/results.md)."""
    if scenario.kind == "attitude":
        return np.asarray(scenario.vehicles[0].position_m, dtype=float)
    return ref.position_m


def reference_quaternion(scenario: Scenario, ref) -> np.ndarray:
    """What the attitude errors are measured against (sim_vehicle/experiments/metrics.py)."""
    if scenario.kind == "attitude":
        return np.asarray(ref.quaternion, dtype=float)
    return quat.from_euler(0.0, 0.0, ref.yaw_rad)


def _pop_due(q: collections.deque, t: float) -> float:
    """Drop the chunks complete by t from a pipe's queue; the next one's completion time."""
    while q and q[0] <= t + 1e-12:
        q.popleft()
    return q[0] if q else math.inf


class VehicleSide:
    """The vehicle side of one vehicle's flight: plant and firmware, both directions of the
    serial link (BytePipes) and the Vicon emulator — what `sim_vehicle serve` runs. Its
    instants are the firmware's events, the link deliveries, the Vicon frames and the onboard
    node's control ticks; `step(t, tick_due, ...)` does everything due at t, in this order:
    vehicle advance, downlink chunks to the node, uplink chunks to the vehicle, Vicon datagrams
    to the node. The two deliveries to the node are the only outputs (`deliver_vehicle(data,
    t)`, `deliver_mocap(datagram, t)`): the in-process runner calls the node's inputs with
    them, a lock-step `serve` writes them to the pty and the UDP socket and reports (t, length)
    of each (sim_vehicle/flights/lockstep.py), so both give the node the same calls.

    Bytes are handed over in whole chunks (`BytePipe.read_chunks`): one written frame arrives
    at once, as an XBee and a USB-serial adapter hand them to the host — the parser acts only
    on whole frames, so a frame's stamp is its last byte's arrival either way.
    """

    def __init__(self, scenario: Scenario, cond, spec, seed: int | None):
        setup = vehicle_setup(scenario, cond, spec)
        sd = seeds(scenario, spec.id, seed)
        self.vehicle = make_vehicle(setup, sd["firmware"])
        self.vicon = make_vicon(scenario, spec, sd["vicon"])
        self.link = LinkPair(link_params(scenario), seed=sd["link"])
        self.x_view = self.vehicle.plant.x_view
        # Completion times of the chunks in the two pipes, in write order, which is their time
        # order (a pipe sends its bytes one after another): a deque, not a heap.
        self.up_q: collections.deque[float] = collections.deque()
        self.down_q: collections.deque[float] = collections.deque()
        self.up_due = self.down_due = math.inf  # the first of each queue
        # The next instant of the firmware and of the Vicon emulator, and `next_s`, the first of
        # all four (the side's next instant): only step and uplink change them, and they are
        # asked at every instant.
        self.fw_s = self.vehicle.next_s
        self.vicon_s = self.vicon.next_event_s()
        self.next_s = self.fw_s if self.fw_s < self.vicon_s else self.vicon_s

    def step(self, t: float, tick_due: bool, deliver_vehicle, deliver_mocap) -> None:
        """Everything due at t (a control tick's instant when tick_due)."""
        self._run(t, -math.inf, tick_due, deliver_vehicle, deliver_mocap)

    def _run(self, t: float, t_limit: float, tick_due: bool, deliver_vehicle, deliver_mocap) -> float:
        """The instant t, then each next one before t_limit (none when t_limit <= t); returns the
        last instant run. The side's next instants are locals meanwhile, written back at the end:
        only a run and uplink change them, and uplink comes between runs (after a tick; the
        deliveries do not write to the uplink)."""
        vehicle, vicon, x_view = self.vehicle, self.vicon, self.x_view
        uplink, downlink = self.link.uplink, self.link.downlink
        up_q, down_q, pop_due = self.up_q, self.down_q, _pop_due
        fw_s, vicon_s, up_due, down_due = self.fw_s, self.vicon_s, self.up_due, self.down_due
        while True:
            vicon_due = t >= vicon_s
            moved = tick_due or vicon_due or t >= fw_s or t >= up_due
            if moved:
                emitted = vehicle.advance_to(t)
                if emitted:
                    for t_emit, data in emitted:
                        downlink.write(data, t_emit)
                        down_q.append(downlink.last_arrival_s)
                    down_due = down_q[0]
            if t >= down_due:
                down_due = pop_due(down_q, t)
                data = downlink.read_chunks(t)
                if data:
                    deliver_vehicle(data, t)
            if t >= up_due:
                up_due = pop_due(up_q, t)
                vehicle.receive(uplink.read_chunks(t), t)
            if moved:
                fw_s = vehicle.next_s
            if vicon_due:
                for t_deliver, datagram in vicon.sample(t, x_view):
                    deliver_mocap(datagram, t_deliver)
                vicon_s = vicon.next_s
            n = fw_s
            if vicon_s < n:        # comparisons, not min() (its call and tuple cost more)
                n = vicon_s
            if up_due < n:
                n = up_due
            if down_due < n:
                n = down_due
            t_next = n if n > t else t      # never before the last instant run (the loops' max)
            if t_next >= t_limit:
                break
            t = t_next
            tick_due = False
        self.fw_s, self.vicon_s, self.up_due, self.down_due, self.next_s = fw_s, vicon_s, up_due, down_due, n
        return t

    def uplink(self, data: bytes, t: float) -> None:
        """What the node wrote at its control tick t."""
        if data:
            uplink = self.link.uplink
            uplink.write(data, t)
            self.up_q.append(uplink.last_arrival_s)
            self.up_due = self.up_q[0]
            if self.up_due < self.next_s:
                self.next_s = self.up_due

    def run_before(self, t: float, t_limit: float, deliver_vehicle, deliver_mocap) -> float | None:
        """Every instant after `t` (the last one run) and before `t_limit`, with no control tick
        among them (the caller's limit is at most a hair before the node's next tick); returns
        the last instant run (None: none)."""
        n = self.next_s
        if n > t:               # never before the last instant run (the loops' max)
            t = n
        if t >= t_limit:
            return None
        return self._run(t, t_limit, False, deliver_vehicle, deliver_mocap)

    def step_until(self, t_from: float, t_tick: float, deliver_vehicle, deliver_mocap) -> float:
        """Every instant from `t_from` (the last one run) up to and including the node's next
        control tick `t_tick`, exactly as the in-process loop visits them; returns the instant
        the tick runs at (the loop's tolerance can make it a hair before `t_tick`)."""
        # the last instant before the tick (the in-process loop's end rule)
        self.t_before_tick = self.run_before(t_from, t_tick - 1e-12, deliver_vehicle, deliver_mocap)
        t = t_from if self.t_before_tick is None else self.t_before_tick
        t = max(t, min(self.next_s, t_tick))
        self.step(t, True, deliver_vehicle, deliver_mocap)
        return t


class VehicleSim:
    """One vehicle of an in-process flight: its vehicle side (plant, firmware, serial-link
    emulation, Vicon emulator: VehicleSide) and onboard node, joined by direct calls and
    serviced only at its own instants (firmware events, link deliveries, Vicon frames,
    control ticks). `next_event_s()` says when it next has something to do; `step(t)` does
    everything due at t. A team flight interleaves several; a vehicle flying alone runs the
    instants between two ticks in one `run_side` call.
    """

    def __init__(self, scenario: Scenario, cond, spec, seed: int | None, team=None, follower=None):
        self.scenario, self.spec = scenario, spec
        self.side = VehicleSide(scenario, cond, spec, seed)
        self.vehicle, self.vicon, self.link = self.side.vehicle, self.side.vicon, self.side.link
        self.node = build_node(spec.id, spec.airframe_path, scenario.path, spec.controller, spec.gains,
                               rate_hz=scenario.control_rate_hz, imu_period_ms=scenario.imu.period_ms,
                               controller_options=scenario.options_for(spec), team=team, follower=follower,
                               command_mode=scenario.command_mode_for(spec))
        self.core = self.node.core
        self.period = 1.0 / scenario.control_rate_hz
        self.builder = FlightRecordBuilder()
        self.k_ctrl = 0
        self.t_ctrl = 0.0                       # k_ctrl * period: the next control tick
        self.t_end = math.inf                   # path start + duration (or a second after landing)
        self.x_view = self.side.x_view
        self.ticked = False                     # the last step ran a control tick
        # The record's last reference quaternion and the yaw it is of: a path's heading is one
        # float object while it is constant, converted once (from_euler costs ~3 us a tick).
        self._ref_yaw = self._ref_quaternion = None

    def next_event_s(self) -> float:
        t = self.t_ctrl
        s = self.side.next_s
        return s if s < t else t

    def step(self, t: float) -> None:
        node = self.node
        tick_due = self.ticked = t >= self.t_ctrl - 1e-12
        self.side.step(t, tick_due, node.receive_vehicle, node.receive_mocap)
        if tick_due:
            out = node.tick(t)
            self.side.uplink(out, t)
            node.idle()
            self.k_ctrl += 1
            self.t_ctrl = self.k_ctrl * self.period
            self.record_tick(t)

    def run_side(self, t: float) -> float:
        """After the control tick at t, every instant of the vehicle side before the next tick
        and before the flight's end (the loop's end rule: the first instant at or past t_end is
        the loop's own), as step would run them, in one call: for a vehicle flying alone, whose
        instants need not be interleaved with other vehicles'. Returns the last instant run."""
        node = self.node
        t_limit = self.t_ctrl - 1e-12              # step's tolerance: from here on it is a tick
        if self.t_end < t_limit:
            t_limit = self.t_end
        last = self.side.run_before(t, t_limit, node.receive_vehicle, node.receive_mocap)
        return t if last is None else last

    def record_tick(self, t: float) -> None:
        """The flight record's sample of the control tick at t (and the end of the flight)."""
        core = self.core
        sc = self.scenario
        if core.path_t0_s is not None:
            if math.isinf(self.t_end):
                self.t_end = core.path_t0_s + sc.duration_s
            ref = core.last_reference
            if ref is not None and core.mode in RECORDED_MODES:
                cmd = core.last_command
                if ref.yaw_rad is not self._ref_yaw or sc.kind == "attitude":
                    self._ref_yaw, self._ref_quaternion = ref.yaw_rad, reference_quaternion(sc, ref)
                self.builder.append(t - core.path_t0_s, self.x_view, reference_position(sc, ref),
                                    self._ref_quaternion,
                                    cmd.thrust_n, cmd.torque_body_nm, core.last_state.position_m,
                                    cmd.desired_quaternion)
            elif core.mode in (Mode.LANDED, Mode.LINK_LOST):
                self.t_end = min(self.t_end, t + 1.0)       # down and done: a second more for the record
        elif t > START_TIMEOUT_S:
            raise FlightError(f"{sc.name}: the onboard node of vehicle {self.spec.id} was not flying after "
                              f"{START_TIMEOUT_S:g} s (mode {core.mode.value}; events: {[e.text for e in core.events]})")

    def result(self) -> VehicleResult:
        core = self.core
        if len(self.builder) == 0:
            raise FlightError(f"{self.scenario.name}: no samples recorded for vehicle {self.spec.id} "
                              f"(events: {[e.text for e in core.events]})")
        counters = self.vehicle.counters
        link_stats = self.node.link_stats()
        link_stats["frames_bad"] = link_stats["frames_bad_downlink"] + counters["rx_bad_crc"] + \
            counters["rx_bad_length"] + counters["rx_unknown_type"] + counters["rx_bad_value"]
        link_stats["command_timeouts"] = counters["command_timeouts"]
        return VehicleResult(self.spec.id, self.builder.build(), link_stats, list(core.events), core.path_t0_s)


def fly_in_process(scenario: Scenario, condition: str = "nominal", *, seed: int | None = None,
                   progress=None, record: str | None = None) -> FlightResult:
    """Fly one vehicle of `scenario` under `condition`; `progress(t_s)` is called ~1/s;
    `record`: an MCAP file to record the onboard node's every input and output to."""
    if len(scenario.vehicles) != 1:
        raise FlightError(f"{scenario.name}: in-process flights take one vehicle (got {len(scenario.vehicles)})")
    sim = VehicleSim(scenario, scenario.condition(condition), scenario.vehicles[0], seed)
    if record:
        from sim_vehicle.flights.recording import record_vehicle
        record_vehicle(sim, record, scenario, condition, seed)
    t = 0.0
    next_progress = 1.0
    wall0 = time.perf_counter()
    try:
        while t < sim.t_end:
            t_next = sim.next_event_s()
            if t_next > t:
                t = t_next
            sim.step(t)
            if sim.ticked:
                if progress is not None and t >= next_progress:
                    progress(t)
                    next_progress += 1.0
                t = sim.run_side(t)
    finally:
        if record:
            sim.node.close()
    wall = time.perf_counter() - wall0
    return FlightResult(scenario, condition, [sim.result()], wall, "in-process")

"""Fuzz target, structure-aware: the autopilot's MAVLink handlers
(onboard/links/mavlink/autopilot.py ``MavlinkAutopilot.handle``) on a vehicle flying the real
plant, firmware and estimator in process (tests/support/inprocess_autopilot.py).

The input is not bytes on a wire but a sequence of decoded messages: the fuzzer chooses, for
each, the start (once per input: on the floor, hovering, hovering with TDM_FOL_LEAD = 2), the
message type (every type ``handle`` dispatches), its sender (the ground station, the
leader 2, a stranger, the vehicle's own id), every field (NaN, ±Inf, float32 extremes, integer
extremes, right and wrong targets, real and garbage parameter names, command ids the vehicle
serves and others, mission sequence numbers in and out of order) and how long the vehicle
flies before the next one. Each message is packed with pymavlink, parsed back and handed to
``handle``, as a client's would be.

Invariants, checked after every message and every control tick (a failure is a crash):
1. no exception escapes ``handle``, ``tick`` or the vehicle's own loop;
2. every mode change is a transition of the mode machine's table (ALLOWED below, from
   docs/mavlink.md "Modes" and onboard/README.md);
3. every command to the HLP is finite and within the airframe's limits (thrust 0..max_thrust_n,
   torques within what the rotors can produce, TORQUE_MARGIN allowing the controller to
   ask for more than the mixer can give: the HLP's mixer saturates), and every uplink frame
   the node writes parses as a good frame;
4. a refusal changes nothing: a COMMAND_ACK other than ACCEPTED / IN_PROGRESS leaves the mode,
   the parameters, the mission and home as they were; a refused PARAM_SET leaves every
   parameter; a MISSION_ACK error leaves the stored mission;
5. every parameter stays finite and within its declared range.
"""

from __future__ import annotations

import math
import struct

import _harness

with _harness.instrumented(__name__, only=("onboard.links.mavlink", "onboard.flight",
                                           "onboard.guidance", "onboard.node")):
    import numpy as np
    from pymavlink.dialects.v20 import common as M
    from onboard.flight import AIRBORNE_MODES, Mode
    from onboard.links.asctec import protocol as proto
    from onboard.links.mavlink.autopilot import MAV_CMD_TDM_FLY_PATH
    from onboard.links.mavlink import params as mav_params
    from tests.support.inprocess_autopilot import GCS_SYSID, Sim
    import _snapshot as snapshots

import atheris

TARGET = "autopilot"
LEADER = 2

# ---------------------------------------------------------------------- the mode table
_AIR = {Mode.HOLDING, Mode.FLYING, Mode.MISSION, Mode.OFFBOARD, Mode.FOLLOWING, Mode.RETURNING,
        Mode.LANDING}
_AIR_NEXT = _AIR | {Mode.MOCAP_LOST_DESCENT, Mode.LINK_LOST, Mode.LANDED}
ALLOWED: dict[Mode, set[Mode]] = {
    Mode.WAITING: {Mode.ON_GROUND, Mode.LINK_LOST},
    Mode.ON_GROUND: {Mode.STARTING, Mode.WAITING, Mode.LINK_LOST},
    # the take-off is accepted while the motors start; a scenario's auto-start flies on
    Mode.STARTING: {Mode.ARMED, Mode.TAKEOFF, Mode.FLYING, Mode.FOLLOWING, Mode.ON_GROUND,
                    Mode.LANDED, Mode.LINK_LOST},
    Mode.ARMED: {Mode.TAKEOFF, Mode.FLYING, Mode.FOLLOWING, Mode.ON_GROUND, Mode.LANDED,
                 Mode.LINK_LOST},
    Mode.TAKEOFF: _AIR_NEXT,
    **{m: _AIR_NEXT for m in _AIR},
    Mode.MOCAP_LOST_DESCENT: {Mode.LANDED, Mode.LINK_LOST},
    Mode.LINK_LOST: {Mode.ON_GROUND, Mode.LANDED, Mode.WAITING},
    Mode.LANDED: {Mode.ON_GROUND, Mode.STARTING, Mode.WAITING, Mode.LINK_LOST},
}

# ---------------------------------------------------------------------- the messages
HANDLED = ("HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
           "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
           "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
           "MISSION_SET_CURRENT", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
           "SET_ATTITUDE_TARGET", "ODOMETRY", "POSITION_TARGET_LOCAL_NED", "SET_MODE", "PING",
           "TIMESYNC", "FILE_TRANSFER_PROTOCOL", "REQUEST_DATA_STREAM")
CLASSES = {name: M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{name}")] for name in HANDLED}
COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
            M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_SET_HOME,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_TDM_FLY_PATH,
            M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_NAV_WAYPOINT,
            M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_CONDITION_DELAY, M.MAV_CMD_DO_JUMP,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
F32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, F32_MAX, -F32_MAX, 1e-45,
                  21196.0, 1e7, 4.0, 6.0, 3.0, 1.5, 0.5)
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
              "uint16_t": (0, 65535), "int32_t": (-2 ** 31, 2 ** 31 - 1),
              "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-2 ** 63, 2 ** 63 - 1),
              "uint64_t": (0, 2 ** 64 - 1)}
STEP_S = 0.02                       # one control period of the sitl scenario


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


class _Chooser:
    """Field values from the fuzzer's bytes, biased to the values that break handlers."""

    def __init__(self, data: bytes, param_names: tuple[str, ...]):
        self.fdp = atheris.FuzzedDataProvider(data)
        self.param_names = param_names

    def left(self) -> int:
        return self.fdp.remaining_bytes()

    def pick(self, seq):
        return seq[self.fdp.ConsumeIntInRange(0, len(seq) - 1)]

    def float_(self, name: str) -> float:
        if name == "param_value" and self.fdp.ConsumeBool():
            # INT32 parameters travel byte-wise in the float (params.encode_int32)
            return mav_params.encode_int32(self.fdp.ConsumeIntInRange(-3, 300))
        how = self.fdp.ConsumeIntInRange(0, 3)
        if how == 0:
            return self.pick(SPECIAL_FLOATS)
        if how == 1:
            return float(self.fdp.ConsumeIntInRange(-100, 100))
        if how == 2:
            return _f32(self.fdp.ConsumeFloatInRange(-F32_MAX, F32_MAX)) if self.left() >= 8 else 0.0
        return self.fdp.ConsumeIntInRange(-2000, 2000) / 100.0

    def int_(self, kind: str, name: str, sysid: int) -> int:
        lo, hi = INT_RANGES[kind]
        if name == "target_system":
            return self.pick((sysid, sysid, 0, LEADER, GCS_SYSID, hi, lo))
        if name == "target_component":
            return self.pick((1, 1, 0, 190, hi))
        if name == "command":
            return self.pick(COMMANDS) if self.fdp.ConsumeBool() else self.fdp.ConsumeIntInRange(lo, min(hi, 65535))
        how = self.fdp.ConsumeIntInRange(0, 2)
        if how == 0:
            return self.pick((lo, hi, 0, 1, 2, 3, max(lo, -1)))
        if how == 1:
            return self.fdp.ConsumeIntInRange(max(lo, -4), min(hi, 16))
        return self.fdp.ConsumeIntInRange(lo, hi)

    def text(self, name: str, length: int) -> bytes:
        if name == "param_id" and self.fdp.ConsumeBool():
            return self.pick(self.param_names).encode()
        return self.fdp.ConsumeBytes(self.fdp.ConsumeIntInRange(0, length))

    def message(self, sysid: int):
        name = self.pick(HANDLED)
        cls = CLASSES[name]
        kwargs = {}
        lengths = getattr(cls, "array_lengths", [0] * len(cls.fieldnames))
        ordered = list(getattr(cls, "ordered_fieldnames", cls.fieldnames))
        by_name = {f: (t, lengths[ordered.index(f)] if f in ordered else 0)
                   for f, t in zip(cls.fieldnames, cls.fieldtypes)}
        for field in cls.fieldnames:
            kind, n = by_name[field]
            if kind == "char":
                kwargs[field] = self.text(field, max(n, 1))
            elif kind in ("float", "double"):
                vals = [self.float_(field) for _ in range(max(n, 1))]
                kwargs[field] = vals if n else vals[0]
            else:
                vals = [self.int_(kind, field, sysid) for _ in range(max(n, 1))]
                kwargs[field] = vals if n else vals[0]
        return cls(**kwargs)


# ---------------------------------------------------------------------- the vehicle
_SNAPSHOTS: dict[int, Sim] = {}


def _start(which: int) -> Sim:
    """0: on the floor, ready; 1: hovering at MIS_TAKEOFF_ALT; 2: 1 with TDM_FOL_LEAD = 2."""
    if which not in _SNAPSHOTS:
        if which == 0:
            sim = Sim()
            sim.run(1.0)
        elif which == 1:
            sim = _snapshot_clone(_start(0))
            sim.fly_to_hold()
        else:
            sim = _snapshot_clone(_start(1))
            sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, b"TDM_FOL_LEAD",
                                                 mav_params.encode_int32(LEADER),
                                                 M.MAV_PARAM_TYPE_INT32))
            assert sim.ap.params.get("TDM_FOL_LEAD") == LEADER
        sim.received.clear()           # what it sent so far: not needed, and costly to copy
        _SNAPSHOTS[which] = sim
    return _SNAPSHOTS[which]


def _snapshot_clone(sim: Sim) -> Sim:
    return snapshots.clone(sim)


class Violation(AssertionError):
    """An invariant of the autopilot broken by a fuzzer's message sequence."""


class _Watch:
    """Hooks on one vehicle's copy: every mode change and every control tick checked."""

    def __init__(self, sim: Sim):
        self.sim = sim
        core, a = sim.core, sim.core.airframe
        self.max_thrust = a.max_thrust_n
        per_rotor = a.thrust_coeff_n_per_rad_s2 * a.rotor_speed_max_rad_s ** 2
        arm = float(np.max(np.abs(a.rotor_position_m)))
        self.max_torque_xy = TORQUE_MARGIN * 4.0 * per_rotor * max(arm, a.arm_length_m)
        self.max_torque_z = TORQUE_MARGIN * 4.0 * a.moment_coeff_nm_per_rad_s2 * a.rotor_speed_max_rad_s ** 2
        self.parser = proto.FrameParser("uplink")
        self.transitions: list[tuple[Mode, Mode]] = []
        set_mode, tick = core._set_mode, sim.node.tick

        def watched_set_mode(t_s, mode, severity, text):
            before = core.mode
            set_mode(t_s, mode, severity, text)
            if core.mode is not before:
                self.transitions.append((before, core.mode))
                if core.mode not in ALLOWED[before]:
                    raise Violation(f"mode {before.name} -> {core.mode.name} is not in the table "
                                    f"({text!r})")

        def watched_tick(t_s, wall_time_s=None):
            out = tick(t_s, wall_time_s)
            self.check_uplink(out)
            return out

        core._set_mode = watched_set_mode
        sim.node.tick = watched_tick

    def check_uplink(self, out: bytes) -> None:
        cmd = self.sim.core.last_command
        if cmd is not None:
            self.check_command(cmd.thrust_n, np.asarray(cmd.torque_body_nm, dtype=float))
        if not out:
            return
        before = self.parser.frames_good
        for pkt in self.parser.feed(out):
            if isinstance(pkt, proto.ControlThrustTorque):
                self.check_command(pkt.thrust_n, np.array(pkt.torque_body_nm))
        st = self.parser.stats()
        if st["bad_crc"] or st["bad_length"] or st["unknown_type"] or st["bad_value"]:
            raise Violation(f"the node wrote an uplink frame the HLP drops: {st}")
        assert self.parser.frames_good >= before

    def check_command(self, thrust: float, torque: np.ndarray) -> None:
        if not (math.isfinite(thrust) and 0.0 <= thrust <= self.max_thrust * (1 + 1e-6)):
            raise Violation(f"thrust command {thrust} N outside 0..{self.max_thrust:.3f} N")
        if not (np.all(np.isfinite(torque)) and abs(torque[0]) <= self.max_torque_xy
                and abs(torque[1]) <= self.max_torque_xy and abs(torque[2]) <= self.max_torque_z):
            raise Violation(f"torque command {torque} N·m outside the limits "
                            f"({self.max_torque_xy:.3f}, {self.max_torque_z:.4f})")


# The controller may ask for more torque than the four rotors give (the mixer saturates it);
# a command beyond TORQUE_MARGIN times the physical maximum is a law gone wrong.
TORQUE_MARGIN = 5.0


def _state(sim: Sim) -> tuple:
    ap = sim.ap
    return (sim.core.mode, tuple(sorted(ap.params.values().items())), ap.missions.version,
            ap._home_set, tuple(np.round(sim.core.home_m, 9)) if getattr(sim.core, "home_m", None) is not None else None)


def _check_params(sim: Sim) -> None:
    table = sim.ap.params
    for spec in table.specs:
        v = table.get(spec.name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and spec.min <= v <= spec.max):
            raise Violation(f"parameter {spec.name} = {v!r} outside {spec.min}..{spec.max}")


_REFUSED = {M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_UNSUPPORTED,
            M.MAV_RESULT_FAILED}


def _check_refusal(msg, answers, before: tuple, after: tuple) -> None:
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        acks = [m for m in answers if m.get_type() == "COMMAND_ACK"]
        if acks and all(a.result in _REFUSED for a in acks) and before != after:
            raise Violation(f"{kind} {msg.command} refused (result {acks[0].result}) but changed "
                            f"the vehicle: {_diff(before, after)}")
    elif kind == "PARAM_SET":
        if any(m.get_type() == "STATUSTEXT" for m in answers) and before[1] != after[1]:
            raise Violation(f"PARAM_SET {msg.param_id!r} refused but parameters changed: "
                            f"{_diff(before, after)}")
    elif kind.startswith("MISSION_"):
        acks = [m for m in answers if m.get_type() == "MISSION_ACK"]
        if acks and all(a.type != M.MAV_MISSION_ACCEPTED for a in acks) and before[2] != after[2]:
            raise Violation(f"{kind} answered MISSION_ACK {acks[0].type} but the mission changed")


def _diff(before: tuple, after: tuple) -> str:
    names = ("mode", "params", "mission version", "home set", "home")
    out = []
    for n, b, a in zip(names, before, after):
        if b != a:
            if n == "params":
                changed = {k: (v, dict(a)[k]) for k, v in b if dict(a).get(k) != v}
                out.append(f"params {changed}")
            else:
                out.append(f"{n} {b} -> {a}")
    return "; ".join(out)


MAX_MESSAGES = 12


def TestOneInput(data: bytes) -> None:
    if not data:
        return
    which = data[0] % 3
    base = _start(which)
    sim = _snapshot_clone(base)
    names = tuple(spec.name for spec in sim.ap.params.specs)
    ch = _Chooser(data[1:], names)
    watch = _Watch(sim)
    sysid = sim.ap.sysid
    for _ in range(MAX_MESSAGES):
        if ch.left() < 2:
            break
        sender = ch.pick((GCS_SYSID, GCS_SYSID, GCS_SYSID, LEADER, 77, sysid))
        sim.gcs.srcSystem = sender
        sim.gcs.srcComponent = ch.pick((190, 1, 0))
        msg = ch.message(sysid)
        if ch.fdp.ConsumeIntInRange(0, 7) == 0:
            sim.gcs.seq = ch.fdp.ConsumeIntInRange(0, 255)      # a gap or a repeat in the sequence
        before = _state(sim)
        answers = sim.send(msg)
        sim.gcs.srcSystem, sim.gcs.srcComponent = GCS_SYSID, 190
        after = _state(sim)
        _check_refusal(msg, answers, before, after)
        _check_params(sim)
        sim.run(STEP_S * ch.fdp.ConsumeIntInRange(0, 5))
        _check_params(sim)
    sim.run(0.1)
    _check_params(sim)


if __name__ == "__main__":
    for _which in range(3):          # the starts, flown before the fuzzing (seconds, once)
        _start(_which)
    _harness.main(TestOneInput, TARGET)

"""A signed vehicle on the in-process simulator (tests/support/inprocess_autopilot.py): what
the GCS sends goes through the autopilot's real signed Endpoint, so these are the endpoint's
checks and the autopilot's second line together (docs/signing.md).

* 10,000 unsigned / wrongly signed / tampered COMMAND_LONG, COMMAND_INT, SET_MODE, PARAM_SET,
  MISSION_*, SET_POSITION_TARGET_* and teammate ODOMETRY change nothing — mode, arming,
  parameters, mission, set-point, team — are 100 % refused and counted, the refusal
  STATUSTEXT is rate-limited, and the signed ground station still flies the vehicle;
* signed commands captured in a session are refused when sent again, in the session and
  after a restart on the persisted state;
* forged unsigned (and wrongly signed, and replayed) GCS heartbeats do not keep the GCS-loss
  failsafe from firing on time (COM_DL_LOSS_T / TDM_DL_LAND_T set explicitly);
* SETUP_SIGNING unsigned is refused.
"""

from __future__ import annotations

import math
import random

import numpy as np
from pymavlink.dialects.v20 import common as M

from onboard.flight import Mode
from onboard.guidance.paths import PATHS
from onboard.links.mavlink.autopilot import REFUSAL_TEXT_PERIOD_S
from onboard.links.mavlink.signing import SigningKey, SigningState, VehicleSigning, signing_timestamp
from onboard.links.mavlink.params import encode_int32
from tests.support.inprocess_autopilot import Sim
from tests.unit.test_autopilot import ACCEPTED, set_param

KEY = SigningKey(bytes(range(7, 39)))
WRONG = SigningKey(bytes(range(50, 82)))
PERIOD = 0.02
EPS = 1e-6
N_FORGED = 10_000


def codec(key: SigningKey | None, sysid=255, compid=190, link_id=0) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key.secret(), True
        mav.signing.link_id, mav.signing.timestamp = link_id, signing_timestamp()
    return mav


def forged_messages(s: Sim, rng: random.Random):
    """Messages that would change the vehicle if accepted (each kind proved so below)."""
    sysid = s.ap.sysid
    lat, lon, _ = s.ap.origin.to_global([3.0, 3.0, 0.0])
    nan = math.nan
    return [
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, nan, nan, nan, nan),
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0),
        lambda: M.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0),
        lambda: M.MAVLink_command_int_message(sysid, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                              -1, 0, 0, nan, int(lat), int(lon), 490.0),
        lambda: M.MAVLink_set_mode_message(sysid, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (5 << 16)),
        lambda: M.MAVLink_param_set_message(sysid, 1, b"MIS_TAKEOFF_ALT", rng.uniform(1.5, 3.0),
                                            M.MAV_PARAM_TYPE_REAL32),
        lambda: M.MAVLink_param_set_message(sysid, 1, b"COM_DL_LOSS_T", -1.0, M.MAV_PARAM_TYPE_REAL32),
        lambda: M.MAVLink_mission_clear_all_message(sysid, 1, 0),
        lambda: M.MAVLink_mission_count_message(sysid, 1, rng.randint(1, 20), 0),
        lambda: M.MAVLink_mission_set_current_message(sysid, 1, 0),
        lambda: M.MAVLink_mission_item_int_message(sysid, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                   M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, nan,
                                                   int(lat), int(lon), 2.0, 0),
        lambda: M.MAVLink_set_position_target_local_ned_message(0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                                rng.uniform(-5, 5), rng.uniform(-5, 5), -2.0,
                                                                0, 0, 0, 0, 0, 0, 0, 0),
        lambda: M.MAVLink_set_position_target_global_int_message(0, sysid, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                                 0b110111111000, int(lat), int(lon),
                                                                 2.0, 0, 0, 0, 0, 0, 0, 0, 0),
    ]


def odometry(t_s: float, north: float):
    from onboard.links.mavlink.leader_link import leader_state_message
    return leader_state_message(t_s, np.array([north, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0, 0, 0]),
                                np.zeros(3))


def snapshot(s: Sim) -> dict:
    core = s.core
    return {"mode": core.mode, "armed": core.armed,
            "params": {n: s.ap.params.get(n) for n in s.ap.params.names},
            "mission": (s.missions_version(), len(s.ap.missions.items)),
            "team": None if core.team is None else sorted(core.team.trackers),
            "reference": None if core.planned_reference is None else core.planned_reference.position_m.copy()}


Sim.missions_version = lambda self: self.ap.missions.version


def test_10000_unsigned_or_badly_signed_messages_change_nothing():
    rng = random.Random(15)
    s = Sim(signing_key=KEY)
    s.fly_to_hold()
    before = snapshot(s)
    hold_point = s.position_m.copy()
    kinds = forged_messages(s, rng)
    unsigned, wrong = codec(None), codec(WRONG)
    team_unsigned, team_wrong = codec(None, sysid=2, compid=1), codec(WRONG, sysid=2, compid=1)
    right = codec(KEY, link_id=9)              # right key, signature then tampered
    texts0 = len(s.texts())
    t0 = s.t
    sent = {}
    for i in range(N_FORGED):
        variant = i % 3
        if i % 15 == 14:                        # a teammate's state, from system 2
            msg = odometry(s.t, 2.0 + rng.uniform(-1, 1))
            wire = msg.pack(team_unsigned if variant == 0 else team_wrong)
        else:
            msg = kinds[i % len(kinds)]()
            if variant == 0:
                wire = msg.pack(unsigned)
            elif variant == 1:
                wire = msg.pack(wrong)
            else:
                wire = bytearray(msg.pack(right))
                wire[-1 - rng.randrange(6)] ^= 1 << rng.randrange(8)      # one bit of the signature
                wire = bytes(wire)
        sent[msg.get_type()] = sent.get(msg.get_type(), 0) + 1
        s.send_wire(wire)
        if i % 100 == 99:
            s.run(PERIOD)
    s.run(1.0)
    after = snapshot(s)
    # 100 % refused, counted (endpoint and autopilot agree), nothing reached the handlers
    print(f"forged: {s.endpoint.stats['rx_rejected']}/{N_FORGED} refused, by type {sent}")
    assert s.endpoint.stats["rx_rejected"] == N_FORGED, s.endpoint.stats
    assert s.ap.signing_rejected == N_FORGED
    assert sum(s.ap.signing_rejected_by_type.values()) == N_FORGED
    assert s.ap.signing_rejected_by_type == sent
    assert s.ap.unsigned_ignored == 0
    assert after["mode"] is Mode.HOLDING and after["armed"]
    assert after["params"] == before["params"]
    assert after["mission"] == before["mission"]
    assert s.core.team is None or 2 not in s.core.team.trackers
    assert np.allclose(after["reference"], before["reference"])
    assert np.linalg.norm(s.position_m - hold_point) < 0.1
    # rate-limited text, at most one per period of the (simulated) wall clock
    refused = [x for x in s.texts()[texts0:] if "refused: signing required" in x]
    assert 1 <= len(refused) <= (s.t - t0) / REFUSAL_TEXT_PERIOD_S + 1, refused
    # the counter the ground station shows
    nv = s.next_msg("NAMED_VALUE_INT")
    assert nv is not None and nv.name == "SIGN_REJ" and nv.value == N_FORGED
    # the same content signed with the key does act (the forgeries were not harmless) ...
    values, _ = set_param(s, "MIS_TAKEOFF_ALT", 2.5)
    assert values and abs(s.ap.params.get("MIS_TAKEOFF_ALT") - 2.5) < 1e-6
    # ... and the signed ground station still flies it: land
    assert s.ack(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)[0] == ACCEPTED
    assert s.run(30.0, until=lambda s: not s.core.armed), s.core.mode


def test_a_signed_teammate_is_heard_an_unsigned_one_never():
    s = Sim(signing_key=KEY)
    s.run(1.0)
    for i in range(20):
        s.send_wire(odometry(s.t, 3.0).pack(codec(None, sysid=2, compid=1)))
        s.run(PERIOD)
    assert s.core.team is None or 2 not in s.core.team.trackers
    mate = codec(KEY, sysid=2, compid=1, link_id=2)
    for i in range(5):
        s.send_wire(odometry(s.t, 3.0).pack(mate))
        s.run(PERIOD)
    assert 2 in s.core.team.trackers


def _captured_session(s: Sim) -> list[bytes]:
    """Fly arm → takeoff → land with signed commands; the wire bytes of each command."""
    captured = []
    orig = s.send_wire

    def capture(wire):
        if wire[7] == M.MAVLINK_MSG_ID_COMMAND_LONG or wire[7] == M.MAVLINK_MSG_ID_PARAM_SET:
            captured.append(bytes(wire))
        return orig(wire)
    s.send_wire = capture
    s.fly_to_hold()
    assert set_param(s, "MIS_TAKEOFF_ALT", 1.2)[0]
    assert s.ack(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)[0] == ACCEPTED
    assert s.run(30.0, until=lambda s: not s.core.armed)
    s.send_wire = orig
    return captured


def test_replayed_signed_commands_refused_in_session_and_after_a_restart(tmp_path):
    state = SigningState(tmp_path / "v1.state").load()
    s = Sim(signing_key=KEY, signing_streams=state.streams, initial_timestamp=state.timestamp)
    captured = _captured_session(s)
    assert len(captured) >= 4                     # arm, takeoff, param set, land
    print(f"replay: {len(captured)} captured signed commands")
    s.run(1.0)
    before = snapshot(s)
    n0 = s.endpoint.stats["rx_rejected"]
    for wire in captured:
        s.send_wire(wire)
        s.run(PERIOD)
    s.run(1.0)
    assert s.endpoint.stats["rx_rejected"] - n0 == len(captured)          # 100 %
    assert not s.core.armed and snapshot(s)["params"] == before["params"]
    # restart: the state saved at the stop, a new vehicle process on it
    VehicleSigning(KEY, state).save([s.endpoint], clean=True, force=True)
    state2 = SigningState(tmp_path / "v1.state").load()
    s2 = Sim(signing_key=KEY, signing_streams=state2.streams, initial_timestamp=state2.timestamp)
    s2.gcs_heartbeat_s = None
    s2.run(1.0)
    for wire in captured:
        s2.send_wire(wire)
        s2.run(PERIOD)
    s2.run(0.5)
    assert s2.endpoint.stats["rx_rejected"] == len(captured) and s2.ap.signing_rejected == len(captured)
    assert not s2.core.armed and s2.core.mode is not Mode.TAKEOFF
    assert abs(s2.ap.params.get("MIS_TAKEOFF_ALT") - 1.2) > 1e-3         # the replayed PARAM_SET did nothing
    # a fresh signed ground station (its clock is later) still commands it
    s2.gcs.signing.timestamp = signing_timestamp()
    s2.gcs_heartbeat_s = 1.0
    s2._next_hb = s2.t
    s2.run(1.0)
    assert s2.ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED


def test_forged_gcs_heartbeats_do_not_stop_the_gcs_loss_failsafe():
    s = Sim(signing_key=KEY)
    s.fly_to_hold()
    # the failsafe is enabled explicitly (whatever the defaults become): hold after 2 s, land after 6 s
    # NAV_DLL_ACT 1 (off by default, docs/mavlink.md): hold, then land
    assert set_param(s, "NAV_DLL_ACT", encode_int32(1), M.MAV_PARAM_TYPE_INT32)[0]
    assert set_param(s, "COM_DL_LOSS_T", 2.0)[0] and set_param(s, "TDM_DL_LAND_T", 6.0)[0]
    assert s.ack(31010, list(PATHS).index("path1"))[0] == ACCEPTED
    s.run(1.0)
    # a signed heartbeat captured for replay, then the genuine ground station falls silent
    replay = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(s.gcs)
    s.send_wire(replay)
    t_last = s.ap.gcs_heartbeat_wall_s
    assert t_last is not None and abs(t_last - s.t) < 1e-9
    s.gcs_heartbeat_s = None
    forgers = [codec(None), codec(WRONG), codec(None, sysid=254, compid=190)]
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    seen = []
    next_forgery = [s.t]
    last_ctrl = [None]

    def step(s):
        if s.t >= next_forgery[0]:
            next_forgery[0] = s.t + 0.25                     # 4 Hz of forgeries, every kind
            for f in forgers:
                s.send_wire(hb.pack(f))
            s.send_wire(replay)
        if s._next_ctrl != last_ctrl[0]:
            last_ctrl[0] = s._next_ctrl
            seen.append((s.t, s.core.mode))
        return False
    s.run(7.0, until=step)
    t_hold = next(t for t, m in seen if m is Mode.HOLDING)
    t_land = next(t for t, m in seen if m is Mode.LANDING)
    print(f"GCS loss with forged heartbeats: HOLDING after {t_hold - t_last:.3f} s, LANDING after "
          f"{t_land - t_last:.3f} s (COM_DL_LOSS_T 2, TDM_DL_LAND_T 6)")
    assert 2.0 - EPS <= t_hold - t_last <= 2.0 + PERIOD + EPS, t_hold - t_last
    assert 6.0 - EPS <= t_land - t_last <= 6.0 + PERIOD + EPS, t_land - t_last
    assert s.ap.gcs_heartbeat_wall_s == t_last          # no forged heartbeat counted
    assert any("ground station lost" in x for x in s.texts())


def test_unsigned_setup_signing_refused_signed_one_needs_a_key_file():
    s = Sim(signing_key=KEY)
    s.run(0.5)
    msg = M.MAVLink_setup_signing_message(s.ap.sysid, 1, list(WRONG.secret()), signing_timestamp())
    out = s.send_wire(msg.pack(codec(None)))
    assert any("SETUP_SIGNING refused: signing required" in getattr(m, "text", "") for m in out), out
    assert s.ap.signing_rejected_by_type.get("SETUP_SIGNING") == 1
    # signed with the current key: reaches the autopilot, which has no key file to keep it in here
    out = s.send(msg)
    assert any("SETUP_SIGNING refused: no --signing-key" in getattr(m, "text", "") for m in out), out
    replaced = []
    s.ap.on_setup_signing = lambda key, ts: replaced.append((key, ts)) or None
    out = s.send(M.MAVLink_setup_signing_message(s.ap.sysid, 1, list(WRONG.secret()), 123))
    assert replaced == [(WRONG, 123)] and any("signing key replaced" in getattr(m, "text", "") for m in out)


def test_unsigned_vehicle_refuses_setup_signing_from_udp():
    s = Sim()
    s.run(0.5)
    s.ap.on_setup_signing = lambda key, ts: None
    out = s.send(M.MAVLink_setup_signing_message(s.ap.sysid, 1, list(KEY.secret()), 1))
    assert any("unsigned, not serial" in getattr(m, "text", "") for m in out), out
    s.ap.serial_links.add(0)                             # the documented exception: a serial link
    out = s.send(M.MAVLink_setup_signing_message(s.ap.sysid, 1, list(KEY.secret()), 1))
    assert any("signing key replaced" in getattr(m, "text", "") for m in out), out


def test_a_follower_flies_on_the_signed_leader_only():
    """A signed follower in AUTO.FOLLOW_TARGET behind a signed leader; 2,000 forged leader
    states (unsigned, wrong key, tampered) 3 m away, interleaved at 4x the leader's rate, move
    neither its set-point nor the vehicle."""
    from tests.unit.test_autopilot_formation import FOLLOW, formation
    rng = random.Random(3)
    s = Sim(signing_key=KEY)
    s.fly_to_hold()
    formation(s, d=2.0, sigma=0.0)
    leader = codec(KEY, sysid=2, compid=1, link_id=2)
    forgers = [codec(None, sysid=2, compid=1), codec(WRONG, sysid=2, compid=1)]
    tamper = codec(KEY, sysid=2, compid=1, link_id=5)
    leader_at = np.array([2.0, 1.0, 1.5])

    def fly(seconds: float, forged: int = 0) -> int:
        sent = 0
        for _ in range(int(round(seconds / PERIOD))):
            s.send_wire(_odo(s.t, leader_at).pack(leader))
            for k in range(forged):
                msg = _odo(s.t + 1e-3 * (k + 1), leader_at + [0.0, 3.0, 0.5])     # newer than the leader's
                if k % 3 == 2:
                    w = bytearray(msg.pack(tamper))
                    w[-1 - rng.randrange(6)] ^= 4
                    s.send_wire(bytes(w))
                else:
                    s.send_wire(msg.pack(forgers[k % 3]))
                sent += 1
            s.run(PERIOD)
        return sent
    fly(0.2)
    assert s.ack(M.MAV_CMD_DO_SET_MODE, *FOLLOW)[0] == ACCEPTED and s.core.mode is Mode.FOLLOWING
    fly(6.0)
    reference = s.core.planned_reference.position_m.copy()
    assert np.linalg.norm(s.position_m - [0.0, 1.0, 1.5]) < 0.1, s.position_m
    n0 = s.ap.signing_rejected
    sent = fly(5.0, forged=8)
    assert s.core.mode is Mode.FOLLOWING
    assert np.allclose(s.core.planned_reference.position_m, reference, atol=0.02)
    assert np.linalg.norm(s.position_m - [0.0, 1.0, 1.5]) < 0.1, s.position_m
    assert sent >= 2000 and s.ap.signing_rejected - n0 == sent


def _odo(t_s: float, position_m):
    from onboard.links.mavlink.leader_link import leader_state_message
    return leader_state_message(t_s, np.asarray(position_m, float), np.zeros(3), np.array([1.0, 0, 0, 0]),
                                np.zeros(3))

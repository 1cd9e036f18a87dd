"""The leader's state on the wire: one MAVLink ODOMETRY (#331) per sample.

A follower needs the leader's position, velocity, attitude and body rates, time-stamped
where they were measured (thesis 4.2.1; docs/formation.md). ODOMETRY carries all of them
in one message, in float32 metres (FOLLOW_TARGET's 1e-7° integers quantise to ≈ 1 cm), with
a timestamp the spec allows to be Unix time:

* ``time_usec``: the source's clock at the estimate, µs (Unix epoch on a team sharing NTP or
  one host; the simulated clock in-process);
* ``frame_id`` = MAV_FRAME_LOCAL_NED: x, y, z and ``q`` (FRD body in NED) — the conversions
  of frames.py, the one place Tandem's z-up world meets NED;
* ``child_frame_id`` = MAV_FRAME_LOCAL_NED: the velocity is given in the world frame, so the
  receiver needs no attitude to use it; rollspeed/pitchspeed/yawspeed are FRD body rates;
* covariances unknown (first element NaN, as the spec says), ``estimator_type`` MOCAP.

ODOMETRY has no acceleration. Next to it every vehicle that flies a reference sends the
acceleration it *means* to have — its reference's feed-forward — as POSITION_TARGET_LOCAL_NED
(#85, "the current commanded vehicle position, velocity and acceleration", afx/afy/afz in NED):
``planned_acceleration_message`` / ``planned_acceleration_from_message``. The follower feeds that
forward (docs/formation.md §2.1); without it the tracker falls back to a low-passed difference of
successive velocities (onboard/guidance/leader_state.py).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from onboard.guidance.leader_state import LeaderState
from onboard.links.mavlink import frames

_NAN21 = [math.nan] + [0.0] * 20


def leader_state_message(t_source_s: float, position_m, velocity_m_s, quaternion,
                         angular_velocity_rad_s) -> mavlink2.MAVLink_odometry_message:
    """ODOMETRY of one estimate of the sending vehicle (Tandem frames in, NED/FRD on the wire)."""
    p = frames.position_ned_m(position_m)
    v = frames.velocity_ned_m_s(velocity_m_s)
    q = frames.quaternion_ned_frd(quaternion)
    w = frames.angular_velocity_frd_rad_s(angular_velocity_rad_s)
    return mavlink2.MAVLink_odometry_message(
        int(round(t_source_s * 1e6)), mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED,
        float(p[0]), float(p[1]), float(p[2]), [float(c) for c in q],
        float(v[0]), float(v[1]), float(v[2]), float(w[0]), float(w[1]), float(w[2]),
        _NAN21, _NAN21, 0, mavlink2.MAV_ESTIMATOR_TYPE_MOCAP, 100)


def leader_state_from_message(msg, source_id: int) -> LeaderState:
    """The LeaderState an ODOMETRY describes; frames.FrameError (a ValueError) for a message in
    other frames or with non-finite fields — refused, never guessed."""
    if msg.frame_id != mavlink2.MAV_FRAME_LOCAL_NED or msg.child_frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise frames.FrameError(f"ODOMETRY in frames {msg.frame_id}/{msg.child_frame_id}: "
                                "a leader state must be LOCAL_NED/LOCAL_NED")
    return LeaderState(
        t_source_s=msg.time_usec * 1e-6,
        position_m=frames.position_from_ned_m([msg.x, msg.y, msg.z]),
        velocity_m_s=frames.velocity_from_ned_m_s([msg.vx, msg.vy, msg.vz]),
        acceleration_m_s2=None,
        quaternion=frames.quaternion_from_ned_frd(list(msg.q)),
        angular_velocity_rad_s=frames.angular_velocity_from_frd_rad_s([msg.rollspeed, msg.pitchspeed,
                                                                      msg.yawspeed]),
        source_id=int(source_id),
    )


# POSITION_TARGET_TYPEMASK bits that say the acceleration fields are to be ignored (AX, AY, AZ)
# or hold a force (FORCE_SET): either way they are not an acceleration to feed forward.
_ACCEL_IGNORED = 64 | 128 | 256 | 512


def planned_acceleration_message(time_boot_ms: int, position_m, velocity_m_s, acceleration_m_s2, yaw_rad: float,
                                 yaw_rate_rad_s: float) -> mavlink2.MAVLink_position_target_local_ned_message:
    """POSITION_TARGET_LOCAL_NED of the reference a vehicle is flying (Tandem frames in, NED out)."""
    x, y, z = frames.position_ned_m(position_m)
    vx, vy, vz = frames.velocity_ned_m_s(velocity_m_s)
    ax, ay, az = frames.acceleration_ned_m_s2(acceleration_m_s2)
    return mavlink2.MAVLink_position_target_local_ned_message(
        int(time_boot_ms), mavlink2.MAV_FRAME_LOCAL_NED, 0, float(x), float(y), float(z), float(vx), float(vy),
        float(vz), float(ax), float(ay), float(az), frames.yaw_ned_rad(yaw_rad), frames.yaw_rate_ned_rad_s(yaw_rate_rad_s))


def planned_acceleration_from_message(msg):
    """The world-frame (z up) planned acceleration of a POSITION_TARGET_LOCAL_NED, or None when the
    message does not carry one (other frame, acceleration bits masked, non-finite)."""
    if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED or int(msg.type_mask) & _ACCEL_IGNORED:
        return None
    a = [msg.afx, msg.afy, msg.afz]
    if not all(math.isfinite(float(c)) for c in a):
        return None
    return frames.acceleration_from_ned_m_s2(a)


__all__ = ["leader_state_message", "leader_state_from_message", "planned_acceleration_message",
           "planned_acceleration_from_message"]


# -- the team link of recordings of in-process teams made before 2026-12-23 (their /team/rx and
#    /team/tx channels), replayed and re-flown (onboard/recording, sim_vehicle/flights/refly.py).
#    An in-process team vehicle now has the autopilot's team link (sim_vehicle/flights/team.py).

def deliver_team_datagram(team, parser, datagram: bytes, t_s: float) -> int:
    """Hand one team datagram (ODOMETRY and POSITION_TARGET_LOCAL_NED frames of one sender,
    parsed with that sender's `parser`) to `team` at `t_s`; returns how many states were
    refused as malformed."""
    bad = 0
    for msg in parser.parse_buffer(datagram) or []:
        if msg.get_type() == "POSITION_TARGET_LOCAL_NED":
            acc = planned_acceleration_from_message(msg)
            if acc is not None:
                team.receive_planned_acceleration(msg.get_srcSystem(), acc, t_s)
            continue
        if msg.get_type() != "ODOMETRY":
            continue
        try:
            team.receive(leader_state_from_message(msg, msg.get_srcSystem()), t_s)
        except frames.FrameError:
            bad += 1
    return bad


def team_broadcast_wire(core, t_s: float, packer) -> bytes | None:
    """What an in-process vehicle broadcast to its team after a control tick at `t_s`: its
    ODOMETRY and, when it planned a reference this tick, its POSITION_TARGET_LOCAL_NED, in one
    datagram packed by `packer` (the vehicle's pymavlink MAVLink); None when it has no state."""
    st = broadcast_state(core, t_s)
    if st is None:
        return None
    wire = leader_state_message(st.t_s, st.position_m, st.velocity_m_s, st.quaternion,
                                st.angular_velocity_rad_s).pack(packer)
    ref = flown_reference(core, t_s)
    if ref is not None:
        # the acceleration this vehicle means to have (its reference's feed-forward), as the
        # autopilot streams POSITION_TARGET_LOCAL_NED; same datagram
        wire += planned_acceleration_message(int(round(t_s * 1000.0)), ref.position_m, ref.velocity_m_s,
                                             ref.acceleration_m_s2, ref.yaw_rad, ref.yaw_rate_rad_s).pack(packer)
    return wire


def flown_reference(core, t_s: float):
    """The reference guidance planned in this tick, else None: the core's `planned_reference`,
    BEFORE the separation guard and the avoidance (docs/formation.md §3.2) — the autopilot's
    POSITION_TARGET_LOCAL_NED takes the same, so both paths broadcast the same plan."""
    if core.last_state is None or abs(core.last_state.t_s - t_s) > 1e-9 or core.planned_reference is None:
        return None
    return core.planned_reference


def broadcast_state(core, t_s: float):
    """The state a vehicle broadcasts at a control tick: the estimate the core flew with in
    that tick, or — on the floor, landed — the estimator's current one."""
    st = core.last_state
    if st is not None and abs(st.t_s - t_s) <= 1e-9:
        return st
    if core.estimator.initialised:
        return core.estimator.estimate(t_s)
    return st

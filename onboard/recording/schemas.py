"""The channels of a Tandem recording and their JSON schemas (MCAP `jsonschema` encoding).

Every channel is `json` with a `jsonschema` schema: Foxglove and PlotJuggler open both, and
PlotJuggler refuses channels without a schema record. Raw bytes are base64 strings (how
Foxglove shows `bytes` in JSON). Times: `t_s` is the exact float the code was handed (JSON
round-trips a float64 exactly); `wall_s` the driver's wall clock where it has one.

Every field has one JSON type: Foxglove's and Lichtblick's schema parser (Lichtblick's
packages/mcap-support/src/parseJsonSchema.ts) rejects a whole channel for a field typed
["number", "null"] or with no "type", so a value that may be missing (`wall_s`, the
reference) is left out of the message instead of written as null.

Input channels (replayed, in recorded order):
  /asctec/downlink    every read of the vehicle link: OnboardNode.receive_vehicle(data, t_s)
  /vicon/datagram     every mocap datagram: OnboardNode.receive_mocap(datagram, t_s)
  /clock/tick         every control instant: OnboardNode.tick(t_s, wall_s)
  /mavlink/<i>/rx     every MAVLink message handed to the autopilot on link i (its exact bytes)
  /autopilot/tick     every MavlinkAutopilot.tick(t_s, wall_s)
  /team/rx            every team datagram delivered to the in-process team (from `source`)
  /autopilot/config   the driver's set-up of the autopilot (add_link, time_scale)
Output channels (compared):
  /asctec/uplink      the bytes each tick wrote to the vehicle link
  /mavlink/<i>/tx     every MAVLink message the vehicle sent on link i (packed exactly as the
                      link packs it: its own sequence numbers)
  /team/tx            the in-process team broadcast of this vehicle (ODOMETRY + POSITION_TARGET)
Decoded, for people (not compared): /tandem/state, /tandem/command, /tandem/mode,
/tandem/events, /tandem/truth, and the Foxglove well-known /tandem/pose (foxglove.PoseInFrame),
/tandem/truth_pose, /tf (foxglove.FrameTransforms).
"""

from __future__ import annotations

import json

_NUM = {"type": "number"}
_B64 = {"type": "string", "contentEncoding": "base64"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_VEC4 = {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}
_T = {"type": "number", "description": "the time the code saw, s (simulated or control clock)"}
_WALL = {"type": "number", "description": "the driver's wall clock, s (absent: none)"}


def _obj(title: str, props: dict, required=None, description: str = "") -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
            "description": description, "type": "object", "properties": props,
            "required": list(props) if required is None else required}


BYTES_AT = _obj("tandem.BytesAt", {"t_s": _T, "data": _B64},
                description="bytes exactly as they crossed the link, at the time the code saw")
TICK = _obj("tandem.Tick", {"tick": {"type": "integer", "minimum": 0}, "t_s": _T, "wall_s": _WALL},
            required=["tick", "t_s"], description="a control instant")
UPLINK = _obj("tandem.Uplink", {"tick": {"type": "integer", "minimum": 0}, "t_s": _T, "data": _B64},
              description="what one control tick wrote to the vehicle link")
MAVLINK_RX = _obj("tandem.MavlinkRx", {"link": {"type": "integer"}, "t_s": _T, "wall_s": _WALL, "data": _B64,
                                       "msg": {"type": "string"}}, required=["link", "t_s", "data", "msg"],
                  description="one MAVLink message handed to the autopilot (its bytes, get_msgbuf)")
MAVLINK_TX = _obj("tandem.MavlinkTx", {"link": {"type": "integer"}, "t_s": _T, "data": _B64,
                                       "msg": {"type": "string"}},
                  description="one MAVLink message the vehicle sent, packed as its link packs it")
AP_TICK = _obj("tandem.AutopilotTick", {"t_s": _T, "wall_s": _WALL}, required=["t_s"],
                description="MavlinkAutopilot.tick")
TEAM_RX = _obj("tandem.TeamRx", {"t_s": _T, "source": {"type": "integer"}, "data": _B64},
               description="a team datagram delivered to this vehicle (in-process team link)")
_STATE_FIELDS = {
    "t_s": _T, "mode": {"type": "string"}, "x_m": _NUM, "y_m": _NUM, "z_m": _NUM,
    "vx_m_s": _NUM, "vy_m_s": _NUM, "vz_m_s": _NUM, "q0": _NUM, "q1": _NUM, "q2": _NUM, "q3": _NUM,
    "wx_rad_s": _NUM, "wy_rad_s": _NUM, "wz_rad_s": _NUM}
_REF = {"type": "number", "description": "the reference position, m (absent: the tick had none)"}
STATE = _obj("tandem.State", {**_STATE_FIELDS, "ref_x_m": _REF, "ref_y_m": _REF, "ref_z_m": _REF},
             required=list(_STATE_FIELDS), description="the estimate the tick flew with, and its reference")
COMMAND = _obj("tandem.Command", {"t_s": _T, "thrust_n": _NUM, "tau_x_nm": _NUM, "tau_y_nm": _NUM,
                                  "tau_z_nm": _NUM}, description="the command of a tick (float64, before the wire)")
MODE = _obj("tandem.Mode", {"t_s": _T, "mode": {"type": "string"}}, description="a mode change")
EVENT = _obj("tandem.Event", {"t_s": _T, "severity": {"type": "string"}, "text": {"type": "string"}},
             description="a FlightCore event")
TRUTH = _obj("tandem.Truth", {"t_s": _T, "x_m": _NUM, "y_m": _NUM, "z_m": _NUM,
                              "q0": _NUM, "q1": _NUM, "q2": _NUM, "q3": _NUM},
             description="the simulated plant's true pose (in-process flights only)")

# Foxglove's well-known schemas (foxglove-sdk schemas/jsonschema/{PoseInFrame,FrameTransforms}.json),
# field for field, descriptions aside (tests/replay/test_viewers.py): a 3D panel shows these
# without configuration.
_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_FG_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM},
            "required": ["x", "y", "z"]}
_FG_QUAT = {"type": "object", "title": "foxglove.Quaternion",
            "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}, "required": ["x", "y", "z", "w"]}
POSE_IN_FRAME = {
    "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame in 3D space",
    "$comment": "Generated by https://github.com/foxglove/foxglove-sdk", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                   "pose": {"type": "object", "title": "foxglove.Pose",
                            "properties": {"position": _FG_VEC3, "orientation": _FG_QUAT},
                            "required": ["position", "orientation"]}},
    "required": ["timestamp", "frame_id", "pose"]}
_FRAME_TRANSFORM = {
    "type": "object", "title": "foxglove.FrameTransform",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                   "translation": _FG_VEC3, "rotation": _FG_QUAT},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]}
FRAME_TRANSFORMS = {
    "title": "foxglove.FrameTransforms", "description": "An array of FrameTransform messages",
    "$comment": "Generated by https://github.com/foxglove/foxglove-sdk", "type": "object",
    "properties": {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}}, "required": ["transforms"]}

# `value` (op "set": a number, string, boolean or null) is left undeclared, which JSON Schema
# allows: a viewer's parser takes one type per declared field and would drop the channel.
AP_CONFIG = _obj("tandem.AutopilotConfig", {"t_s": _T, "op": {"type": "string", "enum": ["add_link", "set"]},
                                             "link": {"type": "integer"}, "team": {"type": "boolean"},
                                             "name": {"type": "string"}}, required=["t_s", "op"],
                 description="the driver's set-up of the autopilot: a link added, an attribute `name` set to `value`")

SCHEMAS = {s["title"]: s for s in (AP_CONFIG, BYTES_AT, TICK, UPLINK, MAVLINK_RX, MAVLINK_TX, AP_TICK, TEAM_RX, STATE,
                                   COMMAND, MODE, EVENT, TRUTH, POSE_IN_FRAME, FRAME_TRANSFORMS)}

# topic -> schema title; /mavlink/<i>/rx|tx are made per link
TOPICS = {
    "/asctec/downlink": "tandem.BytesAt", "/vicon/datagram": "tandem.BytesAt", "/clock/tick": "tandem.Tick",
    "/asctec/uplink": "tandem.Uplink", "/autopilot/tick": "tandem.AutopilotTick", "/team/rx": "tandem.TeamRx",
    "/team/tx": "tandem.BytesAt", "/tandem/state": "tandem.State", "/tandem/command": "tandem.Command",
    "/tandem/mode": "tandem.Mode", "/tandem/events": "tandem.Event", "/tandem/truth": "tandem.Truth",
    "/tandem/pose": "foxglove.PoseInFrame", "/tandem/truth_pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransforms", "/autopilot/config": "tandem.AutopilotConfig",
    "/capture/uplink": "tandem.BytesAt", "/capture/downlink": "tandem.BytesAt",
}
INPUTS = ("/asctec/downlink", "/vicon/datagram", "/clock/tick", "/autopilot/tick", "/team/rx")  # + /mavlink/<i>/rx
OUTPUTS = ("/asctec/uplink", "/team/tx")                                                       # + /mavlink/<i>/tx
METADATA_NAME = "tandem.recording"
FORMAT_VERSION = 1


def schema_of(topic: str) -> str:
    if topic.startswith("/mavlink/"):
        return "tandem.MavlinkRx" if topic.endswith("/rx") else "tandem.MavlinkTx"
    return TOPICS[topic]


def schema_bytes(title: str) -> bytes:
    return json.dumps(SCHEMAS[title], sort_keys=True).encode()

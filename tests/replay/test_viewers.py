"""A recording opens in the viewers people use (issue 13 item 7, docs/recording.md "Opening a
recording"): every channel's JSON schema is one that Foxglove's and Lichtblick's schema parser
accepts (it drops a whole channel otherwise), the pose and transform channels have Foxglove's
own schemas (tests/replay/foxglove/, from npm @foxglove/schemas) and their messages validate
against them, and a fresh recording is strict JSON (no NaN, no null) that every viewer parses.
"""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from onboard.recording import schemas

FOXGLOVE = Path(__file__).resolve().parent / "foxglove"


def lichtblick_problems(schema: dict, path: str = "") -> list[str]:
    """What Lichtblick's parseJsonSchema (packages/mcap-support/src/parseJsonSchema.ts, the
    parser of json channels with a jsonschema schema, inherited from Foxglove Studio) throws on,
    rule for rule: every object's "type" is "object"; every property has one "type" of
    boolean, string (plain or base64), number, integer, object, or an array of one of them
    (base64 not in arrays), or a oneOf of numeric consts. Empty: the channel loads."""
    out = []
    if schema.get("type") != "object":
        return [f"{path or 'root'}: type {schema.get('type')!r}, not 'object'"]
    for name, field in (schema.get("properties") or {}).items():
        where = f"{path}.{name}" if path else name
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                out.append(f"{where}: oneOf alternatives must be numeric consts")
            continue
        t = field.get("type")
        if t in ("boolean", "number", "integer"):
            continue
        if t == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                out.append(f"{where}: contentEncoding {field['contentEncoding']!r}")
        elif t == "object":
            out += lichtblick_problems(field, where)
        elif t == "array":
            items = field.get("items") or {}
            it = items.get("type")
            if it == "object":
                out += lichtblick_problems(items, where + "[]")
            elif it == "string" and items.get("contentEncoding") is not None:
                out.append(f"{where}[]: contentEncoding in an array")
            elif it not in ("boolean", "string", "number", "integer"):
                out.append(f"{where}[]: unsupported item type {it!r}")
        else:
            out.append(f"{where}: unsupported type {t!r}")
    return out


def test_the_lichtblick_rules_reject_what_lichtblick_rejects():
    """The mirror above against what the TypeScript throws for (its parseJsonSchema.test.ts)."""
    obj = {"type": "object", "properties": {}}
    assert lichtblick_problems(obj) == []
    assert lichtblick_problems({"type": "object", "properties": {"a": {"type": ["number", "null"]}}})
    assert lichtblick_problems({"type": "object", "properties": {"a": {"enum": ["x", "y"]}}})
    assert lichtblick_problems({"type": "object", "properties": {"a": {}}})
    assert lichtblick_problems({"type": "object", "properties": {"a": {"type": "null"}}})
    assert lichtblick_problems({"type": "object", "properties": {
        "a": {"type": "array", "items": {"type": "string", "contentEncoding": "base64"}}}})
    assert lichtblick_problems({"type": "object", "properties": {"a": {"oneOf": [{"const": "x"}]}}})
    assert not lichtblick_problems({"type": "object", "properties": {
        "a": {"oneOf": [{"title": "A", "const": 0}, {"title": "B", "const": 1}]},
        "b": {"type": "string", "contentEncoding": "base64"},
        "c": {"type": "array", "items": {"type": "object", "properties": {"d": {"type": "integer"}}}}}})


@pytest.mark.parametrize("title", sorted(schemas.SCHEMAS))
def test_every_channel_schema_is_one_foxglove_and_lichtblick_parse(title):
    schema = json.loads(schemas.schema_bytes(title))
    jsonschema.Draft202012Validator.check_schema(schema)
    assert lichtblick_problems(schema) == []


def _shape(schema):
    """A JSON schema without its prose (description, $comment, $schema)."""
    if isinstance(schema, dict):
        return {k: _shape(v) for k, v in schema.items() if k not in ("description", "$comment", "$schema")}
    if isinstance(schema, list):
        return [_shape(v) for v in schema]
    return schema


@pytest.mark.parametrize("title", ["foxglove.PoseInFrame", "foxglove.FrameTransforms"])
def test_pose_and_transform_schemas_are_foxglove_s_own(title):
    official = json.loads((FOXGLOVE / f"{title.split('.')[1]}.json").read_text())
    assert official["title"] == title
    assert _shape(json.loads(schemas.schema_bytes(title))) == _shape(official)


@pytest.fixture(scope="module")
def fresh_session(tmp_path_factory):
    """A MAVLink session recorded now (tests/replay/regen.py): it has every kind of channel a
    vehicle records, autopilot ones included, and ticks before there is a reference."""
    from tests.replay.regen import record_mavlink_session
    path = tmp_path_factory.mktemp("viewers") / "session.mcap"
    record_mavlink_session(path)
    return path


def _strict(data: bytes):
    def refuse(constant):
        raise ValueError(f"{constant} is not JSON (a browser's JSON.parse refuses it)")
    return json.loads(data, parse_constant=refuse)


def test_a_fresh_recording_is_strict_json_that_validates_and_has_no_nulls(fresh_session):
    """Every message parses as strict JSON, validates against its embedded schema, has no null
    (a missing value is left out), and the pose and transform messages also validate against
    Foxglove's official schemas."""
    official = {f"foxglove.{n}": jsonschema.Draft202012Validator(json.loads((FOXGLOVE / f"{n}.json").read_text()))
                for n in ("PoseInFrame", "FrameTransforms")}
    validators, seen = {}, {}
    with open(fresh_session, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            if schema.id not in validators:
                s = json.loads(schema.data)
                assert lichtblick_problems(s) == [], schema.name
                validators[schema.id] = jsonschema.Draft202012Validator(s)
            d = _strict(message.data)
            validators[schema.id].validate(d)
            assert "null" not in message.data.decode(), (channel.topic, d)
            if schema.name in official:
                official[schema.name].validate(d)
            seen[channel.topic] = schema.name
    assert {"/clock/tick", "/autopilot/tick", "/autopilot/config", "/mavlink/0/rx", "/mavlink/0/tx",
            "/tandem/state", "/tandem/pose", "/tf"} <= set(seen)


def test_a_tick_without_reference_leaves_the_reference_out():
    """FlightCore may fly a tick without a reference (last_reference None): the state message
    then has no ref_* fields, rather than nulls that the schema parser of a viewer refuses."""
    from types import SimpleNamespace

    from onboard.recording.wrappers import _decoded_messages
    from onboard.flight import Mode
    st = SimpleNamespace(t_s=0.1, position_m=[1.0, 2.0, 3.0], velocity_m_s=[0.0] * 3,
                         quaternion=[1.0, 0.0, 0.0, 0.0], angular_velocity_rad_s=[0.0] * 3)
    command = SimpleNamespace(thrust_n=6.0, torque_body_nm=[0.0, 0.0, 0.0])
    validator = jsonschema.Draft202012Validator(schemas.STATE)
    for ref, has_ref in ((None, False), (SimpleNamespace(position_m=[1.0, 2.0, 4.0]), True)):
        seen = {"mode": Mode.HOLDING.value, "n_events": 0}
        out = dict((topic, m) for topic, _, m in _decoded_messages(seen, 5, 0.1, Mode.HOLDING, [], 0, None,
                                                                    st, ref, command, "hummingbird1"))
        state = out["/tandem/state"]
        validator.validate(state)
        assert ("ref_z_m" in state) is has_ref and None not in state.values()
        assert state.get("ref_z_m", 4.0) == 4.0


def test_a_fresh_recording_is_indexed_down_to_every_message(fresh_session):
    """Foxglove's and Lichtblick's MCAP reader (@mcap/core's McapIndexedReader) takes a file
    with chunk indexes as indexed and then finds messages only through message indexes: a chunk
    index without them plays nothing ("Chunks without message indexes are not currently
    supported", seen in Lichtblick); and several files open together (a team, one per vehicle)
    only when each is indexed. So every chunk has a message index for every message in it."""
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader
    with open(fresh_session, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        fh.seek(0)
        records = list(StreamReader(fh, emit_chunks=True).records)
    indexed = sum(len(r.records) for r in records if isinstance(r, MessageIndex))
    assert len([r for r in records if isinstance(r, Chunk)]) == len(summary.chunk_indexes)
    assert indexed == summary.statistics.message_count > 1000


def test_a_fresh_recording_replays_identical(fresh_session):
    """Leaving out a missing wall clock instead of writing null changes nothing replay sees."""
    from onboard.recording.replay import replay_file
    report = replay_file(fresh_session)
    assert report["identical"], report["first_divergence"]
    assert report["ticks_compared"] > 1000


def test_a_cut_inside_a_message_index_is_a_truncated_file_not_damage(fresh_session, tmp_path):
    """A crash can cut the file inside the small message-index records after a chunk; mcap's
    stream reader then fails to unpack a field instead of raising EndOfFile. That is a file
    cut short (replays what it holds), not a damaged one."""
    from onboard.recording.reader import read_recording
    from onboard.recording.replay import replay_file
    with open(fresh_session, "rb") as fh:
        summary = make_reader(fh).get_summary()
    data = fresh_session.read_bytes()
    ci = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    start = min(ci.message_index_offsets.values())
    for cut in (start + 5, start + 12, start + ci.message_index_length - 3):   # length, channel, records
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        rec = read_recording(path)
        assert rec.truncated and rec.count("/clock/tick") > 0
        report = replay_file(path)
        assert report["identical"] and report["truncated"], report["first_divergence"]

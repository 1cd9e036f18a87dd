"""Every input a fuzzer found that broke a parser or handler, replayed (fuzz/regressions/).

A file ``<target>-<what>`` is an input of fuzz/fuzz_<target>.py; each was a crash (an
exception escaping the parser, or an invariant broken) before the fix named in its test
below, and must now pass its harness. The direct tests say what the fix does."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from onboard.config import ConfigError, load_toml
from onboard.model.airframe import load_airframe

FUZZ = Path(__file__).resolve().parents[2] / "fuzz"
sys.path.insert(0, str(FUZZ))
REGRESSIONS = sorted((FUZZ / "regressions").iterdir())


@pytest.mark.parametrize("path", REGRESSIONS, ids=[p.name for p in REGRESSIONS])
def test_regression_input_passes_its_harness(path):
    target = path.name.split("-", 1)[0]
    harness = importlib.import_module(f"fuzz_{target}")
    harness.TestOneInput(path.read_bytes())


def test_toml_that_is_not_utf8_is_a_config_error(tmp_path):
    # fuzz_airframe / fuzz_scenario / fuzz_gains: tomllib let UnicodeDecodeError through
    p = tmp_path / "a.toml"
    p.write_bytes((FUZZ / "regressions" / "airframe-not-utf8.toml").read_bytes())
    with pytest.raises(ConfigError) as e:
        load_airframe(p)
    assert "not UTF-8" in e.value.reason and str(p) in str(e.value)
    with pytest.raises(ConfigError):
        load_toml(tmp_path)          # a directory: OSError, not a traceback


def _capture_with_metadata(tmp_path, meta: bytes, time_base: int = 1) -> Path:
    import struct
    p = tmp_path / "c.tndmcap"
    p.write_bytes(b"TNDMCAP\0" + struct.pack("<HBBQH", 1, time_base, 0, 0, len(meta)) + meta)
    return p


@pytest.mark.parametrize("meta, words", [(b"1", "not a JSON object"), (b"[1, 2]", "not a JSON object"),
                                         (b"[" * 3000, "nested too deeply")])
def test_capture_metadata_must_be_a_json_object(tmp_path, meta, words):
    # fuzz_capture: a number as metadata was accepted, 3000 "[" raised RecursionError
    from onboard.links.capture import CaptureError, read_capture, read_capture_header
    p = _capture_with_metadata(tmp_path, meta)
    with pytest.raises(CaptureError, match=words):
        read_capture_header(p)
    with pytest.raises(CaptureError, match=words):
        list(read_capture(p))


def test_capture_unknown_time_base_is_refused(tmp_path):
    from onboard.links.capture import CaptureError, read_capture_header
    with pytest.raises(CaptureError, match="unknown time base 7"):
        read_capture_header(_capture_with_metadata(tmp_path, b"{}", time_base=7))


@pytest.mark.filterwarnings("error::RuntimeWarning")      # refused with its reason, no numpy warning
def test_a_quaternion_whose_norm_overflows_is_refused():
    # tests/unit/test_properties_mavlink.py: [0, 0, 0, 1.34e154] normalised to a zero quaternion
    from onboard.links.mavlink import frames
    with pytest.raises(frames.FrameError, match="too large"):
        frames.quaternion_from_ned_frd([0.0, 0.0, 0.0, 1.3407807929942597e154])
    assert frames.quaternion_from_ned_frd([0.0, 0.0, 0.0, 3.4e38]).tolist() == [0.0, 0.0, -0.0, -1.0]


@pytest.mark.parametrize("key, value, words", [
    ("airframe_toml", None, "key 'airframe_toml': expected a string, got null"),
    ("vehicle_id", "1", "key 'vehicle_id': expected an integer, got a string"),
    ("vehicle_id", True, "key 'vehicle_id': expected an integer, got true or false"),
    ("rate_hz", [50], "key 'rate_hz': expected an integer or a number, got an array"),
    ("team", 3, "key 'team': expected an object or null, got an integer"),
])
def test_recording_metadata_of_the_wrong_type_is_refused_by_key(tmp_path, capsys, key, value, words):
    # fuzz_recording: "airframe_toml": null reached tempfile's write() as a TypeError traceback
    import json

    from fuzz_recording import mcap_from_document
    from onboard.recording.cli import replay_main
    doc = json.loads((FUZZ / "regressions" / "recording-airframe-null").read_bytes()[1:])
    doc["metadata"]["airframe_toml"] = (FUZZ.parent / "configs" / "vehicles" / "hummingbird.toml").read_text()
    doc["metadata"][key] = value
    path = tmp_path / "r.mcap"
    path.write_bytes(mcap_from_document(doc))
    assert replay_main([str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_a_key_with_a_line_break_keeps_the_refusal_on_one_line(capsys):
    # fuzz_recording: a recording's gain family "path\n..." was echoed into the message
    from fuzz_recording import TestOneInput
    err = ConfigError("gains.toml", "path1\n[airframe]", "unknown gain family")
    assert "\n" not in str(err) and "'path1\\n[airframe]'" in str(err)
    TestOneInput((FUZZ / "regressions" / "recording-gains-newline").read_bytes())   # asserts one line


@pytest.mark.parametrize("command", ['{ plan = "waypoint" }', '["waypoint"]', "3"])
def test_a_mission_command_that_is_not_a_string_is_refused(tmp_path, command):
    # fuzz_mission: `command .plan = "waypoint"` (a table) raised "unhashable type: 'dict'"
    from gcs.errors import GcsError
    from gcs.mission_file import load_mission
    p = tmp_path / "m.toml"
    p.write_text(f"[[item]]\ncommand = {command}\nnorth_m = 1\n")
    with pytest.raises(GcsError, match=r"item\[0\] key 'command': unknown command"):
        load_mission(p)


@pytest.mark.parametrize("north", ["4.4e114", "1e308", "2.0e7"])
def test_a_waypoint_off_the_globe_is_refused(tmp_path, north):
    # fuzz_mission: north_m = 4.4e114 resolved to a latitude that its own QGC WPL could not hold
    from gcs.errors import GcsError
    from gcs.mission_file import load_mission
    p = tmp_path / "m.toml"
    p.write_text(f'[[item]]\ncommand = "takeoff"\nup_m = 1.0\n\n[[item]]\ncommand = "waypoint"\nnorth_m = {north}\neast_m = 0.0\nup_m = 1.0\n')
    plan = load_mission(p)
    with pytest.raises(GcsError, match=r"item\[1\].*off the globe"):
        plan.resolve(47.397742, 8.545594, 488.0)

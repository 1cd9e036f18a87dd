"""Hardware-link replay tests (docs/recording.md): the golden recordings of tests/replay/golden/
— and every recording of `--replay-dir DIR` — replayed through the code under test, every
uplink byte and every MAVLink byte the vehicle sent compared; a changed gain is caught; what
a crash leaves replays; bad files are refused with a reason.

After an intended change of behaviour, re-record the goldens: `python -m tests.replay.regen`
(and review `git diff tests/replay/golden/summary.json`).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from onboard.links.mavlink.params import tandem_parameters
from onboard.recording.rebuild import Overrides, rebuild
from onboard.recording.cli import replay_main
from onboard.recording.reader import read_recording
from onboard.recording.replay import Replay, replay_file

GOLDEN = Path(__file__).resolve().parent / "golden"
PATH1 = GOLDEN / "hinf-quat-path1.mcap"
SESSION = GOLDEN / "mavlink-session.mcap"
ROOT = Path(__file__).resolve().parents[2]


def test_recording_replays_byte_identical(recording_path):
    report = replay_file(recording_path)
    assert report["identical"], report["first_divergence"]
    assert report["ticks_compared"] > 0 and report["mismatches"] == 0
    for topic, c in report["channels"].items():
        if c["replayed"] is not None:
            assert c["replayed"] == c["recorded"], (topic, c)
    assert all(v == 0.0 for v in report["max_abs_diff"].values())


def test_the_goldens_are_the_four_the_issue_names_each_under_a_megabyte():
    names = {p.name for p in GOLDEN.glob("*.mcap")}
    assert names >= {"hinf-quat-path1.mcap", "mavlink-session.mcap", "formation-follower.mcap", "mocap-loss.mcap"}
    for p in GOLDEN.glob("*.mcap"):
        assert p.stat().st_size <= 1_000_000, p
    summary = json.loads((GOLDEN / "summary.json").read_text())
    assert "mocap_lost_descent" in summary["mocap-loss.mcap"]["modes"]
    assert summary["formation-follower.mcap"]["messages"]["/team/rx"] > 500
    assert {"takeoff", "mission", "landing"} <= set(summary["mavlink-session.mcap"]["modes"])
    # what the summary says is what the file holds
    from tests.replay.regen import summarize
    for name in ("mocap-loss.mcap",):
        fresh = summarize(GOLDEN / name)
        assert {k: v for k, v in fresh.items() if k != "bytes"} == {
            k: v for k, v in summary[name].items() if k != "bytes"}


def test_an_in_process_team_recording_replays_its_team_link_through_the_autopilot(tmp_path):
    """An in-process team vehicle has the autopilot `onboard --team` runs: its recording holds
    the team link as MAVLink link 0 — the leader's ODOMETRY, HEARTBEAT and EXTENDED_SYS_STATE
    in, its own team streams out — and replays byte-identical."""
    import re
    from sim_vehicle.experiments.scenario import load_scenario
    from sim_vehicle.flights.team import fly_team_in_process
    text = (ROOT / "tests/replay/scenarios/replay-formation-loss.toml").read_text()
    scenario = tmp_path / "team.toml"
    scenario.write_text(re.sub(r"^duration_s = .*$", "duration_s = 6.0", text, flags=re.M))
    fly_team_in_process(load_scenario(str(scenario)), record=str(tmp_path / "rec"))
    follower = tmp_path / "rec" / "vehicle2.mcap"
    rec = read_recording(follower)
    heard = {(m.data["msg"]) for m in rec.messages if m.topic == "/mavlink/0/rx"}
    assert {"ODOMETRY", "POSITION_TARGET_LOCAL_NED", "HEARTBEAT", "EXTENDED_SYS_STATE"} <= heard, heard
    assert rec.count("/team/rx") == 0 and rec.metadata["autopilot"]["builder"] == "build_autopilot"
    report = replay_file(follower)
    assert report["identical"], report["first_divergence"]
    assert report["channels"]["/mavlink/0/tx"]["replayed"] == report["channels"]["/mavlink/0/tx"]["recorded"] > 100


@pytest.mark.parametrize("path", [PATH1, SESSION], ids=["path1", "mavlink-session"])
def test_onboard_replay_in_a_fresh_process_exits_0(path, tmp_path):
    report = tmp_path / "r.json"
    p = subprocess.run([sys.executable, "-m", "onboard.entry", "replay", str(path), "--report", str(report)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "identical" in p.stdout
    data = json.loads(report.read_text())
    for key in ("identical", "ticks_compared", "first_divergence", "max_abs_diff", "channels", "truncated",
                "wall_s", "realtime_factor"):
        assert key in data
    assert set(data["max_abs_diff"]) == {"thrust_n", "tau_x_nm", "tau_y_nm", "tau_z_nm"}


HINF = [n for n in tandem_parameters("path1").names if n.startswith("HINF_")]


@pytest.fixture(scope="module")
def path1():
    return read_recording(PATH1)


@pytest.mark.parametrize("name", HINF)
def test_a_one_percent_gain_change_is_caught_within_a_second(path1, name):
    value = tandem_parameters("path1").get(name) * 1.01
    t0 = next(m.data["t_s"] for m in path1.messages if m.topic == "/asctec/uplink"
              and m.data["t_s"] > 0.05 and len(m.data["data"]) > 20)
    report = Replay(path1, Overrides(params=(f"{name}={value!r}",)), until_s=t0 + 1.5).run()
    assert not report["identical"], name
    fd = report["first_divergence"]
    assert fd["channel"] == "/asctec/uplink" and fd["field"] in ("thrust_n", "tau_x_nm", "tau_y_nm", "tau_z_nm")
    assert fd["recorded"] != fd["replayed"]
    assert fd["t_s"] - report["first_control_t_s"] <= 1.0, fd


def test_an_unchanged_parameter_value_changes_nothing(path1):
    value = float(rebuild(path1.metadata)[0].core.controller.gains.k_q[0])     # HINF_KQ_XY as flown
    report = Replay(path1, Overrides(params=(f"HINF_KQ_XY={value!r}",)), until_s=3.0).run()
    assert report["identical"], report["first_divergence"]


def test_a_gain_change_in_the_mavlink_session_is_caught():
    report = replay_file(SESSION, Overrides(params=("HINF_KP_Z=30.3",)))
    assert not report["identical"]
    assert report["first_divergence"]["t_s"] >= report["first_control_t_s"]


@pytest.mark.parametrize("controller", ["lqr", "ilqr"])
def test_what_if_another_controller_runs_and_reports(path1, controller):
    report = Replay(path1, Overrides(controller=controller), until_s=2.0).run()
    assert not report["identical"]
    assert report["ticks_compared"] >= 95
    assert report["max_abs_diff"]["thrust_n"] > 0.0
    assert report["replayed_with"]["controller"] == controller


def test_a_recording_cut_in_half_replays_what_it_holds(tmp_path):
    half = tmp_path / "half.mcap"
    data = PATH1.read_bytes()
    half.write_bytes(data[: len(data) // 2])
    report = replay_file(half)
    assert report["truncated"] and report["identical"], report["first_divergence"]
    assert 300 < report["ticks_compared"] < 2007


def _run_replay(capsys, path) -> tuple[int, str]:
    rc = replay_main([str(path)])
    err = capsys.readouterr().err
    return rc, err


def test_bad_files_exit_2_with_one_line(tmp_path, capsys):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    noise = tmp_path / "noise.mcap"
    noise.write_bytes(random.Random(1).randbytes(5000))
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/chatter", "json", sid)
        for i in range(10):
            w.add_message(cid, log_time=i, data=b'{"a": 1}', publish_time=i)
        w.finish()
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(PATH1.read_bytes())
    for i in range(len(data) // 3, len(data) // 3 + 64):      # inside a compressed chunk
        data[i] ^= 0x5A
    damaged.write_bytes(bytes(data))
    expected = {empty: "empty file", noise: "not an MCAP file", foreign: "not a Tandem recording",
                damaged: "damaged", tmp_path / "missing.mcap": "cannot open"}
    for path, words in expected.items():
        rc, err = _run_replay(capsys, path)
        assert rc == 2, (path, err)
        assert words in err and str(path) in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1, err


def test_a_bad_override_exits_2_with_the_reason(capsys):
    assert replay_main([str(PATH1), "--controller", "nonsense"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert replay_main([str(PATH1), "--param", "TDM_PATH=1"]) == 2
    assert "no autopilot" in capsys.readouterr().err
    assert replay_main([str(PATH1), "--param", "HINF_KQ_XY=99"]) == 2
    assert "outside" in capsys.readouterr().err


def test_every_channel_validates_against_its_json_schema():
    """Read back with mcap's own (indexed) reader; every message against its channel's schema."""
    for path in sorted(GOLDEN.glob("*.mcap")):
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            assert summary is not None and summary.chunk_indexes
            validators = {}
            seen = set()
            for schema, channel, message in reader.iter_messages():
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                v = validators.get(schema.id)
                if v is None:
                    s = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(s)
                    v = validators[schema.id] = jsonschema.Draft202012Validator(s)
                v.validate(json.loads(message.data))
                seen.add((channel.topic, schema.name))
        names = dict(seen)
        assert names["/tandem/pose"] == "foxglove.PoseInFrame" and names["/tf"] == "foxglove.FrameTransforms"
        assert names["/clock/tick"] == "tandem.Tick"


def test_replay_report_and_plot(tmp_path):
    report = tmp_path / "r.json"
    rc = replay_main([str(GOLDEN / "mocap-loss.mcap"), "--param", "HINF_KQ_XY=0.505", "--report", str(report),
                      "--plot", str(tmp_path / "plots"), "--quiet"])
    assert rc == 1
    data = json.loads(report.read_text())
    fd = data["first_divergence"]
    assert set(fd) == {"tick", "t_s", "channel", "field", "recorded", "replayed"}
    assert (tmp_path / "plots" / "replay_commands.png").stat().st_size > 10_000


def test_replay_at_a_rate_keeps_to_the_clock():
    report = replay_file(GOLDEN / "mocap-loss.mcap", until_s=1.0, rate=2.0)
    assert report["identical"]
    assert 0.45 <= report["wall_s"] <= 1.5          # 1 s of flight at 2x real time


def test_capture_to_mcap_converts_a_tndmcap_capture(tmp_path, capsys):
    from onboard.entry import main
    from onboard.links.capture import DOWNLINK, UPLINK, CaptureWriter, TIME_BASE_SIM
    clock = iter([0.0, 0.01, 0.02, 0.03])
    cap = tmp_path / "link.cap"
    with CaptureWriter(cap, metadata={"end": "onboard"}, clock=lambda: next(clock), time_base=TIME_BASE_SIM) as w:
        w.write(UPLINK, b"\x01\x02")
        w.write(DOWNLINK, b"\x03\x04\x05")
        w.write(UPLINK, b"\x06")
    out = tmp_path / "link.mcap"
    assert main(["capture-to-mcap", str(cap), str(out)]) == 0
    with open(out, "rb") as fh:
        msgs = [(c.topic, json.loads(m.data)) for _, c, m in make_reader(fh).iter_messages()]
    assert [t for t, _ in msgs] == ["/capture/uplink", "/capture/downlink", "/capture/uplink"]
    assert msgs[1][1]["data"] == "AwQF" and abs(msgs[1][1]["t_s"] - 0.02) < 1e-9
    capsys.readouterr()
    assert main(["replay", str(out)]) == 2                # bytes only: nothing to rebuild a node from
    assert "no /clock/tick" in capsys.readouterr().err
    assert main(["capture-to-mcap", str(tmp_path / "nope.cap"), str(out)]) == 2


def test_replay_dir_option_is_documented():
    text = (ROOT / "docs" / "recording.md").read_text()
    assert "--replay-dir" in text and "python -m tests.replay.regen" in text
    assert os.path.exists(ROOT / "tests" / "conftest.py")


def test_refly_of_the_mavlink_session_follows_the_recording():
    from sim_vehicle.flights.refly import refly
    same = refly(SESSION)
    assert same["same_modes"], (same["modes_recorded"], same["modes_reflown"])
    assert same["rmse_3d_m"] <= 0.05 and same["samples"] > 200
    assert {"takeoff", "mission", "landing"} <= set(same["modes_reflown"])
    off = refly(SESSION, Overrides(params=("HINF_KP_XY=4.8", "HINF_KV_XY=4.8")))      # 20 % off
    assert off["max_deviation_m"] > same["max_deviation_m"] and off["rmse_3d_m"] > 1e-4
    for key in ("rmse_m", "max_deviation_m", "modes_recorded", "modes_reflown"):
        assert key in off


def test_sim_vehicle_refly_cli(tmp_path, capsys):
    from sim_vehicle.cli import main
    out = tmp_path / "refly.json"
    assert main(["refly", str(GOLDEN / "mocap-loss.mcap"), "--json", str(out), "--tolerance-m", "0.1"]) == 0
    data = json.loads(out.read_text())
    assert "mocap_lost_descent" in data["modes_reflown"] and data["mocap_outages_s"]
    assert main(["refly", str(tmp_path / "nope.mcap")]) == 2
    assert "cannot open" in capsys.readouterr().err


def test_regen_check_says_what_changed_in_a_summary():
    from tests.replay.regen import _comparable, _differences
    old = {"bytes": 100, "ticks": 10, "messages": {"/tandem/state": 50, "/asctec/uplink": 9},
           "output_sha256": {"/asctec/uplink": "aa"}, "modes": ["flying"]}
    new = {"bytes": 90, "ticks": 10, "messages": {"/tandem/state": 10, "/asctec/uplink": 9, "/tf": 10},
           "output_sha256": {"/asctec/uplink": "bb"}, "modes": ["flying"]}
    assert _differences(_comparable(old), _comparable(new)) == ["messages./tandem/state: 50 -> 10", "messages./tf: None -> 10",
                                      "output_sha256./asctec/uplink: 'aa' -> 'bb'"]
    assert _differences(old, old) == []

"""The command lines users and scripts rely on: `sim_vehicle fly ... --json -` and its keys,
refusals with file, key and reason, and the `gcs` placeholder."""

from __future__ import annotations

import json
import subprocess
import sys

CONTRACT_TOP = {"scenario", "condition", "controller", "duration_s", "capture_s", "caught_s", "wall_s",
                "realtime_factor", "vehicles"}
ERROR_KEYS = {"x_m", "y_m", "z_m", "q0", "q1", "q2", "q3"}


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


def test_fly_json_on_stdout_carries_the_contract_keys():
    p = _run("sim_vehicle.cli", "fly", "hinf-quat-attitude", "--json", "-", "--quiet")
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert CONTRACT_TOP <= set(data)
    assert data["scenario"] == "hinf-quat-attitude" and data["condition"] == "nominal"
    v = data["vehicles"]["1"]
    assert v["role"] == "single"
    for key in ("rmse", "rmse_after_capture", "max_abs_error_after_capture"):
        assert set(v[key]) == ERROR_KEYS
        assert all(isinstance(x, float) for x in v[key].values())
    assert set(v["link"]) == {"frames_sent", "frames_bad", "command_timeouts"}
    assert v["link"]["frames_sent"] > 400 and v["link"]["frames_bad"] == 0
    assert 0.0 < data["caught_s"] <= 2.0


def test_invalid_scenario_is_refused_with_file_key_and_reason(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = 10\n[controller]\nname = "hinf-quat"\ngains = "path1"\n'
                   '[path]\nname = "path1"\n[[vehicles]]\nquaternion = [1.0, 0.2, 0.0, 0.0]\n')
    p = _run("sim_vehicle.cli", "fly", str(bad))
    assert p.returncode == 2
    assert f"{bad}: vehicles[0].quaternion: must be a unit quaternion" in p.stderr
    assert p.stdout == ""


def test_unknown_condition_lists_the_available_ones():
    p = _run("sim_vehicle.cli", "fly", "hinf-quat-path1", "--condition", "windy")
    assert p.returncode == 2
    assert "no condition 'windy'" in p.stderr and "disturbed" in p.stderr and "plus30" in p.stderr


def test_gcs_without_a_command_is_a_usage_error():
    p = _run("gcs.cli")
    assert p.returncode == 2 and "usage: gcs" in p.stderr


def test_onboard_param_overrides_are_checked_like_a_param_set():
    bad = _run("onboard.cli", "--vehicle", "udp:127.0.0.1:9", "--path", "path1", "--gains", "path1",
               "--mavlink", "udp:127.0.0.1:9", "--param", "TDM_LINK_TO_S=9")
    assert bad.returncode == 2 and "TDM_LINK_TO_S=9 out of range" in bad.stderr
    unknown = _run("onboard.cli", "--vehicle", "udp:127.0.0.1:9", "--path", "path1", "--gains", "path1",
                   "--mavlink", "udp:127.0.0.1:9", "--param", "NOPE=1")
    assert unknown.returncode == 2 and "known NAME" in unknown.stderr
    no_mavlink = _run("onboard.cli", "--vehicle", "udp:127.0.0.1:9", "--path", "path1", "--gains", "path1",
                      "--param", "TDM_LINK_TO_S=0.5")
    assert no_mavlink.returncode == 2 and "--param needs --mavlink" in no_mavlink.stderr

"""Where the command mode is chosen: the scenario ([controller] command_mode, per
[[vehicles]] entry), `sim_vehicle fly --command-mode`, `onboard --command-mode` and the
process command lines; bad values refused with file, key and reason."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from onboard.config import ConfigError
from sim_vehicle.experiments.scenario import load_scenario

BASE = """
name = "t"
[controller]
name = "hinf-quat"
gains = "path1"
{controller}
[path]
name = "path1"
[[vehicles]]
id = 1
{v1}
[[vehicles]]
id = 2
position_m = [2.0, 0.0, 0.0]
"""


def scenario(tmp_path, controller="", v1=""):
    p = tmp_path / "t.toml"
    p.write_text(textwrap.dedent(BASE.format(controller=controller, v1=v1)))
    return load_scenario(str(p))


def test_default_is_thrust_torque_and_the_key_and_a_vehicle_override_are_read(tmp_path):
    sc = scenario(tmp_path)
    assert sc.command_mode == "thrust-torque"
    assert [sc.command_mode_for(v) for v in sc.vehicles] == ["thrust-torque"] * 2
    sc = scenario(tmp_path, controller='command_mode = "attitude"', v1='command_mode = "thrust-torque"')
    assert [sc.command_mode_for(v) for v in sc.vehicles] == ["thrust-torque", "attitude"]
    every = sc.with_command_mode("attitude")
    assert [every.command_mode_for(v) for v in every.vehicles] == ["attitude", "attitude"]
    assert sc.with_command_mode(None) is sc


@pytest.mark.parametrize("controller, v1, key", [
    ('command_mode = "torque"', "", "controller.command_mode"),
    ("", 'command_mode = "ll"', "command_mode"),
    ("command_mode = 1", "", "controller.command_mode"),
])
def test_bad_command_modes_are_refused_naming_the_key(tmp_path, controller, v1, key):
    with pytest.raises(ConfigError) as e:
        scenario(tmp_path, controller, v1)
    assert key in str(e.value) and "t.toml" in str(e.value)


def test_the_process_command_lines_carry_the_mode(tmp_path):
    from sim_vehicle.flights.run import onboard_command, plan_vehicles
    sc = scenario(tmp_path, controller='command_mode = "attitude"')
    v = plan_vehicles(sc, 1)[0]
    cmd = onboard_command(sc, v, "serial:/dev/null:57600", 1.0, tmp_path)
    assert cmd[cmd.index("--command-mode") + 1] == "attitude"
    assert "--command-mode" not in onboard_command(scenario(tmp_path), v, "serial:/dev/null:57600", 1.0, tmp_path)


def test_cli_flags_are_checked():
    p = subprocess.run([sys.executable, "-m", "onboard.cli", "--vehicle", "udp:127.0.0.1:9", "--path", "path1",
                        "--gains", "path1", "--command-mode", "torque"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--command-mode" in p.stderr
    p = subprocess.run([sys.executable, "-m", "onboard.cli", "--vehicle", "udp:127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--path, --gains" in p.stderr
    p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "fly", "hinf-quat-path1", "--command-mode", "x"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--command-mode" in p.stderr


def test_build_node_refuses_an_unknown_mode():
    from onboard.cli import build_node
    from onboard.control.attitude_mode import CommandModeError
    from onboard.model.airframe import DEFAULT_AIRFRAME
    with pytest.raises(CommandModeError):
        build_node(1, DEFAULT_AIRFRAME, "path1", "hinf-quat", "path1", command_mode="ll")
    node = build_node(1, DEFAULT_AIRFRAME, "path1", "hinf-quat", "path1", command_mode="attitude")
    assert node.core.command_mode == "attitude"


def test_the_attitude_lead_is_settable_and_checked():
    from onboard.cli import build_node
    from onboard.model.airframe import DEFAULT_AIRFRAME
    node = build_node(1, DEFAULT_AIRFRAME, "path1", "hinf-quat", "path1", command_mode="attitude",
                      attitude_lead_s=0.05)
    assert node.attitude_commander.lead_s == 0.05
    with pytest.raises(ValueError, match="lead_s"):
        build_node(1, DEFAULT_AIRFRAME, "path1", "hinf-quat", "path1", attitude_lead_s=float("nan"))

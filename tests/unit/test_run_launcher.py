"""`sim_vehicle run` without processes: where the vehicles start, the exact command lines
of serve and onboard, the VEHICLE line, the scaled clock, the served vehicle."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from sim_vehicle.cli import main
from sim_vehicle.flights.run import (PortPlan, onboard_command, plan_vehicles, serve_command, vehicle_line)
from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.flights.serve import SimClock, served_vehicle
from sim_vehicle.flights.supervisor import describe_returncode, exit_report, parent_death_preexec, pdeathsig_available

WORK = Path("/tmp/w")


def test_default_scenario_is_on_the_ground_and_vehicles_are_spaced_2_m_east():
    sc = load_scenario("sitl")
    assert (sc.kind, sc.controller, sc.gains, sc.path) == ("path", "hinf-quat", "path1", "exp-hover")
    assert len(sc.vehicles) == 1 and sc.vehicles[0].start == "ground" and sc.vehicles[0].position_m == (0, 0, 0)
    plans = plan_vehicles(sc, 3)
    assert [v.sysid for v in plans] == [1, 2, 3]
    assert [v.position_m for v in plans] == [(0.0, 0.0, 0.0), (0.0, -2.0, 0.0), (0.0, -4.0, 0.0)]
    assert [(v.mocap_port, v.mavlink_port, v.mavlink_local_port, v.gcs_port, v.gcs_local_port) for v in plans] == [
        (51001, 14540, 14580, 14550, 18570), (51002, 14541, 14581, 14550, 18571),
        (51003, 14542, 14582, 14550, 18572)]


def test_a_scenario_listing_n_vehicles_places_them_itself():
    sc = load_scenario("sitl")
    two = dataclasses.replace(sc, vehicles=(dataclasses.replace(sc.vehicles[0], position_m=(1.0, 2.0, 0.0)),
                                            dataclasses.replace(sc.vehicles[0], id=2, position_m=(3.0, 4.0, 0.0))))
    assert [v.position_m for v in plan_vehicles(two, 2)] == [(1.0, 2.0, 0.0), (3.0, 4.0, 0.0)]
    assert [v.position_m for v in plan_vehicles(two, 3)][2] == (0.0, -4.0, 0.0)   # not N: spaced
    ports = PortPlan(mocap=40000, mavlink=41000, mavlink_local=42000, gcs=43000, gcs_local=44000)
    assert plan_vehicles(sc, 2, ports)[1].mavlink_local_port == 42001


def test_onboard_gets_the_contract_command_line():
    sc = load_scenario("sitl")
    v = plan_vehicles(sc, 2)[1]
    cmd = onboard_command(sc, v, "serial:/dev/pts/9:57600", 2.0, WORK)
    assert cmd[:3] == [sys.executable, "-m", "onboard.cli"]
    line = " ".join(cmd[3:])
    assert line.startswith("--vehicle serial:/dev/pts/9:57600 --mocap udp:127.0.0.1:51002 --id 2 --gains path1 "
                           "--path exp-hover --mavlink udp:127.0.0.1:14541/14581 "
                           "--mavlink udp:127.0.0.1:14550/18571 --time-scale 2 "
                           "--log /tmp/w/onboard2.csv --summary /tmp/w/onboard2.json"), line
    assert "--param" not in cmd          # hardware defaults unless asked
    with_params = onboard_command(sc, v, "serial:/dev/pts/9:57600", 2.0, WORK, ("TDM_LINK_TO_S=0.5", "COM_OF_LOSS_T=2"))
    assert with_params[-4:] == ["--param", "TDM_LINK_TO_S=0.5", "--param", "COM_OF_LOSS_T=2"]


def test_serve_gets_id_position_speedup_and_its_mocap_port():
    sc = load_scenario("sitl")
    v = plan_vehicles(sc, 2)[1]
    cmd = serve_command(sc, "plus30", v, 3.0, WORK)
    assert cmd[1:4] == ["-m", "sim_vehicle.cli", "serve"]
    line = " ".join(cmd[4:])
    for part in ("--condition plus30", "--mocap-port 51002", "--vehicle-id 2", "--position-m=0,-2,0",
                 "--speedup 3", "--summary /tmp/w/vehicle2.json"):
        assert part in line, part
    assert "--position-m=0,0,0" in " ".join(serve_command(sc, "nominal", plan_vehicles(sc, 1)[0], 1.0, WORK))


def test_vehicle_line():
    v = plan_vehicles(load_scenario("sitl"), 2)[1]
    assert vehicle_line(v, "serial:/dev/pts/9:57600", WORK) == (
        "VEHICLE 2 mavlink udp:127.0.0.1:14541 gcs udp:127.0.0.1:14550 link serial:/dev/pts/9:57600 "
        "mocap udp:127.0.0.1:51002 log /tmp/w")


def test_sim_clock_scales_time_and_sleeps():
    now = [100.0]
    clock = SimClock(4.0, monotonic=lambda: now[0])
    assert clock() == 0.0
    clock.start()
    now[0] = 102.5
    assert clock() == pytest.approx(10.0) and clock.wall_s(1.0) == 0.25
    one = SimClock(monotonic=lambda: now[0])
    one.start()
    now[0] = 103.0
    assert one() == 103.0 - 102.5 and one.wall_s(0.003) == 0.003     # K = 1: exactly as before
    with pytest.raises(ValueError):
        SimClock(0.0)


def test_served_vehicle_id_and_position():
    sc = load_scenario("sitl")
    assert served_vehicle(sc) == sc.vehicles[0]
    spec = served_vehicle(sc, vehicle_id=3, position_m=(1.0, -2.0, 0.5))
    assert spec.id == 3 and spec.position_m == (1.0, -2.0, 0.5) and spec.start == "ground"
    with pytest.raises(ValueError):
        served_vehicle(sc, position_m=(1.0, 2.0))


@pytest.mark.parametrize("args", [["--position-m", "1,2"], ["--vehicle-id", "0"], ["--speedup", "0"],
                                  ["--speedup", "x"], ["--pty-fds", "x"], ["--pty-fds", "7"],
                                  ["--pty-fds", "1,2"], ["--pty-fds", "9998,9999"]])
def test_serve_refuses_bad_options(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["serve", "sitl", *args])
    assert exc.value.code == 2
    if args[0] == "--pty-fds":
        assert "two open file descriptors MASTER,SLAVE" in capsys.readouterr().err


def test_serve_refuses_a_launchers_pty_for_a_udp_link(capsys):
    import os

    from sim_vehicle.links.serial_link import open_raw_pty
    fds = open_raw_pty()
    try:
        assert main(["serve", "sitl", "--link", "udp:127.0.0.1:5760", "--pty-fds", f"{fds[0]},{fds[1]}"]) == 2
    finally:
        for fd in fds:
            os.close(fd)
    assert "--pty-fds is a pty link's" in capsys.readouterr().err


def test_run_refuses_an_unknown_condition_before_starting_anything(capsys):
    assert main(["run", "-n", "2", "--condition", "windy"]) == 2
    assert "no condition 'windy'" in capsys.readouterr().err


def test_supervisor_helpers():
    assert describe_returncode(-9) == "exit code -9 (killed by SIGKILL)"
    assert describe_returncode(3) == "exit code 3"
    assert callable(parent_death_preexec())
    if sys.platform.startswith("linux"):
        assert pdeathsig_available()


def test_a_dead_childs_report_says_how_it_died_and_the_end_of_its_stderr(tmp_path):
    err = tmp_path / "onboard.err"
    err.write_text("x" * 3000 + "\nonboard: cannot open serial:/dev/pts/9\n")
    report = exit_report("onboard of vehicle 2", 1, err)
    assert report.startswith("onboard of vehicle 2 exited with exit code 1: ")
    assert report.endswith("cannot open serial:/dev/pts/9") and len(report) < 2100
    err.write_text("")
    assert exit_report("serve", -9, err) == "serve exited with exit code -9 (killed by SIGKILL) (nothing on its stderr)"
    assert exit_report("serve", -15, tmp_path / "missing") == \
        "serve exited with exit code -15 (killed by SIGTERM) (nothing on its stderr)"

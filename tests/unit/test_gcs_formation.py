"""`gcs formation`: argument parsing and refusals (exit 2, nothing sent), the star / chain
parameter plans, and the measured geometry against hand-computed cases."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from gcs.cli import _join_signed_values, build_parser, main
from gcs.errors import GcsError
from gcs.formation import (Measured, desired_position_error_m, formation_errors, formation_plan,
                           measure_formation, parse_angle_deg, parse_sysid_list, wrap_deg)
from onboard.guidance.formation import FormationGeometry, heading_quaternion


# -- parsing -------------------------------------------------------------------------------

@pytest.mark.parametrize("text, deg", [
    ("15", 15.0), ("-15", -15.0), ("-15deg", -15.0), ("180deg", 180.0), ("15°", 15.0),
    ("0.5rad", math.degrees(0.5)), ("-3.14159265rad", -180.0), (".5", 0.5), ("1e1", 10.0),
    (" 90 DEG ", 90.0),
])
def test_angles_take_deg_and_rad_suffixes_and_bare_numbers_are_degrees(text, deg):
    assert parse_angle_deg(text) == pytest.approx(deg, abs=1e-6)


@pytest.mark.parametrize("text", ["", "deg", "15 grad", "1.2.3", "nan", "inf", "15x"])
def test_bad_angles_are_refused(text):
    with pytest.raises(ValueError):
        parse_angle_deg(text)


def test_sysid_lists():
    assert parse_sysid_list("2,3") == [2, 3]
    assert parse_sysid_list(" 4 ") == [4]
    for bad in ("", "2,", "0", "255", "a"):
        with pytest.raises(ValueError):
            parse_sysid_list(bad)


def test_negative_angles_after_an_option_are_joined_for_argparse():
    assert _join_signed_values(["formation", "start", "--sigma", "-15deg", "--rho", "-.2rad"]) == \
        ["formation", "start", "--sigma=-15deg", "--rho=-.2rad"]
    assert _join_signed_values(["--sigma", "--rho"]) == ["--sigma", "--rho"]
    args = build_parser().parse_args(_join_signed_values(
        ["formation", "start", "--leader", "1", "--followers", "2,3", "--d", "2", "--rho", "0",
         "--sigma", "-15deg", "--shape", "chain", "--timeout-s", "1.5", "--separation-m", "0.7"]))
    assert (args.leader, args.followers, args.d, args.rho, args.sigma, args.shape) == \
        (1, [2, 3], 2.0, 0.0, -15.0, "chain")
    assert args.leader_timeout_s == 1.5 and args.separation_m == 0.7
    assert args.timeout_s == 3.0                      # the discovery window is not touched


@pytest.fixture
def listener():
    """Stands in for a vehicle the GCS would send to: nothing may arrive."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    yield s
    s.close()


def _nothing_sent(sock) -> bool:
    try:
        sock.recv(65535)
        return False
    except socket.timeout:
        return True


@pytest.mark.parametrize("extra, message", [
    (["--followers", "1,2"], "the leader 1 is listed as a follower"),
    (["--followers", "2,3,2"], "duplicate followers: 2"),
    (["--followers", "2", "--rho", "100"], "--rho must be within [-90, 90]"),
    (["--followers", "2", "--d", "0.5"], "is not below --d"),
])
def test_start_refusals_exit_2_before_anything_is_sent(extra, message, listener, capsys):
    url = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    argv = ["--connect", url, "--timeout-s", "0.3", "formation", "start", "--leader", "1", *extra]
    if "--d" not in extra:
        argv += ["--d", "2"]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert _nothing_sent(listener)


@pytest.mark.parametrize("argv", [
    ["formation", "start", "--leader", "1", "--followers", "2", "--d", "-2"],
    ["formation", "start", "--leader", "1", "--followers", "2", "--d", "2", "--sigma", "3x"],
    ["formation", "start", "--leader", "0", "--followers", "2", "--d", "2"],
    ["formation", "start", "--leader", "1", "--followers", "2,x", "--d", "2"],
    ["formation", "start", "--leader", "1", "--followers", "2"],             # --d required
    ["formation", "relay", "--leader", "1,1"],
    ["formation", "stop", "--followers", "2,2"],
    ["formation", "relay", "--leader", "1", "--rate-hz", "0"],
])
def test_bad_command_lines_exit_2(argv, listener, capsys):
    url = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    assert main(["--connect", url, "--timeout-s", "0.3", *argv]) == 2
    assert _nothing_sent(listener)


def test_an_unheard_vehicle_is_refused_before_any_parameter_is_set(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    assert main(["--connect", f"udpin:127.0.0.1:{port}", "--timeout-s", "0.3", "formation",
                 "start", "--leader", "1", "--followers", "7", "--d", "2"]) == 1
    err = capsys.readouterr().err
    assert "unknown vehicle" in err and "1, 7" in err and "nothing was sent" in err


# -- parameter plans -----------------------------------------------------------------------

def test_star_plan_every_follower_follows_the_leader_with_the_same_offset():
    plans = formation_plan(1, [2, 3], shape="star", distance_m=2.0, incidence_deg=0.0,
                           bearing_deg=-15.0, timeout_s=1.0, separation_m=0.8)
    assert [(p.sysid, p.target) for p in plans] == [(2, 1), (3, 1)]
    assert plans[0].params == (("TDM_FOL_LEAD", 1), ("TDM_FOL_HEAD", 0), ("TDM_FOL_D", 2.0), ("TDM_FOL_RHO", 0.0),
                               ("TDM_FOL_SIG", -15.0), ("TDM_FOL_TO_S", 1.0), ("TDM_SEP_MIN", 0.8))
    assert isinstance(plans[0].params[0][1], int)


def test_chain_plan_each_follows_the_previous_one():
    plans = formation_plan(5, [3, 2, 9], shape="chain", distance_m=1.5, separation_m=0.5)
    assert [(p.sysid, p.target) for p in plans] == [(3, 5), (2, 3), (9, 2)]
    assert [dict(p.params)["TDM_FOL_LEAD"] for p in plans] == [5, 3, 2]
    # predecessor–leader following: every follower of the chain takes its feed-forward from the head
    assert [dict(p.params)["TDM_FOL_HEAD"] for p in plans] == [5, 5, 5]


def test_bearing_outside_plus_minus_180_is_wrapped():
    assert dict(formation_plan(1, [2], distance_m=2, bearing_deg=270.0)[0].params)["TDM_FOL_SIG"] == -90.0
    assert dict(formation_plan(1, [2], distance_m=2, bearing_deg=180.0)[0].params)["TDM_FOL_SIG"] == 180.0
    assert dict(formation_plan(1, [2], distance_m=2, bearing_deg=-540.0)[0].params)["TDM_FOL_SIG"] == 180.0


@pytest.mark.parametrize("kw, message", [
    (dict(followers=[]), "no followers"),
    (dict(followers=[2, 2]), "duplicate"),
    (dict(followers=[1]), "listed as a follower"),
    (dict(shape="ring"), "unknown team shape"),
    (dict(incidence_deg=-91.0), "--rho"),
    (dict(timeout_s=0.0), "--timeout-s"),
    (dict(separation_m=-1.0), "--separation-m"),
    (dict(distance_m=0.0), "--d"),
])
def test_plan_refusals(kw, message):
    args = dict(followers=[2], shape="star", distance_m=2.0)
    args.update(kw)
    followers = args.pop("followers")
    with pytest.raises(GcsError) as e:
        formation_plan(1, followers, **args)
    assert e.value.code == "USAGE" and message in e.value.reason


# -- geometry ------------------------------------------------------------------------------
# Tandem world: x north, y west, z up; p_F = p_L − Rz(ψ) d [cosρ cosσ, cosρ sinσ, sinρ].

R2 = math.sqrt(2.0)


@pytest.mark.parametrize("leader, yaw_deg, follower, d, rho_deg, sigma_deg", [
    # yaw 0: behind (south) is σ 0, north is σ 180, west (+y) is σ −90, east (−y) is σ 90
    ((0, 0, 1.5), 0, (-2, 0, 1.5), 2.0, 0.0, 0.0),
    ((0, 0, 1.5), 0, (2, 0, 1.5), 2.0, 0.0, 180.0),
    ((0, 0, 1.5), 0, (0, 2, 1.5), 2.0, 0.0, -90.0),
    ((0, 0, 1.5), 0, (0, -2, 1.5), 2.0, 0.0, 90.0),          # the SITL start: 2 m east
    # yaw 90° (facing +y, west): behind is −y (east)
    ((0, 0, 1.5), 90, (0, -2, 1.5), 2.0, 0.0, 0.0),
    ((0, 0, 1.5), 90, (2, 0, 1.5), 2.0, 0.0, 90.0),
    # yaw −90° (facing east): 2 m east is straight ahead
    ((0, 0, 1.5), -90, (0, -2, 1.5), 2.0, 0.0, 180.0),
    # yaw 180° (facing south): 2 m north is behind
    ((1, 1, 1), 180, (3, 1, 1), 2.0, 0.0, 0.0),
    # yaw 45°, follower 1 m south and 1 m east of the leader: right behind
    ((0, 0, 0), 45, (-1, -1, 0), R2, 0.0, 0.0),
    # ρ: 1 m below and 1 m behind → ρ 45°; 1 m above → ρ −45°
    ((0, 0, 2), 0, (-1, 0, 1), R2, 45.0, 0.0),
    ((0, 0, 1), 0, (-1, 0, 2), R2, -45.0, 0.0),
    # docs/formation.md's example: d 2, ρ 15°, σ −90°, yaw 0 → p_L + [0, 1.932, −0.518]
    ((0, 0, 1.5), 0, (0, 1.9318517, 1.5 - 0.5176381), 2.0, 15.0, -90.0),
    # yaw 30°, ρ 30°, σ 60° (hand: u = [cos30 cos60, cos30 sin60, sin30] = [.4330, .75, .5];
    # Rz(30°) u = [.4330·.8660 − .75·.5, .4330·.5 + .75·.8660, .5] = [−.0000, .8660, .5])
    ((0, 0, 0), 30, (0, -0.8660254 * 2, -1.0), 2.0, 30.0, 60.0),
])
def test_measured_geometry_against_hand_computed_cases(leader, yaw_deg, follower, d, rho_deg, sigma_deg):
    m = measure_formation(leader, math.radians(yaw_deg), follower)
    assert m.distance_m == pytest.approx(d, abs=1e-6)
    assert math.degrees(m.incidence_rad) == pytest.approx(rho_deg, abs=1e-5)
    assert wrap_deg(math.degrees(m.bearing_rad) - sigma_deg) == pytest.approx(0.0, abs=1e-5)
    # ... and it is where FormationGeometry puts the follower: zero position error
    assert desired_position_error_m(leader, math.radians(yaw_deg), follower, d, rho_deg, sigma_deg) \
        == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("yaw_deg", [-170.0, -90.0, -15.0, 0.0, 33.0, 90.0, 180.0])
@pytest.mark.parametrize("rho_deg, sigma_deg", [(0.0, 0.0), (20.0, -90.0), (-40.0, 135.0), (10.0, 180.0)])
def test_measure_inverts_the_vehicles_geometry(yaw_deg, rho_deg, sigma_deg):
    p_l = np.array([1.0, -2.0, 1.5])
    g = FormationGeometry(2.5, math.radians(rho_deg), math.radians(sigma_deg))
    p_f = g.desired_position(p_l, heading_quaternion(math.radians(yaw_deg)))
    m = measure_formation(p_l, math.radians(yaw_deg), p_f)
    assert m.distance_m == pytest.approx(2.5)
    assert math.degrees(m.incidence_rad) == pytest.approx(rho_deg, abs=1e-9)
    assert wrap_deg(math.degrees(m.bearing_rad) - sigma_deg) == pytest.approx(0.0, abs=1e-9)


def test_errors_are_measured_minus_desired_and_the_bearing_wraps():
    m = Measured(2.1, math.radians(2.0), math.radians(-179.0))
    e_d, e_rho, e_sig = formation_errors(2.0, 0.0, 180.0, m)
    assert e_d == pytest.approx(0.1) and e_rho == pytest.approx(2.0) and e_sig == pytest.approx(1.0)
    # the SITL start (2 m east, leader at yaw 0) against σ 180°: a quarter turn off
    m0 = measure_formation((0, 0, 1.5), 0.0, (0, -2, 1.5))
    assert formation_errors(2.0, 0.0, 180.0, m0)[2] == pytest.approx(-90.0)
    assert desired_position_error_m((0, 0, 1.5), 0.0, (0, -2, 1.5), 2.0, 0.0, 180.0) == pytest.approx(2 * R2)


def test_degenerate_cases():
    m = measure_formation((0, 0, 1), 0.0, (0, 0, 1))
    assert m.distance_m == 0.0 and math.isnan(m.bearing_rad)
    m = measure_formation((0, 0, 2), 0.3, (0, 0, 1))           # straight below: no bearing
    assert m.distance_m == pytest.approx(1.0) and math.degrees(m.incidence_rad) == pytest.approx(90.0)
    assert math.isnan(m.bearing_rad) and math.isnan(formation_errors(1.0, 90.0, 0.0, m)[2])

"""The attitude command mode (CONTROL_LL to the LLP's own attitude controller).

Wire compatibility with the stock ETH firmware's ground side: the frames Tandem sends must be
byte-identical to what ETH's asctec_hl_interface sends for the same roll, pitch, yaw rate and
thrust. The reference below is written from ETH's source, not from Tandem's codec:
ethz-asl/asctec_mav_framework, ``asctec_hl_interface/src/hl_interface.cpp``
(``HLInterface::sendAccCommandLL``, k_stick = 25 and k_stick_yaw = 120 by default, thrust
``z·4096`` for z = 0..1, yaw clamped to ±1700), ``asctec_hl_comm/include/asctec_hl_comm/
HL_interface.h`` (``HLI_CMD_LL``: int16 x = pitch, y = roll, yaw, z = thrust;
``HLI_PACKET_ID_CONTROL_LL`` = 0x06) and ``asctec_hl_interface/src/comm.cpp``
(``Comm::serializePacket``: 'a' '*' '>' · size · id · flag 0 · payload · crc16 over id,
flag and payload, init 0xff, ``Comm::crc_update``).
"""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest

from onboard.control.attitude_mode import (MAX_TILT_RAD, AttitudeCommander, CommandModeError,
                                           check_command_mode)
from onboard.links.asctec import protocol as hl
from onboard.model import quaternion as quat


# --------------------------------------------------------------------------- ETH's ground side

def _eth_crc_update(crc: int, data: int) -> int:
    # comm.cpp Comm::crc_update, with C's uint8_t / uint16_t truncations
    data = (data ^ (crc & 0xFF)) & 0xFF
    data = (data ^ (data << 4)) & 0xFF
    return (((data << 8) | ((crc >> 8) & 0xFF)) ^ (data >> 4) ^ (data << 3)) & 0xFFFF


def _eth_crc16(buf: bytes, crc: int = 0xFF) -> int:
    for b in buf:
        crc = _eth_crc_update(crc, b)
    return crc


def _c_short(v: float) -> int:
    # (short)(double): truncation toward zero (in range for the vectors below)
    assert -32768 < v < 32768
    return int(math.trunc(v))


def _clamp(lo, hi, v):
    return lo if v < lo else hi if v > hi else v


def eth_control_ll_frame(roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, z: float,
                         k_stick: int = 25, k_stick_yaw: int = 120) -> bytes:
    """What asctec_hl_interface sends for a mav_ctrl of type acceleration (x = pitch, y = roll,
    yaw = yaw rate, z = thrust 0..1); the message fields are float32."""
    x, y, yaw, zf = (float(np.float32(v)) for v in (pitch_rad, roll_rad, yaw_rate_rad_s, z))
    assert zf <= 1.0                      # ETH refuses a thrust above full scale
    cx = _clamp(-2047, 2047, _c_short(x * 180.0 / math.pi * 1000.0 / float(k_stick)))
    cy = _clamp(-2047, 2047, _c_short(y * 180.0 / math.pi * 1000.0 / float(k_stick)))
    cyaw = _clamp(-1700, 1700, _c_short(yaw * 180.0 / math.pi * 1000.0 / float(k_stick_yaw)))
    cz = _clamp(0, 4096, _c_short(zf * 4096.0))
    payload = struct.pack("<hhhh", cx, cy, cyaw, cz)
    body = bytes([0x06, 0x00]) + payload
    crc = _eth_crc16(body)
    return b"a*>" + bytes([len(payload)]) + body + bytes([crc & 0xFF, crc >> 8])


# (roll rad, pitch rad, yaw rate rad/s, thrust N): hover, small and large tilts of both signs,
# values on and just off a count boundary, the yaw clamp, full thrust
VECTORS = [
    (0.0, 0.0, 0.0, 4.905),
    (0.05, -0.03, 0.1, 5.2),
    (-0.2, 0.15, -0.5, 7.5),
    (math.radians(0.025) * 37, -math.radians(0.025) * 37, math.radians(0.12) * 5, 10.0),
    (math.radians(0.025) * 37 - 1e-9, 1e-9 - math.radians(0.025) * 37, 0.0, 0.0),
    (math.radians(51.0), -math.radians(51.0), math.radians(204.0), 19.99),
    (0.0, 0.0, math.radians(240.0), 20.0),
    (0.0, 0.0, -math.radians(240.0), 0.001),
    (0.3, 0.3, 2.0, 12.3456),
]


@pytest.mark.parametrize("roll, pitch, rate, thrust", VECTORS)
def test_control_ll_frames_are_byte_identical_to_eth_asctec_hl_interface(roll, pitch, rate, thrust):
    ours = hl.encode_uplink(hl.ControlLL(roll_rad=roll, pitch_rad=pitch, yaw_rate_rad_s=rate, thrust_n=thrust))
    assert ours == eth_control_ll_frame(roll, pitch, rate, thrust / 20.0)


def test_eth_reference_matches_the_documented_example_framing():
    # the framing/CRC reference itself against asctec_protocol.md's "start motors" example
    body = bytes([0x09, 0x00, 0x01])
    crc = _eth_crc16(body)
    assert b"a*>" + bytes([1]) + body + bytes([crc & 0xFF, crc >> 8]) == bytes.fromhex("612A3E010900016 44B".replace(" ", ""))


def test_out_of_range_values_saturate_and_never_wrap():
    big = hl.ControlLL(roll_rad=100.0, pitch_rad=-100.0, yaw_rate_rad_s=1e6, thrust_n=1e9).counts()
    assert big == (-2047, 2047, 1700, 4096)
    small = hl.ControlLL(roll_rad=-1e30, pitch_rad=1e30, yaw_rate_rad_s=-1e30, thrust_n=-5.0).counts()
    assert small == (2047, -2047, -1700, 0)
    with pytest.raises(ValueError):
        hl.ControlLL(roll_rad=float("nan")).counts()
    # and the HLP side decodes what we send (full-scale thrust 4096 included)
    frame = hl.encode_uplink(hl.ControlLL(thrust_n=20.0))
    (pkt, _), = hl.FrameParser("uplink").feed_frames(frame)
    assert pkt.counts()[3] == 4096 and pkt.thrust_n == pytest.approx(20.0)


# --------------------------------------------------------------------------- the mapping

def test_level_q_d_is_a_level_command_with_the_thrust():
    sp = AttitudeCommander().setpoint(quat.from_euler(0, 0, 0.3), quat.from_euler(0, 0, 0.3), 4.9)
    assert (sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert sp.thrust_n == pytest.approx(4.9)


def test_roll_and_pitch_follow_zyx_euler_of_q_d_at_the_same_heading():
    q_d = quat.from_euler(0.1, -0.2, 0.4)
    sp = AttitudeCommander().setpoint(quat.from_euler(0, 0, 0.4), q_d, 5.0)
    assert (sp.roll_rad, sp.pitch_rad) == pytest.approx((0.1, -0.2), abs=1e-9)


def test_the_tilt_direction_is_kept_when_the_heading_differs():
    # q_d tilts the thrust towards world +x (pitch 0.2 at yaw 0); the vehicle faces world +y,
    # so its body -y is world +x: that is a positive roll, no pitch
    sp = AttitudeCommander(yaw_gain_1_s=0.0).setpoint(quat.from_euler(0, 0, math.pi / 2),
                                                      quat.from_euler(0, 0.2, 0.0), 5.0)
    assert sp.roll_rad == pytest.approx(0.2, abs=1e-9) and sp.pitch_rad == pytest.approx(0.0, abs=1e-9)
    b3_d = quat.rotation_matrix(quat.from_euler(0, 0.2, 0.0))[:, 2]
    b3 = quat.rotation_matrix(quat.from_euler(sp.roll_rad, sp.pitch_rad, math.pi / 2))[:, 2]
    assert b3 == pytest.approx(b3_d, abs=1e-9)


def test_yaw_is_a_rate_loop_on_the_heading_error_plus_feed_forward_and_saturates():
    c = AttitudeCommander(yaw_gain_1_s=2.0)
    sp = c.setpoint(quat.from_euler(0, 0, 0.0), quat.from_euler(0, 0, 0.1), 5.0, yaw_rate_ff_rad_s=0.05)
    assert sp.yaw_rate_rad_s == pytest.approx(0.05 + 2.0 * 0.1)
    # the short way round across ±π
    sp = c.setpoint(quat.from_euler(0, 0, 3.1), quat.from_euler(0, 0, -3.1), 5.0)
    assert sp.yaw_rate_rad_s == pytest.approx(2.0 * (2 * math.pi - 6.2))
    sp = c.setpoint(quat.from_euler(0, 0, 0.0), quat.from_euler(0, 0, 3.0), 5.0, yaw_rate_ff_rad_s=10.0)
    assert sp.yaw_rate_rad_s == pytest.approx(c.max_yaw_rate_rad_s)
    assert c.max_yaw_rate_rad_s == pytest.approx(math.radians(204.0))


def test_tilt_and_thrust_saturate_at_the_packet_limits_keeping_the_direction():
    c = AttitudeCommander()
    sp = c.setpoint(quat.from_euler(0, 0, 0), quat.from_euler(1.2, 0.6, 0.0), 50.0)
    assert max(abs(sp.roll_rad), abs(sp.pitch_rad)) == pytest.approx(MAX_TILT_RAD)
    assert MAX_TILT_RAD == pytest.approx(math.radians(51.175))
    assert sp.thrust_n == 20.0
    assert c.setpoint(quat.from_euler(0, 0, 0), quat.from_euler(0, 0, 0), -3.0).thrust_n == 0.0


def test_command_mode_names_are_checked():
    assert check_command_mode("attitude") == "attitude"
    with pytest.raises(CommandModeError, match="unknown command mode 'torque'"):
        check_command_mode("torque")


# --------------------------------------------------------------------------- a flight

def test_an_attitude_mode_flight_sends_only_eth_frames_and_the_hlp_flies_control_ll():
    """hinf-quat-path1 in the attitude mode, in process: every control frame the node sends
    is ETH's frame for the set-point it computed, no Tandem extension packet goes up, and
    the HLP hands the LLP attitude commands (llp_mode ATTITUDE) and is never timed out."""
    import onboard.node as nodemod
    from sim_vehicle.flights.runner import fly_in_process
    from sim_vehicle.experiments.scenario import load_scenario

    sent: list[tuple] = []
    orig = nodemod.OnboardNode._encode

    def spy(self, action):
        out = orig(self, action)
        sp = self.last_attitude_setpoint if action.kind == "control" else None
        sent.append((action.kind, out, sp))
        return out

    sc = dataclasses.replace(load_scenario("hinf-quat-path1").with_command_mode("attitude"), duration_s=6.0)
    nodemod.OnboardNode._encode = spy
    try:
        res = fly_in_process(sc, "nominal")
    finally:
        nodemod.OnboardNode._encode = orig
    controls = [(out, sp) for kind, out, sp in sent if kind == "control"]
    assert len(controls) > 250
    for out, sp in controls:
        assert out == eth_control_ll_frame(sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, sp.thrust_n / 20.0)
    types = {out[4] for _, out, _ in sent}
    assert hl.TYPE_CONTROL_THRUST_TORQUE not in types and hl.TYPE_CONTROL_LL in types
    d = res.to_json()
    assert d["command_mode"] == "attitude" and d["vehicles"]["1"]["command_mode"] == "attitude"
    assert d["vehicles"]["1"]["link"]["command_timeouts"] == 0
    assert d["caught_s"] is not None
    assert max(d["vehicles"]["1"]["rmse_after_capture"][k] for k in ("x_m", "y_m", "z_m")) < 0.05


# --------------------------------------------------------------------------- TDM_CMD_MODE

def _set_int(sim, name: str, value: int):
    from pymavlink.dialects.v20 import common as M
    from onboard.links.mavlink.params import decode_int32, encode_int32
    out = sim.send(M.MAVLink_param_set_message(sim.ap.sysid, 1, name.encode(), encode_int32(value),
                                               M.MAV_PARAM_TYPE_INT32))
    values = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert len(values) == 1, out
    return decode_int32(values[0].param_value), [m.text for m in out if m.get_type() == "STATUSTEXT"]


def test_tdm_cmd_mode_on_the_floor_then_flies_control_ll_on_the_hlp():
    from sim_vehicle.vehicle.firmware.llp import LlpMode
    from tests.support.inprocess_autopilot import Sim
    sim = Sim()
    sim.run(1.0)
    assert sim.ap.params.get("TDM_CMD_MODE") == 0 and sim.core.command_mode == "thrust-torque"
    assert _set_int(sim, "TDM_CMD_MODE", 1) == (1, [])
    assert sim.core.command_mode == "attitude"
    hlp = sim.vehicle.board.hlp
    before = dict(hlp.packets_by_type)
    sim.fly_to_hold()
    sim.run(3.0)
    assert abs(sim.position_m[2] - 1.5) < 0.1
    assert sim.vehicle.board.llp.mode == LlpMode.ATTITUDE
    assert hlp.control_source == hl.ControlSource.CONTROL_LL and hlp.in_control
    # nothing but CONTROL_LL carried the flight: no Tandem extension packet since the switch
    assert hlp.packets_by_type.get(hl.TYPE_CONTROL_THRUST_TORQUE, 0) == before.get(hl.TYPE_CONTROL_THRUST_TORQUE, 0)
    assert hlp.packets_by_type[hl.TYPE_CONTROL_LL] > 100


def test_tdm_cmd_mode_in_the_air_follows_the_tdm_ctrl_rules():
    from tests.support.inprocess_autopilot import Sim
    sim = Sim()
    sim.fly_to_hold()
    sim.run(2.0)
    value, texts = _set_int(sim, "TDM_CMD_MODE", 1)
    assert value == 0 and texts and "in the air" in texts[0] and "TDM_CTRL_AIRSW" in texts[0]
    assert sim.core.command_mode == "thrust-torque"
    assert _set_int(sim, "TDM_CTRL_AIRSW", 1) == (1, [])
    # not bumpless while the vehicle is off its desired attitude: refused, nothing changes
    saved = sim.core.last_state
    sim.core.last_state = dataclasses.replace(saved, quaternion=quat.from_euler(0.2, 0.0, 0.0))
    assert "not bumpless" in sim.core.command_mode_refusal("attitude", allow_in_air=True)
    sim.core.last_state = saved
    value, texts = _set_int(sim, "TDM_CMD_MODE", 1)
    assert (value, texts) == (1, [])
    assert sim.core.command_mode == "attitude"
    hold = sim.core.last_reference.position_m.copy()
    for _ in range(150):
        sim.run(0.02)
        assert np.linalg.norm(sim.position_m - hold) < 0.1
    assert sim.vehicle.board.hlp.control_source == hl.ControlSource.CONTROL_LL
    # and back
    assert _set_int(sim, "TDM_CMD_MODE", 0) == (0, [])
    sim.run(2.0)
    assert np.linalg.norm(sim.position_m - hold) < 0.1
    assert sim.vehicle.board.hlp.control_source == hl.ControlSource.THRUST_TORQUE

"""Parameter micro-service (onboard.links.mavlink.params): table validation, byte-wise INT32
encoding, and the service driven through real pymavlink MAVLink 2 packing and parsing
(a "GCS" MAVLink instance with srcSystem=255 on one side, the vehicle's on the other)."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.control.hinf_quat import load_gains
from onboard.guidance.paths import PATHS
from onboard.links.mavlink import params as P
from onboard.links.mavlink.params import INT32, REAL32, ParamError, ParamService, ParamSpec, ParamTable

SYSID = 3


def small_table() -> ParamTable:
    return ParamTable([
        ParamSpec("A_INT", INT32, 5, -100000, 100000, "", "an int"),
        ParamSpec("B_REAL", REAL32, 0.07, 0.0, 10.0, "m", "a float"),
        ParamSpec("C_EXACTLY_16_CHR", REAL32, 1.0, -1.0, 2.0),
        ParamSpec("D_ID", INT32, 1, 1, 254),
    ])


class Link:
    """A GCS (sysid 255) and the vehicle, each with its own pymavlink MAVLink 2 instance;
    every message crosses as bytes."""

    def __init__(self, service: ParamService):
        self.service = service
        self.gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.gcs_rx = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.veh = mavlink2.MAVLink(None, srcSystem=service.sysid, srcComponent=service.compid)
        self.veh_rx = mavlink2.MAVLink(None, srcSystem=service.sysid, srcComponent=service.compid)

    def to_vehicle(self, msg) -> object:
        parsed = self.veh_rx.parse_buffer(P.pack(msg, self.gcs))
        assert parsed is not None and len(parsed) == 1
        return parsed[0]

    def to_gcs(self, msgs) -> list:
        if not msgs:
            return []
        data = P.pack(msgs, self.veh)
        assert data[0] == 0xFD                                  # MAVLink 2 framing
        parsed = self.gcs_rx.parse_buffer(data) or []
        assert len(parsed) == len(msgs)
        for m in parsed:
            assert m.get_srcSystem() == self.service.sysid
            assert m.get_srcComponent() == self.service.compid
        return parsed

    def send(self, msg, t=0.0) -> list:
        return self.to_gcs(self.service.handle(self.to_vehicle(msg), t))

    def tick(self, t) -> list:
        return self.to_gcs(self.service.tick(t))


def gcs_value(m):
    """What a PX4-style client (MAVSDK, QGC) decodes from a PARAM_VALUE."""
    if m.param_type == mavlink2.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
    assert m.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
    return m.param_value


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def set_msg(name, value, ptype, sysid=SYSID, comp=1):
    wire = struct.unpack("<f", struct.pack("<i", value))[0] if ptype == mavlink2.MAV_PARAM_TYPE_INT32 else value
    return mavlink2.MAVLink_param_set_message(sysid, comp, name.encode(), wire, ptype)


def read_msg(name="", index=-1, sysid=SYSID, comp=1):
    return mavlink2.MAVLink_param_request_read_message(sysid, comp, name.encode(), index)


def types(msgs):
    return [m.get_type() for m in msgs]


@pytest.fixture
def link():
    return Link(ParamService(small_table(), SYSID))


# ----------------------------------------------------------------------------- encoding

def test_mav_param_type_values_match_pymavlink():
    assert P.MAV_PARAM_TYPE == {"INT32": 6, "REAL32": 9}
    assert mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE == 16


@pytest.mark.parametrize("i", [0, 1, 21196, 254, -1, -2, -21196, 2 ** 31 - 1, -(2 ** 31), 0x7FC00001])
def test_int32_bytewise_is_the_int_bytes_as_float(i):
    f = P.encode_int32(i)
    # the float's four bytes are exactly the int's four bytes (not a cast)
    assert struct.pack("<f", f) == struct.pack("<i", i)
    assert P.decode_int32(f) == i


def test_int32_bytewise_known_values():
    assert P.encode_int32(21196) == pytest.approx(2.9701922e-41, rel=1e-6)    # a denormal, not 21196.0
    assert P.encode_int32(21196) != 21196.0
    assert P.encode_int32(1) == 1.401298464324817e-45                          # smallest denormal
    assert math.isnan(P.encode_int32(-1))                                       # 0xFFFFFFFF is a (quiet) NaN
    assert P.encode_int32(0x3F800000) == 1.0


@pytest.mark.parametrize("i", [-5000000, -4194305, -8388607, 2139095041, 2143289343])
def test_int32_signalling_nan_patterns_refused(i):
    # these do not survive pymavlink's float field; show that, then that we refuse them
    f = struct.unpack("<f", struct.pack("<i", i))[0]
    assert struct.unpack("<i", struct.pack("<f", f))[0] != i
    with pytest.raises(ParamError):
        P.encode_int32(i)


@pytest.mark.parametrize("bad", [2 ** 31, -(2 ** 31) - 1, 1.5, True, "3"])
def test_int32_encode_refuses_non_int32(bad):
    with pytest.raises(ParamError):
        P.encode_int32(bad)


def test_real32_value_rounds_to_float32():
    assert P.encode_value(REAL32, 0.07) == f32(0.07) != 0.07
    assert P.decode_value(REAL32, f32(0.07)) == f32(0.07)
    with pytest.raises(ParamError):
        P.float32(1e39)


# ----------------------------------------------------------------------------- specs / table

@pytest.mark.parametrize("kwargs", [
    dict(name="THIS_NAME_IS_17CH", type=REAL32, default=0, min=0, max=1),
    dict(name="", type=REAL32, default=0, min=0, max=1),
    dict(name="BAD NAME", type=REAL32, default=0, min=0, max=1),
    dict(name="X", type="UINT8", default=0, min=0, max=1),
    dict(name="X", type=INT32, default=0.5, min=0, max=1),
    dict(name="X", type=REAL32, default=2, min=0, max=1),
    dict(name="X", type=REAL32, default=0, min=1, max=0),
    dict(name="X", type=REAL32, default=math.nan, min=0, max=1),
    dict(name="X", type=INT32, default=0, min=-(2 ** 31), max=0),     # contains sNaN ints
])
def test_bad_specs_refused(kwargs):
    with pytest.raises(ParamError):
        ParamSpec(**kwargs)


def test_table_basics():
    t = small_table()
    assert len(t) == 4 and t.names == ("A_INT", "B_REAL", "C_EXACTLY_16_CHR", "D_ID")
    assert t.index_of("C_EXACTLY_16_CHR") == 2 and t.spec(2).name == "C_EXACTLY_16_CHR"
    assert t.get("A_INT") == 5 and t.get(0) == 5
    assert t.get("B_REAL") == f32(0.07)            # stored as float32
    with pytest.raises(ParamError):
        t.index_of("NOPE")
    with pytest.raises(ParamError):
        t.get(4)
    with pytest.raises(ParamError):
        ParamTable([ParamSpec("X", INT32, 0, 0, 1), ParamSpec("X", INT32, 0, 0, 1)])


@pytest.mark.parametrize("name,value", [
    ("NOPE", 1), ("A_INT", 2.5), ("A_INT", 3.0), ("A_INT", True), ("A_INT", "3"),
    ("A_INT", 100001), ("B_REAL", math.nan), ("B_REAL", math.inf), ("B_REAL", -math.inf),
    ("B_REAL", 10.5), ("B_REAL", -0.1), ("B_REAL", None), ("D_ID", 0), ("D_ID", 255),
])
def test_table_set_refusals_change_nothing(name, value):
    t = small_table()
    seen = []
    t.on_change(lambda *a: seen.append(a))
    before = t.values()
    with pytest.raises(ParamError) as e:
        t.set(name, value)
    assert e.value.reason
    assert t.values() == before and seen == []


def test_table_set_on_change_reset():
    t = small_table()
    seen = []
    remove = t.on_change(lambda *a: seen.append(a))
    assert t.set("A_INT", -7) == -7 and t.get("A_INT") == -7
    assert t.set("A_INT", -7) == -7                     # same value: no second callback
    assert t.set("B_REAL", 0.1) == f32(0.1)
    assert seen == [("A_INT", 5, -7), ("B_REAL", f32(0.07), f32(0.1))]
    t.reset()
    assert t.values() == small_table().values()
    assert len(seen) == 4
    remove()
    t.set("A_INT", 9)
    assert len(seen) == 4


def test_cross_check_refuses():
    t = ParamTable([ParamSpec("X", INT32, 0, 0, 10)], check=lambda tab, n, v: "odd" if v % 2 else None)
    assert t.set("X", 4) == 4
    with pytest.raises(ParamError, match="odd"):
        t.set("X", 3)
    assert t.get("X") == 4


# ----------------------------------------------------------------------------- Tandem table

def test_tandem_parameters():
    t = P.tandem_parameters()
    g = load_gains("path1")
    for name in ("MAV_SYS_ID", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "TDM_PATH", "HINF_KQ_XY",
                 "HINF_KQ_Z", "HINF_KW_XY", "HINF_KW_Z", "HINF_KP_Z", "HINF_KV_Z", "HINF_KI_Z",
                 "HINF_KP_XY", "HINF_KV_XY"):
        assert name in t
    assert all(len(n) <= 16 for n in t.names)
    assert t.spec("MAV_SYS_ID").type == INT32 and (t.spec("MAV_SYS_ID").min, t.spec("MAV_SYS_ID").max) == (1, 254)
    assert t.get("MIS_TAKEOFF_ALT") == 1.5 and t.spec("MIS_TAKEOFF_ALT").units == "m"
    assert t.spec("RTL_RETURN_ALT").type == REAL32
    expected = {"HINF_KQ_XY": g.k_q[0], "HINF_KQ_Z": g.k_q[2], "HINF_KW_XY": g.k_omega[0],
                "HINF_KW_Z": g.k_omega[2], "HINF_KP_XY": g.k_p[0], "HINF_KV_XY": g.k_v[0],
                "HINF_KP_Z": 30.0, "HINF_KV_Z": 11.0, "HINF_KI_Z": 20.0}
    for name, v in expected.items():
        assert t.get(name) == f32(float(v)), name
    assert t.get("HINF_KQ_Z") == f32(0.095) and t.get("HINF_KW_XY") == f32(0.07)
    paths = list(PATHS)
    assert list(PATHS)[t.get("TDM_PATH")] == "path1"
    assert (t.spec("TDM_PATH").min, t.spec("TDM_PATH").max) == (0, len(paths) - 1)
    for n in ("HINF_KP_Z", "HINF_KV_Z"):                # the thesis' quoted sets are settable
        t.spec(n).validate({"HINF_KP_Z": 112.0, "HINF_KV_Z": 50.0}[n])


def test_tandem_cross_checks():
    t = P.tandem_parameters()
    with pytest.raises(ParamError, match="KI_Z"):
        t.set("HINF_KI_Z", 400.0)                         # ≥ 30 · 11
    with pytest.raises(ParamError):
        t.set("HINF_KV_Z", 0.5)                           # 30 · 0.5 = 15 ≤ k_iz = 20
    with pytest.raises(ParamError):
        t.set("MAV_SYS_ID", 245)
    assert t.set("HINF_KI_Z", 300.0) == 300.0
    assert t.set("MAV_SYS_ID", 2) == 2


# ----------------------------------------------------------------------------- service

def test_list_stream_every_param_once_paced():
    table = P.tandem_parameters()
    svc = ParamService(table, SYSID, interval_s=0.02, max_per_tick=3)
    link = Link(svc)
    n = len(table)
    assert link.send(mavlink2.MAVLink_param_request_list_message(SYSID, 1), t=10.0) == []
    assert svc.streaming
    got, when = [], []
    t = 10.0
    while svc.streaming and t < 20.0:
        out = link.tick(t)
        assert len(out) <= 3
        for m in out:
            got.append(m)
            when.append(t)
        t = round(t + 0.005, 6)
    assert not svc.streaming
    assert [m.param_index for m in got] == list(range(n))
    assert all(m.param_count == n for m in got)
    assert [m.param_id for m in got] == list(table.names)
    assert {m.param_id: gcs_value(m) for m in got} == table.values()
    assert {m.param_id: m.param_type for m in got} == {s.name: s.mav_type for s in table.specs}
    for k, tk in enumerate(when):                       # k-th not before t_list + k·interval
        assert tk >= 10.0 + k * 0.02 - 1e-9
    assert when[-1] - when[0] >= (n - 1) * 0.02 - 1e-9
    assert link.tick(t + 1.0) == []


def test_list_stream_capped_per_tick_and_no_burst_after_a_stall():
    svc = ParamService(P.tandem_parameters(), SYSID, interval_s=0.01, max_per_tick=2)
    svc.handle(mavlink2.MAVLink_param_request_list_message(SYSID, 0), 0.0)
    assert len(svc.tick(0.0)) == 1
    assert len(svc.tick(5.0)) == 2                      # long stall: capped, no catch-up burst
    assert len(svc.tick(5.0)) == 0
    assert len(svc.tick(5.0 + 0.01)) == 1


def test_list_restart_and_interleaved_read():
    table = small_table()
    svc = ParamService(table, SYSID, interval_s=1.0)
    svc.handle(mavlink2.MAVLink_param_request_list_message(SYSID, 1), 0.0)
    assert [m.param_index for m in svc.tick(0.0)] == [0]
    assert [m.param_index for m in svc.tick(1.0)] == [1]
    # a read in the middle is answered at once and does not disturb the stream
    assert [m.param_index for m in svc.handle(read_msg(index=3), 1.5)] == [3]
    svc.handle(mavlink2.MAVLink_param_request_list_message(SYSID, 1), 2.0)     # restarts
    indices = []
    for t in (2.0, 3.0, 4.0, 5.0, 6.0):
        indices += [m.param_index for m in svc.tick(t)]
    assert indices == [0, 1, 2, 3]


def test_read_by_name_and_by_index(link):
    out = link.send(read_msg("B_REAL"))
    assert types(out) == ["PARAM_VALUE"]
    m = out[0]
    assert (m.param_id, m.param_index, m.param_count) == ("B_REAL", 1, 4)
    assert m.param_type == mavlink2.MAV_PARAM_TYPE_REAL32 and m.param_value == f32(0.07)
    out = link.send(read_msg("IGNORED_NAME", index=0))     # index ≥ 0 wins, name ignored
    assert types(out) == ["PARAM_VALUE"] and out[0].param_id == "A_INT" and gcs_value(out[0]) == 5
    out = link.send(read_msg("C_EXACTLY_16_CHR"))          # 16 chars, no terminator on the wire
    assert out[0].param_id == "C_EXACTLY_16_CHR" and out[0].param_index == 2


def test_read_unknown_gives_statustext_only(link):
    out = link.send(read_msg("NOPE"))
    assert types(out) == ["STATUSTEXT"] and "NOPE" in out[0].text
    assert out[0].severity == mavlink2.MAV_SEVERITY_INFO
    out = link.send(read_msg(index=4))
    assert types(out) == ["STATUSTEXT"] and "4" in out[0].text


@pytest.mark.parametrize("name,value,ptype", [
    ("A_INT", -21196, mavlink2.MAV_PARAM_TYPE_INT32),
    ("A_INT", 99999, mavlink2.MAV_PARAM_TYPE_INT32),
    ("D_ID", 254, mavlink2.MAV_PARAM_TYPE_INT32),
    ("B_REAL", f32(0.1), mavlink2.MAV_PARAM_TYPE_REAL32),
    ("B_REAL", f32(3.14159), mavlink2.MAV_PARAM_TYPE_REAL32),
    ("C_EXACTLY_16_CHR", f32(-0.3), mavlink2.MAV_PARAM_TYPE_REAL32),
])
def test_set_round_trip_echo_exact(link, name, value, ptype):
    out = link.send(set_msg(name, value, ptype))
    assert types(out) == ["PARAM_VALUE"]
    m = out[0]
    # MAVSDK: same name, same type, value equal
    assert m.param_id == name and m.param_type == ptype and gcs_value(m) == value
    assert struct.pack("<f", m.param_value) == struct.pack(
        "<i" if ptype == mavlink2.MAV_PARAM_TYPE_INT32 else "<f", value)
    assert m.param_index == link.service.table.index_of(name) and m.param_count == 4
    assert link.service.table.get(name) == value
    # read back
    assert gcs_value(link.send(read_msg(name))[0]) == value


def test_set_retry_is_idempotent(link):
    seen = []
    link.service.table.on_change(lambda *a: seen.append(a))
    first = link.send(set_msg("B_REAL", f32(2.5), mavlink2.MAV_PARAM_TYPE_REAL32))
    again = link.send(set_msg("B_REAL", f32(2.5), mavlink2.MAV_PARAM_TYPE_REAL32))
    assert [(m.param_id, m.param_value, m.param_index) for m in first] == \
           [(m.param_id, m.param_value, m.param_index) for m in again]
    assert len(seen) == 1
    assert link.tick(1.0) == []                          # own sets are not re-broadcast


@pytest.mark.parametrize("name,wire,ptype,old", [
    ("A_INT", 2.5, mavlink2.MAV_PARAM_TYPE_REAL32, 5),               # wrong type
    ("B_REAL", struct.unpack("<f", struct.pack("<i", 3))[0], mavlink2.MAV_PARAM_TYPE_INT32, f32(0.07)),
    ("A_INT", struct.unpack("<f", struct.pack("<i", 100001))[0], mavlink2.MAV_PARAM_TYPE_INT32, 5),
    ("D_ID", struct.unpack("<f", struct.pack("<i", 0))[0], mavlink2.MAV_PARAM_TYPE_INT32, 1),
    ("B_REAL", math.nan, mavlink2.MAV_PARAM_TYPE_REAL32, f32(0.07)),
    ("B_REAL", math.inf, mavlink2.MAV_PARAM_TYPE_REAL32, f32(0.07)),
    ("B_REAL", 11.0, mavlink2.MAV_PARAM_TYPE_REAL32, f32(0.07)),
])
def test_refused_set_echoes_old_value_and_statustext(link, name, wire, ptype, old):
    table = link.service.table
    before = table.values()
    out = link.send(mavlink2.MAVLink_param_set_message(SYSID, 1, name.encode(), wire, ptype))
    assert types(out) == ["PARAM_VALUE", "STATUSTEXT"]
    m, st = out
    assert m.param_id == name and m.param_type == table.spec(name).mav_type
    assert gcs_value(m) == old
    assert name in st.text and st.severity == mavlink2.MAV_SEVERITY_WARNING
    assert table.values() == before


def test_set_unknown_name(link):
    before = link.service.table.values()
    out = link.send(set_msg("NOPE", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert types(out) == ["STATUSTEXT"] and "NOPE" in out[0].text
    assert link.service.table.values() == before


def test_param_error_option():
    link = Link(ParamService(small_table(), SYSID, param_error=True))
    out = link.send(set_msg("B_REAL", 11.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert types(out) == ["PARAM_VALUE", "STATUSTEXT", "PARAM_ERROR"]
    e = out[2]
    assert (e.target_system, e.target_component, e.param_id) == (255, 190, "B_REAL")
    assert e.error == mavlink2.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    out = link.send(read_msg("NOPE"))
    assert types(out) == ["STATUSTEXT", "PARAM_ERROR"]
    assert out[1].error == mavlink2.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_statustext_fits():
    link = Link(ParamService(P.tandem_parameters(), SYSID))
    out = link.send(set_msg("MIS_TAKEOFF_ALT", 1e30, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert types(out) == ["PARAM_VALUE", "STATUSTEXT"]
    assert "MIS_TAKEOFF_ALT" in out[1].text and "range" in out[1].text


@pytest.mark.parametrize("sysid,comp,answered", [
    (SYSID, 1, True), (SYSID, 0, True), (SYSID, 2, False), (SYSID + 1, 1, False),
    (0, 1, False), (0, 0, False),
])
def test_addressing(sysid, comp, answered):
    link = Link(ParamService(small_table(), SYSID))
    svc = link.service
    assert bool(link.send(read_msg("A_INT", sysid=sysid, comp=comp))) == answered
    out = link.send(set_msg("A_INT", 7, mavlink2.MAV_PARAM_TYPE_INT32, sysid=sysid, comp=comp))
    assert bool(out) == answered
    assert svc.table.get("A_INT") == (7 if answered else 5)
    link.send(mavlink2.MAVLink_param_request_list_message(sysid, comp))
    assert svc.streaming == answered


def test_other_messages_ignored(link):
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert link.send(hb) == []


def test_external_change_broadcast_on_tick(link):
    link.service.table.set("A_INT", 42)
    out = link.tick(0.0)
    assert types(out) == ["PARAM_VALUE"] and out[0].param_id == "A_INT" and gcs_value(out[0]) == 42
    assert link.tick(0.1) == []


def test_pack_helper_parses_as_mavlink2():
    svc = ParamService(small_table(), SYSID)
    veh = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    data = P.pack(svc.value_message("A_INT"), veh)
    assert data[0] == 0xFD                                 # MAVLink 2 magic
    gcs = mavlink2.MAVLink(None, srcSystem=255)
    (m,) = gcs.parse_buffer(data)
    assert m.get_type() == "PARAM_VALUE" and gcs_value(m) == 5
    two = P.pack([svc.value_message(0), svc.value_message(1)], veh)
    assert len(gcs.parse_buffer(two)) == 2


def test_service_argument_validation():
    for kwargs in (dict(sysid=0), dict(sysid=256), dict(sysid=1, compid=0),
                   dict(sysid=1, interval_s=-1.0), dict(sysid=1, max_per_tick=0)):
        with pytest.raises(ValueError):
            ParamService(small_table(), **kwargs)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_reason_says_so(value):
    with pytest.raises(ParamError, match="finite"):
        small_table().set("B_REAL", value)

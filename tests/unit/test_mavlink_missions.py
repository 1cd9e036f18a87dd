"""Mission micro-service, vehicle side (onboard.links.mavlink.missions), driven by a pymavlink
GCS (srcSystem 255). Every message crosses a real MAVLink 2 pack/parse in both directions."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.missions import (
    MAX_RETRIES, ITEM_TIMEOUT_S, MissionItem, MissionService)

M = mavlink2
SYS, COMP = 1, 1
GCS_SYS, GCS_COMP = 255, 190


class Link:
    """A GCS and a vehicle MissionService joined by packed MAVLink 2 bytes."""

    def __init__(self, **kw):
        self.svc = MissionService(SYS, COMP, **kw)
        self.gcs_tx = M.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.gcs_rx = M.MAVLink(None)
        self.veh_tx = M.MAVLink(None, srcSystem=SYS, srcComponent=COMP)
        self.veh_rx = M.MAVLink(None)
        self.t = 0.0

    def _to_gcs(self, out):
        got = []
        for m in out:
            parsed = self.gcs_rx.parse_buffer(m.pack(self.veh_tx)) or []
            assert len(parsed) == 1 and parsed[0].get_srcSystem() == SYS
            got += parsed
        return got

    def send(self, msg, tx=None):
        """GCS → vehicle; returns what the vehicle answers, as the GCS parsed it."""
        parsed = self.veh_rx.parse_buffer(msg.pack(tx or self.gcs_tx))
        assert parsed and len(parsed) == 1
        return self._to_gcs(self.svc.handle(parsed[0], self.t))

    def tick(self, t):
        self.t = t
        return self._to_gcs(self.svc.tick(t))


def wp(seq, lat=47.3977419, lon=8.5455938, alt=10.0, current=0, cmd=M.MAV_CMD_NAV_WAYPOINT,
       frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p=(0.0, 0.5, 0.0, float("nan")), mtype=0,
       target=(SYS, COMP)):
    return M.MAVLink_mission_item_int_message(
        target[0], target[1], seq, frame, cmd, current, 1, *p,
        int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mtype)


THREE = [wp(0, current=1, alt=5.0), wp(1, lat=47.3978, lon=8.5456, alt=7.5),
         wp(2, lat=47.3979, lon=8.5457, alt=12.25, p=(2.0, 1.0, 0.0, 90.0))]


def count(n, mtype=0, target=(SYS, COMP)):
    return M.MAVLink_mission_count_message(target[0], target[1], n, mtype)


def types(msgs):
    return [m.get_type() for m in msgs]


def only(msgs, kind):
    assert types(msgs) == [kind], types(msgs)
    return msgs[0]


def upload(link, items):
    req = only(link.send(count(len(items))), "MISSION_REQUEST_INT")
    for item in items:
        assert req.seq == item.seq
        out = link.send(item)
        if item.seq < len(items) - 1:
            req = only(out, "MISSION_REQUEST_INT")
    return only(out, "MISSION_ACK")


def download(link):
    n = only(link.send(M.MAVLink_mission_request_list_message(SYS, COMP, 0)), "MISSION_COUNT")
    got = [only(link.send(M.MAVLink_mission_request_int_message(SYS, COMP, s, 0)),
                "MISSION_ITEM_INT") for s in range(n.count)]
    assert link.send(M.MAVLink_mission_ack_message(SYS, COMP, 0, 0)) == []
    assert not link.svc.downloading
    return got


def fields(m):
    d = {k: getattr(m, k) for k in m.get_fieldnames()
         if k not in ("target_system", "target_component")}
    return {k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def with_old_mission():
    link = Link()
    assert upload(link, THREE).type == M.MAV_MISSION_ACCEPTED
    return link, link.svc.items


# --- round trip ---------------------------------------------------------------------------

def test_three_waypoint_upload_then_download_round_trips_exactly():
    link = Link()
    ack = upload(link, THREE)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    assert len(link.svc.items) == 3 and link.svc.current == 0
    got = download(link)
    assert [fields(g) for g in got] == [fields(i) for i in THREE]
    # float32 through the wire: 12.25 and 90.0 are exact; lat/lon are int32 and exact.
    assert got[2].x == int(round(47.3979 * 1e7)) and got[2].z == 12.25


def test_request_targets_the_uploader_and_uses_request_int():
    link = Link()
    req = only(link.send(count(3)), "MISSION_REQUEST_INT")
    assert (req.target_system, req.target_component, req.seq, req.mission_type) == (
        GCS_SYS, GCS_COMP, 0, 0)


def test_legacy_mission_request_answered_with_item_int():
    link, _ = with_old_mission()
    out = link.send(M.MAVLink_mission_request_message(SYS, COMP, 1, 0))
    item = only(out, "MISSION_ITEM_INT")
    assert item.seq == 1 and item.x == THREE[1].x and item.current == 0


def test_legacy_float_mission_item_accepted_and_encoded():
    link = Link()
    only(link.send(count(1)), "MISSION_REQUEST_INT")
    legacy = M.MAVLink_mission_item_message(SYS, COMP, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                            M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                            47.5, 8.25, 3.0, 0)
    assert only(link.send(legacy), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert (link.svc.items[0].x, link.svc.items[0].y) == (475_000_000, 82_500_000)


def test_download_out_of_range_seq_is_invalid_sequence():
    link, _ = with_old_mission()
    ack = only(link.send(M.MAVLink_mission_request_int_message(SYS, COMP, 3, 0)), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE


# --- ordering and timing ------------------------------------------------------------------

def test_out_of_order_item_is_dropped_and_expected_one_re_requested():
    link = Link()
    only(link.send(count(3)), "MISSION_REQUEST_INT")
    assert only(link.send(THREE[0]), "MISSION_REQUEST_INT").seq == 1
    assert only(link.send(THREE[2]), "MISSION_REQUEST_INT").seq == 1   # skipped ahead
    assert link.svc.items == ()                                         # nothing committed
    assert only(link.send(THREE[1]), "MISSION_REQUEST_INT").seq == 2
    assert only(link.send(THREE[2]), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


def test_late_duplicate_of_previous_item_is_ignored_silently():
    link = Link()
    only(link.send(count(3)), "MISSION_REQUEST_INT")
    only(link.send(THREE[0]), "MISSION_REQUEST_INT")
    assert link.send(THREE[0]) == []


def test_per_item_timeout_re_requests_at_250_ms_and_not_before():
    link = Link()
    link.t = 10.0
    only(link.send(count(3)), "MISSION_REQUEST_INT")
    assert link.tick(10.0 + ITEM_TIMEOUT_S - 0.001) == []
    assert only(link.tick(10.0 + ITEM_TIMEOUT_S), "MISSION_REQUEST_INT").seq == 0
    assert link.tick(10.0 + ITEM_TIMEOUT_S + 0.2) == []              # timer restarted
    link.t = 10.3
    only(link.send(THREE[0]), "MISSION_REQUEST_INT")                  # progress at 10.3
    assert link.tick(10.3 + 0.249) == []
    assert only(link.tick(10.3 + 0.25), "MISSION_REQUEST_INT").seq == 1


def test_gives_up_after_five_retries_with_old_mission_intact():
    link, old = with_old_mission()
    link.t = 0.0
    only(link.send(count(2)), "MISSION_REQUEST_INT")
    only(link.send(wp(0, alt=99.0)), "MISSION_REQUEST_INT")           # progress, then silence
    for k in range(1, MAX_RETRIES + 1):
        assert only(link.tick(k * 0.25), "MISSION_REQUEST_INT").seq == 1
    out = link.tick((MAX_RETRIES + 1) * 0.25)                          # 1.5 s
    assert types(out) == ["MISSION_ACK", "STATUSTEXT"]
    assert out[0].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert not link.svc.uploading and link.svc.items == old
    assert link.tick(5.0) == []
    # the abandoned transfer's items are refused afterwards
    assert only(link.send(wp(1)), "MISSION_ACK").type == M.MAV_MISSION_ERROR
    assert link.svc.items == old


def test_new_count_during_transfer_restarts_it():
    link, old = with_old_mission()
    only(link.send(count(3)), "MISSION_REQUEST_INT")
    only(link.send(THREE[0]), "MISSION_REQUEST_INT")
    assert only(link.send(count(1)), "MISSION_REQUEST_INT").seq == 0
    assert only(link.send(wp(0, alt=3.0)), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert len(link.svc.items) == 1 and link.svc.items[0].z == 3.0


def test_count_from_another_gcs_during_transfer_refused_and_transfer_continues():
    link = Link()
    only(link.send(count(2)), "MISSION_REQUEST_INT")
    other = M.MAVLink(None, srcSystem=254, srcComponent=190)
    ack = only(link.send(count(1), tx=other), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ERROR and ack.target_system == 254
    only(link.send(THREE[0]), "MISSION_REQUEST_INT")
    assert only(link.send(THREE[1]), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


# --- refusals leave the old mission --------------------------------------------------------

def test_count_65535_is_no_space_and_old_mission_intact():
    link, old = with_old_mission()
    ack = only(link.send(count(65535)), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_NO_SPACE
    assert link.svc.items == old and not link.svc.uploading


def test_count_just_above_max_items_is_no_space():
    link = Link(max_items=3)
    assert only(link.send(count(4)), "MISSION_ACK").type == M.MAV_MISSION_NO_SPACE
    assert upload(link, THREE).type == M.MAV_MISSION_ACCEPTED


def test_unsupported_command_is_unsupported_and_old_mission_intact():
    link, old = with_old_mission()
    only(link.send(count(2)), "MISSION_REQUEST_INT")
    only(link.send(wp(0)), "MISSION_REQUEST_INT")
    bad = wp(1, cmd=M.MAV_CMD_NAV_LOITER_UNLIM)
    assert only(link.send(bad), "MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED
    assert link.svc.items == old and not link.svc.uploading
    assert only(link.send(bad), "MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED  # same again


@pytest.mark.parametrize("item, code", [
    (wp(0, alt=float("nan")), M.MAV_MISSION_INVALID_PARAM7),
    (wp(0, p=(0, float("inf"), 0, 0)), M.MAV_MISSION_INVALID_PARAM2),
    (wp(0, cmd=M.MAV_CMD_NAV_LOITER_TIME, p=(float("nan"), 0, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1),
    (wp(0, cmd=M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION, lat=0, lon=0,
        p=(1, float("nan"), -1, 0)), M.MAV_MISSION_INVALID_PARAM2),
    (wp(0, frame=M.MAV_FRAME_BODY_FRD), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(0, frame=M.MAV_FRAME_MISSION), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(0, lat=95.0), M.MAV_MISSION_INVALID_PARAM5_X),
])
def test_invalid_items_are_refused_with_their_code(item, code):
    link, old = with_old_mission()
    only(link.send(count(1)), "MISSION_REQUEST_INT")
    assert only(link.send(item), "MISSION_ACK").type == code
    assert link.svc.items == old


def test_nan_hold_time_means_the_default():
    link = Link()
    only(link.send(count(1)), "MISSION_REQUEST_INT")
    item = wp(0, p=(float("nan"), 0.5, 0.0, 0.0))
    assert only(link.send(item), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert math.isnan(link.svc.items[0].param1)


def test_nan_yaw_is_allowed():
    link = Link()
    only(link.send(count(1)), "MISSION_REQUEST_INT")
    assert only(link.send(wp(0)), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert math.isnan(link.svc.items[0].param4)


def jump(seq, target, repeat=1):
    return wp(seq, cmd=M.MAV_CMD_DO_JUMP, frame=M.MAV_FRAME_MISSION, lat=0, lon=0,
              alt=0.0, p=(target, repeat, 0, 0))


@pytest.mark.parametrize("target, ok", [(0, True), (1, False), (2, False), (-1, False),
                                        (0.5, False)])
def test_do_jump_target_must_be_another_item_in_range(target, ok):
    link = Link()
    only(link.send(count(2)), "MISSION_REQUEST_INT")
    only(link.send(wp(0)), "MISSION_REQUEST_INT")
    ack = only(link.send(jump(1, target)), "MISSION_ACK")
    assert ack.type == (M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_INVALID_PARAM1)


def test_all_supported_commands_accepted():
    link = Link()
    items = [wp(0, cmd=M.MAV_CMD_NAV_TAKEOFF, p=(0, 0, 0, float("nan")), current=1),
             wp(1),
             wp(2, cmd=M.MAV_CMD_NAV_LOITER_TIME, p=(5, 0, 0, 0)),
             wp(3, cmd=M.MAV_CMD_NAV_DELAY, frame=M.MAV_FRAME_MISSION, p=(2, -1, -1, -1)),
             wp(4, cmd=M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION, p=(1, 2.0, -1, 0)),
             jump(5, 1, 2),
             wp(6, frame=M.MAV_FRAME_LOCAL_NED, lat=0.00015, lon=-0.0002, alt=-1.0),
             wp(7, cmd=M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION, lat=0, lon=0),
             wp(8, cmd=M.MAV_CMD_NAV_LAND, alt=float("nan"))]
    assert upload(link, items).type == M.MAV_MISSION_ACCEPTED
    assert [fields(g) for g in download(link)] == [fields(i) for i in items]


# --- clear, types, addressing, idempotence -------------------------------------------------

def test_clear_all_and_count_zero_clear():
    link, _ = with_old_mission()
    ack = only(link.send(M.MAVLink_mission_clear_all_message(SYS, COMP, 0)), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and link.svc.items == ()
    assert only(link.send(M.MAVLink_mission_request_list_message(SYS, COMP, 0)),
                "MISSION_COUNT").count == 0
    upload(link, THREE)
    assert only(link.send(count(0)), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert link.svc.items == ()


@pytest.mark.parametrize("mtype", [M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_unsupported(mtype):
    link, old = with_old_mission()
    for msg in (count(2, mtype=mtype),
                M.MAVLink_mission_request_list_message(SYS, COMP, mtype),
                M.MAVLink_mission_clear_all_message(SYS, COMP, mtype)):
        ack = only(link.send(msg), "MISSION_ACK")
        assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == mtype
    assert link.svc.items == old and not link.svc.uploading


@pytest.mark.parametrize("target", [(2, COMP), (SYS, 2), (0, COMP)])
def test_messages_for_another_target_are_ignored(target):
    link, old = with_old_mission()
    assert link.send(count(0, target=target)) == []
    assert link.send(M.MAVLink_mission_clear_all_message(*target, 0)) == []
    assert link.send(M.MAVLink_mission_request_list_message(*target, 0)) == []
    assert link.svc.items == old


def test_component_broadcast_is_accepted():
    link, _ = with_old_mission()
    assert only(link.send(count(0, target=(SYS, 0))), "MISSION_ACK").type == 0
    assert link.svc.items == ()


def test_wrong_target_item_does_not_advance_upload():
    link = Link()
    only(link.send(count(1)), "MISSION_REQUEST_INT")
    assert link.send(wp(0, target=(9, COMP))) == []
    assert link.svc.uploading and link.svc.items == ()


def test_repeated_final_item_gets_the_same_ack_and_changes_nothing():
    link = Link()
    ack = upload(link, THREE)
    version = link.svc.version
    again = only(link.send(THREE[2]), "MISSION_ACK")
    assert (again.type, again.target_system) == (ack.type, ack.target_system) == (0, GCS_SYS)
    assert link.svc.version == version and len(link.svc.items) == 3
    # a stray item that did not end the transfer is an error
    assert only(link.send(THREE[1]), "MISSION_ACK").type == M.MAV_MISSION_ERROR


# --- current item ----------------------------------------------------------------------------

def test_set_current_and_item_reached():
    link, _ = with_old_mission()
    cur = only(link.send(M.MAVLink_mission_set_current_message(SYS, COMP, 2)), "MISSION_CURRENT")
    assert (cur.seq, cur.total) == (2, 3) and link.svc.current == 2
    assert download(link)[2].current == 1
    assert only(link.send(M.MAVLink_mission_set_current_message(SYS, COMP, 3)),
                "STATUSTEXT")
    assert link.svc.current == 2
    reached = link.svc.item_reached(1)
    assert reached.get_type() == "MISSION_ITEM_REACHED" and reached.seq == 1
    assert link._to_gcs([reached])[0].seq == 1


def test_mission_item_dataclass_round_trip():
    item = MissionItem.from_message(THREE[2])
    assert fields(item.to_message(GCS_SYS, GCS_COMP)) == fields(THREE[2])
    assert item.validate(3) == M.MAV_MISSION_ACCEPTED


def test_retry_budget_is_per_item_and_resets_on_progress():
    link = Link()
    only(link.send(count(2)), "MISSION_REQUEST_INT")
    for k in range(1, MAX_RETRIES):                                   # 4 retries on item 0
        assert only(link.tick(k * 0.25), "MISSION_REQUEST_INT").seq == 0
    link.t = 1.1
    only(link.send(THREE[0]), "MISSION_REQUEST_INT")
    for k in range(1, MAX_RETRIES + 1):                               # 5 more on item 1
        assert only(link.tick(1.1 + k * 0.25), "MISSION_REQUEST_INT").seq == 1
    assert types(link.tick(1.1 + (MAX_RETRIES + 1) * 0.25)) == ["MISSION_ACK", "STATUSTEXT"]


def test_out_of_order_re_requests_count_against_the_retry_budget():
    link = Link()
    only(link.send(count(3)), "MISSION_REQUEST_INT")
    for _ in range(MAX_RETRIES):
        assert only(link.send(THREE[2]), "MISSION_REQUEST_INT").seq == 0
    out = link.tick(ITEM_TIMEOUT_S)
    assert types(out) == ["MISSION_ACK", "STATUSTEXT"]
    assert out[0].type == M.MAV_MISSION_OPERATION_CANCELLED

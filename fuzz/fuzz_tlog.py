"""Fuzz target: the tlog reader of ``gcs log show`` (gcs/tlogview.py ``read_tlog`` and
``summarize_tlog``, pymavlink's parser underneath) and the tlog writer's signature strip
(onboard/links/mavlink/tlog.py ``unsigned_packet``). Input: the .tlog file. A damaged file
must give GcsError or a summary — nothing else; unsigned_packet never raises and never
lengthens a packet."""

import _harness

with _harness.instrumented(__name__, extra=("pymavlink.mavutil",)):
    from gcs.errors import GcsError
    from gcs.tlogview import summarize_tlog
    from onboard.links.mavlink.tlog import unsigned_packet

TARGET = "tlog"


def TestOneInput(data: bytes) -> None:
    out = unsigned_packet(data)
    assert len(out) <= len(data)
    path = _harness.scratch_file("input.tlog", data)
    try:
        summary = summarize_tlog(path)
    except GcsError as exc:
        assert str(exc), exc
        return
    assert summary.packets == sum(summary.counts_by_type.values()), summary


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

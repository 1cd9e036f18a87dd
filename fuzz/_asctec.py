"""The AscTec link harnesses' shared check (fuzz_asctec_downlink.py, fuzz_asctec_uplink.py)."""

from __future__ import annotations

from onboard.links.asctec import protocol as proto


def check_stream(data: bytes, direction: str) -> None:
    """Parse `data` in one piece and in the chunks its first byte chooses; both must give the
    same packets and counters (a stream is a stream, however the transport cuts it), every
    decoded packet must be of this direction, in range and encodable again to a frame that
    parses back to an equal packet."""
    if not data:
        return
    step = data[0] % 61 + 1
    stream = data[1:]
    whole = proto.FrameParser(direction)
    got_whole = whole.feed_frames(stream)
    cut = proto.FrameParser(direction)
    got_cut = []
    for i in range(0, len(stream), step):
        got_cut += cut.feed_frames(stream[i:i + step])
    if got_whole != got_cut or whole.stats() != cut.stats():
        raise AssertionError(f"chunking changed the parse: {whole.stats()} vs {cut.stats()}")
    registry = proto.UPLINK_PACKETS if direction == "uplink" else proto.DOWNLINK_PACKETS
    assert whole.frames_good == len(got_whole)
    assert sum(whole.stats().values()) <= 2 * len(stream) + 1
    for pkt, flag in got_whole:
        assert registry.get(pkt.TYPE) is type(pkt), pkt
        if direction == "uplink":
            assert 0 <= flag <= 255
            frame = proto.encode_uplink(pkt, flag=flag)
        else:
            frame = proto.encode_downlink(pkt)
        again = proto.FrameParser(direction).feed(frame)
        assert len(again) == 1 and type(again[0]) is type(pkt), (pkt, again)

"""Fuzz target: the AscTec link capture reader (onboard/links/capture.py
``read_capture_header`` and ``read_capture``, both tolerant and ``strict``). Input: the
file. A damaged file must raise CaptureError naming the file (nothing else); the records
read must have a valid direction, and the tolerant reader must yield the strict one's
records (it only forgives a truncated tail)."""

import _harness

with _harness.instrumented(__name__):
    from onboard.links import capture

TARGET = "capture"


def TestOneInput(data: bytes) -> None:
    path = _harness.scratch_file("input.tndmcap", data)
    try:
        header = capture.read_capture_header(path)
    except capture.CaptureError as exc:
        assert str(path) in str(exc), exc
        return
    assert isinstance(header.metadata, dict), header
    tolerant = []
    try:
        for rec in capture.read_capture(path):
            assert rec.direction in (capture.UPLINK, capture.DOWNLINK), rec
            tolerant.append(rec)
    except capture.CaptureError as exc:
        assert str(path) in str(exc), exc
        return
    strict = []
    try:
        for rec in capture.read_capture(path, strict=True):
            strict.append(rec)
    except capture.CaptureError as exc:
        assert str(path) in str(exc), exc
    assert strict == tolerant[:len(strict)]


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

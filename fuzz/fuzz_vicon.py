"""Fuzz target: the Vicon Tracker UDP datagram decoder (onboard/links/vicon.py
``decode_frame``). Input: one datagram. A malformed one must raise ViconError (nothing
else); a decoded one must hold finite poses with unit quaternions and, when its names are
encodable, encode to a datagram that decodes to the same frame."""

import math

import _harness

with _harness.instrumented(__name__):
    import numpy as np
    from onboard.links import vicon

TARGET = "vicon"


def TestOneInput(data: bytes) -> None:
    try:
        frame = vicon.decode_frame(data)
    except vicon.ViconError:
        return
    for obj in frame.objects:
        assert all(math.isfinite(v) for v in (*obj.translation_mm, *obj.rotation_rad)), obj
        p, q = vicon.pose_from_object(obj)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(q)), obj
        assert abs(float(np.dot(q, q)) - 1.0) < 1e-9, (obj, q)
    try:
        again = vicon.encode_frame(frame, pad_to=None)
    except vicon.ViconError:
        # names of 24 characters with no NUL, or with bytes that decode but do not re-encode
        assert any(len(o.name) >= vicon.NAME_LENGTH for o in frame.objects), frame
        return
    assert vicon.decode_frame(again) == frame


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

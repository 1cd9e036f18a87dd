"""TNDMCAP link captures (onboard/links/capture.py) as MCAP: `onboard capture-to-mcap IN OUT`.

A capture holds the link's bytes only — no control ticks, no mocap, no node metadata — so
the result opens in Foxglove and PlotJuggler (channels /capture/uplink, /capture/downlink,
base64 bytes at the capture's times, s from its start) but is not replayable; a flight to
replay is recorded with `--record` instead.
"""

from __future__ import annotations

import base64

from onboard.links.capture import DOWNLINK, CaptureError, read_capture, read_capture_header
from onboard.recording.writer import Recorder, RecordingError


def capture_to_mcap(capture_path, out_path) -> int:
    """Convert; returns the number of records. RecordingError naming the file and reason."""
    try:
        header = read_capture_header(capture_path)
        records = list(read_capture(capture_path))
    except CaptureError as exc:
        raise RecordingError(str(exc)) from None
    except OSError as exc:
        raise RecordingError(f"{capture_path}: cannot open: {exc.strerror}") from None
    meta = {"driver": "capture-to-mcap", "source": str(capture_path), "capture_metadata": header.metadata,
            "capture_time_base": "unix" if header.time_base == 0 else "sim", "capture_start_us": header.start_us}
    with Recorder(out_path, meta) as rec:
        for r in records:
            t_s = (r.t_us - header.start_us) * 1e-6
            topic = "/capture/downlink" if r.direction == DOWNLINK else "/capture/uplink"
            rec.write(topic, max(t_s, 0.0), {"t_s": t_s, "data": base64.b64encode(r.data).decode("ascii")})
    return len(records)

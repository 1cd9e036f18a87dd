"""Fuzz target: a flight recording given to ``onboard replay`` (onboard/recording/: the MCAP
reader, the node rebuilt from the recording's metadata, and the replay of its inputs).

Input: byte 0 picks the form, the rest is
* even: the file itself (MCAP bytes: magic, records, chunks, CRCs);
* odd: a JSON document ``{"metadata": {...}, "messages": [[topic, t_s, {...}], ...]}`` that the
  harness writes as a well-formed MCAP file with Tandem's writer (onboard/recording/writer.py),
  so that the fuzzer gets past the framing and CRCs to what a valid file can hold: metadata
  that rebuilds no node, messages without their fields, times out of order, bytes that are
  not base64 or not frames.

Invariant: ``onboard replay FILE --until 0.3`` (its command-line entry, as a user runs it)
returns 0, 1 or 2 and never raises; a refusal (2) is one line on stderr that starts with
``onboard replay:`` — a reason, never a traceback.
"""

import contextlib
import io
import json
import math

import _harness

with _harness.instrumented(__name__):
    from onboard.recording import schemas
    from onboard.recording.cli import replay_main
    from onboard.recording.writer import register_channel, start_writer

TARGET = "recording"
UNTIL_S = "0.3"     # a few ticks of each input: enough to reach every handler, and fast


def _topic_ok(topic) -> bool:
    if not isinstance(topic, str):
        return False
    if topic.startswith("/mavlink/"):
        return topic.endswith(("/rx", "/tx"))
    return topic in schemas.TOPICS


def mcap_from_document(doc, *, complete: bool = True) -> bytes | None:
    """The MCAP file of a JSON document (the odd form), or None when the document is not of
    that shape (the harness' own input format, not the code under test). `complete=False`:
    cut after the last chunk, as a crash leaves a recording (no summary, no footer)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("metadata"), dict):
        return None
    messages = doc.get("messages")
    if not isinstance(messages, list):
        return None
    out = io.BytesIO()
    writer, _ = start_writer(out, doc["metadata"])
    schema_ids, channels = {}, {}
    for item in messages:
        if not (isinstance(item, list) and len(item) == 3 and _topic_ok(item[0])
                and isinstance(item[1], (int, float)) and isinstance(item[2], dict)):
            continue
        topic, t_s, data = item
        ns = int(t_s * 1e9) if math.isfinite(t_s) and 0 <= t_s < 1.8e10 else 0
        cid = channels.get(topic)
        if cid is None:
            cid = channels[topic] = register_channel(writer, schema_ids, topic)
        writer.add_message(cid, log_time=ns, publish_time=ns, data=json.dumps(data).encode())
    if complete:
        writer.finish()
    else:
        writer.flush()
    return out.getvalue()


def TestOneInput(data: bytes) -> None:
    if not data:
        return
    body = data[1:]
    if data[0] % 2:
        try:
            doc = json.loads(body)
        except (ValueError, UnicodeDecodeError, RecursionError):
            return
        try:
            body = mcap_from_document(doc)
        except (TypeError, ValueError, OverflowError, RecursionError):
            return      # metadata the writer cannot store (not JSON-able): not a file we can make
        if body is None:
            return
    path = _harness.scratch_file("input.mcap", body)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = replay_main([str(path), "--until", UNTIL_S, "--quiet"])
    assert rc in (0, 1, 2), rc
    if rc == 2:
        lines = err.getvalue().splitlines()
        assert len(lines) == 1 and lines[0].startswith("onboard replay:"), err.getvalue()


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

"""Reading a Tandem recording back: every message in the order it was written.

The file is read as a stream (mcap's StreamReader, CRCs checked), not through its index:
a recording cut short by a crash has no summary or footer, and a stream reader yields every
complete chunk before the cut. Such a file is `truncated`; a chunk whose CRC or compression
is broken is damage, and the file is refused (RecordingError) with the byte offset.
"""

from __future__ import annotations

import base64
import dataclasses
import json
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from onboard.recording import schemas
from onboard.recording.writer import RecordingError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclasses.dataclass
class RecordedMessage:
    topic: str
    log_time_ns: int
    data: dict


@dataclasses.dataclass
class Recording:
    path: Path
    metadata: dict
    messages: list[RecordedMessage]
    truncated: bool
    schemas: dict                     # topic -> (schema name, encoding, schema data bytes)

    def count(self, topic: str) -> int:
        return sum(1 for m in self.messages if m.topic == topic)

    def topics(self) -> list[str]:
        return sorted({m.topic for m in self.messages})


def b64(text: str) -> bytes:
    return base64.b64decode(text)


def read_recording(path, *, require_tandem: bool = True) -> Recording:
    """All messages of `path`, in file order. RecordingError (one line: file and reason) for a
    missing, empty, non-MCAP, damaged or foreign file."""
    path = Path(path)
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    with fh:
        size = fh.seek(0, 2)
        if size == 0:
            raise RecordingError(f"{path}: empty file, not a recording")
        fh.seek(0)
        if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)")
        fh.seek(0)
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=256 * 2**20)
        meta_raw = None
        chans: dict[int, Channel] = {}
        schema_recs: dict[int, Schema] = {}
        messages: list[RecordedMessage] = []
        complete = False
        truncated = False
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    ch = chans.get(rec.channel_id)
                    if ch is None:
                        raise RecordingError(f"{path}: message on unknown channel {rec.channel_id} "
                                             f"at byte {fh.tell()}")
                    try:
                        data = json.loads(rec.data)
                    except (ValueError, UnicodeDecodeError):
                        if require_tandem:
                            raise RecordingError(f"{path}: channel {ch.topic!r}: a message is not JSON") from None
                        continue
                    messages.append(RecordedMessage(ch.topic, rec.log_time, data))
                elif isinstance(rec, Channel):
                    chans[rec.id] = rec
                elif isinstance(rec, Schema):
                    schema_recs[rec.id] = rec
                elif isinstance(rec, Metadata) and rec.name == schemas.METADATA_NAME:
                    meta_raw = rec.metadata
                elif isinstance(rec, (DataEnd, Footer)):
                    complete = True
        except EndOfFile:
            truncated = True
        except InvalidMagic:
            raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)") from None
        except CRCValidationError as exc:
            raise RecordingError(f"{path}: damaged: a chunk fails its CRC before byte {fh.tell()} ({exc}); "
                                 f"{len(messages)} messages before it are intact") from None
        except RecordingError:
            raise
        except (McapError, ValueError, KeyError, OSError, MemoryError, Exception) as exc:  # noqa: BLE001
            # zstandard / lz4 errors of a broken chunk, struct errors of a broken record; but a
            # record that runs into the end of the file is one a crash cut short (mcap's reader
            # then fails to unpack it rather than raise EndOfFile): the small message indexes
            # after each chunk are where a cut often falls
            if fh.tell() < size:
                raise RecordingError(f"{path}: damaged near byte {fh.tell()}: {type(exc).__name__}: {exc}; "
                                     f"{len(messages)} messages before it are intact") from None
            truncated = True
    if not complete:
        truncated = True
    if meta_raw is None:
        if require_tandem:
            what = f"{len(messages)} messages on {len({m.topic for m in messages})} channels" if messages else "no messages"
            raise RecordingError(f"{path}: not a Tandem recording (no {schemas.METADATA_NAME} metadata; {what})")
        metadata = {}
    else:
        try:
            metadata = json.loads(meta_raw["json"])
        except (KeyError, ValueError):
            raise RecordingError(f"{path}: metadata {schemas.METADATA_NAME!r}: key 'json' missing or not JSON") from None
    topic_schemas = {}
    for ch in chans.values():
        s = schema_recs.get(ch.schema_id)
        topic_schemas[ch.topic] = (s.name, s.encoding, s.data) if s is not None else (None, None, None)
    if require_tandem and not any(t == "/clock/tick" for t in topic_schemas):
        raise RecordingError(f"{path}: not a Tandem flight recording (no /clock/tick channel)")
    return Recording(path, metadata, messages, truncated, topic_schemas)

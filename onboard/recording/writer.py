"""The MCAP writer of a flight recording, crash-safe.

MCAP (the `mcap` package) keeps messages in compressed, CRC-checked chunks; a chunk reaches
the file only when it is finished, and the chunk index and footer only at `close()`. So
that a crash loses at most a second, the open chunk is finished and handed to the OS every
`FLUSH_INTERVAL_S` of wall time (a killed process loses nothing the OS has), and a
`PeriodicFsync` thread makes it durable within `SYNC_INTERVAL_S` more (fsync can block for
longer than a control period, onboard/filesync.py). A file cut short is readable by
onboard/recording/reader.py up to its last complete chunk.

The wall clock here only paces the flushes; the times recorded are the ones the drivers
hand in.
"""

from __future__ import annotations

import base64
import collections
import json
import os
import subprocess
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, IndexType, Writer

from onboard.filesync import PeriodicFsync
from onboard.recording import schemas

FLUSH_INTERVAL_S = 0.5
SYNC_INTERVAL_S = 0.5
WAKE_S = 0.25               # the writer thread's longest sleep without a kick
KICK_EVERY_TICKS = 5        # RecordingNode kicks it after every 5th tick (0.1 s at 50 Hz)
CHUNK_SIZE = 1024 * 1024     # an upper bound; the flush interval ends most chunks first
_b64 = base64.b64encode
_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=True).encode


class RecordingError(ValueError):
    """A recording that cannot be written or read; `reason` names the file and what is wrong."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def software_version() -> str:
    """`git describe` of the source tree where it is a checkout, else the package version."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and out.stdout.strip():
            return "git " + out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        from importlib.metadata import version
        return "tandem " + version("tandem")
    except Exception:  # noqa: BLE001 - not installed: say so rather than fail a flight
        return "tandem (unknown version)"


def start_writer(fh, metadata: dict, *, chunk_size: int = CHUNK_SIZE) -> tuple[Writer, dict]:
    """An MCAP writer on `fh`, started, with Tandem's metadata record first (so a truncated
    file still has it). Returns the writer and the metadata as written."""
    # Every index, message indexes included (16 uncompressed bytes per message, a quarter of
    # a flight's file): Foxglove's and Lichtblick's reader (@mcap/core) refuses chunk indexes
    # without them ("Chunks without message indexes are not currently supported": nothing
    # plays), and opens several files at once (a team, one file per vehicle) only when each
    # is indexed. A crashed file has no summary; viewers and reader.py read it linearly.
    writer = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
    writer.start(profile="", library="tandem")
    meta = dict(metadata)
    meta.setdefault("format_version", schemas.FORMAT_VERSION)
    # MCAP metadata is a string map: the whole record as JSON under "json", and the plain
    # fields a person looks for first beside it.
    record = {"json": json.dumps(meta, sort_keys=True)}
    for key in ("driver", "software", "scenario", "controller", "gains", "path", "vehicle_id"):
        if key in meta:
            record[key] = str(meta[key])
    writer.add_metadata(schemas.METADATA_NAME, record)
    return writer, meta


def register_channel(writer: Writer, schema_ids: dict, topic: str) -> int:
    """The channel id of `topic` on `writer`, registering its JSON schema once per title."""
    title = schemas.schema_of(topic)
    sid = schema_ids.get(title)
    if sid is None:
        sid = schema_ids[title] = writer.register_schema(title, "jsonschema", schemas.schema_bytes(title))
    return writer.register_channel(topic, "json", sid)


class Recorder:
    """Appends JSON messages to one MCAP file. `metadata` (JSON-able) is what replay rebuilds
    the node from (onboard/recording/replay.py); it is written first, as an MCAP metadata
    record named `tandem.recording`, so a truncated file still has it.

    `threaded=True` (the real-time `onboard` process): `write` and `defer` only queue; a
    writer thread encodes, compresses, writes and fsyncs (PX4's logger does the same), so the
    control step pays a deque append per message and never waits on the file (a write into
    a file being fsynced blocked the loop for milliseconds). Otherwise (in-process flights,
    as fast as the machine allows) the caller's thread does it all and a PeriodicFsync thread
    fsyncs. Bytes values in a message are written base64.
    """

    def __init__(self, path, metadata: dict, *, flush_interval_s: float = FLUSH_INTERVAL_S,
                 sync_interval_s: float = SYNC_INTERVAL_S, chunk_size: int = CHUNK_SIZE, clock=time.monotonic,
                 threaded: bool = False):
        self.path = Path(path)
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write: {exc.strerror}") from None
        meta = dict(metadata)
        meta.setdefault("software", software_version())
        self._writer, self.metadata = start_writer(self._fh, meta, chunk_size=chunk_size)
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._clock = clock
        self._flush_interval_s = flush_interval_s
        self._sync_interval_s = sync_interval_s
        self._next_flush = clock() + flush_interval_s
        self._writer.flush()
        os.fsync(self._fh.fileno())
        self.closed = False
        self.messages = 0
        self.error: str | None = None
        self._threaded = threaded
        if threaded:
            self._queue: collections.deque = collections.deque()
            self._stop = threading.Event()
            self._wake = threading.Event()
            self._fsync = None
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()
        else:
            self._fsync = PeriodicFsync(self._fh.fileno(), sync_interval_s)

    def _channel(self, topic: str) -> int:
        cid = self._channels[topic] = register_channel(self._writer, self._schema_ids, topic)
        return cid

    def write(self, topic: str, t_s: float, message: dict) -> None:
        """One message on `topic` at time `t_s` (the MCAP log and publish time, ns). The
        message must not be changed afterwards (a threaded recorder writes it later)."""
        if self.closed or self.error is not None:
            return
        if self._threaded:
            self._queue.append((topic, t_s, message))
            return
        self._add(topic, t_s, message)
        now = self._clock()
        if now >= self._next_flush:
            self._next_flush = now + self._flush_interval_s
            self.flush()

    def defer(self, build, *args) -> None:
        """`build(*args)` -> [(topic, t_s, message)], called in order with the writes (in the
        writer thread of a threaded recorder): the encoding of decoded channels off the loop."""
        if self.closed or self.error is not None:
            return
        if self._threaded:
            self._queue.append((None, build, args))
            return
        for topic, t_s, message in build(*args):
            self.write(topic, t_s, message)

    def _add(self, topic: str, t_s: float, message: dict) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic)
        data = message.get("data")
        if type(data) is bytes:
            message = dict(message, data=_b64(data).decode("ascii"))
        ns = int(t_s * 1e9) if t_s == t_s and t_s > 0.0 else 0
        self._writer.add_message(cid, log_time=ns, data=_dumps(message).encode(), publish_time=ns,
                                 sequence=self._sequence)
        self._sequence = (self._sequence + 1) & 0xFFFFFFFF
        self.messages += 1

    # -- the writer thread (threaded=True)
    def _drain(self) -> None:
        q = self._queue
        n = 0
        while q:
            topic, a, b = q.popleft()
            if topic is None:
                for item in a(*b):
                    self._add(*item)
            else:
                self._add(topic, a, b)
            n += 1
            if n % 32 == 0:
                time.sleep(0)       # hand the GIL to the control loop if it is waiting for it

    def _run(self) -> None:
        next_sync = self._clock() + self._sync_interval_s
        while True:
            self._wake.wait(WAKE_S)
            self._wake.clear()
            stopping = self._stop.is_set()
            try:
                self._drain()
                now = self._clock()
                if now >= self._next_flush:
                    self._next_flush = now + self._flush_interval_s
                    self._writer.flush()
                if now >= next_sync:
                    next_sync = now + self._sync_interval_s
                    os.fsync(self._fh.fileno())
            except Exception as exc:  # noqa: BLE001 - disk full, file gone: the flight goes on without it
                self.error = f"{self.path}: recording stopped: {type(exc).__name__}: {exc}"
                self._queue.clear()
                return
            if stopping:
                return

    def kick(self) -> None:
        """Wake the writer thread now: RecordingNode.idle calls it when the driver has finished
        a control step, so that the thread works while the loop waits for the next one
        instead of in the middle of it."""
        if self._threaded:
            self._wake.set()

    def flush(self) -> None:
        """Finish the open chunk and hand it to the OS; the fsync thread makes it durable."""
        if self.closed or self._threaded:
            return
        self._writer.flush()
        self._fsync.mark_dirty()

    def close(self) -> None:
        """Write the summary and footer (a complete, indexed MCAP) and fsync."""
        if self.closed:
            return
        self.closed = True
        if self._threaded:
            self._stop.set()
            self._wake.set()
            self._thread.join()
        else:
            self._fsync.stop()
        try:
            if self.error is None:
                self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

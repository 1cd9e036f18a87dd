"""fsync off the real-time path.

Logs and captures are flushed to the operating system on every write (a crashed process
loses nothing) and made durable with fsync at least every second. fsync can block for
tens of milliseconds, longer than a 50 Hz control period or the SITL's 1 ms tick, so it
runs here, in a daemon thread, on the file's descriptor (os.fsync releases the GIL).
"""

from __future__ import annotations

import os
import threading


class PeriodicFsync:
    def __init__(self, fileno: int, period_s: float = 1.0):
        self._fd = fileno
        self._period_s = period_s
        self._dirty = threading.Event()
        self._stop = threading.Event()
        self.syncs = 0
        self._thread = threading.Thread(target=self._run, name="fsync", daemon=True)
        self._thread.start()

    def mark_dirty(self) -> None:
        """Something was written (and flushed to the OS) since the last fsync."""
        # Event.set takes a lock; a flag already set needs nothing. Safe against the thread's
        # clear(): whatever was flushed before it clears is covered by the fsync that follows.
        if not self._dirty.is_set():
            self._dirty.set()

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            self._sync_if_dirty()

    def _sync_if_dirty(self) -> None:
        if self._dirty.is_set():
            self._dirty.clear()
            try:
                os.fsync(self._fd)
                self.syncs += 1
            except OSError:
                pass            # the file was closed under us: close() syncs it itself

    def stop(self) -> None:
        """Stop the thread; the caller fsyncs and closes the file afterwards."""
        self._stop.set()
        self._thread.join()


class SyncedWriter:
    """Base of the append-only writers (flight logs, link captures): every write is flushed
    to the OS at once, a `PeriodicFsync` makes it durable within the period, `close()`
    fsyncs what is left."""

    def _open_synced(self, fh, period_s: float) -> None:
        self._fh = fh
        self._fsync = PeriodicFsync(fh.fileno(), period_s)

    def _written(self) -> None:
        self._fh.flush()
        self._fsync.mark_dirty()

    def sync(self) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fsync.stop()
            self.sync()
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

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

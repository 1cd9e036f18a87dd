"""What every ``gcs`` command prints, shared by the command line (gcs/cli.py) and the formation
commands (gcs/formation.py): the per-vehicle result lines, the exit codes, a progress line.

Kept apart from the parser so that the formation commands need not import the CLI that
imports them.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import signal
import sys
import threading
import time
from typing import Callable

from gcs.errors import GcsError

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class ProgressLine:
    """One stderr line showing every vehicle's progress, redrawn in place."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.period = 0.2 if self.tty else 2.0
        self.parts: dict[int, str] = {}
        self.lock = threading.Lock()
        self.t_last = 0.0
        self.drawn = False

    def update(self, sysid: int, text: str) -> None:
        with self.lock:
            self.parts[sysid] = text
            now = time.monotonic()
            if now - self.t_last < self.period:
                return
            self.t_last = now
            line = " | ".join(f"vehicle {k}: {v}" for k, v in sorted(self.parts.items()))
            if self.tty:
                self.stream.write("\r\x1b[K" + line)
            else:
                self.stream.write(line + "\n")
            self.stream.flush()
            self.drawn = True

    def end(self) -> None:
        with self.lock:
            if self.drawn and self.tty:
                self.stream.write("\n")
                self.stream.flush()


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event):
    """While inside, Ctrl-C / SIGINT / SIGTERM set `stop` instead of raising KeyboardInterrupt
    wherever the main thread happens to be: inside a write to stderr, holding a lock (a
    ProgressLine's, a log writer's), where an exception would leave the lock held and the
    command's clean-up waiting for it for ever. A long-running command then always ends the
    same way, promptly. The previous handlers come back on the way out."""
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def report_error(e: GcsError, sysid: int | None = None) -> str:
    sysid = e.sysid if sysid is None else sysid
    who = f"vehicle {sysid}: " if sysid is not None else "gcs: "
    if e.code == "TIMEOUT":
        return f"{who}timed out: {e.reason}"
    if e.code in (None, "USAGE"):
        return f"{who}error: {e.reason}"
    return f"{who}refused ({e.code}): {e.reason}"


def for_each(vehicles, fn: Callable) -> dict[int, tuple[bool, object]]:
    """Run ``fn(vehicle)`` for every vehicle in parallel → sysid → (ok, result | GcsError)."""
    out: dict[int, tuple[bool, object]] = {}
    if not vehicles:
        return out

    def run(v):
        try:
            return True, fn(v)
        except GcsError as e:
            return False, e if e.sysid is not None else e.for_vehicle(v.sysid)

    with concurrent.futures.ThreadPoolExecutor(max_workers=len(vehicles)) as pool:
        futures = {v.sysid: pool.submit(run, v) for v in vehicles}
        for sysid, fut in futures.items():
            out[sysid] = fut.result()
    return out


def print_results(results, ok_text: Callable[[int, object], str | None]) -> int:
    code = EXIT_OK
    for sysid, (ok, value) in sorted(results.items()):
        if ok:
            text = ok_text(sysid, value)
            if text:
                print(text)
        else:
            print(report_error(value, sysid), file=sys.stderr)
            code = EXIT_FAIL
    return code

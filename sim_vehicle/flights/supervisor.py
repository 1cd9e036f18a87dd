"""Starting, watching and stopping child processes by their process ids.

Used by `sim_vehicle run` (N `serve` + N `onboard` processes) and by `sim_vehicle fly
--processes` (the `serve` start-up handshake and the stop). A supervised child

* runs in its own process group, so a Ctrl-C at the terminal reaches only the supervisor,
  which then stops its children in order;
* gets SIGTERM from the kernel if the supervisor dies, even by SIGKILL (Linux
  `prctl(PR_SET_PDEATHSIG)`; elsewhere this is skipped and only the supervisor's own stop
  applies). The signal follows the *thread* that forked the child: start children from the
  thread that lives as long as they should (the main thread);
* writes its stdout and stderr to one log file. A child whose stdout the supervisor reads
  (`pipe_stdout=True`, e.g. the LINK/MOCAP/READY lines of `serve`) has that pipe copied
  into the same log by `read_endpoints` and `Supervisor.pump`.

Children are stopped by pid: SIGTERM, a grace period (3 s), then SIGKILL; by tiers, so that
a client (onboard) is stopped before the server it talks to (serve).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

PR_SET_PDEATHSIG = 1
STOP_GRACE_S = 3.0


class StartupError(RuntimeError):
    """A child did not come up (exited, or did not report in time)."""


def _load_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


_PRCTL = _load_prctl()   # loaded in the parent: nothing is loaded between fork and exec


def parent_death_preexec(sig: int = signal.SIGTERM):
    """A `preexec_fn` that asks the kernel to send `sig` to the child when its parent dies
    (Linux); a no-op where prctl is not available."""
    parent = os.getpid()
    prctl = _PRCTL

    def preexec() -> None:
        if prctl is None:
            return
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        # The parent may have died between fork and prctl: then nobody will send the signal.
        if os.getppid() != parent:
            os.kill(os.getpid(), sig)
    return preexec


def pdeathsig_available() -> bool:
    return _PRCTL is not None


def describe_returncode(rc: int | None) -> str:
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = f"signal {-rc}"
        return f"exit code {rc} (killed by {name})"
    return f"exit code {rc}"


def children_of(pid: int) -> dict[int, str]:
    """pid → command line of every process whose parent is `pid` ({} where there is none; a
    zombie's is "")."""
    import psutil
    try:
        kids = psutil.Process(pid).children()
    except psutil.NoSuchProcess:
        return {}
    out = {}
    for child in kids:
        try:
            out[child.pid] = " ".join(child.cmdline())
        except psutil.ZombieProcess:
            out[child.pid] = ""
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def exit_report(name: str, returncode: int | None, err_path=None) -> str:
    """"NAME exited with exit code -9 (killed by SIGKILL): <the end of its stderr>", for a
    child that died: the error a launcher raises."""
    text = f"{name} exited with {describe_returncode(returncode)}"
    try:
        with open(err_path, errors="replace") as fh:
            tail = fh.read()[-2000:].strip()
    except (OSError, TypeError):          # no file (or none named): nothing to quote
        tail = ""
    return f"{text}: {tail}" if tail else f"{text} (nothing on its stderr)"


def stop_process(proc: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM, wait up to `grace_s`, then SIGKILL; by pid (a reaped child is not signalled)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def read_endpoints(proc: subprocess.Popen, timeout_s: float, *, tee=None,
                   what: str = "sim_vehicle serve") -> dict[str, str]:
    """The `KEY value` lines a child prints on its stdout pipe before `READY` (for `serve`:
    LINK and MOCAP), as {KEY: value}. With `tee` (a binary file), every byte read is copied
    there too."""
    found: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    buf = b""
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise StartupError(f"{what} exited with {describe_returncode(proc.returncode)} before it was ready")
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            continue
        chunk = os.read(fd, 4096)
        if tee is not None and chunk:
            tee.write(chunk)
            tee.flush()
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            key, _, value = line.decode().strip().partition(" ")
            if key == "READY":
                return found
            found[key] = value
    raise StartupError(f"{what} did not report its endpoints within {timeout_s:g} s")


@contextlib.contextmanager
def launcher_pty(baud: int):
    """A pty for a `serve` to inherit: yields (the onboard's link spec, the serve's extra
    arguments `--pty-fds MASTER,SLAVE`, the fds to pass with pass_fds); this process's copies
    are closed when the block that starts the serve ends. The launcher knows the link before
    the serve is up, and can start the onboard at the same time."""
    from sim_vehicle.links.serial_link import open_raw_pty
    fds = open_raw_pty()
    try:
        yield f"serial:{os.ttyname(fds[1])}:{baud}", ["--pty-fds", f"{fds[0]},{fds[1]}"], fds
    finally:
        for fd in fds:
            os.close(fd)


@dataclasses.dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    log_path: Path
    log: object                      # the open binary log file (the parent's copy)
    tier: int = 0                    # stop_all stops the highest tier first
    expected_exit: bool = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()


class Supervisor:
    """Children started, watched and stopped by pid. Use as a context manager: leaving the
    block stops every child still running."""

    def __init__(self, log_dir: str | Path, *, grace_s: float = STOP_GRACE_S):
        self.log_dir = Path(log_dir)
        self.grace_s = grace_s
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str], *, pipe_stdout: bool = False, env=None, tier: int = 0,
              pass_fds=()) -> Child:
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "ab", buffering=0)
        log.truncate(0)
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE if pipe_stdout else log, stderr=log,
                                preexec_fn=parent_death_preexec(), process_group=0, env=env,
                                close_fds=True, pass_fds=pass_fds)
        child = Child(name, list(argv), proc, log_path, log, tier)
        self.children.append(child)
        return child

    def pump(self, timeout_s: float = 0.0) -> None:
        """Copy what piped children printed into their logs (waits up to `timeout_s`)."""
        fds = {c.proc.stdout.fileno(): c for c in self.children
               if c.proc.stdout is not None and not c.proc.stdout.closed}
        if not fds:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return
        try:
            ready, _, _ = select.select(list(fds), [], [], timeout_s)
        except InterruptedError:
            return
        for fd in ready:
            child = fds[fd]
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                chunk = b""
            if chunk:
                child.log.write(chunk)
            else:
                child.proc.stdout.close()

    def exited(self) -> list[Child]:
        """Children that have exited and were not being stopped."""
        return [c for c in self.children if not c.expected_exit and c.proc.poll() is not None]

    def running(self) -> list[Child]:
        return [c for c in self.children if c.proc.poll() is None]

    def stop(self, children: list[Child]) -> None:
        """SIGTERM to each of `children` still running, up to `grace_s` for all of them to
        exit, then SIGKILL to the rest."""
        for child in children:
            child.expected_exit = True
            if child.proc.poll() is None:
                try:
                    child.proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + self.grace_s
        for child in children:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for child in children:
            if child.proc.poll() is None:
                child.proc.kill()
                child.proc.wait()

    def stop_all(self) -> None:
        """Stop every child, tier by tier, the highest tier first (a client before the
        server it talks to); the children of one tier together. Closes the logs."""
        for tier in sorted({c.tier for c in self.children}, reverse=True):
            self.stop([c for c in self.children if c.tier == tier])
        self.pump(0.0)
        for child in self.children:
            if child.proc.stdout is not None and not child.proc.stdout.closed:
                child.proc.stdout.close()
            child.log.close()

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()

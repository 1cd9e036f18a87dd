"""``gcs session start|status|stop``: a ground station that stays between one-shot commands.

Every ``gcs`` command is its own process: between two of them nothing sends the ground-station
heartbeat, and a vehicle whose ground-station failsafe is on (``NAV_DLL_ACT``, off by default)
holds and lands in the gap (issue 11). A session is one background process that

* holds the vehicle links (``--connect``, default ``udpin:0.0.0.0:14550``) and sends the
  heartbeat (1 Hz, type GCS) to every vehicle for as long as it runs (``gcs.team.Team``);
* serves the one-shot commands on a loopback UDP port: every packet a vehicle sends is passed on
  to every command process heard in the last ``CLIENT_TIMEOUT_S`` (they send their own heartbeat
  each second), and every packet of a command goes, byte for byte (its system id, sequence
  number and CRC unchanged, as mavlink-router does), to the vehicle it addresses
  (``target_system``), or to every vehicle;
* writes what it is doing — pid, links, the commands' port, the vehicles heard — to the session
  file each second (``TANDEM_GCS_SESSION``, else ``$XDG_RUNTIME_DIR/tandem-gcs-session.json``,
  else ``~/.cache/tandem/gcs-session.json``) and removes it when it stops.

While a session runs, a ``gcs`` command given no ``--connect`` uses it
(``udpout:127.0.0.1:PORT``) instead of binding the ground-station port itself, which the
session holds. ``gcs session stop`` stops it by its pid (SIGTERM, then SIGKILL after 5 s).
"""

from __future__ import annotations

import json
import os
import pathlib
import select
import signal
import socket
import subprocess
import sys
import threading
import time

from gcs.errors import GcsError

__all__ = ["session_file", "running_session", "SessionRouter", "start", "stop", "status", "serve",
           "CLIENT_TIMEOUT_S"]

SESSION_ENV = "TANDEM_GCS_SESSION"
CLIENT_TIMEOUT_S = 5.0          # a command process not heard for this long is gone
START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 5.0
_READ_SIZE = 65535


def session_file() -> pathlib.Path:
    if os.environ.get(SESSION_ENV):
        return pathlib.Path(os.environ[SESSION_ENV])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return pathlib.Path(os.environ["XDG_RUNTIME_DIR"]) / "tandem-gcs-session.json"
    return pathlib.Path.home() / ".cache" / "tandem" / "gcs-session.json"


def _alive_session_process(pid: int) -> bool:
    """`pid` runs and is a gcs session (its command line says so: a recycled pid is not one)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            if fh.read().rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                return False
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = fh.read().split(b"\0")
    except (FileNotFoundError, ProcessLookupError, IndexError, PermissionError):
        return False
    return b"session" in argv and b"serve" in argv


def _read(path: pathlib.Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def running_session(path: pathlib.Path | None = None) -> dict | None:
    """The session file's contents when its process runs, else None."""
    data = _read(path or session_file())
    if data is None or not _alive_session_process(data["pid"]):
        return None
    return data


def _write_atomic(path: pathlib.Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class SessionRouter:
    """The session's work: a ``Team`` on the vehicle links (its heartbeat thread keeps the
    team's ground station alive) and a loopback UDP port for the command processes."""

    def __init__(self, vehicle_urls, *, client_host: str = "127.0.0.1", client_port: int = 0,
                 source_system: int = 255, signing_key=None):
        from gcs.team import Team
        # with a key the session signs its heartbeats, and forwards only what the command
        # processes signed themselves (_client_parser; docs/signing.md)
        self.team = Team(vehicle_urls, source_system=source_system, signing_key=signing_key)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((client_host, client_port))
        except OSError as exc:
            self.sock.close()
            raise GcsError(f"cannot bind the session's command port {client_host}:{client_port}: {exc}") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()[:2]
        self.clients: dict[tuple, float] = {}
        self._parsers: dict[tuple, object] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve_clients, name="gcs-session-clients", daemon=True)
        self.to_clients = 0
        self.to_vehicles = 0

    @property
    def url(self) -> str:
        return f"udpout:{self.address[0]}:{self.address[1]}"

    def open(self) -> "SessionRouter":
        self.team.add_receive_listener(self._from_vehicle)
        self.team.open()
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self.team.close()
        self.sock.close()

    def _live_clients(self) -> list[tuple]:
        now = time.monotonic()
        with self._lock:
            for addr in [a for a, t in self.clients.items() if now - t > CLIENT_TIMEOUT_S]:
                del self.clients[addr]
                self._parsers.pop(addr, None)
            return list(self.clients)

    def _from_vehicle(self, msg, link_index: int, address) -> None:
        buf = bytes(msg.get_msgbuf())
        for addr in self._live_clients():
            try:
                self.sock.sendto(buf, addr)
                self.to_clients += 1
            except OSError:
                pass

    def _serve_clients(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], 0.1)
            except (OSError, ValueError):
                return
            while ready:
                try:
                    data, addr = self.sock.recvfrom(_READ_SIZE)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                with self._lock:
                    self.clients[addr] = time.monotonic()
                    parser = self._parsers.get(addr)
                    if parser is None:
                        parser = self._parsers[addr] = self._client_parser()
                try:
                    msgs = parser.parse_buffer(data) or []
                except Exception:
                    continue
                for msg in msgs:
                    if msg.get_type() != "BAD_DATA":
                        self._to_vehicles(msg)

    def _client_parser(self):
        """A command process's messages: with a key, their signatures checked as a vehicle
        checks them (gcs/team.py), so that only what the command signed is forwarded — byte for
        byte, its own signature (Team.forward); without, any message."""
        from onboard.links.mavlink.signing import SignedMAVLink, signing_timestamp
        from pymavlink.dialects.v20 import common as mavlink2
        parser = SignedMAVLink(None, 0, 0) if self.team.signing_key is not None else mavlink2.MAVLink(None, 0, 0)
        parser.robust_parsing = True
        if self.team.signing_key is not None:
            parser.signing.secret_key = self.team.signing_key.secret()
            parser.signing.allow_unsigned_callback = lambda mav, msg_id: False
            parser.signing.timestamp = signing_timestamp()
        return parser

    def _to_vehicles(self, msg) -> None:
        vehicles = self.team.vehicles
        target = getattr(msg, "target_system", 0)
        chosen = [vehicles[target]] if target in vehicles else list(vehicles.values()) if target == 0 else []
        for v in chosen:
            try:
                self.team.forward(msg, v)
                self.to_vehicles += 1
            except GcsError:
                pass

    def snapshot(self) -> dict:
        ages = {str(s): v.heartbeat_age_s for s, v in self.team.vehicles.items()}
        return {"vehicles": {s: None if a is None else round(a, 1) for s, a in ages.items()},
                "clients": len(self._live_clients()), "to_clients": self.to_clients,
                "to_vehicles": self.to_vehicles}


def serve(vehicle_urls, path: pathlib.Path, port: int = 0, source_system: int = 255, signing_key=None) -> int:
    """The session process: route until SIGTERM / SIGINT, the session file kept up to date."""
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    signal.signal(signal.SIGINT, lambda *_: stopping.set())
    router = SessionRouter(vehicle_urls, client_port=port, source_system=source_system,
                           signing_key=signing_key).open()
    base = {"pid": os.getpid(), "links": list(router.team.urls), "client_url": router.url,
            "started_unix_s": time.time()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        while not stopping.is_set():
            _write_atomic(path, {**base, **router.snapshot(), "updated_unix_s": time.time()})
            stopping.wait(1.0)
    finally:
        router.close()
        mine = _read(path)
        if mine is not None and mine.get("pid") == os.getpid():
            path.unlink(missing_ok=True)
    return 0


def start(vehicle_urls, *, port: int = 0, source_system: int = 255, out=print, signing_key_file=None) -> int:
    path = session_file()
    running = running_session(path)
    if running is not None:
        raise GcsError(f"a session is already running (pid {running['pid']}, {running['client_url']}); "
                       "`gcs session stop` first")
    path.parent.mkdir(parents=True, exist_ok=True)
    log_path = path.with_name(path.name + ".log")
    cmd = [sys.executable, "-m", "gcs.cli", "--source-system", str(source_system)]
    if signing_key_file:
        cmd += ["--signing-key", str(pathlib.Path(signing_key_file).resolve())]
    for url in vehicle_urls:
        cmd += ["--connect", url]
    cmd += ["session", "serve", "--port", str(port)]
    env = dict(os.environ, **{SESSION_ENV: str(path)})
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                                start_new_session=True)          # lives on after this command
    t_end = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < t_end:
        data = _read(path)
        if data is not None and data["pid"] == proc.pid:
            out(f"gcs session: pid {proc.pid}, vehicles on {', '.join(data['links'])}, "
                f"commands via {data['client_url']}; `gcs session stop` ends it")
            return 0
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
    tail = log_path.read_text(errors="replace").strip().splitlines()[-3:] if log_path.exists() else []
    raise GcsError("the session did not start" + (f": {' / '.join(tail)}" if tail else ""))


def stop(out=print) -> int:
    path = session_file()
    data = _read(path)
    if data is None or not _alive_session_process(data["pid"]):
        if data is not None:
            path.unlink(missing_ok=True)
        out("gcs session: none running")
        return 0
    pid = data["pid"]
    os.kill(pid, signal.SIGTERM)
    t_end = time.monotonic() + STOP_TIMEOUT_S
    while time.monotonic() < t_end and _alive_session_process(pid):
        time.sleep(0.05)
    if _alive_session_process(pid):
        os.kill(pid, signal.SIGKILL)
        path.unlink(missing_ok=True)
    out(f"gcs session: stopped (pid {pid})")
    return 0


def status(out=print) -> int:
    data = running_session()
    if data is None:
        out("gcs session: none running")
        return 1
    age = time.time() - data.get("updated_unix_s", 0.0)
    out(f"gcs session: pid {data['pid']}, up {time.time() - data['started_unix_s']:.0f} s, vehicles on "
        f"{', '.join(data['links'])}, commands via {data['client_url']}, {data.get('clients', 0)} command "
        f"process(es) connected (updated {age:.1f} s ago)")
    vehicles = data.get("vehicles") or {}
    if not vehicles:
        out("  no vehicle heard yet")
    for sysid, hb_age in sorted(vehicles.items(), key=lambda kv: int(kv[0])):
        out(f"  vehicle {sysid}: heartbeat {hb_age if hb_age is not None else '-'} s ago")
    return 0

"""Links, discovery and the GCS heartbeat: ``Team`` owns the MAVLink connections.

Every byte goes through pymavlink: each ``--connect`` URL is opened with
``mavutil.mavlink_connection`` (which binds / connects the socket or opens the serial port),
packets are built and parsed with the pymavlink MAVLink 2 ``common`` codec. Two details
differ from a plain ``recv_match`` loop, both because several vehicles share one UDP port
(every Tandem / PX4 SITL instance sends to 127.0.0.1:14550):

* On a ``udpin`` link the datagrams are read with ``recvfrom`` from the pymavlink socket and
  parsed by one pymavlink parser *per sender address*, so that a message is attributed to the
  address it came from (a shared parser could hand out a buffered message of one vehicle
  with the address of another), and a packet for vehicle N is sent to vehicle N's address
  only (pymavlink's own ``write`` sends every packet to every client).
* The GCS heartbeat (1 Hz, type GCS, autopilot INVALID) goes to every address heard on a
  ``udpin`` link and is written once on any other link, from a background thread, for as
  long as the Team is open — vehicles time their link-loss failsafe on it.

Signing (``signing_key``, a ``SigningKey``; docs/signing.md): every packet we send is signed
— heartbeats, commands, and what the formation relay forwards stays as the vehicle signed it
— with a link id per link and process (``(pid + link index) % 256``: two ``gcs`` processes at
once are two streams, neither's timestamps "old" to the other) and a timestamp kept at least
at the wall clock (10 µs since 2015, as MAVProxy's idle task does). Received packets are
checked by pymavlink (``SignedMAVLink``): unsigned or badly signed ones are dropped and
counted in ``packets_refused``, except HEARTBEAT and RADIO_STATUS, so that an unsigned
vehicle is still seen (``gcs status`` shows how each vehicle signs). A relayed ODOMETRY is
therefore always one signed by its vehicle.

A vehicle is a system whose component 1 sends HEARTBEATs with ``autopilot`` other than
MAV_AUTOPILOT_INVALID and ``type`` other than MAV_TYPE_GCS. Messages from other systems (other
ground stations, MAVSDK) are ignored, except by packet listeners, which see every packet in
both directions (``log record``).
"""

from __future__ import annotations

import os
import select
import threading
import time
from typing import Callable, Iterable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil                                   # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2           # noqa: E402

from gcs.errors import GcsError                                 # noqa: E402
from gcs.vehicle import VehicleLink                             # noqa: E402
from onboard.links.mavlink.signing import SignedMAVLink, signing_timestamp, unsigned_ok  # noqa: E402

__all__ = ["Team", "DEFAULT_URL", "GCS_SYSTEM_ID", "GCS_COMPONENT_ID", "open_connection"]

DEFAULT_URL = "udpin:0.0.0.0:14550"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER       # 190, as QGroundControl
AUTOPILOT_COMPONENT_ID = 1
_READ_SIZE = 65535

PacketListener = Callable[[bytes, float], None]


def open_connection(url: str, source_system: int, source_component: int):
    """``mavutil.mavlink_connection`` for a Tandem URL.

    Accepted: anything pymavlink accepts (``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial device path), and
    ``serial:DEVICE:BAUD`` / ``DEVICE,BAUD`` for a radio, as the onboard CLI spells it.
    """
    kwargs = dict(source_system=source_system, source_component=source_component,
                  autoreconnect=True, dialect="common")
    try:
        if url.startswith("serial:"):
            rest = url[len("serial:"):]
            device, _, baud = rest.rpartition(":")
            if not device or not baud.isdigit():
                raise GcsError(f"bad serial URL {url!r}: expected serial:DEVICE:BAUD", code="USAGE")
            return mavutil.mavlink_connection(device, baud=int(baud), **kwargs)
        if "," in url and not url.startswith(("udp", "tcp")):
            device, _, baud = url.rpartition(",")
            if baud.isdigit():
                return mavutil.mavlink_connection(device, baud=int(baud), **kwargs)
        return mavutil.mavlink_connection(url, **kwargs)
    except GcsError:
        raise
    except Exception as e:      # pymavlink raises bare OSError / ValueError / SerialException
        raise GcsError(f"cannot open {url}: {e}") from None


class _Link:
    """One opened connection: pymavlink transport, our sender codec, per-peer parsers."""

    def __init__(self, index: int, url: str, conn, source_system: int, source_component: int,
                 signing_key=None):
        self.index = index
        self.url = url
        self.conn = conn
        self.udp_server = isinstance(conn, mavutil.mavudp) and conn.udp_server
        self.codec = SignedMAVLink(None, source_system, source_component)
        self.signing_key = signing_key
        self.refused = 0
        if signing_key is not None:
            sg = self.codec.signing
            sg.secret_key, sg.sign_outgoing = signing_key.secret(), True
            sg.link_id = (os.getpid() + index) % 256
            sg.timestamp = signing_timestamp()
        self.lock = threading.Lock()
        self.parsers: dict[object, mavlink2.MAVLink] = {}
        self.peers: dict[object, float] = {}           # address -> last heard (udpin only)

    def parser(self, address) -> mavlink2.MAVLink:
        p = self.parsers.get(address)
        if p is None:
            p = SignedMAVLink(None, 0, 0)
            p.robust_parsing = True
            if self.signing_key is not None:
                p.signing.secret_key = self.signing_key.secret()
                p.signing.allow_unsigned_callback = lambda mav, msg_id: unsigned_ok(msg_id)
                p.signing.timestamp = signing_timestamp()
            self.parsers[address] = p
        return p

    def pack(self, msg) -> bytes:
        with self.lock:
            if self.signing_key is not None:
                sg = self.codec.signing
                sg.timestamp = max(sg.timestamp, signing_timestamp())
            buf = msg.pack(self.codec)
            self.codec.seq = (self.codec.seq + 1) % 256
        return buf

    def send_bytes(self, buf: bytes, address=None) -> None:
        """To ``address`` on a udpin link (every known peer when None); else the link's peer."""
        try:
            if self.udp_server:
                targets = [address] if address is not None else list(self.peers)
                for a in targets:
                    self.conn.port.sendto(buf, a)
            else:
                self.conn.write(buf)
        except OSError:
            pass             # a vanished peer; the vehicle's own timeouts will say so

    def read(self, timeout_s: float) -> list[tuple[object, bytes]]:
        """Datagrams / byte chunks available within ``timeout_s``: [(address, data)]."""
        if self.udp_server:
            try:
                ready, _, _ = select.select([self.conn.port], [], [], timeout_s)
            except (OSError, ValueError):
                return []
            out = []
            while ready:
                try:
                    data, address = self.conn.port.recvfrom(_READ_SIZE)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                self.peers[address] = time.monotonic()
                out.append((address, data))
            return out
        try:
            self.conn.select(timeout_s)
            data = self.conn.recv(_READ_SIZE)
        except Exception:    # serial unplugged, TCP reset: try again later (autoreconnect)
            time.sleep(timeout_s)
            return []
        if not data:
            return []
        if isinstance(data, str):
            data = data.encode("latin-1")
        return [(None, bytes(data))]

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass


class Team:
    """The vehicles heard on a set of MAVLink links.

    Use as a context manager (or ``open()`` / ``close()``)::

        with Team(["udpin:0.0.0.0:14550"]) as team:
            vehicles = team.wait_for_vehicles(timeout_s=3.0)
            vehicles[0].arm()

    Thread model: one reader thread per link dispatches parsed messages to the
    ``VehicleLink`` of their system (created at its first autopilot heartbeat) and to packet
    listeners; one heartbeat thread. ``VehicleLink`` methods block the calling thread only,
    so a caller may drive several vehicles from several threads at once.
    """

    def __init__(self, urls: Iterable[str] = (DEFAULT_URL,), *, source_system: int = GCS_SYSTEM_ID,
                 source_component: int = GCS_COMPONENT_ID, heartbeat_hz: float = 1.0,
                 signing_key=None):
        self.urls = list(urls) or [DEFAULT_URL]
        if not 1 <= source_system <= 255:
            raise GcsError(f"source system {source_system} outside 1..255", code="USAGE")
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_period_s = 1.0 / heartbeat_hz if heartbeat_hz > 0 else None
        self._links: list[_Link] = []
        self._vehicles: dict[int, VehicleLink] = {}
        self._vehicles_lock = threading.Lock()
        self._vehicle_added = threading.Condition(self._vehicles_lock)
        self._listeners: list[PacketListener] = []
        self._receivers: list[Callable] = []       # (msg, link index, address) of every message received
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.packets_received = 0
        self.packets_sent = 0
        self.signing_key = signing_key

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> "Team":
        if self._links:
            return self
        try:
            for i, url in enumerate(self.urls):
                conn = open_connection(url, self.source_system, self.source_component)
                self._links.append(_Link(i, url, conn, self.source_system, self.source_component,
                                         self.signing_key))
        except Exception:
            self.close()
            raise
        for link in self._links:
            t = threading.Thread(target=self._reader, args=(link,), daemon=True,
                                 name=f"gcs-reader-{link.index}")
            t.start()
            self._threads.append(t)
        if self.heartbeat_period_s is not None:
            t = threading.Thread(target=self._heartbeat_loop, daemon=True, name="gcs-heartbeat")
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=1.0)
        self._threads.clear()
        for link in self._links:
            link.close()
        self._links.clear()

    def __enter__(self) -> "Team":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- vehicles ---------------------------------------------------------------------------
    @property
    def vehicles(self) -> dict[int, VehicleLink]:
        """sysid → VehicleLink of every vehicle heard so far (a copy)."""
        with self._vehicles_lock:
            return dict(sorted(self._vehicles.items()))

    def vehicle(self, sysid: int) -> VehicleLink:
        with self._vehicles_lock:
            try:
                return self._vehicles[sysid]
            except KeyError:
                raise GcsError(f"vehicle {sysid} has not been heard", sysid=sysid,
                               code="TIMEOUT") from None

    def wait_for_vehicles(self, sysids: Iterable[int] | None = None, *, timeout_s: float = 3.0,
                          settle_s: float = 2.1) -> list[VehicleLink]:
        """Vehicles to work with, sorted by system id.

        ``sysids`` given: wait until all of them are heard or ``timeout_s`` passed; raises
        GcsError naming the missing ones. ``sysids`` None ("all"): every vehicle heard
        within the window — the wait ends ``settle_s`` (two heartbeat periods) after the
        first vehicle was heard, or at ``timeout_s``; GcsError if none was heard.
        """
        t_end = time.monotonic() + timeout_s
        wanted = None if sysids is None else sorted(set(sysids))
        with self._vehicle_added:
            t_first = None
            while True:
                now = time.monotonic()
                have = set(self._vehicles)
                if wanted is not None:
                    if set(wanted) <= have:
                        return [self._vehicles[s] for s in wanted]
                else:
                    if have and t_first is None:
                        t_first = now
                    if t_first is not None and now >= min(t_end, t_first + settle_s):
                        break
                if now >= t_end:
                    break
                deadline = t_end if t_first is None else min(t_end, t_first + settle_s)
                self._vehicle_added.wait(timeout=max(0.01, min(0.1, deadline - now)))
            if wanted is not None:
                missing = [s for s in wanted if s not in self._vehicles]
                raise GcsError(f"no heartbeat from vehicle {', '.join(map(str, missing))} "
                               f"within {timeout_s:g} s on {', '.join(self.urls)}",
                               sysid=missing[0], code="TIMEOUT")
            if not self._vehicles:
                raise GcsError(f"no vehicle heard within {timeout_s:g} s on "
                               f"{', '.join(self.urls)}", code="TIMEOUT")
            return [v for _, v in sorted(self._vehicles.items())]

    def local_addresses(self) -> list[tuple[str, int] | None]:
        """(host, port) each link's socket is bound to (None for non-socket links); lets a
        caller use ``udpin:127.0.0.1:0`` and learn the port."""
        out = []
        for link in self._links:
            port = getattr(link.conn, "port", None)
            try:
                out.append(port.getsockname()[:2])
            except Exception:
                out.append(None)
        return out

    @property
    def packets_refused(self) -> int:
        """Packets dropped for their signature (unsigned or not signed with our key)."""
        return sum(link.refused for link in self._links)

    # -- packet listeners (tlog) -------------------------------------------------------------
    def add_packet_listener(self, listener: PacketListener) -> None:
        """``listener(packet_bytes, t_unix_s)`` for every packet received or sent, from the
        reader / heartbeat / calling threads (keep it short and thread-safe)."""
        self._listeners.append(listener)

    def remove_packet_listener(self, listener: PacketListener) -> None:
        self._listeners.remove(listener)

    def add_receive_listener(self, listener: Callable) -> None:
        """``listener(msg, link_index, address)`` for every message received, from any system,
        on the reader threads (``gcs session`` passes them on to its command processes)."""
        self._receivers.append(listener)

    def _notify(self, buf: bytes) -> None:
        if self._listeners:
            t = time.time()
            for listener in list(self._listeners):
                try:
                    listener(buf, t)
                except Exception:
                    pass

    # -- sending ----------------------------------------------------------------------------
    def _send_to(self, route, msg) -> None:
        link_index, address = route
        link = self._links[link_index] if link_index < len(self._links) else None
        if link is None:
            raise GcsError("link closed")
        buf = link.pack(msg)
        link.send_bytes(buf, address)
        self.packets_sent += 1
        self._notify(buf)

    def forward(self, msg, vehicle: VehicleLink) -> None:
        """Relay a received message to ``vehicle`` byte for byte (its sender's system and
        component ids, sequence number and CRC unchanged, as a MAVLink router does), on the
        link and address ``vehicle`` was last heard on (``gcs formation relay``)."""
        if self.signing_key is not None and not msg.get_signed():
            return                  # signed team: only what its vehicle signed is relayed
        route = vehicle.route
        if route is None:
            raise GcsError("vehicle has no route yet", sysid=vehicle.sysid)
        link_index, address = route
        link = self._links[link_index] if link_index < len(self._links) else None
        if link is None:
            raise GcsError("link closed")
        buf = bytes(msg.get_msgbuf())
        link.send_bytes(buf, address)
        self.packets_sent += 1
        self._notify(buf)

    def send_heartbeat(self) -> None:
        msg = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS,
                                                 mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink2.MAV_STATE_ACTIVE, 3)
        for link in list(self._links):
            buf = link.pack(msg)
            link.send_bytes(buf, None)
            self.packets_sent += 1
            self._notify(buf)

    def _heartbeat_loop(self) -> None:
        period = self.heartbeat_period_s
        t_next = time.monotonic()
        while not self._stop.is_set():
            self.send_heartbeat()
            t_next += period
            delay = t_next - time.monotonic()
            if delay < 0:                       # a stall: do not burst to catch up
                t_next = time.monotonic()
                delay = 0
            self._stop.wait(delay)

    # -- receiving --------------------------------------------------------------------------
    def _reader(self, link: _Link) -> None:
        while not self._stop.is_set():
            for address, data in link.read(0.1):
                try:
                    msgs = link.parser(address).parse_buffer(data) or []
                except Exception:
                    continue
                for msg in msgs:
                    if msg.get_type() == "BAD_DATA":
                        if msg.reason == "Invalid signature":
                            link.refused += 1
                        continue
                    self._dispatch(link, address, msg)

    def _dispatch(self, link: _Link, address, msg) -> None:
        self.packets_received += 1
        t_unix = time.time()
        msg._timestamp = t_unix
        self._notify(msg.get_msgbuf())
        for receiver in self._receivers:
            try:
                receiver(msg, link.index, address)
            except Exception:
                pass
        sysid = msg.get_srcSystem()
        vehicle = self._vehicles.get(sysid)
        if vehicle is None:
            if (msg.get_type() != "HEARTBEAT" or msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID
                    or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
                    or msg.type == mavlink2.MAV_TYPE_GCS or sysid == self.source_system):
                return
            with self._vehicle_added:
                vehicle = self._vehicles.get(sysid)
                if vehicle is None:
                    vehicle = VehicleLink(sysid, send=self._send_to,
                                          source_system=self.source_system,
                                          source_component=self.source_component)
                    vehicle.have_key = self.signing_key is not None
                    self._vehicles[sysid] = vehicle
                self._vehicle_added.notify_all()
        vehicle._on_message(msg, (link.index, address), time.monotonic())

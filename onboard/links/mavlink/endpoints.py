"""The autopilot's MAVLink links: UDP and serial endpoints (mavlink_autopilot.md, "Links and
discovery", "Logs and signing").

URL forms (``open_endpoint(url, link_id, sysid=...)``)
------------------------------------------------------
``udp:REMOTE_HOST:REMOTE_PORT[/LOCAL_PORT]``
    Speaks first: every outgoing packet goes to the fixed REMOTE_HOST:REMOTE_PORT (e.g.
    ``udp:127.0.0.1:14540`` for MAVSDK's ``udpin://0.0.0.0:14540``, ``udp:127.0.0.1:14550``
    for a ground station) and, if different, also to the address that last sent us a valid
    MAVLink packet ("answer whoever last wrote"). Binds 127.0.0.1 when REMOTE_HOST is a
    loopback address (nothing off the machine can reach the link), else 0.0.0.0; on
    LOCAL_PORT, or an ephemeral port when it is 0 or absent (``local_address`` tells which).
``udpin:LOCAL_HOST:LOCAL_PORT``
    Listens only; replies go to whoever last wrote. Until someone writes, sends go nowhere
    (counted in ``stats["tx_dropped"]``).
``serial:DEVICE:BAUD``
    pyserial, ``timeout=0`` reads and non-blocking writes (what the OS will not take now is
    kept, up to SERIAL_TX_BUFFER_BYTES, and written on the next send or read; beyond that
    whole packets are dropped and counted as tx_errors). DEVICE may itself contain ':'.

Behaviour (decisions)
---------------------
* Each endpoint has its own pymavlink ``common`` ``MAVLink`` object, ``mav``: srcSystem =
  sysid, srcComponent = compid, so sequence numbers are per link. It packs MAVLink 2 and
  parses MAVLink 1 and 2 with ``robust_parsing=True``: a bad frame becomes
  ``MAVLink_bad_data`` and is counted in ``rx_bad``, never raised. Messages of ids the
  dialect does not know (``MAVLink_unknown``) cannot have their CRC checked, so random bytes
  can look like them: they are counted in ``rx_unknown`` and neither returned, logged, nor
  taken as the last writer.
* UDP: every datagram is parsed on its own. A frame left incomplete at the end of a datagram
  is dropped (``rx_bad``) instead of waiting for the next datagram, which would otherwise
  be spoiled by it. Serial is a byte stream: frames span reads.
* Sending never raises. An ICMP port-unreachable (nobody listening on the fixed remote)
  can come back as ConnectionRefusedError on the *next* send or receive of the socket; it
  is counted (``tx_errors`` and ``icmp_refused``) and the send is tried once more. (Linux
  reports it on an unconnected UDP socket only with IP_RECVERR set — kernel ``__udp4_lib_err``
  — and always on connected ones; the handling does not depend on which.) Any other
  OSError of a send is counted in ``tx_errors``.
* ``stats``: rx_packets, rx_bad, rx_unknown, tx_packets (packets handed to the OS; once per
  packet even when sent to two addresses), tx_errors, tx_dropped, icmp_refused, remote (the
  last writer as (host, port), the device for serial, or None).
* ``tlog``: every received valid packet (``msg.get_msgbuf()``) and every sent packet are
  written to the TlogWriter (signed ones unsigned, see tlog.py).
* Signing (``signing_key``: a ``signing.SigningKey`` or 32 bytes; docs/signing.md): the codec
  is ``signing.SignedMAVLink`` (pymavlink's, with its signature check made safe against a
  forged far-future timestamp) and pymavlink's ``mavutil.mavfile.setup_signing`` is applied
  to it; outgoing packets are signed with this link's ``link_id``. Incoming packets that are
  unsigned or badly signed (wrong key, old or replayed timestamp) are refused by pymavlink's
  check — counted in ``rx_rejected`` (not ``rx_bad``), their message ids kept for
  ``take_refused()`` — except the ids of ``signing.UNSIGNED_OK`` (HEARTBEAT, RADIO_STATUS),
  which pass with ``get_signed()`` false (``rx_unsigned``). ``accept_unsigned``
  (the documented per-link choice for a local serial/USB link, as ArduPilot's): every
  unsigned message is accepted, outgoing ones are still signed. ``signing_streams``: a
  stream-timestamp dict shared by every endpoint of the vehicle (``SigningState.streams``),
  so that a packet accepted on one link is a replay on all; ``initial_timestamp``: the
  persisted one (``SigningState.timestamp``). Persisting it is the caller's job.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.links.mavlink.signing import SignedMAVLink, SigningKey, unsigned_ok

__all__ = ["Endpoint", "EndpointError", "open_endpoint", "SERIAL_TX_BUFFER_BYTES"]

M = mavlink2
SERIAL_TX_BUFFER_BYTES = 16384
_RECV_BYTES = 65535
_SIGNING_KEY_LEN = 32


def pack_as_link(msg, mav) -> bytes:
    """`msg` packed as a link sends it: by the link's own pymavlink MAVLink object `mav`, whose
    sequence advances by one per message (MAVLink_message.pack does not advance it; only
    MAVLink.send does). The endpoints, the in-process team radio and the recorder pack with it."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)

class EndpointError(Exception):
    """A link that cannot be opened or used (bad URL, port taken, device missing, bad key);
    ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class Endpoint:
    """One MAVLink link. Use ``open_endpoint``; subclasses supply the transport."""

    def __init__(self, url: str, link_id: int, *, sysid: int, compid: int = 1, tlog=None,
                 signing_key: "SigningKey | bytes | None" = None, accept_unsigned: bool = False,
                 signing_streams: dict | None = None, initial_timestamp: int | None = None):
        if not 1 <= int(sysid) <= 255 or not 0 <= int(compid) <= 255:
            raise EndpointError(f"{url}: bad ids sysid={sysid} compid={compid}")
        if not 0 <= int(link_id) <= 255:
            raise EndpointError(f"{url}: link_id must be 0..255, got {link_id}")
        self.url = url
        self.link_id = int(link_id)
        self.tlog = tlog
        self.mav = SignedMAVLink(None, srcSystem=int(sysid), srcComponent=int(compid))
        self.mav.robust_parsing = True
        self.stats: dict = {"rx_packets": 0, "rx_bad": 0, "rx_unknown": 0, "tx_packets": 0,
                            "tx_errors": 0, "tx_dropped": 0, "icmp_refused": 0,
                            "remote": None}
        self.closed = False
        self.accept_unsigned = bool(accept_unsigned)
        self._refused: list[int] = []
        if signing_key is not None:
            self.stats.update(signed=True, accept_unsigned=self.accept_unsigned, rx_rejected=0,
                              rx_unsigned=0)
            self.setup_signing(signing_key, initial_timestamp)
            if signing_streams is not None:
                self.mav.signing.stream_timestamps = signing_streams

    # -- signing
    def setup_signing(self, key, initial_timestamp: int | None = None) -> None:
        """Sign outgoing packets with ``key`` (SigningKey or 32 bytes) and refuse unsigned or
        badly signed incoming ones (module docstring). ``initial_timestamp`` in 10 µs since
        2015-01-01 (pymavlink's default: now)."""
        if not isinstance(key, SigningKey):
            key = bytes(key)
            if len(key) != _SIGNING_KEY_LEN:
                raise EndpointError(f"{self.url}: signing key must be 32 bytes, got {len(key)}")
            key = SigningKey(key)
        # mavfile.setup_signing only touches self.mav.signing, so it applies to any object
        # with a ``mav``; calling it keeps pymavlink's timestamp epoch and defaults.
        mavutil.mavfile.setup_signing(self, key.secret(), sign_outgoing=True,
                                      allow_unsigned_callback=self._allow_unsigned,
                                      initial_timestamp=initial_timestamp,
                                      link_id=self.link_id)

    @property
    def signed(self) -> bool:
        return self.mav.signing.secret_key is not None

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        # pymavlink asks for every unsigned or badly signed packet (MAVLink.decode)
        if self.accept_unsigned or unsigned_ok(msg_id):
            self.stats["rx_unsigned"] = self.stats.get("rx_unsigned", 0) + 1
            return True
        if len(self._refused) < 4096:
            self._refused.append(int(msg_id))
        return False

    def take_refused(self) -> list[int]:
        """Message ids of the packets refused for their signature since the last call."""
        out, self._refused = self._refused, []
        return out

    # -- transport hooks
    def fileno(self) -> int:
        raise NotImplementedError

    def _chunks(self):
        """Yield (bytes, source) until nothing is pending; source becomes ``remote``."""
        raise NotImplementedError

    def _transmit(self, buf: bytes) -> int:
        """Hand one packet to the OS; bytes sent (0 when dropped). Never raises."""
        raise NotImplementedError

    def _end_of_chunk(self) -> None:
        """Called after each chunk is parsed (UDP drops an incomplete trailing frame)."""

    # -- API
    def read(self) -> list:
        """Everything received since the last call, as pymavlink messages (valid ones only)."""
        if self.closed:
            raise EndpointError(f"{self.url}: endpoint closed")
        return self._parse(self._chunks())

    def parse_datagram(self, data: bytes, source=None) -> list:
        """The messages of one datagram the caller read itself (the lock-step driver reads
        exactly the fenced datagrams, onboard/process.py), counted and logged as read() does."""
        return self._parse([(data, source)])

    def _parse(self, chunks) -> list:
        out = []
        for data, source in chunks:
            valid = False
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:              # robust parsing should not raise; never let it
                msgs = [M.MAVLink_bad_data(bytearray(data), "parser raised")]
                self._reset_parser()
            t = time.time()
            for m in msgs:
                if isinstance(m, M.MAVLink_bad_data):
                    if m.reason == "Invalid signature":      # pymavlink's refusal of a signed link
                        self.stats["rx_rejected"] += 1
                    else:
                        self.stats["rx_bad"] += 1
                elif isinstance(m, M.MAVLink_unknown):
                    self.stats["rx_unknown"] += 1
                else:
                    self.stats["rx_packets"] += 1
                    valid = True
                    out.append(m)
                    if self.tlog is not None:
                        self.tlog.write(bytes(m.get_msgbuf()), t)
            self._end_of_chunk()
            if valid:
                self.stats["remote"] = source
        return out

    coalesce = False      # True: a list of messages leaves in one write (one datagram)

    def send(self, msgs) -> int:
        """Pack and send one message or a list; returns the bytes handed to the OS.

        With ``coalesce`` a list goes out in one write — one UDP datagram holding several
        MAVLink frames, which pymavlink, MAVSDK and mavlink-router all parse. The team links
        use it: a vehicle's ODOMETRY and its POSITION_TARGET of the same instant travel
        together, halving the datagrams the team's radio relays and the others wake for."""
        if self.closed:
            raise EndpointError(f"{self.url}: endpoint closed")
        if not isinstance(msgs, (list, tuple)):
            msgs = [msgs]
        bufs = []
        for msg in msgs:
            buf = pack_as_link(msg, self.mav)
            self.mav.total_packets_sent += 1
            self.mav.total_bytes_sent += len(buf)
            if self.tlog is not None:
                self.tlog.write(buf)
            bufs.append(buf)
        chunks = [(b"".join(bufs), len(bufs))] if self.coalesce and len(bufs) > 1 else [(b, 1) for b in bufs]
        total = 0
        for chunk, count in chunks:
            n = self._transmit(chunk)
            if n:
                total += n
                self.stats["tx_packets"] += count
        return total

    def close(self) -> None:
        """Close the socket / port (the tlog belongs to the caller and stays open)."""
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- helpers
    def _reset_parser(self) -> None:
        # Drop buffered bytes of an incomplete frame (pymavlink MAVLink parser state).
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = M.HEADER_LEN_V1 + 2


# ---------------------------------------------------------------------------------- UDP

def _resolve(host: str, port: str, url: str) -> tuple[str, int]:
    try:
        port_i = int(port)
    except ValueError:
        raise EndpointError(f"{url}: port {port!r} is not a number") from None
    if not 0 <= port_i <= 65535:
        raise EndpointError(f"{url}: port {port_i} out of range")
    try:
        info = socket.getaddrinfo(host, port_i, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        raise EndpointError(f"{url}: cannot resolve {host!r}: {e}") from None
    return info[0][4][0], port_i


class UdpEndpoint(Endpoint):
    """``udp:`` (fixed remote + last writer) and ``udpin:`` (last writer only)."""

    def __init__(self, url: str, link_id: int, *, bind: tuple[str, int],
                 fixed_remote: tuple[str, int] | None, **kw):
        super().__init__(url, link_id, **kw)
        self.fixed_remote = fixed_remote
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            self._sock.setblocking(False)
            self._sock.bind(bind)
        except OSError as e:
            self._sock.close()
            raise EndpointError(f"{url}: cannot bind {bind[0]}:{bind[1]}: {e.strerror}") from None

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def fileno(self) -> int:
        return self._sock.fileno()

    def _chunks(self):
        while True:
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                self._count_refused()
                continue
            except OSError:
                self.stats["rx_bad"] += 1
                return
            yield data, addr

    def _end_of_chunk(self) -> None:
        if self.mav.buf_len() > 0:
            self.stats["rx_bad"] += 1
            self._reset_parser()

    def _count_refused(self) -> None:
        self.stats["icmp_refused"] += 1
        self.stats["tx_errors"] += 1

    def _sendto(self, buf: bytes, addr) -> int:
        for attempt in (0, 1):
            try:
                return self._sock.sendto(buf, addr)
            except ConnectionRefusedError:
                # A pending ICMP error of an earlier datagram; this one was not sent.
                self._count_refused()
            except OSError:
                self.stats["tx_errors"] += 1
                return 0
        return 0

    def _transmit(self, buf: bytes) -> int:
        dests = []
        if self.fixed_remote is not None:
            dests.append(self.fixed_remote)
        last = self.stats["remote"]
        if last is not None and last != self.fixed_remote:
            dests.append(last)
        if not dests:
            self.stats["tx_dropped"] += 1
            return 0
        return sum(self._sendto(buf, d) for d in dests)

    def close(self) -> None:
        if not self.closed:
            self._sock.close()
        super().close()


# ------------------------------------------------------------------------------- serial

class SerialEndpoint(Endpoint):
    """``serial:DEVICE:BAUD`` through pyserial, never blocking."""

    def __init__(self, url: str, link_id: int, *, device: str, baud: int, **kw):
        super().__init__(url, link_id, **kw)
        import serial                       # pyserial; only serial links need it
        self._serial_exc = serial.SerialException
        try:
            self._port = serial.Serial(device, baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise EndpointError(f"{url}: cannot open {device}: {e}") from None
        self.device = device
        self._txbuf = bytearray()

    def fileno(self) -> int:
        return self._port.fileno()

    def _chunks(self):
        self._flush_tx()
        while True:
            try:
                data = self._port.read(4096)
            except (self._serial_exc, OSError) as e:
                raise EndpointError(f"{self.url}: read failed: {e}") from None
            if not data:
                return
            yield data, self.device      # a stream has no address: remote = the device

    def _flush_tx(self) -> None:
        if not self._txbuf:
            return
        try:
            n = self._port.write(bytes(self._txbuf)) or 0
        except (self._serial_exc, OSError) as e:
            if getattr(e, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK):
                return
            self.stats["tx_errors"] += 1
            self._txbuf.clear()
            return
        del self._txbuf[:n]

    def _transmit(self, buf: bytes) -> int:
        if len(self._txbuf) + len(buf) > SERIAL_TX_BUFFER_BYTES:
            self._flush_tx()
            if len(self._txbuf) + len(buf) > SERIAL_TX_BUFFER_BYTES:
                self.stats["tx_errors"] += 1
                return 0
        self._txbuf += buf
        self._flush_tx()
        return len(buf)

    def close(self) -> None:
        if not self.closed:
            self._flush_tx()
            self._port.close()
        super().close()


# --------------------------------------------------------------------------------- open

def _is_loopback(host_ip: str) -> bool:
    try:
        return ipaddress.ip_address(host_ip).is_loopback
    except ValueError:
        return False


def open_endpoint(url: str, link_id: int, *, sysid: int, compid: int = 1, tlog=None,
                  signing_key=None, accept_unsigned: bool = False, signing_streams: dict | None = None,
                  initial_timestamp: int | None = None) -> Endpoint:
    """Open the link described by ``url`` (forms in the module docstring)."""
    kw = dict(sysid=sysid, compid=compid, tlog=tlog, signing_key=signing_key, accept_unsigned=accept_unsigned,
              signing_streams=signing_streams, initial_timestamp=initial_timestamp)
    scheme, sep, rest = str(url).partition(":")
    if not sep:
        raise EndpointError(f"{url}: expected SCHEME:..., SCHEME one of udp, udpin, serial")
    if scheme == "udp":
        remote, slash, local = rest.partition("/")
        host, colon, port = remote.rpartition(":")
        if not colon or not host:
            raise EndpointError(f"{url}: expected udp:REMOTE_HOST:REMOTE_PORT[/LOCAL_PORT]")
        fixed = _resolve(host, port, url)
        if fixed[1] == 0:
            raise EndpointError(f"{url}: remote port 0")
        local_port = _resolve("127.0.0.1", local or "0", url)[1] if slash else 0
        bind_host = "127.0.0.1" if _is_loopback(fixed[0]) else "0.0.0.0"
        return UdpEndpoint(url, link_id, bind=(bind_host, local_port), fixed_remote=fixed,
                           **kw)
    if scheme == "udpin":
        host, colon, port = rest.rpartition(":")
        if not colon or not host:
            raise EndpointError(f"{url}: expected udpin:LOCAL_HOST:LOCAL_PORT")
        return UdpEndpoint(url, link_id, bind=_resolve(host, port, url), fixed_remote=None,
                           **kw)
    if scheme == "serial":
        device, colon, baud = rest.rpartition(":")
        if not colon or not device:
            raise EndpointError(f"{url}: expected serial:DEVICE:BAUD")
        try:
            baud_i = int(baud)
        except ValueError:
            raise EndpointError(f"{url}: baud {baud!r} is not a number") from None
        if baud_i <= 0:
            raise EndpointError(f"{url}: baud must be positive")
        return SerialEndpoint(url, link_id, device=device, baud=baud_i, **kw)
    raise EndpointError(f"{url}: unknown scheme {scheme!r} (udp, udpin, serial)")

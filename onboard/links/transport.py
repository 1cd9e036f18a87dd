"""Byte transports for the onboard side of the AscTec link.

A transport is opened from a spec string, the same way for a real Hummingbird and for the
SITL (DESIGN.md §1: the SITL must be a drop-in replacement):

* ``serial:/dev/ttyUSB0:57600`` — a serial port (the XBee), or the SITL's pseudo-terminal
  ``serial:/dev/pts/N:57600``; opened with pyserial, 8N1, no flow control, non-blocking
  reads.
* ``udp:HOST:PORT`` — the vehicle listens at HOST:PORT; this side sends from an ephemeral
  port and only accepts datagrams from HOST:PORT (the socket is connected).

Every transport has ``write(bytes)``, ``read() -> bytes`` (never blocks, ``b''`` when
nothing is there), ``fileno()`` (for select/poll) and ``close()``. Every failure is a
`TransportError` carrying the spec and the reason.
"""

from __future__ import annotations

import dataclasses
import errno
import socket

READ_CHUNK = 4096


class TransportError(OSError):
    """Opening, reading or writing a transport failed; `.spec` and `.reason` say which/why."""

    def __init__(self, spec: str, reason: str):
        self.spec = spec
        self.reason = reason
        super().__init__(f"{spec}: {reason}")


@dataclasses.dataclass(frozen=True)
class TransportSpec:
    kind: str            # "serial" or "udp"
    path: str = ""       # serial device
    baud: int = 0
    host: str = ""
    port: int = 0
    text: str = ""

    def __str__(self) -> str:
        return self.text


def parse_transport_spec(spec: str) -> TransportSpec:
    """Parse ``serial:PATH:BAUD`` or ``udp:HOST:PORT``; raises TransportError."""
    if not isinstance(spec, str) or ":" not in spec:
        raise TransportError(str(spec), "expected 'serial:PATH:BAUD' or 'udp:HOST:PORT'")
    kind, rest = spec.split(":", 1)
    if kind == "serial":
        path, sep, baud = rest.rpartition(":")
        if not sep or not path:
            raise TransportError(spec, "expected 'serial:PATH:BAUD', e.g. serial:/dev/ttyUSB0:57600")
        try:
            b = int(baud)
        except ValueError:
            raise TransportError(spec, f"baud rate must be an integer (got {baud!r})") from None
        if b <= 0:
            raise TransportError(spec, f"baud rate must be > 0 (got {b})")
        return TransportSpec("serial", path=path, baud=b, text=spec)
    if kind == "udp":
        host, sep, port = rest.rpartition(":")
        if not sep or not host:
            raise TransportError(spec, "expected 'udp:HOST:PORT', e.g. udp:127.0.0.1:14600")
        host = host.strip("[]")
        try:
            p = int(port)
        except ValueError:
            raise TransportError(spec, f"port must be an integer (got {port!r})") from None
        if not 0 < p < 65536:
            raise TransportError(spec, f"port must be 1..65535 (got {p})")
        return TransportSpec("udp", host=host, port=p, text=spec)
    raise TransportError(spec, f"unknown transport kind {kind!r} (use 'serial' or 'udp')")


class Transport:
    """Interface; see the module docstring."""
    spec: str

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def read(self) -> bytes:
        raise NotImplementedError

    def fileno(self) -> int:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialTransport(Transport):
    """pyserial port, raw 8N1, non-blocking reads; writes block at most `write_timeout_s`."""

    def __init__(self, path: str, baud: int, *, spec: str | None = None, write_timeout_s: float = 1.0):
        import serial  # pyserial; imported here so UDP-only users do not need it

        self.spec = spec or f"serial:{path}:{baud}"
        self._serial_exc = serial.SerialException
        try:
            self._port = serial.Serial(port=path, baudrate=baud, bytesize=8, parity="N",
                                       stopbits=1, timeout=0, write_timeout=write_timeout_s,
                                       xonxoff=False, rtscts=False, dsrdtr=False)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(self.spec, f"cannot open serial port: {exc}") from None

    def write(self, data: bytes) -> None:
        try:
            n = self._port.write(data)
        except (self._serial_exc, OSError) as exc:
            raise TransportError(self.spec, f"write failed: {exc}") from None
        if n is not None and n != len(data):
            raise TransportError(self.spec, f"short write ({n} of {len(data)} bytes)")

    def read(self) -> bytes:
        try:
            waiting = self._port.in_waiting
            return self._port.read(max(waiting, 1)) if waiting else b""
        except (self._serial_exc, OSError) as exc:
            raise TransportError(self.spec, f"read failed: {exc}") from None

    def fileno(self) -> int:
        return self._port.fileno()

    def close(self) -> None:
        try:
            self._port.close()
        except (self._serial_exc, OSError):
            pass


class UdpTransport(Transport):
    """Connected UDP socket from an ephemeral local port to the vehicle at host:port."""

    def __init__(self, host: str, port: int, *, spec: str | None = None):
        self.spec = spec or f"udp:{host}:{port}"
        self.refused = 0     # ICMP port-unreachable seen (the vehicle is not listening yet)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise TransportError(self.spec, f"cannot resolve host {host!r}: {exc}") from None
        family, _, _, _, addr = infos[0]
        try:
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
            self._sock.connect(addr)
        except OSError as exc:
            raise TransportError(self.spec, f"cannot open UDP socket: {exc}") from None

    @property
    def local_address(self):
        return self._sock.getsockname()

    def write(self, data: bytes) -> None:
        try:
            self._sock.send(data)
        except ConnectionRefusedError:
            self.refused += 1      # nobody listening: the datagram is lost, as on a radio
        except BlockingIOError:
            raise TransportError(self.spec, "socket send buffer full") from None
        except OSError as exc:
            raise TransportError(self.spec, f"send failed: {exc}") from None

    def read(self) -> bytes:
        chunks = []
        while True:
            try:
                chunks.append(self._sock.recv(65536))
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                self.refused += 1
                continue
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                raise TransportError(self.spec, f"receive failed: {exc}") from None
        return b"".join(chunks)

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self) -> None:
        self._sock.close()


def open_transport(spec: str) -> Transport:
    """Open a transport from its spec string (see the module docstring)."""
    s = parse_transport_spec(spec)
    if s.kind == "serial":
        return SerialTransport(s.path, s.baud, spec=spec)
    return UdpTransport(s.host, s.port, spec=spec)

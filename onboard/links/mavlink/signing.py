"""MAVLink 2 message signing: key files, the persisted timestamp, and the checks a signed
link makes (docs/signing.md; MAVLink signing guide, https://mavlink.io/en/guide/message_signing.html).

Key file
    One line: the 32-byte secret key as 64 hex characters (a trailing newline allowed,
    nothing else). Refused — with the file and the reason, never the key — when it is not a
    regular file, is readable or writable by group or others (mode wider than 0600, as
    ssh refuses a private key), or is not exactly 64 hex characters. ``write_key_file``
    creates it 0600 (O_EXCL, fsynced). ``key_from_passphrase`` is MAVProxy's ``signing
    setup``/``signing key`` derivation — SHA-256 of the ASCII passphrase — so a MAVProxy
    user types the same passphrase (MAVProxy/modules/mavproxy_signing.py,
    ``passphrase_to_key``).

Secrets
    A key lives in a ``SigningKey``: its repr and str show only a fingerprint (the first 8
    hex digits of SHA-256 over the key, which reveals nothing of it), and it refuses to be
    pickled or copied into a recording (``__reduce__`` raises). The raw bytes come out only
    through ``SigningKey.secret()``, for pymavlink's ``MAVLinkSigning.secret_key``.

Timestamps (spec: 48-bit, 10 µs units since 2015-01-01 00:00 UTC)
    pymavlink does the checks (``MAVLink.check_signature``: per-(link id, system, component)
    stream timestamps that must increase; a new stream at most one minute behind our
    timestamp; the SHA-256 signature). ``SignedMAVLink`` wraps it for two things the
    installed pymavlink does not do:

    * it records a stream's timestamp *before* checking the signature, so a single forged
      packet with a far-future timestamp would lock the genuine sender out (every later
      packet "old"): here a packet that fails keeps the stream table as it was;
    * a timestamp more than ``FUTURE_TOLERANCE`` (one minute, the spec's start-up
      tolerance used the other way round) ahead of both our own timestamp and our clock is
      refused — a signed packet from a clock that far off would drag every stream forward.

Persisted state (``SigningState``, one JSON file per vehicle)
    ``{"version": 1, "timestamp": T, "streams": [[link_id, sysid, compid, T], ...],
    "clean": bool}``: the highest timestamp this vehicle signed with and the last timestamp
    accepted per stream, so that a packet captured before a restart is refused after it
    (its stream's timestamp is no newer than the saved one). Written (temporary file,
    fsync, rename, directory fsync) at most every ``SAVE_PERIOD_S`` while it changes and at
    an orderly stop (``clean`` true). After an unclean stop the file may be up to one save
    period old: every saved timestamp is then raised by ``CRASH_MARGIN`` (two save
    periods) on load, which refuses what was accepted in that last period; a genuine
    sender's timestamps are past it by the time the vehicle is back.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import stat
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["SigningError", "SigningKey", "SignedMAVLink", "SigningState", "load_key_file",
           "write_key_file", "key_from_passphrase", "signing_timestamp", "EPOCH_2015_UNIX_S",
           "FUTURE_TOLERANCE", "UNSIGNED_OK", "unsigned_ok", "VehicleSigning"]

M = mavlink2
KEY_LEN = 32
EPOCH_2015_UNIX_S = 1420070400          # 2015-01-01T00:00:00Z, the signing epoch
TICKS_PER_S = 100_000                   # 10 µs units
FUTURE_TOLERANCE = 60 * TICKS_PER_S     # one minute
SAVE_PERIOD_S = 1.0
CRASH_MARGIN = int(2 * SAVE_PERIOD_S * TICKS_PER_S)
_HEX_LINE = re.compile(r"[0-9a-fA-F]{64}\n?")
_TS = struct.Struct("<IH")

# Unsigned messages a signed link accepts (docs/signing.md). RADIO_STATUS: a SiK-type
# radio injects them itself and cannot sign (ArduPilot and MAVProxy accept them unsigned for
# that reason). HEARTBEAT: a client without the key (MAVSDK cannot sign) stays visible, and the
# vehicle can tell it why its commands are refused; it commands nothing, and the autopilot no
# longer counts an unsigned one as a live ground station (the GCS-loss failsafe).
UNSIGNED_OK = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS})


def unsigned_ok(msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


class SigningError(Exception):
    """A key or state file that cannot be used; ``reason`` names the file and says why (never
    the key)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def signing_timestamp(unix_s: float | None = None) -> int:
    """Now (or ``unix_s``) in the signing clock: 10 µs units since 2015-01-01 UTC."""
    t = time.time() if unix_s is None else unix_s
    return int(max(t - EPOCH_2015_UNIX_S, 0.0) * TICKS_PER_S)


class SigningKey:
    """A 32-byte MAVLink signing key that does not show itself."""

    __slots__ = ("_key",)

    def __init__(self, key: bytes):
        key = bytes(key)
        if len(key) != KEY_LEN:
            raise SigningError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
        object.__setattr__(self, "_key", key)

    def secret(self) -> bytes:
        return self._key

    @property
    def fingerprint(self) -> str:
        """8 hex digits of SHA-256(key): tells two keys apart in a log, reveals nothing."""
        return hashlib.sha256(b"tandem-key-fingerprint" + self._key).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SigningKey(fingerprint={self.fingerprint})"

    __str__ = __repr__

    def __eq__(self, other) -> bool:
        return isinstance(other, SigningKey) and secrets.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __reduce__(self):
        raise TypeError("a SigningKey is never serialised (recordings, results, pickles)")

    def __setattr__(self, name, value):
        raise AttributeError("SigningKey is immutable")


def key_from_passphrase(passphrase: str) -> SigningKey:
    """MAVProxy's derivation (``passphrase_to_key``): SHA-256 of the ASCII passphrase."""
    if not passphrase:
        raise SigningError("empty passphrase")
    if not passphrase.isascii():
        raise SigningError("the passphrase must be ASCII (MAVProxy encodes it as ASCII)")
    if any(c.isspace() for c in passphrase):
        raise SigningError("the passphrase must not contain spaces (MAVProxy's `signing key` "
                           "takes one word)")
    return SigningKey(hashlib.sha256(passphrase.encode("ascii")).digest())


def load_key_file(path) -> SigningKey:
    """The key of a key file (module docstring); SigningError says what is wrong."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SigningError(f"{path}: no such key file") from None
    except OSError as exc:
        raise SigningError(f"{path}: cannot read the key file: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningError(f"{path}: not a regular file")
    if st.st_mode & 0o077:
        raise SigningError(f"{path}: mode {stat.S_IMODE(st.st_mode):04o} lets other users read or "
                           f"write the key; make it 0600 (chmod 600 {path})")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SigningError(f"{path}: cannot read the key file: {exc.strerror}") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise SigningError(f"{path}: not a key file: expected one line of 64 hex characters") from None
    if not _HEX_LINE.fullmatch(text):
        raise SigningError(f"{path}: not a key file: expected one line of 64 hex characters "
                           f"(got {len(text.strip())} characters{'' if text.count(chr(10)) <= 1 else ' on several lines'})")
    return SigningKey(bytes.fromhex(text.strip()))


def write_key_file(path, key: SigningKey, *, overwrite: bool = False) -> None:
    """Create a key file with mode 0600 (refuses an existing file unless ``overwrite``)."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise SigningError(f"{path}: exists; not overwritten (--force replaces it)") from None
    except OSError as exc:
        raise SigningError(f"{path}: cannot create: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)              # O_TRUNC of an existing file keeps its old mode
        os.write(fd, key.secret().hex().encode("ascii") + b"\n")
        os.fsync(fd)
    finally:
        os.close(fd)
    _fsync_dir(path.parent)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _stamp_of(msgbuf) -> tuple[int, int]:
    """(link id, timestamp) of a signed packet's signature block."""
    tlow, thigh = _TS.unpack(bytes(msgbuf[-12:-6]))
    return msgbuf[-13], tlow + (thigh << 32)


class SignedMAVLink(M.MAVLink):
    """pymavlink's MAVLink codec whose signature check keeps the stream table intact on a
    failed packet and refuses timestamps from more than a minute ahead (module docstring).
    ``rejected_future`` counts the latter."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.rejected_future = 0

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        link_id, timestamp = _stamp_of(msgbuf)
        if timestamp > max(self.signing.timestamp, signing_timestamp()) + FUTURE_TOLERANCE:
            self.rejected_future += 1
            return False
        streams = self.signing.stream_timestamps
        key = (link_id, srcSystem, srcComponent)
        before = streams.get(key)
        ts_before = self.signing.timestamp
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            if before is None:
                streams.pop(key, None)
            else:
                streams[key] = before
            self.signing.timestamp = ts_before
        return ok


class SigningState:
    """One vehicle's persisted signing timestamps (module docstring). ``streams`` is the dict
    every signed endpoint of the vehicle shares as its ``stream_timestamps``, so that a packet
    accepted on one link cannot be replayed on another."""

    def __init__(self, path, *, clock=time.time):
        self.path = Path(path)
        self._clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = 0                   # highest we signed with (or start from)
        self._saved: tuple | None = None
        self._t_saved = -1e18
        self.loaded_clean: bool | None = None  # None: no file yet

    # -- file
    def load(self) -> "SigningState":
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            self.timestamp = signing_timestamp(self._clock())
            return self
        except OSError as exc:
            raise SigningError(f"{self.path}: cannot read the signing state: {exc.strerror}") from None
        try:
            data = json.loads(text)
            if data.get("version") != 1:
                raise ValueError("version")
            ts = int(data["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data["streams"]}
            clean = bool(data["clean"])
            if ts < 0 or any(t < 0 for t in streams.values()) or \
                    any(not (0 <= k[0] <= 255 and 0 <= k[1] <= 255 and 0 <= k[2] <= 255) for k in streams):
                raise ValueError("range")
        except (ValueError, TypeError, KeyError, AttributeError):
            raise SigningError(f"{self.path}: not a signing state file (remove it only if you know no "
                               f"captured packet can be replayed: it is what refuses them)") from None
        margin = 0 if clean else CRASH_MARGIN
        self.streams.update({k: t + margin for k, t in streams.items()})
        self.timestamp = max(ts + margin + 1, signing_timestamp(self._clock()))
        self.loaded_clean = clean
        return self

    def save(self, timestamp: int, *, clean: bool = False, force: bool = False) -> bool:
        """Write the state if it changed and the last write is ``SAVE_PERIOD_S`` old (or
        ``force``); True when written."""
        now = self._clock()
        self.timestamp = max(self.timestamp, int(timestamp))
        snapshot = (self.timestamp, tuple(sorted(self.streams.items())), clean)
        if snapshot == self._saved or (not force and now - self._t_saved < SAVE_PERIOD_S):
            return False
        self._t_saved = now                  # a failing disk is retried a period later, not every tick
        data = {"version": 1, "timestamp": self.timestamp,
                "streams": [[*k, t] for k, t in sorted(self.streams.items())], "clean": clean}
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, json.dumps(data).encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError as exc:
            raise SigningError(f"{self.path}: cannot write the signing state: {exc.strerror}") from None
        _fsync_dir(self.path.parent)
        self._saved = snapshot
        return True


class VehicleSigning:
    """What one vehicle's process signs with: the key, its file, the persisted state; opens
    the endpoints' signing and saves their timestamps (onboard/process.py)."""

    def __init__(self, key: SigningKey, state: SigningState, key_path=None):
        self.key = key
        self.state = state
        self.key_path = None if key_path is None else Path(key_path)

    @classmethod
    def from_files(cls, key_path, state_path) -> "VehicleSigning":
        key = load_key_file(key_path)
        state = SigningState(state_path).load()
        state.save(state.timestamp, force=True)      # an unwritable state path fails now, not in flight
        return cls(key, state, key_path)

    def endpoint_kwargs(self, accept_unsigned: bool = False) -> dict:
        return dict(signing_key=self.key, accept_unsigned=accept_unsigned,
                    signing_streams=self.state.streams, initial_timestamp=self.state.timestamp)

    @staticmethod
    def highest_timestamp(endpoints) -> int:
        return max((ep.mav.signing.timestamp for ep in endpoints if ep.signed), default=0)

    def save(self, endpoints, *, clean: bool = False, force: bool = False) -> bool:
        if not force and self.state._clock() - self.state._t_saved < SAVE_PERIOD_S:
            return False
        return self.state.save(self.highest_timestamp(endpoints), clean=clean, force=force)

    def replace_key(self, endpoints, key: SigningKey | None, initial_timestamp: int) -> str | None:
        """SETUP_SIGNING accepted: every endpoint signs with ``key`` from then on and the key
        file holds it (so a restart keeps it). ``None`` (the all-zero key) is refused: a
        vehicle started with a key stays signed (restart it without --signing-key instead)."""
        if key is None:
            return "SETUP_SIGNING refused: cannot disable signing"
        if self.key_path is None:
            return "SETUP_SIGNING refused: no key file"
        write_key_file(self.key_path, key, overwrite=True)
        ts = max(int(initial_timestamp), self.highest_timestamp(endpoints) + 1, self.state.timestamp)
        self.key = key
        self.state.streams.clear()            # the old key's streams mean nothing now
        for ep in endpoints:
            if ep.signed:
                ep.setup_signing(key, ts)
                ep.mav.signing.stream_timestamps = self.state.streams
        self.save(endpoints, force=True)
        return None

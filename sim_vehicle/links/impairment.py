"""Impairments for the MAVLink (UDP) links between processes: delay, jitter, loss, bursty
loss and a rate limit, on datagrams.

Not the AscTec serial link (sim_vehicle/links/serial_link.py emulates that byte stream): here the unit
is a whole datagram, which is what a MAVLink UDP link loses, delays and reorders.

`ImpairedChannel` is one direction of a link on an injected clock (seconds, monotonic; no
wall clock inside): in-process runs drive it with simulated time, the UDP relay
(sim_vehicle/links/udp_impairer.py) with ``time.monotonic()``. A datagram sent at ``t`` goes
through three stages, in this order:

1. **Rate limit** (``rate_bps`` > 0; 0 = unlimited). Serialisation of the datagram's bytes
   (UDP payload, 8 bits per byte, no header overhead) on a line of ``rate_bps`` bit/s:
   ``tx_end = max(t, line_free) + 8·len/rate_bps``; datagrams wait FIFO behind each other
   (a token bucket one datagram deep). Queue limit: the backlog at ``t`` is
   ``(line_free − t)·rate_bps/8`` bytes (what is accepted but not yet on the air, counting
   the part of the datagram being sent); a datagram is dropped (``dropped_queue``) when
   backlog + its length > ``queue_bytes``. Dropped datagrams take no air time.
2. **Loss**, decided at ``tx_end`` (when the datagram is on the air). Lost datagrams still
   took their air time (as on a radio).
   * ``burst_s == 0``: i.i.d. — each datagram is lost with probability ``loss``
     (``dropped_loss``).
   * ``burst_s > 0``: Gilbert–Elliott in continuous time, and the bursts *carry* the loss:
     the channel is Good or Bad; in Bad every datagram is lost (``dropped_burst``), in Good
     none. Sojourn times are exponential: mean Bad time ``burst_s``, mean Good time
     ``burst_s·(1 − loss)/loss``. The stationary Bad fraction is then exactly ``loss``, so
     ``loss`` is the long-run lost fraction whatever ``burst_s`` is (a datagram stream
     whose timing does not depend on the channel state, e.g. periodic, sees the time
     fraction), and ``burst_s`` only changes how the losses cluster: a sweep over loss at
     fixed burst_s compares the same average loss i.i.d. vs bursty. The state at the first
     datagram is drawn from the stationary law (no start-up transient); loss = 1 is always
     Bad, loss = 0 never.
3. **Delay and jitter**: latency = ``delay_ms + U(−jitter_ms, +jitter_ms)``, uniform,
   clipped at 0 (so the mean is exactly ``delay_ms`` when ``jitter_ms ≤ delay_ms``), added
   to ``tx_end``. ``reorder=False`` (default) keeps FIFO order: a datagram is never
   delivered before the previous one (``due = max(tx_end + latency, previous due)``), which
   lengthens the tail when jitter exceeds the datagram spacing. ``reorder=True`` delivers
   by due time alone, so jitter may reorder datagrams, as UDP over a real radio can.
   Equal due times keep send order.

Each stage draws from its own child stream of the seed (``numpy.random.SeedSequence``), so
e.g. turning jitter on does not change which datagrams are lost. ``deliver(t)`` returns
what is due by ``t`` (1 ns tolerance for float sums like 0.7 + 0.1).
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import math
from typing import Any

import numpy as np

__all__ = ["Impairment", "ImpairedChannel", "add_impairment_arguments",
           "impairment_from_args", "impairment_from_config", "DEFAULT_QUEUE_BYTES"]

# 16 KiB: a couple of seconds of MAVLink telemetry at radio rates (57.6 kbit/s ≈ 7 kB/s),
# about what SiK-class radios buffer; deep enough not to drop in steady state below the rate.
DEFAULT_QUEUE_BYTES = 16384
_DUE_EPS_S = 1e-9

_FLOAT_FIELDS = ("delay_ms", "jitter_ms", "loss", "burst_s", "rate_bps")


@dataclasses.dataclass(frozen=True)
class Impairment:
    """How one MAVLink link is impaired; see the module docstring for each definition."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    burst_s: float = 0.0
    rate_bps: float = 0.0
    reorder: bool = False
    queue_bytes: int = DEFAULT_QUEUE_BYTES

    def __post_init__(self):
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{name} must be a number (got {v!r})")
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0 (got {v})")
            object.__setattr__(self, name, float(v))
        if self.loss > 1.0:
            raise ValueError(f"loss must be a probability in [0, 1] (got {self.loss})")
        if not isinstance(self.reorder, bool):
            raise ValueError(f"reorder must be true or false (got {self.reorder!r})")
        if isinstance(self.queue_bytes, bool) or not isinstance(self.queue_bytes, int) \
                or self.queue_bytes < 1:
            raise ValueError(f"queue_bytes must be an integer >= 1 (got {self.queue_bytes!r})")

    @classmethod
    def none(cls) -> "Impairment":
        return cls()

    @property
    def is_none(self) -> bool:
        """True when datagrams pass unchanged and at once (burst_s, reorder and
        queue_bytes do nothing without loss, jitter or a rate limit)."""
        return (self.delay_ms == 0.0 and self.jitter_ms == 0.0 and self.loss == 0.0
                and self.rate_bps == 0.0)

    @property
    def mean_good_s(self) -> float:
        """Mean Good-state time of the Gilbert–Elliott model (inf: never Bad)."""
        if self.burst_s <= 0.0 or self.loss <= 0.0:
            return math.inf
        return self.burst_s * (1.0 - self.loss) / self.loss

    @classmethod
    def from_args(cls, **kw: Any) -> "Impairment":
        """Build from loose values (e.g. strings from a command line or a form): ``None``
        keeps the default; anything else is converted and validated, and a ValueError names
        the field."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kw) - fields)
        if unknown:
            raise ValueError(f"unknown impairment field {unknown[0]!r}")
        out: dict[str, Any] = {}
        for name, v in kw.items():
            if v is None:
                continue
            try:
                if name in _FLOAT_FIELDS:
                    v = float(v)
                elif name == "queue_bytes":
                    v = int(v)
                elif name == "reorder":
                    if isinstance(v, str):
                        if v.lower() not in ("1", "0", "true", "false", "yes", "no"):
                            raise ValueError(v)
                        v = v.lower() in ("1", "true", "yes")
                    else:
                        v = bool(v)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a {'number' if name != 'reorder' else 'boolean'}"
                                 f" (got {v!r})") from None
            out[name] = v
        return cls(**out)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class ImpairedChannel:
    """One direction of an impaired datagram link on an injected clock (see the module
    docstring). Times must not go backwards between ``send`` calls."""

    def __init__(self, impairment: Impairment | None = None, seed: int | np.random.SeedSequence = 0):
        self.impairment = imp = impairment or Impairment.none()
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        loss_ss, burst_ss, jitter_ss = ss.spawn(3)
        self._rng_loss = np.random.default_rng(loss_ss)
        self._rng_burst = np.random.default_rng(burst_ss)
        self._rng_jitter = np.random.default_rng(jitter_ss)
        self._delay_s = imp.delay_ms / 1000.0
        self._jitter_s = imp.jitter_ms / 1000.0
        self._bytes_per_s = imp.rate_bps / 8.0
        self._bursty = imp.burst_s > 0.0 and imp.loss > 0.0
        self._mean_good_s = imp.mean_good_s
        self._bad: bool | None = None        # Gilbert–Elliott state; None until first use
        self._state_start = -math.inf
        self._state_until = -math.inf        # when the current state ends
        self._line_free_s = -math.inf        # when the last accepted datagram is off the air
        self._last_send_s = -math.inf
        self._last_due_s = -math.inf         # FIFO floor when reorder is False
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.sent = 0
        self.dropped_loss = 0
        self.dropped_burst = 0
        self.dropped_queue = 0
        self.delivered = 0
        self.bad_time_s = 0.0     # Bad time elapsed so far (only in bursty mode; for checks)
        self.bursts = 0           # Bad periods entered so far

    # -- Gilbert–Elliott
    def _advance_state(self, t: float) -> bool:
        """The state at time t (monotone in t): flip through every sojourn ending by t."""
        imp = self.impairment
        if self._bad is None:
            self._bad = bool(self._rng_burst.random() < imp.loss)   # stationary start
            self.bursts += self._bad
            self._state_start = t
            self._state_until = t + self._sojourn(self._bad)
        while t >= self._state_until:
            if self._bad:
                self.bad_time_s += self._state_until - self._state_start
            self._state_start = self._state_until
            self._bad = not self._bad
            self.bursts += self._bad
            self._state_until = self._state_start + self._sojourn(self._bad)
        return self._bad

    def _sojourn(self, bad: bool) -> float:
        mean = self.impairment.burst_s if bad else self._mean_good_s
        if math.isinf(mean):
            return math.inf
        return float(self._rng_burst.exponential(mean)) if mean > 0.0 else 0.0

    # -- API
    def send(self, t_s: float, datagram: bytes) -> None:
        if t_s < self._last_send_s - 1e-12:
            raise ValueError(f"time went backwards ({t_s} < {self._last_send_s})")
        self._last_send_s = max(self._last_send_s, t_s)
        self.sent += 1
        data = bytes(datagram)
        imp = self.impairment
        if self._bytes_per_s > 0.0:
            backlog = max(0.0, self._line_free_s - t_s) * self._bytes_per_s
            if backlog + len(data) > imp.queue_bytes + 1e-6:
                self.dropped_queue += 1
                return
            tx_end = max(t_s, self._line_free_s) + len(data) / self._bytes_per_s
            self._line_free_s = tx_end
        else:
            tx_end = t_s
        if self._bursty:
            if self._advance_state(tx_end):
                self.dropped_burst += 1
                return
        elif imp.loss > 0.0 and self._rng_loss.random() < imp.loss:
            self.dropped_loss += 1
            return
        latency = self._delay_s
        if self._jitter_s > 0.0:
            latency = max(0.0, latency + self._jitter_s * (2.0 * self._rng_jitter.random() - 1.0))
        due = tx_end + latency
        if not imp.reorder:
            due = max(due, self._last_due_s)
            self._last_due_s = due
        heapq.heappush(self._heap, (due, self._seq, data))
        self._seq += 1

    def deliver(self, t_s: float) -> list[bytes]:
        """Every datagram due by t_s, in delivery order."""
        out = []
        heap = self._heap
        while heap and heap[0][0] <= t_s + _DUE_EPS_S:
            out.append(heapq.heappop(heap)[2])
        self.delivered += len(out)
        return out

    def deliver_timed(self, t_s: float) -> list[tuple[float, bytes]]:
        """Like ``deliver`` but with each datagram's due time (for tests and metrics)."""
        out = []
        heap = self._heap
        while heap and heap[0][0] <= t_s + _DUE_EPS_S:
            due, _, data = heapq.heappop(heap)
            out.append((due, data))
        self.delivered += len(out)
        return out

    def next_due_s(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    @property
    def in_flight(self) -> int:
        return len(self._heap)

    def stats(self) -> dict:
        return {"sent": self.sent, "delivered": self.delivered, "in_flight": self.in_flight,
                "dropped_loss": self.dropped_loss, "dropped_burst": self.dropped_burst,
                "dropped_queue": self.dropped_queue}


# -- command line and scenario file ---------------------------------------------------

def _nonneg_float(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: not a number: {text!r}") from None
        if not (math.isfinite(v) and v >= 0.0):
            raise argparse.ArgumentTypeError(f"{name}: must be finite and >= 0 (got {text})")
        return v
    return parse


def _probability(text: str) -> float:
    v = _nonneg_float("--link-loss")(text)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"--link-loss: must be a probability in [0, 1] (got {text})")
    return v


def add_impairment_arguments(parser: argparse.ArgumentParser, prefix: str = "link") -> None:
    """Add ``--link-delay-ms`` ``--link-jitter-ms`` ``--link-loss`` ``--link-burst-s``
    ``--link-rate-bps`` ``--link-queue-bytes`` ``--link-reorder``. Defaults are None so that
    ``impairment_from_args(ns, base)`` can tell a flag given from one left out (flags
    override a scenario's ``[mavlink_link]``)."""
    g = parser.add_argument_group("MAVLink link impairment (every MAVLink link between processes)")
    p = f"--{prefix}-"
    g.add_argument(p + "delay-ms", type=_nonneg_float(p + "delay-ms"), default=None, metavar="D",
                   help="one-way delay, ms (default 0)")
    g.add_argument(p + "jitter-ms", type=_nonneg_float(p + "jitter-ms"), default=None, metavar="J",
                   help="delay varies uniformly in D±J, clipped at 0 (default 0)")
    g.add_argument(p + "loss", type=_probability, default=None, metavar="P",
                   help="long-run fraction of datagrams lost, 0..1 (default 0)")
    g.add_argument(p + "burst-s", type=_nonneg_float(p + "burst-s"), default=None, metavar="B",
                   help="0: i.i.d. loss; > 0: the loss comes in bursts of mean B s "
                        "(Gilbert–Elliott, same long-run loss P)")
    g.add_argument(p + "rate-bps", type=_nonneg_float(p + "rate-bps"), default=None, metavar="R",
                   help="rate limit in bit/s of UDP payload, 0 = unlimited (default 0)")
    g.add_argument(p + "queue-bytes", type=int, default=None, metavar="Q",
                   help=f"rate-limit queue; beyond it datagrams are dropped (default {DEFAULT_QUEUE_BYTES})")
    g.add_argument(p + "reorder", action="store_true", default=None,
                   help="let jitter reorder datagrams (default: FIFO order kept)")


def impairment_from_args(ns: argparse.Namespace, base: Impairment | None = None,
                         prefix: str = "link") -> Impairment:
    """The Impairment of the flags added by ``add_impairment_arguments``: flags left out
    keep ``base``'s values (default: no impairment). ValueError names the field."""
    base = base or Impairment.none()
    p = prefix.replace("-", "_") + "_"
    kw = {}
    for name in ("delay_ms", "jitter_ms", "loss", "burst_s", "rate_bps", "queue_bytes", "reorder"):
        v = getattr(ns, p + name, None)
        kw[name] = getattr(base, name) if v is None else v
    return Impairment.from_args(**kw)


def impairment_from_config(cfg, *, base: Impairment | None = None,
                           reject_unknown: bool = True) -> Impairment:
    """The Impairment of a scenario table (e.g. ``[mavlink_link]``) read through an
    ``onboard.config.ConfigReader``: keys ``delay_ms``, ``jitter_ms``, ``loss``,
    ``burst_s``, ``rate_bps``, ``queue_bytes``, ``reorder``; missing keys keep ``base``'s
    values. Bad values raise ConfigError with the file, the key and the reason; unknown
    keys too unless ``reject_unknown`` is False (a caller adding its own keys)."""
    b = base or Impairment.none()
    kw = dict(
        delay_ms=cfg.number("delay_ms", b.delay_ms, min=0.0),
        jitter_ms=cfg.number("jitter_ms", b.jitter_ms, min=0.0),
        loss=cfg.number("loss", b.loss, min=0.0, max=1.0),
        burst_s=cfg.number("burst_s", b.burst_s, min=0.0),
        rate_bps=cfg.number("rate_bps", b.rate_bps, min=0.0),
        queue_bytes=cfg.integer("queue_bytes", b.queue_bytes, min=1),
        reorder=cfg.boolean("reorder", b.reorder),
    )
    if reject_unknown:
        cfg.reject_unknown()
    try:
        return Impairment(**kw)
    except ValueError as exc:     # per-key checks above should catch everything; keep the file
        field = str(exc).split(" ", 1)[0]
        raise cfg.error(field if field in kw else "", str(exc)) from None

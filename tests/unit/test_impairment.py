"""MAVLink link impairment model (sim_vehicle/links/impairment.py) on a simulated clock, seeded."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from onboard.config import ConfigError, ConfigReader
from sim_vehicle.links.impairment import (ImpairedChannel, Impairment, add_impairment_arguments,
                                    impairment_from_args, impairment_from_config)


def pkt(i: int, size: int = 8) -> bytes:
    return i.to_bytes(4, "big") + bytes(max(0, size - 4))


def idx(d: bytes) -> int:
    return int.from_bytes(d[:4], "big")


def run_periodic(ch: ImpairedChannel, n: int, dt: float, size: int = 8):
    """Send n datagrams every dt; returns [(send index, send t, delivery t)] delivered."""
    out = []
    for i in range(n):
        t = i * dt
        ch.send(t, pkt(i, size))
        for due, d in ch.deliver_timed(t):
            out.append((idx(d), due))
    for due, d in ch.deliver_timed(math.inf):
        out.append((idx(d), due))
    return [(i, i * dt, due) for i, due in out]


def lost_runs(ch: ImpairedChannel, n: int, dt: float):
    """Send n datagrams every dt; returns the lost mask."""
    delivered = {i for i, _, _ in run_periodic(ch, n, dt)}
    return np.array([i not in delivered for i in range(n)])


def run_lengths(mask: np.ndarray) -> np.ndarray:
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


# -- delay and jitter

def test_no_impairment_delivers_at_once():
    ch = ImpairedChannel(Impairment.none(), seed=1)
    assert Impairment.none().is_none
    ch.send(2.5, b"abc")
    assert ch.next_due_s() == 2.5
    assert ch.deliver(2.5) == [b"abc"]
    assert ch.next_due_s() == math.inf and ch.delivered == 1


def test_delay_is_exact_without_jitter():
    ch = ImpairedChannel(Impairment(delay_ms=100), seed=1)
    for k, t in enumerate([0.0, 0.013, 0.7, 0.8]):
        ch.send(t, pkt(k))
    assert ch.next_due_s() == pytest.approx(0.1, abs=1e-12)
    assert ch.deliver(0.0999) == []
    assert [idx(d) for d in ch.deliver(0.1)] == [0]
    got = ch.deliver_timed(10.0)
    assert [due for due, _ in got] == pytest.approx([0.113, 0.8, 0.9], abs=1e-12)
    assert ch.sent == 4 and ch.delivered == 4


@pytest.mark.parametrize("delay_ms,jitter_ms", [(100, 20), (50, 50)])
def test_jitter_is_uniform_within_bounds_with_mean_delay(delay_ms, jitter_ms):
    # reorder=True: the pure latency law, no FIFO floor.
    ch = ImpairedChannel(Impairment(delay_ms=delay_ms, jitter_ms=jitter_ms, reorder=True), seed=3)
    lat = np.array([due - t for _, t, due in run_periodic(ch, 20000, 0.001)]) * 1000
    assert lat.min() >= delay_ms - jitter_ms - 1e-6 and lat.max() <= delay_ms + jitter_ms + 1e-6
    assert lat.mean() == pytest.approx(delay_ms, abs=0.02 * jitter_ms)      # σ_mean ≈ 0.004 J
    assert lat.std() == pytest.approx(2 * jitter_ms / math.sqrt(12), rel=0.03)
    # and the range is used: both ends within 1 % of J
    assert lat.min() < delay_ms - 0.99 * jitter_ms and lat.max() > delay_ms + 0.99 * jitter_ms


def test_jitter_larger_than_delay_is_clipped_at_zero():
    ch = ImpairedChannel(Impairment(delay_ms=10, jitter_ms=30, reorder=True), seed=4)
    lat = np.array([due - t for _, t, due in run_periodic(ch, 5000, 0.001)]) * 1000
    assert lat.min() == 0.0 and lat.max() <= 40 + 1e-6
    assert np.mean(lat == 0.0) == pytest.approx(20 / 60, abs=0.03)     # P(U(−30,30) < −10)


def test_fifo_order_kept_when_reorder_false():
    imp = Impairment(delay_ms=50, jitter_ms=40)
    rows = run_periodic(ImpairedChannel(imp, seed=5), 5000, 0.001)      # spacing 1 ms ≪ 2J
    order = [i for i, _, _ in rows]
    assert order == sorted(order) and len(order) == 5000
    dues = [due for _, _, due in rows]
    assert all(b >= a for a, b in zip(dues, dues[1:]))
    assert min(due - t for _, t, due in rows) >= 0.010 - 1e-9            # never before D − J


def test_jitter_reorders_when_allowed():
    rows = run_periodic(ImpairedChannel(Impairment(delay_ms=50, jitter_ms=40, reorder=True), seed=5),
                        5000, 0.001)
    order = [i for i, _, _ in rows]
    assert sorted(order) == list(range(5000))
    inversions = sum(b < a for a, b in zip(order, order[1:]))
    assert inversions > 1000            # 1 ms spacing, 80 ms spread: heavily shuffled


# -- loss

@pytest.mark.parametrize("p", [0.05, 0.15, 0.30])
def test_iid_loss_fraction(p):
    n = 100_000
    ch = ImpairedChannel(Impairment(loss=p), seed=11)
    for i in range(n):
        ch.send(i * 1e-3, b"x")
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(ch.dropped_loss / n - p) < 4 * sigma
    assert ch.dropped_burst == 0 and ch.dropped_queue == 0
    assert len(ch.deliver(math.inf)) == n - ch.dropped_loss == ch.delivered
    # i.i.d.: loss runs are geometric, mean 1/(1−p)
    runs = run_lengths(lost_runs(ImpairedChannel(Impairment(loss=p), seed=12), 50_000, 1e-3))
    assert runs.mean() == pytest.approx(1 / (1 - p), rel=0.05)


def test_loss_one_and_zero():
    ch = ImpairedChannel(Impairment(loss=1.0), seed=1)
    for i in range(100):
        ch.send(i * 0.01, b"x")
    assert ch.dropped_loss == 100 and ch.deliver(math.inf) == []
    ch = ImpairedChannel(Impairment(loss=1.0, burst_s=0.5), seed=1)
    for i in range(100):
        ch.send(i * 0.01, b"x")
    assert ch.dropped_burst == 100
    ch = ImpairedChannel(Impairment(loss=0.0, burst_s=0.5), seed=1)
    for i in range(100):
        ch.send(i * 0.01, b"x")
    assert len(ch.deliver(math.inf)) == 100


@pytest.mark.parametrize("p,burst_s", [(0.05, 0.02), (0.30, 0.02), (0.15, 0.1)])
def test_gilbert_elliott_burst_length_and_long_run_loss(p, burst_s):
    dt, n = 1e-3, 200_000                  # 200 s at 1 kHz
    ch = ImpairedChannel(Impairment(loss=p, burst_s=burst_s), seed=21)
    mask = lost_runs(ch, n, dt)
    assert ch.dropped_loss == 0 and ch.dropped_burst == mask.sum()
    runs = run_lengths(mask)
    cycle_s = burst_s / p                  # mean Bad + mean Good
    n_bursts = n * dt / cycle_s
    assert len(runs) == pytest.approx(n_bursts, rel=5 / math.sqrt(n_bursts))
    # A Bad period of length L holds L/dt periodic samples on average (random phase); Bad
    # periods between two samples go unseen and Good ones too short merge two runs, which
    # biases the count down and the mean up by ~dt/burst_s (5 % here) — inside the bounds.
    assert runs.mean() * dt == pytest.approx(burst_s, rel=6 / math.sqrt(len(runs)))
    # Long-run lost fraction = loss: the count of bursts and their lengths both vary, so
    # the relative σ of the fraction is ≈ sqrt(2(1−p)/n_bursts).
    sigma = p * math.sqrt(2 * (1 - p) / n_bursts)
    assert abs(mask.mean() - p) < 4 * sigma
    # bursty, not i.i.d.: runs much longer than the i.i.d. 1/(1−p)
    assert runs.mean() > 5 / (1 - p)


def test_burst_and_iid_same_average_loss_differ_in_clustering():
    n, dt, p = 100_000, 1e-3, 0.15
    iid = lost_runs(ImpairedChannel(Impairment(loss=p), seed=8), n, dt)
    ge = lost_runs(ImpairedChannel(Impairment(loss=p, burst_s=0.05), seed=8), n, dt)
    assert iid.mean() == pytest.approx(p, abs=0.005)
    assert ge.mean() == pytest.approx(p, abs=0.04)
    assert run_lengths(ge).max() > 20 * run_lengths(iid).max()


# -- rate limit

def test_rate_limit_serialises_and_queues():
    ch = ImpairedChannel(Impairment(rate_bps=8000, queue_bytes=10_000), seed=1)   # 1000 B/s
    ch.send(0.0, bytes(100))
    ch.send(0.0, bytes(100))           # waits behind the first
    ch.send(1.0, bytes(50))            # idle line: starts at once
    got = ch.deliver_timed(math.inf)
    assert [due for due, _ in got] == pytest.approx([0.1, 0.2, 1.05])


def test_rate_limit_throughput_and_queue_drops():
    rate_bps, size = 57600.0, 100
    ch = ImpairedChannel(Impairment(rate_bps=rate_bps, queue_bytes=2000, delay_ms=20), seed=1)
    # offered 200 datagrams/s × 100 B = 160 kbit/s, ~2.8× the rate
    dt, n = 0.005, 4000
    dues = [due for _, _, due in run_periodic(ch, n, dt, size=size)]
    assert ch.dropped_queue > 0 and ch.dropped_loss == ch.dropped_burst == 0
    assert ch.delivered + ch.dropped_queue == n
    steady = [d for d in dues if 2.0 <= d <= 18.0]
    throughput_bps = len(steady) * size * 8 / 16.0
    assert throughput_bps == pytest.approx(rate_bps, rel=0.01)
    assert ch.delivered / n == pytest.approx(rate_bps / (8 * size / dt), rel=0.02)
    # queueing delay bounded by the queue: ≤ queue_bytes·8/rate + own air time + delay
    lat = [due - t for _, t, due in run_periodic(
        ImpairedChannel(Impairment(rate_bps=rate_bps, queue_bytes=2000, delay_ms=20), seed=1), n, dt, size)]
    assert max(lat) <= 2000 * 8 / rate_bps + 0.020 + 1e-9


def test_rate_limit_below_capacity_drops_nothing():
    ch = ImpairedChannel(Impairment(rate_bps=57600), seed=1)
    rows = run_periodic(ch, 2000, 0.05, size=280)    # 5.6 kB/s = 44.8 kbit/s < 57.6 kbit/s
    assert ch.dropped_queue == 0 and ch.delivered == 2000
    assert max(due - t for _, t, due in rows) == pytest.approx(280 * 8 / 57600)   # no backlog


def test_oversized_datagram_is_dropped_by_queue():
    ch = ImpairedChannel(Impairment(rate_bps=8000, queue_bytes=100), seed=1)
    ch.send(0.0, bytes(101))
    ch.send(0.0, bytes(100))
    assert ch.dropped_queue == 1 and len(ch.deliver(math.inf)) == 1


# -- determinism and validation

def _trace(seed: int):
    imp = Impairment(delay_ms=30, jitter_ms=20, loss=0.2, burst_s=0.05, rate_bps=100_000, reorder=True)
    return [(i, round(d, 12)) for i, _, d in run_periodic(ImpairedChannel(imp, seed), 3000, 0.002, 60)]


def test_deterministic_for_a_seed():
    assert _trace(7) == _trace(7)
    assert _trace(7) != _trace(8)


def test_loss_pattern_independent_of_jitter():
    a = lost_runs(ImpairedChannel(Impairment(loss=0.2), seed=9), 5000, 1e-3)
    b = lost_runs(ImpairedChannel(Impairment(loss=0.2, jitter_ms=5, delay_ms=5), seed=9), 5000, 1e-3)
    assert (a == b).all()


def test_time_backwards_refused():
    ch = ImpairedChannel(Impairment(delay_ms=1), seed=1)
    ch.send(1.0, b"x")
    with pytest.raises(ValueError, match="backwards"):
        ch.send(0.5, b"y")


@pytest.mark.parametrize("kw,field", [
    (dict(delay_ms=-1), "delay_ms"), (dict(jitter_ms=math.nan), "jitter_ms"),
    (dict(loss=1.5), "loss"), (dict(loss=-0.1), "loss"), (dict(burst_s=math.inf), "burst_s"),
    (dict(rate_bps=-5), "rate_bps"), (dict(queue_bytes=0), "queue_bytes"),
    (dict(reorder="yes"), "reorder"), (dict(delay_ms="10"), "delay_ms"),
])
def test_validation_names_the_field(kw, field):
    with pytest.raises(ValueError, match=f"^{field} "):
        Impairment(**kw)


def test_from_args_converts_and_validates():
    imp = Impairment.from_args(delay_ms="100", jitter_ms=None, loss="0.05", reorder="true")
    assert imp == Impairment(delay_ms=100.0, loss=0.05, reorder=True)
    with pytest.raises(ValueError, match="^loss must be a number"):
        Impairment.from_args(loss="lots")
    with pytest.raises(ValueError, match="^loss must be a probability"):
        Impairment.from_args(loss="2")
    with pytest.raises(ValueError, match="unknown impairment field 'lag'"):
        Impairment.from_args(lag=1)


def test_argparse_flags_and_base_override():
    ap = argparse.ArgumentParser()
    add_impairment_arguments(ap)
    ns = ap.parse_args(["--link-delay-ms", "200", "--link-loss", "0.15", "--link-burst-s", "0.3"])
    assert impairment_from_args(ns) == Impairment(delay_ms=200, loss=0.15, burst_s=0.3)
    base = Impairment(jitter_ms=10, rate_bps=57600, delay_ms=5)
    imp = impairment_from_args(ns, base)          # flags override, the rest is the scenario's
    assert (imp.delay_ms, imp.jitter_ms, imp.rate_bps, imp.loss) == (200, 10, 57600, 0.15)
    assert impairment_from_args(ap.parse_args([])).is_none
    assert impairment_from_args(ap.parse_args(["--link-reorder", "--link-rate-bps", "1e5"])) == \
        Impairment(reorder=True, rate_bps=1e5)
    for bad in (["--link-loss", "1.2"], ["--link-delay-ms", "-3"], ["--link-jitter-ms", "x"]):
        with pytest.raises(SystemExit):
            ap.parse_args(bad)


def test_from_config_reads_keys_and_refuses_bad_values():
    cfg = ConfigReader({"delay_ms": 100, "jitter_ms": 10, "loss": 0.05, "burst_s": 0.2,
                        "rate_bps": 57600, "reorder": True}, "s.toml", "mavlink_link")
    assert impairment_from_config(cfg) == Impairment(delay_ms=100, jitter_ms=10, loss=0.05,
                                                     burst_s=0.2, rate_bps=57600, reorder=True)
    assert impairment_from_config(ConfigReader({}, "s.toml", "mavlink_link")).is_none
    for data, key, reason in [({"loss": 1.5}, "loss", "<= 1"), ({"delay_ms": -1}, "delay_ms", ">= 0"),
                              ({"reorder": 1}, "reorder", "true or false"),
                              ({"rate_bps": "fast"}, "rate_bps", "number"),
                              ({"lag_ms": 3}, "lag_ms", "unknown key")]:
        with pytest.raises(ConfigError) as ei:
            impairment_from_config(ConfigReader(data, "s.toml", "mavlink_link"))
        assert ei.value.file == "s.toml" and ei.value.key == f"mavlink_link.{key}"
        assert reason in ei.value.reason

"""The host-stall probe's arithmetic (sim_vehicle/flights/stall_probe.py) and the probe process itself."""

from __future__ import annotations

import json
import time

import pytest

from sim_vehicle.flights import stall_probe as sp


def test_intersect_keeps_only_what_both_lists_cover():
    a = [(0.0, 1.0), (2.0, 4.0), (5.0, 6.0)]
    b = [(0.5, 2.5), (3.0, 3.5), (6.0, 7.0)]
    assert sp.intersect(a, b) == [(0.5, 1.0), (2.0, 2.5), (3.0, 3.5)]   # (6, 6) touches: empty


def test_machine_stalls_are_the_times_no_cpu_ran():
    cpu0 = [(1.0, 1.1), (2.0, 2.05)]
    cpu1 = [(1.05, 1.2)]
    assert sp.machine_stalls([cpu0, cpu1]) == [(1.05, 1.1)]
    assert sp.machine_stalls([cpu0]) == cpu0
    assert sp.machine_stalls([]) == []


def test_stalled_time_counts_only_the_overlap():
    stalls = [(1.0, 1.1), (1.2, 1.25)]
    assert sp.stalled_time_s(stalls, 1.05, 1.22) == pytest.approx(0.05 + 0.02)
    assert sp.stalled_time_s(stalls, 2.0, 3.0) == 0.0


def probe(machine, per_cpu):
    return {"stalls_s": machine, "cpu_stalls_s": {str(c): g for c, g in per_cpu.items()}}


def test_a_late_tick_is_the_hosts_only_if_the_stall_covers_all_but_one_period():
    period = 0.02
    # due 10.000, ran 10.050 (50 ms late): a 35 ms stall on its CPU leaves 15 ms ≤ 20 ms
    p = probe([], {0: [(10.005, 10.040)], 1: []})
    assert sp.explained_by_stalls([(10.0, 10.050, 0)], p, period) == 1
    # the same tick on CPU 1, which ran all along: not the host's
    assert sp.explained_by_stalls([(10.0, 10.050, 1)], p, period) == 0
    # a 25 ms stall leaves 25 ms > 20 ms of lateness the host does not explain
    p = probe([], {0: [(10.005, 10.030)]})
    assert sp.explained_by_stalls([(10.0, 10.050, 0)], p, period) == 0


def test_a_tick_without_its_cpu_is_set_beside_the_whole_machines_stalls():
    p = probe([(10.0, 10.04)], {0: [(10.0, 10.04)], 1: [(9.0, 11.0)]})
    assert sp.explained_by_stalls([(10.0, 10.05)], p, 0.02) == 1          # no cpu: machine-wide
    assert sp.explained_by_stalls([(10.0, 10.05, -1)], p, 0.02) == 1      # unknown cpu: machine-wide
    assert sp.explained_by_stalls([(10.0, 10.07, -1)], p, 0.02) == 0      # 30 ms left over


def test_summary_gives_counts_durations_and_the_longest():
    p = {"priority": "normal", "started_s": 0.0, "stopped_s": 10.0, "stalls_s": [[1.0, 1.03]],
         "cpu_stalls_s": {"0": [[1.0, 1.03], [2.0, 2.1]], "1": []}}
    s = sp.summary(p)
    assert s["probe_priority"] == "normal" and s["probed_s"] == 10.0
    assert s["machine"] == {"count": 1, "stalled_s": pytest.approx(0.03), "max_ms": pytest.approx(30.0)}
    assert s["cpus"]["0"]["count"] == 2 and s["cpus"]["0"]["max_ms"] == pytest.approx(100.0)
    assert s["cpus"]["1"] == {"count": 0, "stalled_s": 0.0, "max_ms": 0.0}
    assert sp.summary(None) is None


def test_the_probe_process_writes_its_findings_on_sigterm(tmp_path):
    out = tmp_path / "probe.json"
    probe_proc = sp.StallProbe(out).start()
    assert probe_proc.proc is not None
    time.sleep(0.3)
    data = probe_proc.stop()
    assert data is not None and json.loads(out.read_text()) == data
    assert data["stopped_s"] - data["started_s"] >= 0.3
    assert set(data["cpu_stalls_s"]) == {str(c) for c in data["cpus"]}
    assert data["priority"] in ("normal", f"SCHED_FIFO {sp.FIFO_PRIORITY}")
    for lo, hi in data["stalls_s"]:
        assert data["started_s"] <= lo < hi <= data["stopped_s"]

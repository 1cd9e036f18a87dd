"""benchmarks/lockstep_flood.py, shortened: a lock-step flight whose onboard mocap port is
flooded from outside is the undisturbed flight. Here in bursts of 100 datagrams 0.3 ms apart
(the benchmark: back to back), which fill the kernel's buffer of a socket nobody reads within
a few milliseconds: without the drain and the connect (simclock.FencedSocket) such flights
stopped on a fence timeout at t = 0."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("lockstep_flood", ROOT / "benchmarks" / "lockstep_flood.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_a_flooded_lockstep_flight_is_the_undisturbed_one(tmp_path):
    text = (ROOT / "configs" / "scenarios" / "hinf-quat-path1.toml").read_text()
    scenario = tmp_path / "path1-short.toml"
    scenario.write_text(re.sub(r"^duration_s = .*$", "duration_s = 6.0", text, flags=re.M))
    runs = {}
    for name, flood in (("undisturbed", False), ("flooded", True)):
        (tmp_path / name).mkdir()
        runs[name] = bench.fly(str(scenario), tmp_path / name, flood, pause_s=0.0003)
    (quiet, base), (run, flooded) = runs["undisturbed"], runs["flooded"]
    assert base and quiet["sent"] == 0
    assert "error" not in run, run
    assert run["sent"] > 5_000, run           # the flood found the onboard's port
    assert bench.flown_figures(flooded) == bench.flown_figures(base)

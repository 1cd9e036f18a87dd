"""benchmarks/campaign_scaling.py, shortened: the three ways (bare loop, Dask with 1 and 2
local workers), each a fresh process, fly the same rows, and the figures the requirement is
judged on are there and consistent."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("campaign_scaling", ROOT / "benchmarks" / "campaign_scaling.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_three_fresh_processes_fly_the_same_rows(tmp_path, capsys):
    out = tmp_path / "scaling.json"
    assert bench.main(["--flights", "3", "--duration-s", "4", "--rounds", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["rows_identical"] is True and res["flights"] == 3 and len(res["rounds"]) == 1
    r = res["rounds"][0]
    for way in ("bare_loop", "dask_1_worker", "dask_2_workers"):
        w = r[way]
        # a way's life holds its flights, and its flights' own threads took CPU
        assert 0 < w["flights_s"] < w["wall_s"] and w["cpu_s"] > w["cpu_flights_s"] > 0, (way, w)
    # the cluster's start and stop are Dask's own: the bare loop has none
    assert r["bare_loop"]["stop_s"] == 0.0 and r["dask_1_worker"]["stop_s"] > 0
    assert res["dask_overhead"] == (r["dask_1_worker"]["wall_s"] - r["bare_loop"]["wall_s"]) / r["bare_loop"]["wall_s"]
    own = ((r["dask_1_worker"]["wall_s"] - r["dask_1_worker"]["cpu_flights_s"])
           - (r["bare_loop"]["wall_s"] - r["bare_loop"]["cpu_flights_s"])) / r["bare_loop"]["wall_s"]
    assert res["dask_overhead_own"] == own
    assert res["speedup_2_vs_1"] == r["dask_1_worker"]["wall_s"] / r["dask_2_workers"]["wall_s"]
    assert "rows identical in all three, every round: True" in capsys.readouterr().out


def test_a_rows_mismatch_is_found():
    rows = [{"row": 0, "wall_s": 1.0, "x": 1.0, "y": float("nan")}]
    other = [{"row": 0, "wall_s": 2.0, "x": 1.0, "y": float("nan")}]
    assert bench._same(bench._figures(rows), bench._figures(other))          # wall_s and NaN aside
    assert not bench._same(bench._figures(rows), bench._figures([{**other[0], "x": math.nextafter(1.0, 2.0)}]))

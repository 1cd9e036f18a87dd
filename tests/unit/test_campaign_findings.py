"""benchmarks/campaign_findings.py (the tables of docs/results.md's shipped campaigns) on small
hand-made results: what it prints is what the rows say."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

_spec = importlib.util.spec_from_file_location(
    "campaign_findings", Path(__file__).resolve().parents[2] / "benchmarks" / "campaign_findings.py")
findings = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(findings)


def _campaign(dir_: Path, cols: dict) -> Path:
    (dir_ / "results.parquet").mkdir(parents=True)
    n = len(next(iter(cols.values())))
    pq.write_table(pa.table({"row": list(range(n)), **cols}), dir_ / "results.parquet" / "part-000000.parquet")
    return dir_


def test_the_single_vehicle_tables_count_each_push_and_plant(tmp_path, capsys):
    d = _campaign(tmp_path, {
        "scenario": ["a-path1"] * 4, "status": ["ok", "diverged", "failed", "ok"],
        "mass_factor": [1.0, 0.6, 1.0, 1.4], "inertia_factor": [1.0, 0.6, 1.0, 1.3],
        "push_n": [0.0, 0.0, 2.0, 2.0], "worst_rmse_after_capture_m": [0.01, 5.0, 0.07, 0.03]})
    assert findings.main([str(d)]) == 0
    lines = capsys.readouterr().out.splitlines()
    by_push, plants, near = (lines[i + 1] for i, l in enumerate(lines) if not l.startswith("  "))
    assert by_push.split() == ["a-path1", "50", "(", "50)", "50", "(", "0)"]      # 0 N: ok + diverged; 2 N: 1 of 2
    # no push: the low-low cell diverged, the nominal one ok, the rest empty
    assert plants.split() == ["a-path1", "0", "—", "—", "|", "—", "100", "—", "|", "—", "—", "—"]
    assert near.split() == ["a-path1", "1.00", "7.00"]          # the nominal plant's RMSE in cm, by push


def test_the_formation_tables_and_a_campaign_of_neither_kind(tmp_path, capsys):
    d = _campaign(tmp_path / "f", {
        "scenario": ["b-formation1"] * 4, "status": ["ok", "failed", "ok", "failed"],
        "link_loss": [0.0, 0.4, 0.0, 0.4], "link_burst_s": [0.0, 0.0, 2.0, 2.0],
        "worst_distance_max_error_after_capture_m": [0.01, 0.03, 0.02, 0.5],
        "min_separation_m": [1.9, 1.2, 1.8, 1.5]})
    assert findings.main([str(d)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].split() == ["b-formation1", "i.i.d.", "100", "0"]
    assert out[2].split() == ["b-formation1", "bursts", "2", "s", "100", "0"]
    assert out[4].split() == ["b-formation1", "2.00", "/", "3.00;", "separation", "1.20"]   # i.i.d. rows only
    assert findings.main([str(_campaign(tmp_path / "g", {"scenario": ["x"], "status": ["ok"]}))]) == 2

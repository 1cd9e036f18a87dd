"""`sim_vehicle reproduce`: the thesis' tables as printed, the arithmetic, the claims, and one
real run of the command (Table 3.2: five 10 s attitude flights)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sim_vehicle.experiments import reproduce as rp
from sim_vehicle.experiments.metrics import FlightRecord
from sim_vehicle.experiments.thesis_tables import TABLES, Row, TableSpec, thesis_values

# ---------------------------------------------------------------- the thesis' numbers


@pytest.mark.parametrize("table,row,column,value", [
    ("3.2", "H∞", "q0", 0.0055),
    ("3.2", "H∞ − 30%", "q3", 0.0068),
    ("3.3", "H∞ + d", "Path 1 y(m)", 0.0419),
    ("3.4", "H∞ − 30%", "Path 2 q3", 2e-5),
    ("3.5", "H∞ + d", "Path 2 ψ(deg.)", 6e-6),
    ("3.5", "H∞", "Path 1 z(m)", 0.0857),
    ("5.1", "PD² − 30%", "q3", 0.0240),
    ("5.1", "PD² + 30%", "q2", 0.0934),
    ("5.2", "IBS-15%", "Path 2 q3", 0.0517),
    ("5.2", "IBS + d", "Path 1 x(m)", 0.0672),
    ("5.3", "IBS + d", "Path 2 y(m)", 1.1018),
    ("5.3", "IBS-30%", "Path 1 ψ(deg.)", 0.0004),
    ("6.1", "iLQR (5)", "q2", 0.0066),
    ("6.1", "LQR", "q3", 0.0075),
    ("6.2", "iLQR(1)", "Path 1 q3", 2.02e-6),
    ("6.2", "LQR", "Path 2 q3", 1.5e-4),
    ("6.2", "iLQR(5)", "Path 2 z(m)", 0.0017),
])
def test_table_values_as_printed(table, row, column, value):
    assert TABLES[table].thesis(row, column) == value


def test_blanks_stay_blank_and_every_row_names_its_flight():
    assert TABLES["3.2"].thesis("H∞ + d1", "q0") is None
    assert TABLES["3.2"].thesis("H∞ + d1", "q1") == 0.0012
    rows = {r.label: r for r in TABLES["5.2"].rows}
    assert rows["IBS+15%"].condition == "plus15"
    assert rows["IBS + d"].scenario_for("Path 2") == "ibs-quat-path2"
    it = {r.label: r.iterations for r in TABLES["6.2"].rows}
    assert it == {"iLQR(1)": 1, "iLQR(5)": 5, "LQR": None}


def test_thesis_values_in_results_json_units():
    v = thesis_values("hinf-quat-path2", "minus30")
    assert v["rmse"]["x_m"] == 0.0319 and v["max"]["q3"] == 2e-5
    # ψ(deg.) is printed in degrees; the results JSON's yaw_rad is in radians.
    assert math.isclose(thesis_values("hinf-euler-path1", "nominal")["rmse"]["yaw_rad"], math.radians(0.0004))
    assert thesis_values("ilqr-path1", "nominal", iterations=5)["rmse"]["z_m"] == 0.0039
    assert thesis_values("ilqr-path1", "nominal")["rmse"]["z_m"] == 0.0041
    assert thesis_values("no-such", "nominal") == {"rmse": {}, "max": {}}


# ---------------------------------------------------------------- arithmetic on synthetic flights

def _outcome(value: float, *, yaw_rad: float = 0.0, max_value: float | None = None, caught: float | None = 1.0,
             stability: dict | None = None) -> dict:
    keys = ("x_m", "y_m", "z_m", "q0", "q1", "q2", "q3")
    figures = {k: value for k in keys} | {"yaw_rad": yaw_rad}
    whole_max = {k: (max_value if max_value is not None else 10 * value) for k in figures}
    s = {"rmse": dict(figures), "rmse_after_capture": {k: v / 2 for k, v in figures.items()},
         "max_abs_error": whole_max, "max_abs_error_after_capture": {k: v / 4 for k, v in whole_max.items()},
         "caught_s": caught, "capture_s": 3.0, "duration_s": 40.0, "wall_s": 1.0}
    if stability is not None:
        s["stability"] = stability
    return {"status": rp.OK, "summary": s, "record": None}


def _synthetic(tables, values: dict[str, float] | None = None, default: float = 0.01, **kw) -> dict:
    """data as reproduce() builds it, every run at `default` unless `values[run id]` says otherwise."""
    values = values or {}
    outcomes = {k.id: _outcome(values.get(k.id, default), **kw) for k in rp.plan_runs(tables)}
    data = rp.build_tables(tables, outcomes)
    data["runs"] = rp.runs_json(outcomes)
    return data


def test_ratio():
    assert rp.ratio(0.04, 0.02) == pytest.approx(2.0)
    assert rp.ratio(0.0, 0.02) == 0.0
    assert rp.ratio(0.01, 0) is None          # the thesis prints 0 (Table 3.5 ψ)
    assert rp.ratio(None, 0.01) is None and rp.ratio(0.01, None) is None
    assert rp.ratio(float("nan"), 0.01) is None


def test_cells_keyed_as_printed_with_ratio_and_units():
    data = _synthetic(["3.3", "3.4", "3.5"], {"hinf-quat-path1/disturbed": 0.0442}, yaw_rad=math.radians(0.5))
    c = data["3.3"]["H∞ + d"]["Path 1 x(m)"]
    assert c["thesis"] == 0.0221 and c["tandem"] == pytest.approx(0.0442)
    assert c["ratio"] == pytest.approx(2.0) and c["tandem_after_capture"] == pytest.approx(0.0221)
    assert (c["scenario"], c["condition"]) == ("hinf-quat-path1", "disturbed")
    # Table 3.4: the whole run's maximum, and the after-capture maximum beside it.
    m = data["3.4"]["H∞ + d"]["Path 1 x(m)"]
    assert m["tandem"] == pytest.approx(0.442) and m["tandem_after_capture"] == pytest.approx(0.442 / 4)
    # ψ(deg.): radians in the flight, degrees in the table.
    psi = data["3.5"]["H∞"]["Path 1 ψ(deg.)"]
    assert psi["tandem"] == pytest.approx(0.5) and psi["ratio"] == pytest.approx(0.5 / 0.0004)
    assert data["3.5"]["H∞"]["Path 2 ψ(deg.)"]["ratio"] is None      # printed 0


def test_flags_only_outside_the_band():
    # H∞ row of 3.2: q0 0.0055, q1 0.0012, q2 0.0034, q3 0.0011; Tandem 0.0024 everywhere.
    data = _synthetic(["3.2"], default=0.0024)
    flagged, _ = rp.flagged_cells(data)
    h = {(c["row"], c["column"]) for c in flagged if c["row"] == "H∞"}
    # ratios 0.44 (flag), 2.0 (edge: not flagged), 0.71, 2.18 (flag)
    assert h == {("H∞", "q0"), ("H∞", "q3")}


# ---------------------------------------------------------------- claims, holding and failing

def _claim(data, name):
    return next(c for c in rp.evaluate_claims(data) if c["claim"].startswith(name))


def test_claim_hinf_beats_pd2():
    holds = _synthetic(["3.2", "5.1"], {k.id: 0.1 for k in rp.plan_runs(["5.1"])}, default=0.001)
    assert _claim(holds, "H∞ attitude beats PD²")["status"] == "holds"
    assert _claim(holds, "H∞ attitude beats PD²")["thesis"] == "holds"
    pd2 = {k.id: 0.1 for k in rp.plan_runs(["5.1"])} | {"pd2-quat-attitude/plus30": 0.0001}
    fails = _synthetic(["3.2", "5.1"], pd2, default=0.001)
    c = _claim(fails, "H∞ attitude beats PD²")
    assert c["status"] == "does not hold" and "8 of 12" in c["detail"]
    assert _claim(_synthetic(["3.2"]), "H∞ attitude beats PD²")["status"] == "not available"


def test_claim_pd2_unstable():
    unstable = {"finite": True, "final_attitude_error": 0.3, "growth": 5.0, "end_s": 10.0, "unstable": True}
    stable = dict(unstable, final_attitude_error=0.001, growth=0.5, unstable=False)
    assert _claim(_synthetic(["5.1"], stability=unstable), "PD² is unstable")["status"] == "holds"
    assert _claim(_synthetic(["5.1"], stability=stable), "PD² is unstable")["status"] == "does not hold"


def test_claim_caught_in_3_s():
    assert _claim(_synthetic(["3.3"], caught=2.9), "the H∞ path is caught")["status"] == "holds"
    c = _claim(_synthetic(["3.3"], caught=3.4), "the H∞ path is caught")
    assert c["status"] == "does not hold" and "3.40 s" in c["detail"]


def test_claim_ibs_worse_and_ilqr_claims():
    ibs = {k.id: 0.2 for k in rp.plan_runs(["5.2"])}
    assert _claim(_synthetic(["3.3", "5.2"], ibs, default=0.01), "IBS errors")["status"] == "holds"
    assert _claim(_synthetic(["3.3", "5.2"], ibs, default=0.3), "IBS errors")["status"] == "does not hold"

    lqr_bad = {"lqr-path1/nominal": 0.05, "lqr-path2/nominal": 0.05, "lqr-attitude/nominal": 0.05}
    i5 = {k.id: 0.0095 for k in rp.plan_runs(["6.1", "6.2"]) if k.iterations == 5}
    good = _synthetic(["6.1", "6.2"], lqr_bad | i5, default=0.01)
    assert _claim(good, "iLQR beats LQR")["status"] == "holds"
    assert _claim(good, "iLQR(5) improves slightly")["status"] == "holds"
    bad = _synthetic(["6.1", "6.2"], {"lqr-path2/nominal": 0.001}, default=0.01)
    assert _claim(bad, "iLQR beats LQR")["status"] == "does not hold"
    assert _claim(bad, "iLQR(5) improves slightly")["status"] == "does not hold"    # identical: no improvement


def _record(err_q1: np.ndarray) -> FlightRecord:
    n = err_q1.size
    truth = np.zeros((n, 17))
    truth[:, 6] = np.sqrt(1 - err_q1 ** 2)
    truth[:, 7] = err_q1
    ref_q = np.tile([1.0, 0, 0, 0], (n, 1))
    return FlightRecord(np.linspace(0, 10, n), truth, np.zeros((n, 3)), ref_q, np.zeros(n), np.zeros((n, 3)))


def test_stability_of_a_decaying_and_a_growing_attitude():
    t = np.linspace(0, 10, 501)
    assert not rp.stability(_record(0.2 * np.exp(-2 * t)), 2.0)["unstable"]
    assert rp.stability(_record(0.001 * np.exp(0.5 * t)), 2.0)["unstable"]


# ---------------------------------------------------------------- missing and failing flights

def test_missing_scenario_and_failing_flight_are_reported(tmp_path):
    spec = TableSpec("9.9", 9, "test table", "rmse", "attitude",
                     (Row("gone", "nominal", ((None, "no-such-scenario"),)),
                      Row("bad", "no-such-condition", ((None, "hinf-quat-attitude"),))),
                     TABLES["3.2"].columns, {"gone": {"q0": 0.1}, "bad": {"q0": 0.1}})
    data = rp.reproduce(["9.9"], tmp_path, tmp_path / "r.json", specs={"9.9": spec})
    assert data["9.9"]["gone"]["q0"]["status"] == "not available"
    assert data["9.9"]["bad"]["q0"]["status"] == "failed"
    assert "no-such-condition" in data["9.9"]["bad"]["q0"]["reason"]
    report = (tmp_path / "report.md").read_text()
    assert "no scenario file configs/scenarios/no-such-scenario.toml" in report
    assert "`hinf-quat-attitude/no-such-condition`: failed" in report
    assert json.loads((tmp_path / "r.json").read_text())["9.9"]["gone"]["q0"]["tandem"] is None


# ---------------------------------------------------------------- the command itself

def test_reproduce_table_3_2_subprocess(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "reproduce", "--table", "3.2", "--out", str(out),
                           "--json", str(out / "r.json"), "--quiet"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""                           # --quiet: no progress bar
    data = json.loads((out / "r.json").read_text())
    assert set(data["3.2"]) == {"H∞", "H∞ + d1", "H∞ + d2", "H∞ + 30%", "H∞ − 30%"}
    cell = data["3.2"]["H∞ + d2"]["q3"]
    assert cell["thesis"] == 0.0014 and cell["condition"] == "d2" and cell["scenario"] == "hinf-quat-attitude"
    assert cell["ratio"] == pytest.approx(cell["tandem"] / 0.0014)
    assert 0 < cell["tandem_after_capture"] < cell["tandem"]     # the capture transient is in the whole run
    assert data["3.2"]["H∞ + d1"]["q0"]["thesis"] is None and data["3.2"]["H∞ + d1"]["q0"]["tandem"] > 0
    assert all(r["status"] == "ok" for r in data["runs"].values()) and len(data["runs"]) == 5
    report = (out / "report.md").read_text()
    assert "## Table 3.2" in report and "| H∞ + d2 |" in report
    assert "(hinf-quat-attitude.png)" in report and (out / "hinf-quat-attitude.png").stat().st_size > 10_000
    assert "## Where Tandem does not reproduce the thesis" in report
    assert "sim_vehicle reproduce --table 3.2 --out" in report
    # Claims needing tables this run did not fly say so rather than guess.
    assert all(c["status"] == "not available" for c in data["claims"] if "PD²" in c["claim"])


# ---------------------------------------------------------------- formation (Chapters 4, 5, 6)

def test_formation_selection_and_plan():
    from sim_vehicle.experiments.thesis_tables import FORMATION
    four = rp.select_formation("4")
    assert four == ["hinf-quat-formation1", "hinf-quat-formation2", "hinf-euler-formation1", "hinf-euler-formation2"]
    assert rp.select_tables("4") == []                                   # Chapter 4 prints no table
    assert rp.select_formation("3") == [] and rp.select_formation("6") == ["ilqr-formation1", "ilqr-formation2",
                                                                           "lqr-formation1", "lqr-formation2"]
    assert rp.select_formation("all", tables=["3.2"]) == []              # --table alone: no formation
    assert rp.select_tables("all", None, ["lqr-formation1"]) == []       # --scenario alone: no table
    assert rp.select_formation("all", ["lqr-formation1"]) == ["lqr-formation1"]
    with pytest.raises(ValueError, match="unknown formation scenario"):
        rp.select_formation("all", ["hinf-quat-path1"])
    runs = rp.plan_formation_runs(rp.select_formation("all"))
    assert len(runs) == 46 and len({k.id for k in runs}) == 46
    ids = {k.id for k in runs}
    assert {"hinf-quat-formation1/plus20", "hinf-euler-formation2/minus30", "ibs-quat-formation2/leader-disturbed",
            "ilqr-formation1/nominal/iterations=5", "lqr-formation2/nominal"} <= ids
    assert "hinf-quat-formation1/plus30" not in ids                      # 4.4 flies ±20 %, 4.7 ±30 %
    assert FORMATION["ilqr-lqr-formation"].paths == ("Path 1", "Path 2")


def _formation_outcome(dist_rmse: float, dist_max: float | None = None, capture: float | None = 1.0) -> dict:
    f = {"distance_rmse_after_capture_m": dist_rmse,
         "distance_max_error_after_capture_m": 3 * dist_rmse if dist_max is None else dist_max,
         "position_rmse_after_capture_m": 1.5 * dist_rmse, "capture_time_s": capture, "leader_timeouts": 0,
         "min_distance_to_leader_m": 1.9}
    s = {"kind": "formation", "formation": f, "leader_position_rmse_after_capture_m": 0.002,
         "leader_position_rmse_m": 0.05, "distance_m": 2.0, "capture_s": 5.0, "caught_s": 0.5, "duration_s": 40.0,
         "wall_s": 2.5}
    return {"status": rp.OK, "summary": s, "record": None}


def _formation_data(values: dict[str, tuple] | None = None, scenarios=None, default=(0.005,)) -> dict:
    """data["formation"] as reproduce() builds it; values[run id] = _formation_outcome's arguments."""
    values = values or {}
    scenarios = rp.select_formation("all") if scenarios is None else scenarios
    outcomes = {k.id: _formation_outcome(*values.get(k.id, default)) for k in rp.plan_formation_runs(scenarios)}
    return {"formation": rp.build_formation(scenarios, outcomes), "runs": rp.runs_json(outcomes)}


def test_formation_json_keyed_by_scenario_and_condition():
    data = _formation_data({"ilqr-formation1/nominal/iterations=5": (0.002,)})
    e = data["formation"]["hinf-quat-formation1"]["leader-disturbed"]
    assert e["distance_rmse_after_capture_m"] == 0.005 and e["leader_position_rmse_after_capture_m"] == 0.002
    assert (e["row"], e["path"], e["section"], e["status"]) == ("H∞ + d (leader only)", "Path 1", "4.4", "ok")
    assert set(data["formation"]["hinf-euler-formation2"]) == {"nominal", "disturbed", "plus30", "minus30",
                                                               "leader-disturbed"}
    it = data["formation"]["ilqr-formation1"]
    assert set(it) == {"nominal/iterations=1", "nominal/iterations=5"}
    assert it["nominal/iterations=5"]["distance_rmse_after_capture_m"] == 0.002
    assert it["nominal/iterations=5"]["iterations"] == 5 and it["nominal/iterations=5"]["condition"] == "nominal"


def test_formation_claims_hold_fail_and_not_available():
    small = "the follower maintains the distance with small errors in all circumstances (H∞, 4.4)"
    assert _claim(_formation_data(), small)["status"] == "holds"
    big = _claim(_formation_data({"hinf-quat-formation2/disturbed": (0.01, 0.08)}), small)
    assert big["status"] == "does not hold" and "Path 2 H∞ + d 0.08 m" in big["detail"] and "5 cm" in big["detail"]
    assert _claim(_formation_data(scenarios=["hinf-quat-formation1"]), small)["status"] == "not available"
    assert _claim({}, small)["status"] == "not available"

    ibs = {k.id: (0.05,) for k in rp.plan_formation_runs(["ibs-quat-formation1", "ibs-quat-formation2",
                                                          "ibs-euler-formation1", "ibs-euler-formation2"])}
    assert _claim(_formation_data(ibs), "IBS formation errors")["status"] == "holds"
    c = _claim(_formation_data(ibs | {"ibs-euler-formation1/plus30": (0.001,)}), "IBS formation errors")
    assert c["status"] == "does not hold" and "19 of 20" in c["detail"]
    assert _claim(_formation_data(), "IBS formation errors")["status"] == "does not hold"      # equal: not higher

    lqr = {"lqr-formation1/nominal": (0.02, None, 2.0), "lqr-formation2/nominal": (0.02, None, 2.0)}
    assert _claim(_formation_data(lqr), "iLQR maintains the distance")["status"] == "holds"
    slow = lqr | {"ilqr-formation2/nominal/iterations=1": (0.005, None, None)}             # never captured
    c = _claim(_formation_data(slow), "iLQR maintains the distance")
    assert c["status"] == "does not hold" and "(not faster)" in c["detail"]
    worse = _claim(_formation_data({"lqr-formation1/nominal": (0.001,)}), "iLQR maintains the distance")
    assert worse["status"] == "does not hold" and "(not better)" in worse["detail"]


def test_reproduce_one_formation_scenario_subprocess(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "reproduce", "--scenario", "lqr-formation1",
                           "--out", str(out), "--json", str(out / "r.json"), "--quiet", "--jobs", "1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "r.json").read_text())
    assert list(data["runs"]) == ["lqr-formation1/nominal"] and data["runs"]["lqr-formation1/nominal"]["status"] == "ok"
    assert not any(t in data for t in TABLES)                            # --scenario alone: no table
    e = data["formation"]["lqr-formation1"]["nominal"]
    assert e["status"] == "ok" and e["row"] == "LQR" and e["desired_distance_m"] == 2.0
    assert 0 < e["distance_rmse_after_capture_m"] <= e["distance_max_error_after_capture_m"] < 1.0
    assert e["position_rmse_after_capture_m"] > 0 and e["leader_timeouts"] == 0
    assert 0 < e["leader_position_rmse_after_capture_m"] < 1.0
    report = (out / "report.md").read_text()
    assert "## Chapter 6: iLQR and LQR team formation" in report and "### Section 6.5.3" in report
    assert "| Path 1 | LQR |" in report and "`lqr-formation1` / `nominal`" in report
    assert (out / "lqr-formation1.png").stat().st_size > 10_000
    assert (out / "ilqr-lqr-formation-distance.png").stat().st_size > 10_000
    assert "sim_vehicle reproduce --scenario lqr-formation1 --out" in report
    c = next(c for c in data["claims"] if c["claim"].startswith("iLQR maintains the distance"))
    assert c["status"] == "not available" and "ilqr-formation1 not in this report" in c["detail"]

"""`sim_vehicle reproduce`: fly every flight behind the thesis' tables and compare.

    sim_vehicle reproduce [--chapter 3|4|5|6|all] [--table T ...] [--scenario NAME ...] --out DIR
                          [--json FILE] [--jobs N | --workers N | --scheduler tcp://HOST:PORT] [--quiet]

For each table of `sim_vehicle.experiments.thesis_tables.TABLES` the rows name a scenario, a condition
and (iLQR) an iteration count; every distinct flight is flown once, in-process, in a pool
of worker processes, and `DIR/report.md` puts the thesis' value, Tandem's whole-run value,
their ratio and Tandem's after-capture value side by side, with one figure per scenario
and a section, computed from the numbers, on where Tandem does not reproduce the thesis.

The formation results (Chapter 4, Sections 5.3.1.3, 5.3.2.2, 6.5.3; `thesis_tables.FORMATION`)
have no table in the thesis: every formation scenario is flown as a leader–follower team
(`team.fly_team_in_process`) under the conditions its section uses, and the report gives, per
family, the follower's distance and position errors after capture, its capture time and
leader timeouts and the leader's own position RMSE, the team's 3-D paths and the
leader–follower distance vs time (as Figures 4.8, 5.20, 6.14), and the sections' claims.

A scenario that does not exist yet is "not available", one that fails to fly is "failed"
with its reason: both are reported, neither stops the report.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from sim_vehicle.experiments.thesis_tables import FORMATION, TABLES, FormationFamily, TableSpec

CHAPTERS = {"3": ("3.2", "3.3", "3.4", "3.5"), "5": ("5.1", "5.2", "5.3"), "6": ("6.1", "6.2")}
BAND = (0.5, 2.0)                 # a ratio Tandem/thesis outside this is flagged
UNSTABLE_FINAL_ATTITUDE = 0.01    # the capture threshold of metrics.CAUGHT_ATTITUDE
UNSTABLE_GROWTH = 2.0             # last quarter's peak |q̃| over the third quarter's
SLIGHT = 0.8                      # "improves slightly": geometric-mean ratio in [SLIGHT, 1)
CAUGHT_LIMIT_S = 3.0
# "Maintained the distance with very small errors in all circumstances" (4.4): the follower's
# maximum distance error after capture below the thesis' own number for its experiments, 5 cm (4.8).
FORMATION_SMALL_M = 0.05
# Section 5.3.1.1 says PD² "is unstable" with disturbances but prints no row: fly them too.
PD2_DISTURBED = (("pd2-quat-attitude", "d1"), ("pd2-quat-attitude", "d2"))

OK, FAILED, MISSING = "ok", "failed", "not available"


@dataclasses.dataclass(frozen=True)
class RunKey:
    scenario: str
    condition: str
    iterations: int | None = None

    @property
    def id(self) -> str:
        base = f"{self.scenario}/{self.condition}"
        return base if self.iterations is None else f"{base}/iterations={self.iterations}"


def select_tables(chapter: str = "all", tables: list[str] | None = None,
                  scenarios: list[str] | None = None) -> list[str]:
    """The table ids to report, in the thesis' order; `tables` restricts the chapter's. Only
    formation `scenarios` named and no table: none."""
    if scenarios and not tables:
        return []
    chosen = [t for c in ("3", "5", "6") if chapter in ("all", c) for t in CHAPTERS[c]]
    if tables:
        unknown = sorted(set(tables) - set(TABLES))
        if unknown:
            raise ValueError(f"unknown table(s) {', '.join(unknown)} (known: {', '.join(TABLES)})")
        chosen = [t for t in chosen if t in tables]
    return chosen


def select_formation(chapter: str = "all", scenarios: list[str] | None = None,
                     tables: list[str] | None = None,
                     families: dict[str, FormationFamily] = FORMATION) -> list[str]:
    """The formation scenarios to fly, in the thesis' order: the chapter's families (Chapter 4
    H∞, 5 IBS, 6 iLQR/LQR); `scenarios` restricts them. Only tables named and no scenario: none."""
    known = [s for f in families.values() for s in f.scenario_names]
    if scenarios:
        unknown = sorted(set(scenarios) - set(known))
        if unknown:
            raise ValueError(f"unknown formation scenario(s) {', '.join(unknown)} (known: {', '.join(known)})")
    elif tables:
        return []
    chosen = [s for f in families.values() if chapter in ("all", f.chapter) for s in f.scenario_names]
    return [s for s in chosen if not scenarios or s in scenarios]


def plan_formation_runs(scenarios: list[str], families: dict[str, FormationFamily] = FORMATION) -> list[RunKey]:
    """Every (scenario, condition, iterations) the families' rows fly among `scenarios`."""
    runs: dict[str, RunKey] = {}
    for fam in families.values():
        for row in fam.rows:
            for _path, scenario in row.scenarios:
                if scenario in scenarios:
                    key = RunKey(scenario, row.condition, row.iterations)
                    runs.setdefault(key.id, key)
    return list(runs.values())


def plan_runs(table_ids: list[str], specs: dict[str, TableSpec] = TABLES) -> list[RunKey]:
    """Every distinct flight the tables need (3.3 and 3.4 share theirs), plus PD² under d1/d2."""
    runs: dict[str, RunKey] = {}
    for tid in table_ids:
        for row in specs[tid].rows:
            for _path, scenario in row.scenarios:
                key = RunKey(scenario, row.condition, row.iterations)
                runs.setdefault(key.id, key)
    if "5.1" in table_ids:
        for scenario, condition in PD2_DISTURBED:
            runs.setdefault(RunKey(scenario, condition).id, RunKey(scenario, condition))
    return list(runs.values())


# ---------------------------------------------------------------- flying (worker side)

def _yaw_errors(record) -> np.ndarray:
    """ψ_d − ψ wrapped to ±π: metrics' own where it has it, else the same Z-Y-X yaw here."""
    from sim_vehicle.experiments import metrics
    if hasattr(metrics, "yaw_error_rad"):
        return metrics.yaw_error_rad(record)
    def yaw(q):
        return np.arctan2(2.0 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1.0 - 2.0 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    d = yaw(record.ref_quaternion) - yaw(record.truth[:, 6:10])
    return (d + np.pi) % (2.0 * np.pi) - np.pi


def _errors(record) -> dict[str, np.ndarray]:
    """Per-sample errors of every key a table may print, yaw_rad included (Tables 3.5, 5.3)."""
    from sim_vehicle.experiments import metrics
    e = dict(metrics.errors(record))
    e.setdefault("yaw_rad", _yaw_errors(record))
    return e


def _finite(v) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def stability(record, capture_s: float) -> dict:
    """Attitude runs: is the attitude error bounded and small at the end (PD² claim, 5.3.1.1)?"""
    from sim_vehicle.experiments import metrics
    norm = metrics.attitude_error_norm(record)
    t = record.t_s
    finite = bool(np.isfinite(record.truth).all() and np.isfinite(norm).all())
    n = len(t)
    third = norm[n // 2: 3 * n // 4]
    last = norm[3 * n // 4:]
    growth = float(np.max(last) / max(np.max(third), 1e-12)) if third.size and last.size else float("nan")
    final = float(norm[-1]) if n else float("nan")
    unstable = (not finite) or not (final < UNSTABLE_FINAL_ATTITUDE) or growth > UNSTABLE_GROWTH
    return {"finite": finite, "final_attitude_error": _finite(final), "growth": _finite(growth),
            "end_s": float(t[-1]) if n else None, "unstable": bool(unstable)}


def fly_one(key: RunKey) -> dict:
    """Fly one run; never raises: a failure comes back as status "failed" and its reason."""
    t0 = time.perf_counter()
    try:
        from sim_vehicle.flights.runner import fly_in_process
        from sim_vehicle.experiments.scenario import load_scenario
        scenario = load_scenario(key.scenario)
        if key.iterations is not None:
            if hasattr(scenario, "with_iterations"):      # checks the count like the file's
                scenario = scenario.with_iterations(key.iterations)
            else:
                try:
                    scenario = dataclasses.replace(scenario, iterations=key.iterations)
                except TypeError:
                    raise RuntimeError("sim_vehicle.experiments.scenario.Scenario has no `iterations` field: "
                                       f"cannot fly iLQR({key.iterations})") from None
        scenario.condition(key.condition)
        if getattr(scenario, "formation", None) is not None:
            return fly_team(scenario, key)
        result = fly_in_process(scenario, key.condition)
        data = result.to_json()
        record = result.vehicles[0].record
        vehicle = next(iter(data["vehicles"].values()))
        e = _errors(record)
        after = record.t_s >= scenario.capture_s
        yaw = e["yaw_rad"]
        # The flight JSON has yaw_rad for Euler-form controllers only; the tables' ψ comes from here otherwise.
        vehicle["rmse"].setdefault("yaw_rad", float(np.sqrt(np.mean(yaw ** 2))))
        vehicle["rmse_after_capture"].setdefault(
            "yaw_rad", float(np.sqrt(np.mean(yaw[after] ** 2))) if after.any() else float("nan"))
        vehicle["max_abs_error_after_capture"].setdefault(
            "yaw_rad", float(np.max(np.abs(yaw[after]))) if after.any() else float("nan"))
        summary = {
            "kind": scenario.kind, "controller": data["controller"], "capture_s": scenario.capture_s,
            "duration_s": scenario.duration_s, "caught_s": data["caught_s"], "wall_s": data["wall_s"],
            "rmse": vehicle["rmse"], "rmse_after_capture": vehicle["rmse_after_capture"],
            # The whole run's maximum, which the flight JSON does not carry (Table 3.4).
            "max_abs_error": {k: float(np.max(np.abs(v))) for k, v in e.items()},
            "max_abs_error_after_capture": vehicle["max_abs_error_after_capture"],
            "events": vehicle.get("events", []),
        }
        if scenario.kind == "attitude":
            summary["stability"] = stability(record, scenario.capture_s)
        return {"status": OK, "summary": summary, "record": record}
    except Exception as exc:  # noqa: BLE001 - every failure is reported with its reason
        return {"status": FAILED, "reason": f"{type(exc).__name__}: {exc}",
                "summary": {"wall_s": time.perf_counter() - t0}, "record": None}


def leader_follower_distance(follower, follower_t0_s: float, leader, leader_t0_s: float):
    """(t_s of the follower's record, ‖p_F − p_L‖) from both vehicles' truth, where they overlap."""
    t_abs = follower.t_s + follower_t0_s
    lt = leader.t_s + leader_t0_s
    inside = (t_abs >= lt[0]) & (t_abs <= lt[-1])
    pl = np.column_stack([np.interp(t_abs[inside], lt, leader.truth[:, i]) for i in range(3)])
    return follower.t_s[inside], np.linalg.norm(follower.truth[inside, 0:3] - pl, axis=1)


def fly_team(scenario, key: RunKey) -> dict:
    """A [formation] scenario: the whole team in process; the (first) follower's formation figures
    and the leader's own tracking. Raises on failure (fly_one reports it)."""
    from sim_vehicle.flights.team import fly_team_in_process
    result = fly_team_in_process(scenario, key.condition)
    data = result.to_json()
    form = scenario.formation
    by_id = {str(k): v for k, v in data["vehicles"].items()}
    results = {str(spec.id): res for spec, res in zip(scenario.vehicles, result.vehicles)}
    leader_id = str(form.leader)
    fid = str(next(iter(form.followers)))
    f_spec = form.followers[next(iter(form.followers))]
    leader, follower = by_id[leader_id], by_id[fid]
    la = leader["rmse_after_capture"]
    lw = leader["rmse"]
    t, dist = leader_follower_distance(results[fid].record, results[fid].path_t0_s,
                                       results[leader_id].record, results[leader_id].path_t0_s)
    summary = {
        "kind": "formation", "controller": data["controller"], "capture_s": scenario.capture_s,
        "duration_s": scenario.duration_s, "caught_s": data["caught_s"], "wall_s": data["wall_s"],
        "leader": leader_id, "follower": fid, "distance_m": f_spec.distance_m,
        "incidence_rad": f_spec.incidence_rad, "bearing_rad": f_spec.bearing_rad,
        "formation": dict(follower.get("formation") or {}),
        "leader_position_rmse_after_capture_m": _finite(math.sqrt(sum(la[k] ** 2 for k in ("x_m", "y_m", "z_m")))),
        "leader_position_rmse_m": _finite(math.sqrt(sum(lw[k] ** 2 for k in ("x_m", "y_m", "z_m")))),
        "leader_caught_s": leader.get("caught_s"),
        "follower_position_rmse_after_capture_m_per_axis": {k: follower["rmse_after_capture"][k]
                                                            for k in ("x_m", "y_m", "z_m")},
        "events": {leader_id: leader.get("events", []), fid: follower.get("events", [])},
    }
    series = {"leader": results[leader_id].record, "follower": results[fid].record, "t_s": t, "distance_m": dist}
    return {"status": OK, "summary": summary, "record": results[leader_id].record, "series": series}


def _available(key: RunKey) -> tuple[bool, str, float]:
    """(exists, reason, duration_s); the duration orders the runs longest first."""
    from onboard.config import ConfigError
    from sim_vehicle.experiments.scenario import load_scenario, resolve_scenario_path
    try:
        resolve_scenario_path(key.scenario)
    except ConfigError:
        return False, f"no scenario file configs/scenarios/{key.scenario}.toml", 0.0
    try:
        return True, "", load_scenario(key.scenario).duration_s
    except Exception:  # noqa: BLE001 - fly_one reports the reason
        return True, "", 0.0


def _lost(key: RunKey, exc: Exception) -> dict:
    return {"status": FAILED, "reason": f"worker died: {type(exc).__name__}: {exc}", "summary": {}, "record": None}


def fly_all(runs: list[RunKey], jobs: int = 1, progress: bool = False, scheduler: str | None = None) -> dict[str, dict]:
    """run id → outcome of fly_one (or status "not available"); on the campaign engine's
    fan-out (sim_vehicle/experiments/fanout.py): `jobs` local Dask workers, or the cluster
    at `scheduler`; one job and no scheduler: in this process."""
    from sim_vehicle.experiments.fanout import FLIGHT_MODULES, fan_out
    outcomes: dict[str, dict] = {}
    todo = []
    for key in runs:
        exists, reason, duration = _available(key)
        if exists:
            todo.append((duration, key))
        else:
            outcomes[key.id] = {"status": MISSING, "reason": reason, "summary": {}, "record": None}
    # Longest first, so the pool does not end waiting on one long flight.
    todo = [k for _, k in sorted(todo, key=lambda dk: -dk[0])]
    from tqdm import tqdm
    bar = tqdm(total=len(todo), desc="reproduce (flights)", unit="flight", file=sys.stderr,
               disable=not progress)
    try:
        workers = 1 if len(todo) <= 1 else min(jobs, len(todo))
        for key, outcome in fan_out(fly_one, todo, workers=workers, scheduler=scheduler, on_error=_lost,
                                    preload=FLIGHT_MODULES):
            outcomes[key.id] = outcome
            bar.update()
    finally:
        bar.close()
    return {k.id: outcomes[k.id] for k in runs}


# ---------------------------------------------------------------- numbers

def ratio(tandem: float | None, thesis: float | None) -> float | None:
    """Tandem / thesis; None where either is missing, non-finite, or the thesis prints 0."""
    if tandem is None or thesis is None or thesis == 0 or not math.isfinite(tandem):
        return None
    return tandem / thesis


def build_tables(table_ids: list[str], outcomes: dict[str, dict],
                 specs: dict[str, TableSpec] = TABLES) -> dict:
    """data[table][row][column] = {thesis, tandem, ratio, tandem_after_capture, ...}."""
    data = {}
    for tid in table_ids:
        spec = specs[tid]
        whole, after = (("max_abs_error", "max_abs_error_after_capture") if spec.metric == "max"
                        else ("rmse", "rmse_after_capture"))
        table = {}
        for row in spec.rows:
            cells = {}
            for col in spec.columns:
                key = RunKey(row.scenario_for(col.path), row.condition, row.iterations)
                out = outcomes[key.id]
                s = out["summary"]
                tandem = tandem_after = None
                if out["status"] == OK:
                    tandem = _finite(s[whole].get(col.key))
                    tandem_after = _finite(s[after].get(col.key))
                    tandem = None if tandem is None else tandem * col.scale
                    tandem_after = None if tandem_after is None else tandem_after * col.scale
                thesis = spec.thesis(row.label, col.label)
                cell = {"thesis": thesis, "tandem": tandem, "ratio": ratio(tandem, thesis),
                        "tandem_after_capture": tandem_after,
                        "ratio_after_capture": ratio(tandem_after, thesis),
                        "scenario": key.scenario, "condition": key.condition, "iterations": key.iterations,
                        "run": key.id, "status": out["status"]}
                if out["status"] != OK:
                    cell["reason"] = out["reason"]
                cells[col.label] = cell
            table[row.label] = cells
        data[tid] = table
    return data


FORMATION_FIGURES = ("distance_rmse_after_capture_m", "distance_max_error_after_capture_m",
                     "position_rmse_after_capture_m", "capture_time_s", "leader_timeouts",
                     "min_distance_to_leader_m")


def formation_condition_key(condition: str, iterations: int | None) -> str:
    """data["formation"][scenario][this]: the condition, with the iLQR iterations if any."""
    return condition if iterations is None else f"{condition}/iterations={iterations}"


def build_formation(scenarios: list[str], outcomes: dict[str, dict],
                    families: dict[str, FormationFamily] = FORMATION) -> dict:
    """data["formation"][scenario][condition] = {the follower figures, leader_position_rmse_after_capture_m,
    family, row, path, status, ...} (condition "nominal/iterations=5" for iLQR's iterations)."""
    out: dict[str, dict] = {}
    for fam in families.values():
        for row in fam.rows:
            for path, scenario in row.scenarios:
                if scenario not in scenarios:
                    continue
                key = RunKey(scenario, row.condition, row.iterations)
                o = outcomes[key.id]
                entry = {k: None for k in FORMATION_FIGURES}
                entry["leader_position_rmse_after_capture_m"] = None
                if o["status"] == OK:
                    s = o["summary"]
                    for k in FORMATION_FIGURES:
                        v = s["formation"].get(k)
                        entry[k] = v if isinstance(v, int) and not isinstance(v, bool) else _finite(v)
                    entry["leader_position_rmse_after_capture_m"] = s["leader_position_rmse_after_capture_m"]
                    entry["leader_position_rmse_m"] = s["leader_position_rmse_m"]
                    entry["leader_timeouts"] = s["formation"].get("leader_timeouts")
                    entry["desired_distance_m"] = s["distance_m"]
                    entry["capture_s"] = s["capture_s"]
                entry.update({"family": fam.id, "section": fam.section, "row": row.label, "path": path,
                              "condition": row.condition, "iterations": row.iterations, "run": key.id,
                              "status": o["status"]})
                if o["status"] != OK:
                    entry["reason"] = o["reason"]
                out.setdefault(scenario, {})[formation_condition_key(row.condition, row.iterations)] = entry
    return out


def runs_json(outcomes: dict[str, dict]) -> dict:
    out = {}
    for rid, o in outcomes.items():
        entry = {"status": o["status"], **{k: v for k, v in o["summary"].items()}}
        if o["status"] != OK:
            entry["reason"] = o["reason"]
        out[rid] = entry
    return out


def flagged_cells(data: dict) -> tuple[list[dict], list[dict]]:
    """(cells with a ratio outside BAND, cells where the thesis prints 0 and Tandem is not)."""
    out, zeros = [], []
    for tid in data:
        if tid not in TABLES:
            continue
        for row, cells in data[tid].items():
            for col, c in cells.items():
                if c["status"] != OK:
                    continue
                entry = {"table": tid, "row": row, "column": col, **c}
                if c["ratio"] is not None and not BAND[0] <= c["ratio"] <= BAND[1]:
                    out.append(entry)
                elif c["thesis"] == 0 and c["tandem"] not in (None, 0.0):
                    zeros.append(entry)
    return out, zeros


# ---------------------------------------------------------------- claims

def _verdict(ok: bool) -> str:
    return "holds" if ok else "does not hold"


def _g(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def _cells(data: dict, tid: str, row: str, cols=None) -> dict[str, dict] | None:
    if tid not in data or row not in data[tid]:
        return None
    cells = data[tid][row]
    return {c: v for c, v in cells.items() if cols is None or c in cols}


def _missing(data: dict, needed: list[tuple[str, str]]) -> list[str]:
    """'table row' pairs whose Tandem values are not all there."""
    miss = []
    for tid, row in needed:
        cells = _cells(data, tid, row)
        if cells is None:
            miss.append(f"Table {tid} not in this report")
        elif any(c["tandem"] is None for c in cells.values()):
            why = next((c.get("reason") or c["status"] for c in cells.values() if c["tandem"] is None), "")
            miss.append(f"{tid} {row}: {why}")
    return sorted(set(miss))


def _na(claim: str, ref: str, missing: list[str], thesis: str | None = None) -> dict:
    return {"claim": claim, "ref": ref, "status": MISSING, "thesis": thesis,
            "detail": "; ".join(missing[:4]) + (f"; … {len(missing) - 4} more" if len(missing) > 4 else "")}


def _pairwise(data, pairs, field, better) -> tuple[bool, list[str], int, int]:
    """pairs: (tid_a, row_a, tid_b, row_b); (all hold, the exceptions, wins, comparisons) of
    `better(a, b)` over every column both rows have."""
    wins, total, notes = 0, 0, []
    for ta, ra, tb, rb in pairs:
        ca, cb = data[ta][ra], data[tb][rb]
        for col in ca:
            if col not in cb:
                continue
            a, b = ca[col][field], cb[col][field]
            if a is None or b is None:
                continue
            total += 1
            if better(a, b):
                wins += 1
            else:
                notes.append(f"{ra} {col} {_g(a)} vs {rb} {_g(b)}")
    return wins == total and total > 0, notes, wins, total


def claim_hinf_beats_pd2(data: dict) -> dict:
    claim, ref = "H∞ attitude beats PD² (3.2 vs 5.1)", "Tables 3.2, 5.1; Section 5.3.1.1"
    pairs = [("3.2", "H∞", "5.1", "PD²"), ("3.2", "H∞ + 30%", "5.1", "PD² + 30%"),
             ("3.2", "H∞ − 30%", "5.1", "PD² − 30%")]
    missing = _missing(data, [(t, r) for a, ra, b, rb in pairs for t, r in ((a, ra), (b, rb))])
    if missing:
        return _na(claim, ref, missing)
    th_ok, *_ = _pairwise(data, pairs, "thesis", lambda a, b: a < b)
    ok, notes, wins, total = _pairwise(data, pairs, "tandem", lambda a, b: a < b)
    nums = ", ".join(f"{ra} q0..q3 {'/'.join(_g(data[ta][ra][f'q{i}']['tandem']) for i in range(4))} vs "
                     f"{rb} {'/'.join(_g(data[tb][rb][f'q{i}']['tandem']) for i in range(4))}"
                     for ta, ra, tb, rb in pairs)
    detail = f"H∞ RMSE below PD²'s in {wins} of {total} components: {nums}"
    if notes:
        detail += f". Not lower: {'; '.join(notes)}"
    return {"claim": claim, "ref": ref, "status": _verdict(ok), "thesis": _verdict(th_ok), "detail": detail}


def claim_pd2_unstable(data: dict) -> dict:
    claim, ref = "PD² is unstable under d1/d2 (5.3.1.1)", "Section 5.3.1.1 (no table row)"
    runs = data.get("runs", {})
    ids = [RunKey(s, c).id for s, c in PD2_DISTURBED]
    if not all(i in runs for i in ids):
        return _na(claim, ref, ["Table 5.1 not in this report"], thesis="stated")
    missing = [f"{i}: {runs[i].get('reason', runs[i]['status'])}" for i in ids if runs[i]["status"] != OK]
    missing += [f"{i}: not an attitude scenario (no stability figures)" for i in ids
                if runs[i]["status"] == OK and "stability" not in runs[i]]
    if missing:
        return _na(claim, ref, missing, thesis="stated")
    parts, unstable = [], []
    for i in ids:
        st = runs[i]["stability"]
        unstable.append(st["unstable"])
        parts.append(f"{i}: {'unstable' if st['unstable'] else 'stable'} (finite {st['finite']}, final |q̃| "
                     f"{_g(st['final_attitude_error'])} at {_g(st['end_s'])} s, last-quarter growth ×"
                     f"{_g(st['growth'])})")
    rule = (f"unstable = non-finite, or final |q̃| not below {UNSTABLE_FINAL_ATTITUDE}, or the last quarter's "
            f"peak |q̃| over {UNSTABLE_GROWTH}× the third quarter's")
    return {"claim": claim, "ref": ref, "status": _verdict(all(unstable)), "thesis": "stated",
            "detail": "; ".join(parts) + f". ({rule})"}


def claim_hinf_caught(data: dict) -> dict:
    claim, ref = f"the H∞ path is caught in < {CAUGHT_LIMIT_S:g} s (3.3.2)", "Section 3.3.2 (Table 3.3's flights)"
    if "3.3" not in data:
        return _na(claim, ref, ["Table 3.3 not in this report"], thesis="stated")
    runs = data.get("runs", {})
    ids = sorted({c["run"] for cells in data["3.3"].values() for c in cells.values()})
    missing = [f"{i}: {runs[i].get('reason', runs[i]['status'])}" for i in ids if runs[i]["status"] != OK]
    if missing:
        return _na(claim, ref, missing, thesis="stated")
    caught = {i: runs[i]["caught_s"] for i in ids}
    ok = all(v is not None and v < CAUGHT_LIMIT_S for v in caught.values())
    detail = "caught_s (first |p_d − p| < 0.05 m): " + ", ".join(
        f"{i} {'never' if v is None else f'{v:.2f} s'}" for i, v in caught.items())
    return {"claim": claim, "ref": ref, "status": _verdict(ok), "thesis": "stated", "detail": detail}


def claim_ibs_worse_than_hinf(data: dict) -> dict:
    claim, ref = "IBS errors are higher than H∞'s on the same paths (5.3.1.2 vs 3.3.2)", "Tables 5.2 vs 3.3"
    pairs = [("5.2", "IBS", "3.3", "H∞"), ("5.2", "IBS + d", "3.3", "H∞ + d")]
    missing = _missing(data, [(t, r) for a, ra, b, rb in pairs for t, r in ((a, ra), (b, rb))])
    if missing:
        return _na(claim, ref, missing)
    th_ok, *_ = _pairwise(data, pairs, "thesis", lambda a, b: a > b)
    ok, notes, wins, total = _pairwise(data, pairs, "tandem", lambda a, b: a > b)
    detail = (f"IBS whole-run RMSE above H∞'s in {wins} of {total} cells (rows IBS vs H∞ and IBS + d vs H∞ + d; "
              f"the ±15 % and ±30 % rows are different conditions)")
    if notes:
        detail += f". Not higher: {'; '.join(notes)}"
    return {"claim": claim, "ref": ref, "status": _verdict(ok), "thesis": _verdict(th_ok), "detail": detail}


def _path_scores(cells: dict, path: str, field: str) -> tuple[float, float] | None:
    pos = [cells[f"{path} {c}"][field] for c in ("x(m)", "y(m)", "z(m)")]
    q3 = cells[f"{path} q3"][field]
    if any(v is None for v in pos) or q3 is None:
        return None
    return sum(pos), q3


def claim_ilqr_beats_lqr(data: dict) -> dict:
    claim, ref = "iLQR beats LQR on every path (6.5.2)", "Table 6.2, Section 6.5.2"
    rows = ("iLQR(1)", "iLQR(5)", "LQR")
    missing = _missing(data, [("6.2", r) for r in rows])
    if missing:
        return _na(claim, ref, missing)
    t = data["6.2"]

    def judge(field):
        ok, parts = True, []
        for path in ("Path 1", "Path 2"):
            lqr = _path_scores(t["LQR"], path, field)
            for r in rows[:2]:
                s = _path_scores(t[r], path, field)
                win = s[0] < lqr[0] and s[1] < lqr[1]
                ok &= win
                parts.append(f"{path} {r} x+y+z {_g(s[0])} m, q3 {_g(s[1])} vs LQR {_g(lqr[0])} m, {_g(lqr[1])}"
                             f"{'' if win else ' (not better)'}")
        return ok, parts
    th_ok, _ = judge("thesis")
    ok, parts = judge("tandem")
    return {"claim": claim, "ref": ref, "status": _verdict(ok), "thesis": _verdict(th_ok),
            "detail": "beats = lower sum of the x, y, z RMSE and lower q3 RMSE on the path: " + "; ".join(parts)}


def claim_ilqr5_slightly_better(data: dict) -> dict:
    claim, ref = "iLQR(5) improves slightly on iLQR(1)", "Tables 6.1, 6.2, Section 6.5.2"
    pairs = [("6.1", "iLQR (5)", "iLQR (1)"), ("6.2", "iLQR(5)", "iLQR(1)")]
    missing = _missing(data, [(t, r) for t, a, b in pairs for r in (a, b)])
    if missing:
        return _na(claim, ref, missing)

    def gmean(field):
        logs, worse = [], []
        for tid, r5, r1 in pairs:
            for col, c5 in data[tid][r5].items():
                a, b = c5[field], data[tid][r1][col][field]
                if a is None or b is None or a <= 0 or b <= 0:
                    continue
                logs.append(math.log(a / b))
                if a > b:
                    worse.append(f"{tid} {col} {_g(a)} vs {_g(b)}")
        return (math.exp(sum(logs) / len(logs)) if logs else None), worse, len(logs)

    def holds(g):
        return g is not None and SLIGHT <= g < 1.0
    gt, _, _ = gmean("thesis")
    g, worse, n = gmean("tandem")
    detail = (f"geometric mean of iLQR(5)/iLQR(1) over {n} cells: {_g(g)} (thesis {_g(gt)}); slight improvement "
              f"= in [{SLIGHT}, 1)")
    if worse:
        detail += f". iLQR(5) worse in: {'; '.join(worse)}"
    return {"claim": claim, "ref": ref, "status": _verdict(holds(g)), "thesis": _verdict(holds(gt)),
            "detail": detail}


def _formation_entries(data: dict, family: str, field: str) -> tuple[dict, list[str]]:
    """{(path, row label): entry} of a family, and what is missing for `field`."""
    fam = FORMATION[family]
    form = data.get("formation", {})
    got, miss = {}, []
    for row in fam.rows:
        for path, scenario in row.scenarios:
            e = form.get(scenario, {}).get(formation_condition_key(row.condition, row.iterations))
            if e is None:
                miss.append(f"{scenario} not in this report")
            elif e["status"] != OK:
                miss.append(f"{e['run']}: {e['status']} — {(e.get('reason') or '')[:120]}")
            elif e.get(field) is None and field != "capture_time_s":
                miss.append(f"{e['run']}: no {field}")
            else:
                got[(path, row.label)] = e
    return got, sorted(set(miss))


def _claim_small_distance(data: dict, family: str, claim: str, ref: str) -> dict:
    field = "distance_max_error_after_capture_m"
    got, missing = _formation_entries(data, family, field)
    if missing:
        return _na(claim, ref, missing, thesis="stated")
    big = [f"{p} {r} {_g(e[field])} m" for (p, r), e in got.items() if not e[field] < FORMATION_SMALL_M]
    worst = max(got.items(), key=lambda kv: kv[1][field])
    detail = (f"small = max | ‖p_F − p_L‖ − d | after capture below {FORMATION_SMALL_M * 100:g} cm (the thesis' "
              f"experimental bound, 4.8) in every run; {len(got) - len(big)} of {len(got)} runs; largest "
              f"{worst[0][0]} {worst[0][1]} {_g(worst[1][field])} m")
    if big:
        detail += f". Not small: {'; '.join(big)}"
    return {"claim": claim, "ref": ref, "status": _verdict(not big), "thesis": "stated", "detail": detail}


def claim_formation_small_hinf_quat(data: dict) -> dict:
    return _claim_small_distance(data, "hinf-quat-formation",
                                 "the follower maintains the distance with small errors in all circumstances "
                                 "(H∞, 4.4)", "Section 4.4, Figures 4.2–4.10")


def claim_formation_small_hinf_euler(data: dict) -> dict:
    return _claim_small_distance(data, "hinf-euler-formation",
                                 "the follower maintains the distance with small errors in all circumstances "
                                 "(H∞ Euler, 4.7)", "Section 4.7, Figures 4.11–4.19")


def claim_ibs_formation_worse(data: dict) -> dict:
    claim, ref = ("IBS formation errors are higher than H∞'s (5.3.1.3)",
                  "Sections 5.3.1.3, 5.3.2.2 vs 4.4, 4.7 (Figures 5.20, 5.35 vs 4.8, 4.17)")
    field = "distance_rmse_after_capture_m"
    pairs = (("ibs-quat-formation", "hinf-quat-formation"), ("ibs-euler-formation", "hinf-euler-formation"))
    wins, total, notes, missing = 0, 0, [], []
    for ibs, hinf in pairs:
        a, ma = _formation_entries(data, ibs, field)
        b, mb = _formation_entries(data, hinf, field)
        missing += ma + mb
        rows_b = {r.condition: r.label for r in FORMATION[hinf].rows}
        for (path, label), ea in a.items():
            eb = b.get((path, rows_b.get(ea["condition"])))
            if eb is None:
                continue
            total += 1
            if ea[field] > eb[field]:
                wins += 1
            else:
                notes.append(f"{ibs} {path} {ea['condition']} {_g(ea[field])} vs {_g(eb[field])} m")
    if missing:
        return _na(claim, ref, missing, thesis="stated")
    detail = (f"higher = distance RMSE after capture of the IBS follower above the H∞ follower's on the same path "
              f"and condition: {wins} of {total} runs (quaternion and Euler)")
    if notes:
        detail += f". Not higher: {'; '.join(notes)}"
    return {"claim": claim, "ref": ref, "status": _verdict(total > 0 and wins == total), "thesis": "stated",
            "detail": detail}


def claim_ilqr_formation_better(data: dict) -> dict:
    claim, ref = "iLQR maintains the distance better and faster than LQR (6.5.3)", "Section 6.5.3, Figure 6.14"
    field = "distance_rmse_after_capture_m"
    got, missing = _formation_entries(data, "ilqr-lqr-formation", field)
    if missing:
        return _na(claim, ref, missing, thesis="stated")

    def cap(e):
        v = e["capture_time_s"]
        return math.inf if v is None else v
    ok, parts = True, []
    for path in FORMATION["ilqr-lqr-formation"].paths:
        lqr = got[(path, "LQR")]
        for r in ("iLQR(1)", "iLQR(5)"):
            e = got[(path, r)]
            better, faster = e[field] < lqr[field], cap(e) <= cap(lqr)
            ok &= better and faster
            parts.append(f"{path} {r} {_g(e[field])} m, captured {_g(e['capture_time_s'])} s vs LQR "
                         f"{_g(lqr[field])} m, {_g(lqr['capture_time_s'])} s"
                         + ("" if better else " (not better)") + ("" if faster else " (not faster)"))
    return {"claim": claim, "ref": ref, "status": _verdict(ok), "thesis": "stated",
            "detail": "better = lower distance RMSE after capture; faster = capture time (first ‖p_Fd − p_F‖ "
                      "< 0.05 m) no later, never = ∞: " + "; ".join(parts)}


CLAIMS = (claim_hinf_beats_pd2, claim_pd2_unstable, claim_hinf_caught, claim_ibs_worse_than_hinf,
          claim_ilqr_beats_lqr, claim_ilqr5_slightly_better, claim_formation_small_hinf_quat,
          claim_formation_small_hinf_euler, claim_ibs_formation_worse, claim_ilqr_formation_better)


def evaluate_claims(data: dict) -> list[dict]:
    return [f(data) for f in CLAIMS]


# ---------------------------------------------------------------- figures and report

def figure_groups(table_ids: list[str], specs: dict[str, TableSpec] = TABLES) -> list[dict]:
    """One figure per scenario slot, all the rows' conditions in it; iLQR and LQR share theirs."""
    groups: dict[str, dict] = {}
    for tid in table_ids:
        spec = specs[tid]
        paths = sorted({c.path for c in spec.columns}, key=lambda p: p or "")
        for path in paths:
            runs = [(row.label, RunKey(row.scenario_for(path), row.condition, row.iterations)) for row in spec.rows]
            names = list(dict.fromkeys(k.scenario for _, k in runs))
            name = "+".join(names)
            g = groups.setdefault(name, {"name": name, "kind": spec.kind, "runs": [], "tables": []})
            g["tables"].append(tid)
            for label, key in runs:
                if key.id not in [k.id for _, k in g["runs"]]:
                    g["runs"].append((label, key))
    if "5.1" in table_ids:
        groups["pd2-quat-attitude-disturbed"] = {
            "name": "pd2-quat-attitude-disturbed", "kind": "attitude", "tables": ["5.1"],
            "runs": [(f"PD² + {c}", RunKey(s, c)) for s, c in PD2_DISTURBED]}
    return list(groups.values())


def _num(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def _thesis_num(v) -> str:
    return "(blank)" if v is None else f"{v:g}"


def _cell_md(c: dict) -> str:
    if c["status"] != OK:
        return "failed" if c["status"] == FAILED else "n/a"
    r = c["ratio"]
    flag = " ⚠" if r is not None and not BAND[0] <= r <= BAND[1] else ""
    return (f"{_thesis_num(c['thesis'])} · **{_num(c['tandem'])}** · "
            f"{'—' if r is None else f'×{r:.2f}'}{flag} · {_num(c['tandem_after_capture'])}")


def _row_source(spec: TableSpec, row, data_row: dict) -> str:
    names = ", ".join(dict.fromkeys(s for _, s in row.scenarios))
    it = f", iterations={row.iterations}" if row.iterations is not None else ""
    text = f"`{names}` / `{row.condition}`{it}"
    bad = {c["run"]: c for c in data_row.values() if c["status"] != OK}
    for rid, c in bad.items():
        text += f"; {rid}: {c['status']} — {c['reason'][:160]}".replace("|", "\\|")
    return text


FORMATION_CHAPTER_TITLES = {"4": "Chapter 4: H∞ team formation (Sections 4.4, 4.7)",
                            "5": "Chapter 5: IBS team formation (Sections 5.3.1.3, 5.3.2.2)",
                            "6": "Chapter 6: iLQR and LQR team formation (Section 6.5.3)"}


def formation_figure_groups(scenarios: list[str], families: dict[str, FormationFamily] = FORMATION) -> list[dict]:
    """Per family: a 3-D team figure per path slot (all rows in it; iLQR and LQR share theirs) and one
    distance figure with a panel per path."""
    groups = []
    for fam in families.values():
        panels = []
        for path in fam.paths:
            runs = [(row.label, RunKey(row.scenario_for(path), row.condition, row.iterations))
                    for row in fam.rows if row.scenario_for(path) in scenarios]
            if not runs:
                continue
            name = "+".join(dict.fromkeys(k.scenario for _, k in runs))
            groups.append({"kind": "team", "name": name, "family": fam.id, "path": path, "runs": runs})
            panels.append((path, runs))
        if panels:
            groups.append({"kind": "distance", "name": f"{fam.id}-distance", "family": fam.id, "panels": panels})
    return groups


def _write_formation_figures(out: Path, scenarios: list[str], outcomes: dict[str, dict]) -> list[dict]:
    from sim_vehicle.experiments.report_plots import write_distance_figure, write_team_figure
    figures = []
    for g in formation_figure_groups(scenarios):
        fn = f"{g['name']}.png"
        try:
            if g["kind"] == "team":
                series = [(label, outcomes[k.id]["series"]["leader"], outcomes[k.id]["series"]["follower"])
                          for label, k in g["runs"] if outcomes[k.id]["status"] == OK]
                if not series:
                    continue
                write_team_figure(out / fn, f"{g['name']} ({g['path']})", series)
            else:
                panels = []
                for path, runs in g["panels"]:
                    ok = [(label, outcomes[k.id]) for label, k in runs if outcomes[k.id]["status"] == OK]
                    if ok:
                        panels.append((path, ok[0][1]["summary"]["distance_m"],
                                       [(label, o["series"]["t_s"], o["series"]["distance_m"]) for label, o in ok]))
                if not panels:
                    continue
                write_distance_figure(out / fn, FORMATION[g["family"]].title, panels)
        except Exception as exc:  # noqa: BLE001 - a figure must not cost the report
            print(f"sim_vehicle reproduce: figure {fn} failed: {exc}", file=sys.stderr)
            continue
        figures.append({"name": g["name"], "file": fn, "tables": [], "family": g["family"], "kind": g["kind"]})
    return figures


def _formation_md(data: dict, scenarios: list[str], figures: list[dict]) -> list[str]:
    form = data.get("formation", {})
    L: list[str] = []
    chapters = [c for c in FORMATION_CHAPTER_TITLES
                if any(s in scenarios for f in FORMATION.values() if f.chapter == c for s in f.scenario_names)]
    for ch in chapters:
        L += [f"## {FORMATION_CHAPTER_TITLES[ch]}", "",
              "The thesis prints no formation table, only figures and qualitative claims (tested under *The "
              "thesis' rankings and claims* below). Per run, from the truth of both vehicles, over t ≥ capture_s "
              "(5 s): the follower's distance error | ‖p_F − p_L‖ − d | (RMSE and maximum), its position error "
              "‖p_Fd − p_F‖ (RMSE; p_Fd from the leader's true state through the geometry), its capture time "
              "(first ‖p_Fd − p_F‖ < 0.05 m, s from its start), the leader timeouts its tracker counted, and the "
              "leader's own position RMSE against its path (√(x² + y² + z²) of the per-axis RMSE). All in m.", ""]
        for fam in FORMATION.values():
            if fam.chapter != ch or not any(s in scenarios for s in fam.scenario_names):
                continue
            L += [f"### Section {fam.section}: {fam.title} ({fam.figures})", "",
                  "| path | run | distance RMSE | distance max | position RMSE | capture s | leader timeouts | "
                  "leader position RMSE | flown as |", "|---|---|---|---|---|---|---|---|---|"]
            for path in fam.paths:
                for row in fam.rows:
                    sc = row.scenario_for(path)
                    if sc not in scenarios:
                        continue
                    e = form[sc][formation_condition_key(row.condition, row.iterations)]
                    it = f", iterations={row.iterations}" if row.iterations is not None else ""
                    src = f"`{sc}` / `{row.condition}`{it}"
                    if e["status"] != OK:
                        src += f"; {e['status']} — {(e.get('reason') or '')[:160]}".replace("|", "\\|")
                        cells = ["failed" if e["status"] == FAILED else "n/a"] * 6
                    else:
                        lt = e["leader_timeouts"]
                        cells = [_num(e["distance_rmse_after_capture_m"]), _num(e["distance_max_error_after_capture_m"]),
                                 _num(e["position_rmse_after_capture_m"]),
                                 "never" if e["capture_time_s"] is None else f"{e['capture_time_s']:.2f}",
                                 "—" if lt is None else str(lt), _num(e["leader_position_rmse_after_capture_m"])]
                    L.append("| " + " | ".join([path, row.label] + cells + [src]) + " |")
            mine = [f for f in figures if f.get("family") == fam.id]
            L.append("")
            if mine:
                L += ["Figures: " + ", ".join(f"[{f['name']}]({f['file']})" for f in mine), ""]
        if ch == "4":
            L += ["Section 4.8 (experiments, Figures 4.20–4.23: square, helical and eight-shaped team flights, "
                  "\"less than 5 centimetres\"): not flown by this report (no family in thesis_tables.FORMATION for them yet).", ""]
    return L


def write_report(out_dir: Path, table_ids: list[str], data: dict, claims: list[dict], figures: list[dict],
                 command: str, wall_s: float, jobs: int, specs: dict[str, TableSpec] = TABLES,
                 formation: list[str] | None = None) -> Path:
    runs = data["runs"]
    n_ok = sum(r["status"] == OK for r in runs.values())
    n_failed = sum(r["status"] == FAILED for r in runs.values())
    n_missing = sum(r["status"] == MISSING for r in runs.values())
    L = ["# Tandem vs. the thesis: the tables reproduced",
         "",
         f"Generated {datetime.datetime.now().isoformat(timespec='seconds')} by `{command}`: "
         f"{len(runs)} flights ({n_ok} flown, {n_failed} failed, {n_missing} not available) in "
         f"{wall_s:.1f} s of wall time with {jobs} worker process(es). Tables: {', '.join(table_ids) or 'none'}."
         + (f" Formation scenarios: {', '.join(formation)}." if formation else ""),
         "",
         "## How to read it",
         "",
         "* Each cell: **thesis · Tandem · ×ratio · after capture** — the thesis' printed value (*(blank)* where "
         "it prints none), Tandem's figure over the whole flight (as the thesis' tables), the ratio Tandem/thesis "
         f"(⚠ outside [{BAND[0]}, {BAND[1]}]; — where the thesis prints 0 or nothing), and Tandem's figure over "
         "t ≥ capture_s only (the scenario's capture time: 3 s for paths, 2 s for H∞ attitude), i.e. without "
         "the initial capture transient.",
         "* Table 3.4 (maximum error): the thesis does not say whether its maximum includes the initial capture "
         "transient. *Tandem* is the maximum |error| over the whole flight (from the flight record), *after "
         "capture* the maximum over t ≥ capture_s.",
         "* Path scenarios measure the attitude error against the path's heading-only attitude, so only q3 "
         "(quaternion) or ψ (Euler, converted to degrees for ψ(deg.)) is comparable (docs/results.md). Attitude "
         "scenarios do not control position.",
         "* `n/a`: the scenario does not exist (yet); `failed`: it exists but did not fly — the row's "
         "*flown as* column gives the reason.",
         "* Labels as printed in the thesis with the LaTeX removed ($H_{\\infty}$ → H∞, $PD^2$ → PD², "
         "$+\\mathbf{d}$ → + d, $\\mathbf{d}_1$ → d1, $q_3$ → q3, $\\psi(deg.)$ → ψ(deg.), a LaTeX minus → −):",
         ""]
    for tid in table_ids:
        spec = specs[tid]
        L.append(f"  * {tid}: rows {', '.join(r.label for r in spec.rows)}; "
                 f"columns {', '.join(c.label for c in spec.columns)}")
    L.append("")
    L.append("The same numbers are machine-readable with `--json FILE`: "
             "`data[table][row][column] = {thesis, tandem, ratio, tandem_after_capture, ratio_after_capture, "
             "scenario, condition, iterations, run, status}`, plus `runs`, `claims`, `flagged` and `meta`; "
             "the formation runs under `formation[scenario][condition]` (condition `nominal/iterations=N` for "
             "iLQR) = {distance_rmse_after_capture_m, distance_max_error_after_capture_m, "
             "position_rmse_after_capture_m, capture_time_s, leader_timeouts, min_distance_to_leader_m, "
             "leader_position_rmse_after_capture_m, ...}.")
    L.append("")

    for tid in table_ids:
        spec = specs[tid]
        L += [f"## Table {tid}: {spec.title}", ""]
        head = "RMSE" if spec.metric == "rmse" else "Max. Error"
        L.append("| " + " | ".join([head] + [c.label for c in spec.columns] + ["flown as"]) + " |")
        L.append("|" + "---|" * (len(spec.columns) + 2))
        for row in spec.rows:
            cells = data[tid][row.label]
            L.append("| " + " | ".join([row.label] + [_cell_md(cells[c.label]) for c in spec.columns]
                                        + [_row_source(spec, row, cells)]) + " |")
        mine = [f for f in figures if tid in f["tables"]]
        L.append("")
        if mine:
            L.append("Figures: " + ", ".join(f"[{f['name']}]({f['file']})" for f in mine))
            L.append("")
    if formation:
        L += _formation_md(data, formation, figures)
    flagged, zeros = data["flagged"], data["zero_thesis"]
    L += ["## Where Tandem does not reproduce the thesis", "",
          f"### Cells with Tandem/thesis outside [{BAND[0]}, {BAND[1]}]", ""]
    compared = sum(1 for t in table_ids for cells in data[t].values() for c in cells.values()
                   if c["ratio"] is not None)
    L.append(f"{len(flagged)} of {compared} cells with a ratio. The after-capture ratio tells whether the "
             f"difference is the initial capture transient (in band after capture) or the tracking itself.")
    L.append("")
    if flagged:
        L.append("| table | row | column | thesis | Tandem | ratio | after capture | ratio after capture | flight |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for c in flagged:
            rc = c["ratio_after_capture"]
            L.append(f"| {c['table']} | {c['row']} | {c['column']} | {_thesis_num(c['thesis'])} | {_num(c['tandem'])} "
                     f"| ×{c['ratio']:.2f} | {_num(c['tandem_after_capture'])} | "
                     f"{'—' if rc is None else f'×{rc:.2f}'} | `{c['run']}` |")
        L.append("")
    if zeros:
        L.append("Cells the thesis prints as 0 (no ratio): " + "; ".join(
            f"{c['table']} {c['row']} {c['column']}: Tandem {_num(c['tandem'])}" for c in zeros) + ".")
        L.append("")
    L += ["### The thesis' rankings and claims", "",
          "Computed from the Tandem numbers above; *in the thesis' numbers* applies the same test to the printed "
          "values (\"stated\": a statement of the text with no numbers to test).", "",
          "| claim | Tandem | in the thesis' numbers | numbers |", "|---|---|---|---|"]
    for c in claims:
        detail = c["detail"].replace("|", "\\|")          # |q̃| inside a markdown table cell
        L.append(f"| {c['claim']} ({c['ref']}) | **{c['status']}** | {c['thesis'] or '—'} | {detail} |")
    L.append("")
    for f in figures:
        if f["name"] == "pd2-quat-attitude-disturbed":
            L += [f"PD² under d1 and d2: [{f['name']}]({f['file']}).", ""]
    bad = {rid: r for rid, r in runs.items() if r["status"] != OK}
    L += ["### Flights that failed or are not available", ""]
    if bad:
        for rid, r in bad.items():
            L.append(f"* `{rid}`: {r['status']} — {r['reason']}")
    else:
        L.append("None.")
    L += ["", "## The flights", "", "| flight | status | caught_s | flight s | wall s |", "|---|---|---|---|---|"]
    for rid, r in runs.items():
        L.append(f"| `{rid}` | {r['status']} | {_num(r.get('caught_s'))} | {_num(r.get('duration_s'))} | "
                 f"{_num(r.get('wall_s'))} |")
    L += ["", "## How to rerun", "", "```", command, "```", "",
          "Every flight is deterministic for its scenario's seed; `--jobs N` sets the worker processes "
          "(default: one per CPU), `--table T` (repeatable) or `--chapter 3|4|5|6` restricts the tables, "
          "`--scenario NAME` (repeatable) the formation scenarios (either alone: only what it names).", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(L))
    return path


def _clean(obj):
    """JSON without NaN/inf (not JSON), tuples as lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def reproduce(table_ids: list[str], out_dir: str | Path, json_path: str | Path | None = None, jobs: int = 1,
              progress: bool = False, command: str = "sim_vehicle reproduce",
              specs: dict[str, TableSpec] = TABLES, formation: list[str] | None = None,
              scheduler: str | None = None) -> dict:
    """Fly, compare, plot and write DIR/report.md (and the JSON); returns the JSON's data.
    `formation`: the formation scenarios to fly as teams too (select_formation), none by default."""
    wall0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    formation = list(formation or [])
    runs = plan_runs(table_ids, specs)
    runs += [k for k in plan_formation_runs(formation) if k.id not in {r.id for r in runs}]
    outcomes = fly_all(runs, jobs=jobs, progress=progress, scheduler=scheduler)
    data = build_tables(table_ids, outcomes, specs)
    data["runs"] = runs_json(outcomes)
    if formation:
        data["formation"] = build_formation(formation, outcomes)

    from sim_vehicle.experiments.report_plots import write_group_figure
    figures: list[dict] = []
    for g in figure_groups(table_ids, specs):
        series = [(label, outcomes[k.id]["record"]) for label, k in g["runs"]
                  if outcomes[k.id]["status"] == OK]
        if not series:
            continue
        fn = f"{g['name']}.png"
        try:
            write_group_figure(out / fn, g["name"], g["kind"], series)
        except Exception as exc:  # noqa: BLE001 - a figure must not cost the report
            print(f"sim_vehicle reproduce: figure {fn} failed: {exc}", file=sys.stderr)
            continue
        figures.append({"name": g["name"], "file": fn, "tables": g["tables"]})
    if formation:
        figures += _write_formation_figures(out, formation, outcomes)

    data["flagged"], data["zero_thesis"] = flagged_cells(data)
    claims = evaluate_claims(data)
    data["claims"] = claims
    wall = time.perf_counter() - wall0
    data["meta"] = {"command": command, "tables": table_ids, "formation": formation, "wall_s": wall, "jobs": jobs, "band": list(BAND),
                    "generated": datetime.datetime.now().isoformat(timespec="seconds"),
                    "figures": [f["file"] for f in figures],
                    "tandem": "whole-run RMSE (Table 3.4: whole-run max |error| from the record)",
                    "tandem_after_capture": "the same over t >= the scenario's capture_s",
                    "units": "as printed: m, quaternion components, ψ in degrees",
                    "formation_small_m": FORMATION_SMALL_M}
    write_report(out, table_ids, data, claims, figures, command, wall, jobs, specs, formation)
    if json_path:
        jp = Path(json_path)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps(_clean(data), indent=1, ensure_ascii=False))
    return data


def default_jobs() -> int:
    return os.cpu_count() or 1

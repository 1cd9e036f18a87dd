"""Robustness campaigns: thousands of in-process flights from one TOML file, fanned out on Dask.

    sim_vehicle sweep CAMPAIGN.toml --out DIR [--scheduler tcp://HOST:PORT | --workers N] [--resume]

1. **Campaign file** (schema: configs/campaigns/README.md) → `load_campaign`, which refuses
   bad input with file, key and reason (ConfigError) before any flight: unknown factors,
   values out of range, unknown scenarios, conditions, controllers or gain tables.
2. **Design** → `expand`: `grid` is the full product of the factors' lists; `sobol` / `lhs`
   draw `samples` points of the range factors (`{min, max}`) with scipy.stats.qmc, seeded
   by the campaign's seed, crossed with the product of the list factors. Each design row
   has an index (`row`), its factor values and its flight seed, derived from the campaign
   seed and the row's `seed` factor (its replicate; 0 without one) — so the rows of one
   replicate share their noise (common random numbers) and differ only by the factors.
3. **Fan-out** → `fanout.fan_out`: Dask distributed (a LocalCluster of N single-threaded
   worker processes, or the cluster at `--scheduler`); one task per flight (up to 8 per task
   when there are many, fewer towards the end so that the workers finish together), at most
   a window of them submitted at a time, so a 100,000-flight campaign is never all in the
   client's memory. A worker that dies takes its running flight with it and the scheduler
   reruns it elsewhere; rows are keyed by `row`, so the writer keeps each exactly once.
   `workers=1` without a scheduler flies in the client's own process (no cluster).
4. **Flight** → `fly_row` (on the worker): the same in-process flight `sim_vehicle fly`
   makes (flights/runner.py, flights/team.py) of `variants.apply_factors(scenario, ...)`,
   its results JSON flattened with dots, and a status: ok | failed (the success test) |
   diverged | error (it raised) | timeout (over the per-flight wall-clock limit). Never raises.
5. **Rows** → `RowWriter`: DIR/results.parquet is a parquet dataset directory, one
   `part-NNNNNN.parquet` per batch, each written to a temporary name, fsynced and renamed,
   so a killed client loses at most the batch it held. `--resume` reads the rows already
   there and flies only the others. `read_results(DIR)` is the deduplicated table.
6. **Report** → campaign_report.write_report: DIR/report.md with success maps, RMSE
   distributions, the worst flights and every failing row's `sim_vehicle fly …` command.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

from onboard.config import ConfigError, ConfigReader, load_toml
from sim_vehicle.experiments.fanout import FLIGHT_MODULES, fan_out, prestart_workers, starts_local_cluster
from sim_vehicle.experiments.variants import (FORMATION_FIELDS, LINK_FIELDS, TORQUE_CHOICES, VariantError,
                                              apply_factors, fly_arguments)

DESIGNS = ("grid", "sobol", "lhs")
STATUSES = ("ok", "failed", "diverged", "error", "timeout")


@dataclasses.dataclass(frozen=True)
class FactorSpec:
    kind: str                          # "str", "int" or "float"
    lo: float | None = None
    hi: float | None = None
    strict_lo: bool = False
    choices: tuple[str, ...] = ()
    doc: str = ""


# The factors a campaign may sweep, their types and ranges (README table; variants.py says
# where each one lives in the scenario).
FACTORS: dict[str, FactorSpec] = {
    "scenario": FactorSpec("str", doc="a scenario name (sim_vehicle list) or a scenario TOML file"),
    "condition": FactorSpec("str", doc="a condition of the scenario (nominal, d1, disturbed, plus30, ...)"),
    "controller": FactorSpec("str", doc="the law of every vehicle that flies the scenario's own"),
    "gains": FactorSpec("str", doc="its gain table"),
    "iterations": FactorSpec("int", 1, 50, doc="iLQR iterations per control step"),
    "seed": FactorSpec("int", 0, 2**31 - 1, doc="the replicate: flights with the same seed share their noise"),
    "duration_s": FactorSpec("float", 0.0, 3600.0, strict_lo=True, doc="flight length (s), > capture_s"),
    "mass_factor": FactorSpec("float", 0.0, 10.0, strict_lo=True, doc="x the condition's plant mass"),
    "inertia_factor": FactorSpec("float", 0.0, 10.0, strict_lo=True, doc="x the condition's plant inertia"),
    "push_n": FactorSpec("float", 0.0, 100.0, doc="force pulses as in `disturbed`, N each"),
    "torque_disturbance": FactorSpec("str", choices=TORQUE_CHOICES, doc="none, d1 (3.27), d2 (3.28)"),
    "mocap_noise_m": FactorSpec("float", 0.0, 1.0, doc="Vicon position noise (m, 1 sigma)"),
    "link_loss": FactorSpec("float", 0.0, 1.0, doc="team links: long-run datagram loss"),
    "link_delay_ms": FactorSpec("float", 0.0, 10000.0, doc="team links: one-way delay (ms)"),
    "link_jitter_ms": FactorSpec("float", 0.0, 10000.0, doc="team links: delay jitter (ms)"),
    "link_burst_s": FactorSpec("float", 0.0, 600.0, doc="team links: mean loss burst (s); 0 = i.i.d."),
    "d_m": FactorSpec("float", 0.0, 100.0, doc="formation distance d (m)"),
    "rho_deg": FactorSpec("float", -90.0, 90.0, doc="formation incidence rho (deg)"),
    "sigma_deg": FactorSpec("float", -180.0, 180.0, doc="formation bearing sigma (deg)"),
}
FACTOR_ORDER = tuple(FACTORS)
# success = {...}: per vehicle, after capture; "≤" except min_separation_m (≥).
SUCCESS_KEYS = {
    "rmse_after_capture_m": "every vehicle's x, y and z RMSE after capture <= this (m)",
    "max_abs_error_after_capture_m": "every vehicle's x, y and z max |error| after capture <= this (m)",
    "distance_rmse_after_capture_m": "every follower's distance-error RMSE after capture <= this (m)",
    "distance_max_error_after_capture_m": "every follower's max distance error after capture <= this (m)",
    "min_separation_m": "every follower's smallest distance to any other vehicle >= this (m)",
    "caught_s": "every vehicle caught its reference within this (s)",
}
# the results column each success test reads (classify's derived columns; caught_s is per
# vehicle), and the tests a flight passes at or above the limit rather than at or below
SUCCESS_COLUMNS = {"rmse_after_capture_m": "worst_rmse_after_capture_m",
                   "max_abs_error_after_capture_m": "worst_max_error_after_capture_m",
                   "distance_rmse_after_capture_m": "worst_distance_rmse_after_capture_m",
                   "distance_max_error_after_capture_m": "worst_distance_max_error_after_capture_m",
                   "min_separation_m": "min_separation_m"}
AT_LEAST = ("min_separation_m",)


@dataclasses.dataclass(frozen=True)
class Campaign:
    name: str
    file: str
    design: str
    samples: int
    seed: int
    success: dict
    factors: dict                       # name -> list of values, or (lo, hi) for a range
    timeout_s: float
    diverged_m: float
    batch_rows: int
    description: str = ""

    @property
    def swept(self) -> list[str]:
        return [k for k in FACTOR_ORDER if k in self.factors]


@dataclasses.dataclass
class SweepSummary:
    out: Path
    total: int
    flown: int
    skipped: int
    counts: dict
    wall_s: float
    peak_rss_mb: float
    interrupted: bool = False


# ---------------------------------------------------------------- the campaign file

def _value(cfg: ConfigReader, name: str, spec: FactorSpec, v, where: str):
    key = f"{name}{where}"
    if spec.kind == "str":
        if not isinstance(v, str) or not v:
            raise cfg.error(key, f"must be a non-empty string (got {v!r})")
        if spec.choices and v not in spec.choices:
            raise cfg.error(key, f"must be one of {', '.join(spec.choices)} (got {v!r})")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise cfg.error(key, f"must be a number (got {v!r})")
    if spec.kind == "int" and not (isinstance(v, int) or float(v).is_integer()):
        raise cfg.error(key, f"must be a whole number (got {v!r})")
    if not math.isfinite(v):
        raise cfg.error(key, f"must be finite (got {v})")
    if spec.lo is not None and (v <= spec.lo if spec.strict_lo else v < spec.lo):
        raise cfg.error(key, f"must be {'>' if spec.strict_lo else '>='} {spec.lo:g} (got {v:g})")
    if spec.hi is not None and v > spec.hi:
        raise cfg.error(key, f"must be <= {spec.hi:g} (got {v:g})")
    return int(v) if spec.kind == "int" else float(v)


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file: raises ConfigError(file, key, reason), flies nothing."""
    path = Path(path)
    cfg = ConfigReader(load_toml(path), path)
    c = cfg.table("campaign")
    name = c.string("name", path.stem)
    design = c.string("design", "grid", choices=list(DESIGNS))
    samples = c.integer("samples", 64, min=1, max=10_000_000)
    seed = c.integer("seed", 1, min=0)
    timeout_s = c.number("timeout_s", 600.0, min=0.0, strict_min=True)
    diverged_m = c.number("diverged_m", 2.0, min=0.0, strict_min=True)
    batch_rows = c.integer("batch_rows", 32, min=1, max=100_000)
    description = c.string("description", "")
    s = c.table("success", required=False)
    success = {}
    for k in list(s.data):
        if k not in SUCCESS_KEYS:
            raise s.error(k, f"unknown success test (known: {', '.join(SUCCESS_KEYS)})")
        success[k] = s.number(k, min=0.0)
    s.reject_unknown()
    c.reject_unknown()

    fcfg = cfg.table("factors")
    factors: dict = {}
    for fname in list(fcfg.data):
        if fname not in FACTORS:
            raise fcfg.error(fname, f"unknown factor (known: {', '.join(FACTOR_ORDER)})")
        spec = FACTORS[fname]
        raw = fcfg.raw(fname)
        if isinstance(raw, dict):
            if spec.kind != "float":
                raise fcfg.error(fname, "a range {min, max} is for number factors; give a list")
            r = fcfg.table(fname)
            lo = _value(r, "min", spec, r.raw("min"), "")
            hi = _value(r, "max", spec, r.raw("max"), "")
            if not hi > lo:
                raise r.error("max", f"must be greater than min ({lo:g}), got {hi:g}")
            r.reject_unknown()
            if design == "grid":
                raise fcfg.error(fname, "a range is sampled: set [campaign] design = \"sobol\" or \"lhs\", "
                                        "or give a list of values for the grid")
            factors[fname] = (lo, hi)
        else:
            values = raw if isinstance(raw, list) else [raw]
            if not values:
                raise fcfg.error(fname, "an empty list: give at least one value")
            vals = [_value(fcfg, fname, spec, v, f"[{i}]" if isinstance(raw, list) else "")
                    for i, v in enumerate(values)]
            if len(set(vals)) != len(vals):
                raise fcfg.error(fname, f"a value appears twice in {vals!r}")
            factors[fname] = vals
    fcfg.reject_unknown()
    cfg.reject_unknown()
    if "scenario" not in factors:
        raise fcfg.error("scenario", "required: the scenario(s) to fly")
    if design != "grid" and not any(isinstance(v, tuple) for v in factors.values()):
        raise c.error("design", f"{design!r} samples the range factors ({{min, max}}) and there are none")
    camp = Campaign(name=name, file=str(path), design=design, samples=samples, seed=seed, success=success,
                    factors=factors, timeout_s=timeout_s, diverged_m=diverged_m, batch_rows=batch_rows,
                    description=description)
    _check_flights(camp, fcfg)
    return camp


@functools.lru_cache(maxsize=128)
def _scenario(name: str):
    from sim_vehicle.experiments.scenario import load_scenario
    return load_scenario(name)


def _check_flights(camp: Campaign, fcfg: ConfigReader) -> None:
    """Every scenario loads, every condition exists in it, and every combination of the
    string factors with each scenario builds (controller, gains, iterations, formation-only
    factors): refused here, before any flight."""
    scenarios = camp.factors["scenario"]
    for i, name in enumerate(scenarios):
        try:
            _scenario(name)
        except ConfigError as exc:
            raise fcfg.error(f"scenario[{i}]", f"{name!r}: {exc.reason} ({exc.file}{': ' + exc.key if exc.key else ''})") from None
    discrete = [k for k in ("condition", "controller", "gains", "iterations", "duration_s")
                if k in camp.factors]
    probe = {k: camp.factors[k][0] for k in list(LINK_FIELDS) + list(FORMATION_FIELDS) if k in camp.factors}
    for name in scenarios:
        sc = _scenario(name)
        for combo in itertools.product(*(camp.factors[k] for k in discrete)):
            f = dict(zip(discrete, combo))
            cond = f.pop("condition", "nominal")
            if cond not in sc.conditions:
                raise fcfg.error("condition", f"scenario {name!r} has no condition {cond!r} "
                                              f"(available: {', '.join(sorted(sc.conditions))})")
            try:
                apply_factors(sc, cond, {**f, **{k: (v[0] if isinstance(v, tuple) else v) for k, v in probe.items()}})
            except VariantError as exc:
                raise fcfg.error(exc.factor, f"scenario {name!r}: {exc.reason}") from None


# ---------------------------------------------------------------- the design

def flight_seed(campaign_seed: int, replicate: int) -> int:
    """The flight's seed (its noise) from the campaign's seed and the row's replicate."""
    import numpy as np
    return int(np.random.SeedSequence([campaign_seed, replicate]).generate_state(1)[0] & 0x7FFFFFFF)


def fly_command(factors: dict, seed: int) -> str:
    """The `sim_vehicle fly` command that re-flies this row exactly."""
    words = ["sim_vehicle", "fly", factors["scenario"], "--condition", factors.get("condition", "nominal"),
             "--seed", str(seed)]
    words += fly_arguments({k: v for k, v in factors.items() if k not in ("scenario", "condition", "seed")})
    return shlex.join(words + ["--json", "-"])


def expand(camp: Campaign) -> list[dict]:
    """The design: one dict per flight, {row, factors, flight_seed, command}, in a fixed order."""
    lists = [k for k in camp.swept if isinstance(camp.factors[k], list)]
    ranges = [k for k in camp.swept if isinstance(camp.factors[k], tuple)]
    points: list[dict] = [{}]
    if ranges:
        from scipy.stats import qmc
        import warnings
        d = len(ranges)
        sampler = (qmc.Sobol(d, scramble=True, seed=camp.seed) if camp.design == "sobol"
                   else qmc.LatinHypercube(d, seed=camp.seed))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # Sobol' balance wants 2^m points; any n is allowed
            u = sampler.random(camp.samples)
        lo = [camp.factors[k][0] for k in ranges]
        hi = [camp.factors[k][1] for k in ranges]
        x = qmc.scale(u, lo, hi)
        points = [{k: float(x[i, j]) for j, k in enumerate(ranges)} for i in range(len(x))]
    rows = []
    for combo in itertools.product(*(camp.factors[k] for k in lists)):
        base = dict(zip(lists, combo))
        for p in points:
            f = {k: ({**base, **p})[k] for k in camp.swept}
            f.setdefault("condition", "nominal")
            seed = flight_seed(camp.seed, int(f.get("seed", 0)))
            rows.append({"row": len(rows), "factors": f, "flight_seed": seed, "command": fly_command(f, seed)})
    return rows


def design_digest(rows: list[dict]) -> str:
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()[:16]


# ---------------------------------------------------------------- one flight (worker side)

class FlightTimeout(Exception):
    """The flight ran longer than the campaign's timeout_s of wall time."""


def flatten(obj, prefix: str = "") -> dict:
    """Every number of a results JSON, keyed with dots; lists by index; strings left out."""
    out = {}
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, list):
        items = ((str(i), v) for i, v in enumerate(obj))
    else:
        return out
    for k, v in items:
        key = f"{prefix}{k}"
        if isinstance(v, (dict, list)):
            out.update(flatten(v, key + "."))
        elif isinstance(v, bool):
            out[key] = float(v)
        elif isinstance(v, (int, float)):
            out[key] = float(v)
        elif v is None:
            out[key] = None
    return out


# Whole-flight numbers of the results JSON that measure the machine, not the flight: the
# row's own wall_s replaces them.
MACHINE_KEYS = ("wall_s", "realtime_factor")


def _worst(data: dict, group: str, axes=("x_m", "y_m", "z_m")) -> float:
    vals = [v[group][a] for v in data["vehicles"].values() for a in axes]
    return max((float("nan") if x is None else x) for x in vals) if vals else float("nan")


def classify(data: dict, success: dict, diverged_m: float) -> tuple[str, str, dict]:
    """(status, reason, derived columns) of a flown results JSON."""
    worst_rmse = _worst(data, "rmse_after_capture")
    worst_max = _worst(data, "max_abs_error_after_capture")
    followers = [v["formation"] for v in data["vehicles"].values() if "formation" in v]
    col = SUCCESS_COLUMNS
    derived = {col["rmse_after_capture_m"]: worst_rmse, col["max_abs_error_after_capture_m"]: worst_max}
    if followers:
        for k in ("distance_rmse_after_capture_m", "distance_max_error_after_capture_m"):
            derived[col[k]] = max(f[k] for f in followers)
        derived[col["min_separation_m"]] = min(f["min_separation_m"] for f in followers)
    if not (math.isfinite(worst_max) and math.isfinite(worst_rmse)) or worst_max > diverged_m:
        return "diverged", f"max |position error| after capture {worst_max:.3g} m > diverged_m {diverged_m:g} m", derived
    why = []
    for k, lim in success.items():
        if k == "rmse_after_capture_m" and not worst_rmse <= lim:
            why.append(f"position RMSE after capture {worst_rmse:.4g} m > {lim:g}")
        elif k == "max_abs_error_after_capture_m" and not worst_max <= lim:
            why.append(f"max |position error| after capture {worst_max:.4g} m > {lim:g}")
        elif k in ("distance_rmse_after_capture_m", "distance_max_error_after_capture_m") and followers:
            v = derived[col[k]]
            if not v <= lim:
                why.append(f"follower {k} {v:.4g} m > {lim:g}")
        elif k == "min_separation_m" and followers and not derived[col[k]] >= lim:
            why.append(f"min separation {derived[col[k]]:.4g} m < {lim:g}")
        elif k == "caught_s":
            caught = [v.get("caught_s") for v in data["vehicles"].values()]
            if any(c is None or not c <= lim for c in caught):
                why.append(f"caught at {caught} s, limit {lim:g}")
    return ("failed", "; ".join(why), derived) if why else ("ok", "", derived)




def fly_row(spec: dict, settings: dict) -> dict:
    """Fly one design row; never raises: the row carries status and error."""
    t0 = time.perf_counter()
    f = spec["factors"]
    row = {"row": spec["row"], **f, "flight_seed": spec["flight_seed"], "command": spec["command"]}
    try:
        sc = apply_factors(_scenario(f["scenario"]), f["condition"],
                           {k: v for k, v in f.items() if k not in ("scenario", "condition", "seed")})
        deadline = t0 + settings["timeout_s"]

        def watchdog(_t_s: float) -> None:
            if time.perf_counter() > deadline:
                raise FlightTimeout(f"over the per-flight timeout of {settings['timeout_s']:g} s wall time "
                                    f"(at {_t_s:.1f} s simulated)")
        from sim_vehicle.flights.team import fly_scenario_in_process
        result = fly_scenario_in_process(sc, f["condition"], seed=spec["flight_seed"], progress=watchdog)
        data = result.to_json()
        status, reason, derived = classify(data, settings["success"], settings["diverged_m"])
        row.update({k: v for k, v in flatten(data).items() if k not in MACHINE_KEYS})
        row.update(derived)
        row["status"], row["error"] = status, reason
    except FlightTimeout as exc:
        row["status"], row["error"] = "timeout", str(exc)
    except Exception as exc:  # noqa: BLE001 - a flight that raises is a row, never the campaign's end
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    return row


# ---------------------------------------------------------------- fan-out

def _peak_rss_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------- rows on disk

STRING_COLUMNS = {"scenario", "condition", "controller", "gains", "torque_disturbance", "status", "error", "command"}
INT_COLUMNS = {"row", "flight_seed", "seed", "iterations"}


def _arrow_table(rows: list[dict]):
    import pyarrow as pa
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    cols = {}
    for k in keys:
        t = pa.string() if k in STRING_COLUMNS else pa.int64() if k in INT_COLUMNS else pa.float64()
        cols[k] = pa.array([r.get(k) for r in rows], type=t)
    return pa.table(cols)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class RowWriter:
    """Rows to DIR/results.parquet/part-NNNNNN.parquet in batches, each fsynced before it is
    renamed into place; a row index already written (an earlier part, a retried task) is
    dropped, so every design row is in the dataset exactly once."""

    def __init__(self, dataset: Path, batch_rows: int = 32, batch_s: float = 10.0):
        self.dataset = Path(dataset)
        self.dataset.mkdir(parents=True, exist_ok=True)
        self.batch_rows, self.batch_s = batch_rows, batch_s
        self.seen = set(existing_rows(self.dataset))
        parts = sorted(self.dataset.glob("part-*.parquet"))
        self.next_part = (int(parts[-1].stem.split("-")[1]) + 1) if parts else 0
        self.buffer: list[dict] = []
        self.last_flush = time.monotonic()
        self.written = 0

    def add(self, row: dict) -> None:
        if row["row"] in self.seen:
            return
        self.seen.add(row["row"])
        self.buffer.append(row)
        if len(self.buffer) >= self.batch_rows or time.monotonic() - self.last_flush >= self.batch_s:
            self.flush()

    def flush(self) -> None:
        self.last_flush = time.monotonic()
        if not self.buffer:
            return
        import pyarrow.parquet as pq
        path = self.dataset / f"part-{self.next_part:06d}.parquet"
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pq.write_table(_arrow_table(self.buffer), fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(self.dataset)
        self.next_part += 1
        self.written += len(self.buffer)
        self.buffer = []


def existing_rows(dataset: Path) -> list[int]:
    import pyarrow.parquet as pq
    rows: list[int] = []
    for p in sorted(Path(dataset).glob("part-*.parquet")):
        rows += pq.read_table(p, columns=["row"]).column("row").to_pylist()
    return rows


def read_results(out_dir: str | Path):
    """The campaign's rows as one pyarrow Table, sorted by row, each row once (columns that
    only some batches have are null elsewhere)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    parts = sorted((Path(out_dir) / "results.parquet").glob("part-*.parquet"))
    if not parts:
        return pa.table({"row": pa.array([], pa.int64())})
    table = pa.concat_tables([pq.read_table(p) for p in parts], promote_options="default")
    order = pc.sort_indices(table, [("row", "ascending")])
    table = table.take(order)
    rows = table.column("row").to_pylist()
    keep = [i for i in range(len(rows)) if i == 0 or rows[i] != rows[i - 1]]
    return table.take(pa.array(keep, pa.int64())) if len(keep) != len(rows) else table


# ---------------------------------------------------------------- the sweep

class SweepError(RuntimeError):
    """The sweep cannot start (e.g. DIR holds another campaign); carries the reason."""


def settings_of(camp: Campaign) -> dict:
    return {"timeout_s": camp.timeout_s, "success": dict(camp.success), "diverged_m": camp.diverged_m}


def sweep(campaign_path: str | Path, out_dir: str | Path, *, workers: int = 1, scheduler: str | None = None,
          resume: bool = False, progress: bool = False, report: bool = True, announce=None) -> SweepSummary:
    """Fly the campaign into out_dir (module docstring). Ctrl-C writes what has finished."""
    t0 = time.perf_counter()
    camp = load_campaign(campaign_path)
    design = expand(camp)
    out = Path(out_dir)
    dataset = out / "results.parquet"
    meta_path = out / "campaign.json"
    meta = {"name": camp.name, "file": camp.file, "description": camp.description, "design": camp.design,
            "samples": camp.samples, "seed": camp.seed, "success": camp.success, "timeout_s": camp.timeout_s,
            "diverged_m": camp.diverged_m,
            "factors": {k: (list(v) if isinstance(v, list) else {"min": v[0], "max": v[1]})
                        for k, v in camp.factors.items()},
            "flights": len(design), "digest": design_digest(design), "rows": design}
    if meta_path.exists() or (dataset.exists() and any(dataset.glob("part-*.parquet"))):
        if not resume:
            raise SweepError(f"{out} already holds a campaign's results: --resume to finish it, or another --out")
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise SweepError(f"{meta_path}: cannot resume: {exc}") from None
        if old.get("digest") != meta["digest"]:
            raise SweepError(f"{out} holds another design (campaign {old.get('name')!r}, "
                             f"{old.get('flights')} flights): the campaign file changed; use another --out")
    else:
        out.mkdir(parents=True, exist_ok=True)
        tmp = meta_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, meta_path)
    if starts_local_cluster(workers, scheduler):
        prestart_workers(__name__)      # the input is good: the workers' imports go now (if not yet)
    writer = RowWriter(dataset, camp.batch_rows)
    todo = [r for r in design if r["row"] not in writer.seen]
    skipped = len(design) - len(todo)
    from tqdm import tqdm
    bar = tqdm(total=len(todo), desc=f"{camp.name} (flights)", unit="flight", file=sys.stderr,
               disable=not progress)
    settings = settings_of(camp)

    def lost(spec, exc):
        return {"row": spec["row"], **spec["factors"], "flight_seed": spec["flight_seed"],
                "command": spec["command"], "status": "error",
                "error": f"the cluster gave up on this flight: {type(exc).__name__}: {exc}", "wall_s": None}
    interrupted = False
    try:
        for _spec, row in fan_out(fly_row, todo, workers=workers, scheduler=scheduler, args=(settings,),
                                  on_error=lost, announce=announce, batch=None, preload=FLIGHT_MODULES):
            writer.add(row)
            bar.update()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        writer.flush()
        bar.close()
    table = read_results(out)
    statuses = table.column("status").to_pylist() if "status" in table.column_names else []
    counts = {s: statuses.count(s) for s in STATUSES}
    summary = SweepSummary(out, len(design), writer.written, skipped, counts, time.perf_counter() - t0,
                           _peak_rss_mb(), interrupted)
    if report and not interrupted:
        from sim_vehicle.experiments.campaign_report import write_report
        write_report(out, meta, table, summary,
                     tested=[(SUCCESS_COLUMNS[k], k, lim, k in AT_LEAST) for k, lim in camp.success.items()
                             if k in SUCCESS_COLUMNS])
    return summary

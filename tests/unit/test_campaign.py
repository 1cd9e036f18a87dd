"""The campaign engine without a cluster: the file's checks (file, key, reason; nothing flown),
the design expansion, the factors applied to the scenario, the success test, and the row
writer's exactly-once batches (sim_vehicle/experiments/campaign.py, variants.py)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from onboard.config import ConfigError
from sim_vehicle.experiments import campaign as cp
from sim_vehicle.experiments.scenario import load_scenario
from sim_vehicle.experiments.variants import VariantError, apply_factors, push_pulses

BASE = '[campaign]\nname = "t"\n{campaign}\n[factors]\nscenario = ["hinf-quat-path1"]\n{factors}\n'


def _write(tmp_path, campaign="", factors="", text=None):
    p = tmp_path / "c.toml"
    p.write_text(text if text is not None else BASE.format(campaign=campaign, factors=factors))
    return p


@pytest.mark.parametrize("factors, key, reason", [
    ("mass_facter = [1.0]", "factors.mass_facter", "unknown factor"),
    ("mass_factor = [0.0, 1.0]", "factors.mass_factor[0]", "must be > 0"),
    ("link_loss = [1.5]", "factors.link_loss[0]", "must be <= 1"),
    ("push_n = [1.0, 1.0]", "factors.push_n", "appears twice"),
    ("torque_disturbance = [\"d3\"]", "factors.torque_disturbance[0]", "must be one of none, d1, d2"),
    ("inertia_factor = { min = 0.7, max = 1.3 }", "factors.inertia_factor", "a range is sampled"),
    ("condition = [\"nominal\", \"plus99\"]", "factors.condition", "has no condition 'plus99'"),
    ("link_loss = [0.1]", "factors.link_loss", "has no [formation]"),
    ("d_m = [1.0]", "factors.d_m", "has no [formation]"),
    ("iterations = [5]", "factors.iterations", "'hinf-quat'"),
    ("gains = [\"path9\"]", "factors.gains", "'path9'"),
])
def test_bad_factor_is_refused_with_file_key_and_reason(tmp_path, factors, key, reason):
    path = _write(tmp_path, factors=factors)
    with pytest.raises(ConfigError) as exc:
        cp.load_campaign(path)
    assert exc.value.file == str(path)
    assert exc.value.key == key
    assert reason in exc.value.reason


def test_unknown_scenario_and_malformed_toml_are_refused(tmp_path):
    p = _write(tmp_path, text='[campaign]\n[factors]\nscenario = ["no-such-scenario"]\n')
    with pytest.raises(ConfigError) as exc:
        cp.load_campaign(p)
    assert exc.value.key == "factors.scenario[0]" and "no scenario named 'no-such-scenario'" in exc.value.reason
    p = _write(tmp_path, text='[campaign]\nname = "x\n')
    with pytest.raises(ConfigError) as exc:
        cp.load_campaign(p)
    assert exc.value.file == str(p) and "not valid TOML" in exc.value.reason
    p = _write(tmp_path, campaign='design = "sobol"', factors="mass_factor = [1.0]")
    with pytest.raises(ConfigError) as exc:
        cp.load_campaign(p)
    assert exc.value.key == "campaign.design"
    p = _write(tmp_path, campaign='success = { rmse_m = 0.1 }')
    with pytest.raises(ConfigError) as exc:
        cp.load_campaign(p)
    assert exc.value.key == "campaign.success.rmse_m"


def test_sweep_cli_refuses_before_any_flight(tmp_path):
    path = _write(tmp_path, factors="mass_factor = [0.0]")
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "sweep", str(path), "--out", str(out),
                        "--workers", "1"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert f"{path}: factors.mass_factor[0]: must be > 0" in p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists()


def test_grid_is_the_full_product_in_a_fixed_order_with_commands(tmp_path):
    path = _write(tmp_path, factors='mass_factor = [0.8, 1.2]\npush_n = [0.0, 2.0, 4.0]\nseed = [1, 2]')
    camp = cp.load_campaign(path)
    rows = cp.expand(camp)
    assert len(rows) == 12
    assert [r["row"] for r in rows] == list(range(12))
    assert {(r["factors"]["mass_factor"], r["factors"]["push_n"], r["factors"]["seed"]) for r in rows} == \
        {(m, p, s) for m in (0.8, 1.2) for p in (0.0, 2.0, 4.0) for s in (1, 2)}
    # the replicate decides the noise: same seed factor, same flight seed
    by_rep = {}
    for r in rows:
        by_rep.setdefault(r["factors"]["seed"], set()).add(r["flight_seed"])
    assert all(len(s) == 1 for s in by_rep.values()) and by_rep[1] != by_rep[2]
    r = rows[5]
    assert r["command"].startswith(f"sim_vehicle fly hinf-quat-path1 --condition nominal --seed {r['flight_seed']} ")
    assert f"--mass-factor {r['factors']['mass_factor']!r}" in r["command"]
    assert cp.expand(camp) == rows


def test_sobol_and_lhs_sample_the_ranges_reproducibly(tmp_path):
    for design in ("sobol", "lhs"):
        path = _write(tmp_path, campaign=f'design = "{design}"\nsamples = 16\nseed = 7',
                      factors='mass_factor = { min = 0.6, max = 1.4 }\ninertia_factor = { min = 0.7, max = 1.3 }\n'
                              'push_n = [0.0, 2.0]')
        rows = cp.expand(cp.load_campaign(path))
        assert len(rows) == 32
        m = [r["factors"]["mass_factor"] for r in rows]
        assert all(0.6 <= v <= 1.4 for v in m) and len(set(m)) == 16
        # the same QMC points for each value of the list factor
        assert m[:16] == m[16:]
        if design == "lhs":       # one point in each of the 16 strata
            assert sorted(int((v - 0.6) / 0.8 * 16) for v in m[:16]) == list(range(16))
        assert cp.expand(cp.load_campaign(path)) == rows


def test_factors_land_where_the_scenario_keeps_them():
    sc = load_scenario("hinf-quat-path1")
    v = apply_factors(sc, "nominal", {"mass_factor": 1.2, "inertia_factor": 0.8, "push_n": 3.0,
                                      "torque_disturbance": "d2", "mocap_noise_m": 0.01, "duration_s": 12.0})
    cond = v.condition("nominal")
    assert (cond.mass_factor, cond.inertia_factor, cond.torque) == (1.2, 0.8, "d2")
    # the pulses of `disturbed` (axes, signs, times) at 3 N
    assert [(p.axis, p.magnitude_n, p.start_s) for p in cond.force_pulses] == \
        [("z", -3.0, 10.0), ("x", 3.0, 20.0), ("y", 3.0, 30.0)]
    assert v.mocap.position_noise_m == 0.01 and v.duration_s == 12.0
    assert sc.condition("nominal").mass_factor == 1.0 and sc.duration_s == 40.0     # the original untouched
    # the factors multiply the condition's own
    assert apply_factors(sc, "plus30", {"mass_factor": 1.2}).condition("plus30").mass_factor == pytest.approx(1.56)
    assert apply_factors(sc, "nominal", {}) == sc
    with pytest.raises(VariantError) as exc:
        apply_factors(sc, "nominal", {"duration_s": 2.0})
    assert exc.value.factor == "duration_s"
    lqr = apply_factors(sc, "nominal", {"controller": "lqr", "gains": "thesis"})
    assert (lqr.controller, lqr.vehicles[0].controller, lqr.vehicles[0].gains) == ("lqr", "lqr", "thesis")
    # no `disturbed` pulses: one +x pulse at half the flight
    att = load_scenario("hinf-quat-attitude")
    if not att.conditions.get("disturbed") or not att.conditions["disturbed"].force_pulses:
        (p,) = push_pulses(att, 2.0)
        assert (p.axis, p.magnitude_n, p.start_s) == ("x", 2.0, att.duration_s / 2)


def test_team_factors_set_the_links_and_the_geometry():
    sc = load_scenario("hinf-quat-formation1")
    v = apply_factors(sc, "nominal", {"link_loss": 0.2, "link_delay_ms": 150.0, "link_jitter_ms": 10.0,
                                      "link_burst_s": 0.5, "d_m": 3.0, "rho_deg": 10.0, "sigma_deg": -30.0})
    link = v.mavlink_link
    assert (link.loss, link.delay_ms, link.jitter_ms, link.burst_s) == (0.2, 150.0, 10.0, 0.5)
    for f in v.formation.followers.values():
        assert f.distance_m == 3.0
        assert f.incidence_rad == pytest.approx(math.radians(10.0))
        assert f.bearing_rad == pytest.approx(math.radians(-30.0))


def _data(rmse, max_err, formation=None):
    v = {"rmse_after_capture": {"x_m": rmse, "y_m": rmse / 2, "z_m": 0.0},
         "max_abs_error_after_capture": {"x_m": max_err, "y_m": 0.0, "z_m": 0.0}, "caught_s": 1.0}
    vehicles = {"1": v}
    if formation is not None:
        vehicles["2"] = {**v, "formation": formation}
    return {"vehicles": vehicles}


def test_status_of_a_flight():
    ok = {"rmse_after_capture_m": 0.05}
    assert cp.classify(_data(0.01, 0.1), ok, 2.0)[0] == "ok"
    status, why, derived = cp.classify(_data(0.08, 0.3), ok, 2.0)
    assert status == "failed" and "0.08 m > 0.05" in why and derived["worst_rmse_after_capture_m"] == 0.08
    assert cp.classify(_data(0.5, 3.0), ok, 2.0)[0] == "diverged"
    assert cp.classify(_data(float("nan"), float("nan")), ok, 2.0)[0] == "diverged"
    form = {"distance_rmse_after_capture_m": 0.2, "distance_max_error_after_capture_m": 0.4, "min_separation_m": 1.5}
    status, why, derived = cp.classify(_data(0.01, 0.1, form), {"distance_rmse_after_capture_m": 0.1}, 2.0)
    assert status == "failed" and derived["worst_distance_rmse_after_capture_m"] == 0.2


def test_flatten_keeps_every_number_with_dots():
    flat = cp.flatten({"a": 1, "v": {"1": {"rmse": {"x_m": 0.5}, "events": ["x"], "role": "single",
                                           "rec": [{"peak": 2.0}]}}, "c": None, "ok": True})
    assert flat == {"a": 1.0, "v.1.rmse.x_m": 0.5, "v.1.rec.0.peak": 2.0, "c": None, "ok": 1.0}


def test_row_writer_keeps_each_row_once_across_batches_and_restarts(tmp_path):
    ds = tmp_path / "out" / "results.parquet"
    w = cp.RowWriter(ds, batch_rows=2)
    for i in (0, 1, 1, 2):            # a retried task returns row 1 twice
        w.add({"row": i, "status": "ok", "x": float(i)})
    w.flush()
    assert sorted(p.name for p in ds.glob("*")) == ["part-000000.parquet", "part-000001.parquet"]
    w2 = cp.RowWriter(ds, batch_rows=2)          # a resumed sweep
    assert w2.seen == {0, 1, 2}
    w2.add({"row": 2, "status": "ok", "x": 2.0})
    w2.add({"row": 3, "status": "error", "error": "boom"})
    w2.flush()
    t = cp.read_results(tmp_path / "out")
    assert t.column("row").to_pylist() == [0, 1, 2, 3]
    assert t.column("x").to_pylist() == [0.0, 1.0, 2.0, None]
    assert t.column("error").to_pylist() == [None, None, None, "boom"]


@pytest.mark.parametrize("args, message", [
    (["--mass-factor", "0"], "--mass-factor: must be > 0"),
    (["--distance-m", "3"], "--distance-m: scenario 'hinf-quat-path1' has no [formation]"),
    (["--duration-s", "1"], "--duration-s: must be longer than the scenario's capture_s"),
    (["--controller", "lqr", "--gains", "nope"], "--gains: 'lqr' with gains 'nope'"),
])
def test_fly_refuses_a_bad_factor_option_with_the_reason(args, message):
    p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "fly", "hinf-quat-path1", *args, "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0
    assert message in p.stderr, p.stderr
    assert "Traceback" not in p.stderr

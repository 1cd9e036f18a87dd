"""Scenario files (sim_vehicle/experiments/scenario.py, schema in configs/scenarios/README.md).

Every shipped scenario loads; every kind of mistake is refused with a ConfigError that
names the file, the dotted key and the reason, before anything runs.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from onboard.config import ConfigError
from onboard.guidance.paths import make_path
from sim_vehicle.experiments.scenario import (SCENARIO_DIR, STANDARD_CONDITIONS, ImuSettings, LinkSettings,
                                  MocapSettings, available_scenarios, load_scenario,
                                  resolve_scenario_path)

SHIPPED = ["exp-circle", "exp-formation-eight", "exp-formation-helix", "exp-formation-helix-chain",
           "exp-formation-helix-team", "exp-formation-square", "exp-hover", "exp-spiral",
           "exp-square", "hinf-euler-attitude", "hinf-euler-formation1", "hinf-euler-formation2",
           "hinf-euler-path1", "hinf-euler-path2", "hinf-quat-attitude", "hinf-quat-formation1",
           "hinf-quat-formation2", "hinf-quat-path1", "hinf-quat-path2", "ibs-euler-formation1",
           "ibs-euler-formation2", "ibs-euler-path1", "ibs-euler-path2", "ibs-quat-formation1",
           "ibs-quat-formation2", "ibs-quat-path1", "ibs-quat-path2", "ilqr-attitude",
           "ilqr-formation1", "ilqr-formation2", "ilqr-path1", "ilqr-path2",
           "lqr-attitude", "lqr-formation1", "lqr-formation2", "lqr-path1",
           "lqr-path2", "pd2-quat-attitude", "sitl"]

BASE = """\
name = "t"
duration_s = 10.0
{top}

[controller]
name = "hinf-quat"
gains = "path1"
{controller}

[path]
name = "path1"

[[vehicles]]
{vehicle}
{rest}
"""


def write(tmp_path, top="", controller="", vehicle="", rest="", text=None, name="s.toml") -> Path:
    p = tmp_path / name
    if "id =" not in vehicle:
        vehicle = "id = 1\n" + vehicle
    p.write_text(text if text is not None else BASE.format(top=top, controller=controller,
                                                           vehicle=vehicle, rest=textwrap.dedent(rest)))
    return p


def refused(path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    err = info.value
    assert err.file == str(path)
    assert str(err) == f"{err.file}: {err.key or '<file>'}: {err.reason}"
    return err


# ------------------------------------------------------------------ shipped scenarios

def test_the_shipped_scenarios_are_the_documented_ones():
    assert available_scenarios() == SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads(name):
    sc = load_scenario(name)
    assert sc.name == name and sc.file == SCENARIO_DIR / f"{name}.toml"
    assert 0.0 <= sc.capture_s < sc.duration_s
    assert sc.vehicles and all(1 <= v.id <= 254 for v in sc.vehicles)
    assert all(abs(sum(c * c for c in v.quaternion) - 1.0) < 1e-6 for v in sc.vehicles)
    for cond in ("nominal", "d1", "d2", "plus30", "minus30"):
        assert sc.condition(cond).name == cond
    if name.startswith("exp-"):
        assert "plus20" in sc.conditions and sc.condition("plus20").mass_factor == 1.2
        assert all(v.start == "ground" for v in sc.vehicles)
        # without duration_s: the path's duration plus 3 s to settle
        assert sc.duration_s == pytest.approx(make_path(sc.path).duration_s + 3.0)
    if sc.kind == "path" and name != "sitl":      # sitl: vehicles waiting for a pilot
        assert sc.condition("disturbed").force_pulses


def test_path1_reads_what_the_file_says():
    sc = load_scenario("hinf-quat-path1")
    assert (sc.controller, sc.gains, sc.path, sc.kind) == ("hinf-quat", "path1", "path1", "path")
    assert sc.duration_s == 40.0 and sc.capture_s == 3.0 and sc.control_rate_hz == 50.0 and sc.seed == 1
    v = sc.vehicles[0]
    assert v.position_m == (0.0, 0.5, 0.0) and v.quaternion == (-1.0, 0.0, 0.0, 0.0) and v.start == "airborne"
    assert v.airframe_path.name == "hummingbird.toml"
    d = sc.condition("disturbed")
    assert d.torque == "d1" and d.torque_units == "rad/s2"
    assert [(p.axis, p.magnitude_n, p.start_s, p.duration_s) for p in d.force_pulses] == [
        ("z", -2.0, 10.0, 0.25), ("x", 2.0, 20.0, 0.25), ("y", 2.0, 30.0, 0.25)]
    assert sc.imu == ImuSettings() and sc.mocap == MocapSettings() and sc.link == LinkSettings()
    assert (sc.condition("plus30").mass_factor, sc.condition("plus30").inertia_factor) == (1.3, 1.3)
    assert (sc.condition("minus30").mass_factor, sc.condition("minus30").inertia_factor) == (0.7, 0.7)


def test_attitude_scenario_is_an_attitude_run_from_the_stated_attitude():
    sc = load_scenario("hinf-quat-attitude")
    assert sc.kind == "attitude" and sc.controller == "hinf-quat-attitude" and sc.capture_s == 2.0
    assert sc.vehicles[0].position_m == (0.0, 0.0, 10.0)


def test_names_and_paths_resolve():
    assert resolve_scenario_path("hinf-quat-path1") == SCENARIO_DIR / "hinf-quat-path1.toml"
    with pytest.raises(ConfigError) as info:
        resolve_scenario_path("no-such-scenario")
    assert "no scenario named 'no-such-scenario'" in info.value.reason
    assert all(n in info.value.reason for n in SHIPPED)


def test_unknown_condition_lists_the_available_ones():
    sc = load_scenario("hinf-quat-path1")
    with pytest.raises(ConfigError) as info:
        sc.condition("plus40")
    err = info.value
    assert err.file == str(sc.file) and err.key == "conditions"
    assert "no condition 'plus40'" in err.reason
    listed = err.reason.split("available: ")[1].rstrip(")").split(", ")
    assert listed == sorted(sc.conditions)
    assert {"nominal", "d1", "d2", "disturbed", "plus30", "minus30"} <= set(listed)


# ------------------------------------------------------------------ a minimal valid file

def test_minimal_file_gets_the_documented_defaults(tmp_path):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        'name = "t"\nduration_s = 10.0\n', ""), name="minimal.toml")
    sc = load_scenario(str(p))
    assert sc.name == "minimal" and sc.description == "" and sc.thesis_ref == ""
    assert sc.kind == "path" and sc.seed == 1 and sc.capture_s == 3.0 and sc.control_rate_hz == 50.0
    assert sc.duration_s == pytest.approx(40.0 + 3.0)           # path1 lasts 40 s
    v = sc.vehicles[0]
    assert v.position_m == (0.0, 0.0, 0.0) and v.quaternion == (1.0, 0.0, 0.0, 0.0) and v.start == "airborne"
    assert set(sc.conditions) == set(STANDARD_CONDITIONS)
    assert sc.imu.period_ms == 10 and sc.mocap.rate_hz == 50.0 and sc.link.baud == 57600


def test_sections_and_conditions_are_read(tmp_path):
    p = write(tmp_path, top="seed = 7\ncapture_s = 1.5\nkind = \"path\"", controller="rate_hz = 100",
              vehicle='position_m = [1, 2, 3]\nstart = "ground"', rest="""
        [sensors.imu]
        period_ms = 5
        gyro_noise_rad_s = 0.01
        [sensors.mocap]
        rate_hz = 100
        dropout = 0.1
        [link]
        baud = 115200
        loss = 0.01
        [conditions.plus30]
        description = "heavier"
        mass_factor = 1.5
        [conditions.push]
        force_pulses = [{ axis = "y", magnitude_n = -1.5, start_s = 2, duration_s = 0.1 }]
        torque = "d2"
        torque_units = "N*m"
        """)
    sc = load_scenario(str(p))
    assert sc.seed == 7 and sc.capture_s == 1.5 and sc.control_rate_hz == 100.0
    assert sc.vehicles[0].position_m == (1.0, 2.0, 3.0) and sc.vehicles[0].start == "ground"
    assert sc.imu.period_ms == 5 and sc.imu.gyro_noise_rad_s == 0.01
    assert sc.mocap.rate_hz == 100.0 and sc.mocap.dropout == 0.1
    assert sc.link.baud == 115200 and sc.link.loss == 0.01
    assert sc.condition("plus30").mass_factor == 1.5 and sc.condition("plus30").inertia_factor == 1.0
    push = sc.condition("push")
    assert push.torque == "d2" and push.torque_units == "N*m"
    assert [(f.axis, f.magnitude_n, f.start_s, f.duration_s) for f in push.force_pulses] == [("y", -1.5, 2.0, 0.1)]


# ------------------------------------------------------------------ refused files

@pytest.mark.parametrize("kw, key", [
    (dict(top="durration_s = 5"), "durration_s"),
    (dict(controller="rate = 50"), "controller.rate"),
    (dict(vehicle="positon_m = [0, 0, 0]"), "vehicles[0].positon_m"),
    (dict(rest="[sensors.mocap]\nrate = 50"), "sensors.mocap.rate"),
    (dict(rest="[sensors.gps]\nrate_hz = 5"), "sensors.gps"),
    (dict(rest="[link]\nbaudrate = 9600"), "link.baudrate"),
    (dict(rest="[conditions.heavy]\nmass_factr = 1.2"), "conditions.heavy.mass_factr"),
    (dict(rest='[conditions.p]\nforce_pulses = [{ axis = "x", magnitude_n = 1, start_s = 1, duration_s = 1, shape = "sine" }]'),
     "conditions.p.force_pulses[0].shape"),
])
def test_unknown_keys_are_refused(tmp_path, kw, key):
    err = refused(write(tmp_path, **kw))
    assert err.key == key and err.reason.startswith("unknown key")


@pytest.mark.parametrize("kw, key, reason", [
    (dict(top='seed = "one"'), "seed", "must be an integer"),
    (dict(top="seed = 1.5"), "seed", "must be an integer"),
    (dict(top='capture_s = "3"'), "capture_s", "must be a number"),
    (dict(top="kind = 3"), "kind", "must be a string"),
    (dict(controller="rate_hz = true"), "controller.rate_hz", "must be a number"),
    (dict(vehicle="id = 1.0"), "vehicles[0].id", "must be an integer"),
    (dict(vehicle="position_m = [0, 0]"), "vehicles[0].position_m", "must be a list of 3 numbers"),
    (dict(vehicle='position_m = [0, "a", 0]'), "vehicles[0].position_m", "finite numbers"),
    (dict(rest="[sensors]\nimu = 3"), "sensors.imu", "must be a table"),
    (dict(rest="[conditions]\nheavy = 1.2"), "conditions.heavy", "must be a table"),
    (dict(rest="[conditions.p]\nforce_pulses = 3"), "conditions.p.force_pulses", "must be an array of tables"),
])
def test_wrong_types_are_refused(tmp_path, kw, key, reason):
    err = refused(write(tmp_path, **kw))
    assert err.key == key and reason in err.reason


def test_duration_s_of_the_wrong_type(tmp_path):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        "duration_s = 10.0", 'duration_s = "10"'))
    err = refused(p)
    assert err.key == "duration_s" and "must be a number" in err.reason


def test_non_unit_quaternion_is_refused_as_documented(tmp_path):
    err = refused(write(tmp_path, vehicle="quaternion = [1.2, 0, 0, 0]"))
    assert err.key == "vehicles[0].quaternion"
    assert err.reason == "must be a unit quaternion (norm 1.200000)"
    err = refused(write(tmp_path, vehicle="quaternion = [0.5, 0.5, 0.5, 0.4]"))
    assert err.key == "vehicles[0].quaternion" and "norm 0.953939" in err.reason   # √(3·0.25 + 0.16)
    # −q of a unit quaternion is fine
    sc = load_scenario(str(write(tmp_path, vehicle="quaternion = [-0.6, 0, 0.8, 0]")))
    assert sc.vehicles[0].quaternion == (-0.6, 0.0, 0.8, 0.0)


@pytest.mark.parametrize("capture", [10.0, 12.0])
def test_capture_not_shorter_than_duration_is_refused(tmp_path, capture):
    err = refused(write(tmp_path, top=f"capture_s = {capture}"))
    assert err.key == "capture_s" and "must be shorter than duration_s (10 s)" in err.reason


def test_capture_is_checked_against_the_default_duration(tmp_path):
    no_duration = BASE.replace("duration_s = 10.0\n", "")
    err = refused(write(tmp_path, text=no_duration.format(top="capture_s = 43.0", controller="", vehicle="id = 1", rest="")))
    assert err.key == "capture_s" and "(43 s)" in err.reason
    sc = load_scenario(str(write(tmp_path, text=no_duration.format(top="capture_s = 42.5", controller="",
                                                                        vehicle="id = 1", rest=""))))
    assert sc.capture_s == 42.5 and sc.duration_s == pytest.approx(43.0)


@pytest.mark.parametrize("value, key", [("-1.0", "duration_s"), ("0", "duration_s")])
def test_non_positive_duration_is_refused(tmp_path, value, key):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        "duration_s = 10.0", f"duration_s = {value}"))
    err = refused(p)
    assert err.key == key and err.reason.startswith("must be > 0")


def test_negative_capture_is_refused(tmp_path):
    err = refused(write(tmp_path, top="capture_s = -0.5"))
    assert err.key == "capture_s" and err.reason.startswith("must be >= 0")


def test_unknown_controller_is_refused_with_the_known_ones(tmp_path):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        'name = "hinf-quat"', 'name = "pid"'))
    err = refused(p)
    assert err.key == "controller.name"
    assert "unknown controller 'pid'" in err.reason and "hinf-quat" in err.reason


def test_unknown_gain_table_is_blamed_on_the_scenario(tmp_path):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        'gains = "path1"', 'gains = "path9"'))
    err = refused(p)
    assert err.key == "controller.gains" and "path9" not in err.key
    assert "unknown gain family" in err.reason and "path1" in err.reason


def test_unknown_path_is_refused_with_the_known_ones(tmp_path):
    p = write(tmp_path, text=BASE.format(top="", controller="", vehicle="id = 1", rest="").replace(
        '[path]\nname = "path1"', '[path]\nname = "path3"'))
    err = refused(p)
    assert err.key == "path.name" and "unknown path 'path3'" in err.reason and "path1" in err.reason


def test_missing_sections_are_refused(tmp_path):
    text = BASE.format(top="", controller="", vehicle="id = 1", rest="")
    err = refused(write(tmp_path, text=text.replace('[path]\nname = "path1"\n', "")))
    assert err.key == "path" and err.reason == "required key is missing"
    err = refused(write(tmp_path, text=text.replace("[[vehicles]]\nid = 1\n", "")))
    assert err.key == "vehicles" and "at least one" in err.reason
    err = refused(write(tmp_path, text=text.replace('gains = "path1"\n', "")))
    assert err.key == "controller.gains" and err.reason == "required key is missing"


@pytest.mark.parametrize("rest, key, reason", [
    ('[conditions.bad]\ntorque = "d3"', "conditions.bad.torque", "must be one of d1, d2"),
    ('[conditions.bad]\ntorque_units = "Nm"', "conditions.bad.torque_units", "must be one of"),
    ("[conditions.bad]\nmass_factor = 0", "conditions.bad.mass_factor", "must be > 0"),
    ("[conditions.bad]\ninertia_factor = -1", "conditions.bad.inertia_factor", "must be > 0"),
])
def test_bad_condition_values_are_refused(tmp_path, rest, key, reason):
    err = refused(write(tmp_path, rest=rest))
    assert err.key == key and reason in err.reason


@pytest.mark.parametrize("pulse, key, reason", [
    ('{ axis = "w", magnitude_n = 1, start_s = 1, duration_s = 0.1 }', "axis", "must be one of x, y, z (got 'w')"),
    ('{ axis = "X", magnitude_n = 1, start_s = 1, duration_s = 0.1 }', "axis", "must be one of x, y, z"),
    ('{ axis = "x", magnitude_n = 1, start_s = 1, duration_s = 0 }', "duration_s", "must be > 0"),
    ('{ axis = "x", magnitude_n = 1, start_s = -1, duration_s = 0.1 }', "start_s", "must be >= 0"),
    ('{ axis = "x", start_s = 1, duration_s = 0.1 }', "magnitude_n", "required key is missing"),
])
def test_bad_force_pulses_are_refused(tmp_path, pulse, key, reason):
    rest = ('[conditions.disturbed]\nforce_pulses = [\n'
            '  { axis = "z", magnitude_n = -2, start_s = 1, duration_s = 0.25 },\n'
            f'  {pulse},\n]')
    err = refused(write(tmp_path, rest=rest))
    assert err.key == f"conditions.disturbed.force_pulses[1].{key}" and reason in err.reason


def test_duplicate_vehicle_ids_are_refused(tmp_path):
    err = refused(write(tmp_path, rest="[[vehicles]]\nid = 2\n[[vehicles]]\nid = 1\n"))
    assert err.key == "vehicles" and "unique" in err.reason and "[1, 2, 1]" in err.reason
    # default ids are the 1-based index: a second vehicle without id is 2, no clash
    sc = load_scenario(str(write(tmp_path, rest="[[vehicles]]\nposition_m = [1, 0, 0]\n")))
    assert [v.id for v in sc.vehicles] == [1, 2]


@pytest.mark.parametrize("vehicle, key, reason", [
    ("id = 0", "vehicles[0].id", "must be >= 1"),
    ("id = 255", "vehicles[0].id", "must be <= 254"),
    ('start = "hover"', "vehicles[0].start", "must be one of airborne, ground"),
    ('airframe = "pelican"', "vehicles[0].airframe", "no airframe file pelican.toml"),
])
def test_bad_vehicle_values_are_refused(tmp_path, vehicle, key, reason):
    err = refused(write(tmp_path, vehicle=vehicle))
    assert err.key == key and reason in err.reason


@pytest.mark.parametrize("rest, key", [
    ("[sensors.mocap]\nrate_hz = 200", "sensors.mocap.rate_hz"),
    ("[sensors.mocap]\ndropout = 1.5", "sensors.mocap.dropout"),
    ("[sensors.imu]\nperiod_ms = 0", "sensors.imu.period_ms"),
    ("[sensors.imu]\naccel_noise_m_s2 = -0.1", "sensors.imu.accel_noise_m_s2"),
    ("[link]\nloss = -0.1", "link.loss"),
    ("[link]\nbaud = 300", "link.baud"),
])
def test_out_of_range_sensor_and_link_values_are_refused(tmp_path, rest, key):
    err = refused(write(tmp_path, rest=rest))
    assert err.key == key and err.reason.startswith("must be")


def test_other_out_of_range_top_level_values(tmp_path):
    assert refused(write(tmp_path, top='kind = "formation"')).key == "kind"
    assert refused(write(tmp_path, top="seed = -1")).key == "seed"
    assert refused(write(tmp_path, controller="rate_hz = 0.5")).key == "controller.rate_hz"


def test_invalid_toml_syntax_is_refused(tmp_path):
    p = write(tmp_path, text='name = "t"\n[controller\nname = "hinf-quat"\n')
    err = refused(p)
    assert err.key == "" and err.reason.startswith("not valid TOML")
    assert str(err).startswith(f"{p}: <file>: not valid TOML")


def test_missing_file_is_refused(tmp_path):
    p = tmp_path / "nothing.toml"
    err = refused(p)
    assert err.key == "" and err.reason == "file not found"


# ------------------------------------------------------------------ the reader underneath (onboard/config.py)

@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
def test_non_finite_numbers_are_refused(tmp_path, value):
    err = refused(write(tmp_path, top=f"capture_s = {value}"))
    assert err.key == "capture_s" and err.reason.startswith("must be finite")
    err = refused(write(tmp_path, vehicle=f"position_m = [0, {value}, 0]"))
    assert err.key == "vehicles[0].position_m" and "finite numbers" in err.reason


def test_several_unknown_keys_are_all_named(tmp_path):
    err = refused(write(tmp_path, vehicle="zz = 1\naa = 2\nmm = 3"))
    assert err.key == "vehicles[0].aa" and err.reason == "unknown key (also: mm, zz)"


def test_config_reader_types_and_limits():
    from onboard.config import ConfigReader
    r = ConfigReader({"a": True, "b": 3, "t": {"x": [1, 2]}, "s": "hi", "f": 2.5}, "f.toml", "root")
    assert r.boolean("a") is True
    with pytest.raises(ConfigError) as info:
        r.number("a")                                   # a boolean is not a number
    assert info.value.key == "root.a" and info.value.file == "f.toml"
    assert r.number("b") == 3.0 and isinstance(r.number("b"), float)
    with pytest.raises(ConfigError, match=r"root\.b: must be > 3"):
        r.number("b", min=3, strict_min=True)
    with pytest.raises(ConfigError, match="must be <= 2"):
        r.integer("b", max=2)
    with pytest.raises(ConfigError, match="must be an integer"):
        r.integer("f")
    with pytest.raises(ConfigError, match="must be true or false"):
        r.boolean("b")
    t = r.table("t")
    assert t.prefix == "root.t" and t.vector("x", 2) == [1.0, 2.0]
    with pytest.raises(ConfigError, match=r"root\.t\.x: every element must be >= 1.5"):
        t.vector("x", 2, min=1.5)
    assert r.string("s", choices=["hi", "ho"]) == "hi"
    assert r.number("missing", 7.0) == 7.0
    with pytest.raises(ConfigError) as info:
        r.raw("absent")
    assert info.value.key == "root.absent" and info.value.reason == "required key is missing"
    r.reject_unknown()                                   # every key was read


# ------------------------------------------------------------------ controllers per vehicle, options

def test_a_vehicle_may_fly_its_own_controller_and_the_others_take_the_scenarios(tmp_path):
    text = BASE.format(top="", controller="", vehicle='controller = "lqr"\ngains = "hover"', rest="""
        [[vehicles]]
        id = 2
        position_m = [0, -2, 0]
        """)
    sc = load_scenario(str(write(tmp_path, text=text)))
    assert [(v.id, v.controller, v.gains) for v in sc.vehicles] == [(1, "lqr", "hover"), (2, "hinf-quat", "path1")]
    # a controller of its own needs gains of its own (the scenario's family is another law's)
    err = refused(write(tmp_path, vehicle='controller = "lqr"'))
    assert err.key == "vehicles[0].gains" and "needs its own gains" in err.reason
    err = refused(write(tmp_path, vehicle='controller = "lqr"\ngains = "path1"'))
    assert err.key == "vehicles[0].gains" and "unknown gain family" in err.reason
    err = refused(write(tmp_path, vehicle='controller = "no-such-law"\ngains = "x"'))
    assert err.key == "vehicles[0].controller" and "unknown controller" in err.reason


def test_iterations_is_an_option_of_the_controllers_that_have_it(tmp_path):
    text = BASE.format(top="", controller="iterations = 5", vehicle="id = 1", rest="").replace(
        'name = "hinf-quat"\ngains = "path1"', 'name = "ilqr"\ngains = "path"')
    sc = load_scenario(str(write(tmp_path, text=text)))
    assert sc.iterations == 5 and sc.options_for(sc.vehicles[0]) == {"iterations": 5}
    assert sc.with_iterations(1).iterations == 1 and sc.with_iterations(None) is sc
    err = refused(write(tmp_path, controller="iterations = 5"))          # hinf-quat has none
    assert err.key == "controller.iterations" and "no option 'iterations'" in err.reason
    err = refused(write(tmp_path, text=text.replace("iterations = 5", "iterations = 0")))
    assert err.key == "controller.iterations"
    with pytest.raises(ValueError, match="no option 'iterations'"):
        load_scenario("hinf-quat-path1").with_iterations(5)


def test_the_ibs_conditions_of_section_5_3_1_2():
    for name, factor in (("plus15", 1.15), ("minus15", 0.85)):
        c = STANDARD_CONDITIONS[name]
        assert (c.mass_factor, c.inertia_factor, c.torque, c.force_pulses) == (factor, factor, None, ())

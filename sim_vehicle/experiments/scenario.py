"""Scenario files: what one flight is, read from TOML and validated before anything runs.

The schema is documented in configs/scenarios/README.md. A scenario names the path, the
controller and its gain table, the vehicles and their initial conditions, the sensor and
link settings, and a set of *conditions* (nominal, d1, d2, disturbed, plus30, minus30, ...):
each condition adds disturbances or scales the plant's mass and inertia while the
controller keeps the nominal model.

Every error is a ConfigError naming the file, the key and the reason, and nothing runs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from onboard.config import ConfigError, ConfigReader, load_toml
from onboard.control.attitude_mode import COMMAND_MODES
from onboard.model.airframe import CONFIG_DIR

SCENARIO_DIR = CONFIG_DIR / "scenarios"
VEHICLE_DIR = CONFIG_DIR / "vehicles"
AXES = ("x", "y", "z")
TORQUE_DISTURBANCES = ("d1", "d2")
TORQUE_UNITS = ("rad/s2", "N*m")
START_MODES = ("airborne", "ground")
SETTLE_AFTER_PATH_S = 3.0


@dataclasses.dataclass(frozen=True)
class ForcePulseSpec:
    axis: str
    magnitude_n: float
    start_s: float
    duration_s: float


@dataclasses.dataclass(frozen=True)
class Condition:
    """A variation of the plant: disturbances and parameter uncertainty (truth only)."""
    name: str
    description: str = ""
    force_pulses: tuple[ForcePulseSpec, ...] = ()
    torque: str | None = None               # "d1" (3.27) or "d2" (3.28)
    # How d1/d2 enter the body (docs/errata.md E10): "rad/s2" adds J·d (d as an angular
    # acceleration, which reproduces the thesis' insensitivity to d in Table 3.2); "N*m"
    # adds d itself, the literal reading of k(x) in (3.10).
    torque_units: str = "rad/s2"
    mass_factor: float = 1.0
    inertia_factor: float = 1.0
    vehicles: tuple[int, ...] = ()           # the vehicles it acts on; () = every vehicle

    def acts_on(self, vehicle_id: int) -> bool:
        return not self.vehicles or vehicle_id in self.vehicles


# The thesis' conditions that mean the same in every scenario (Sections 3.3, 3.5, 5.3).
# `disturbed` depends on the path (pulse times differ), so each scenario defines it.
STANDARD_CONDITIONS = {
    "nominal": Condition("nominal", "no disturbance, nominal plant"),
    "d1": Condition("d1", "torque disturbance d1 (3.27) on the attitude", torque="d1"),
    "d2": Condition("d2", "torque disturbance d2 (3.28) on the attitude", torque="d2"),
    "d1-torque": Condition("d1-torque", "d1 (3.27) read literally as N·m on every body axis (docs/errata.md E10)",
                           torque="d1", torque_units="N*m"),
    "d2-torque": Condition("d2-torque", "d2 (3.28) read literally as N·m on every body axis (docs/errata.md E10)",
                           torque="d2", torque_units="N*m"),
    "plus30": Condition("plus30", "+30% mass and inertia in the plant", mass_factor=1.3, inertia_factor=1.3),
    "minus30": Condition("minus30", "-30% mass and inertia in the plant", mass_factor=0.7, inertia_factor=0.7),
    # Section 5.3.1.2: the quaternion IBS runs "recover no more than ±15%".
    "plus15": Condition("plus15", "+15% mass and inertia in the plant", mass_factor=1.15, inertia_factor=1.15),
    "minus15": Condition("minus15", "-15% mass and inertia in the plant", mass_factor=0.85, inertia_factor=0.85),
    # Sections 4.4 and 4.7: the formation runs' ±20 %.
    "plus20": Condition("plus20", "+20% mass and inertia in the plant", mass_factor=1.2, inertia_factor=1.2),
    "minus20": Condition("minus20", "-20% mass and inertia in the plant", mass_factor=0.8, inertia_factor=0.8),
}


@dataclasses.dataclass(frozen=True)
class FollowerSpec:
    """One follower's formation: whom it follows and its (d, ρ, σ) to it (thesis 4.2.1)."""
    follows: int
    distance_m: float
    incidence_rad: float
    bearing_rad: float


@dataclasses.dataclass(frozen=True)
class FormationSpec:
    """[formation]: the leader, the team's shape and every follower's geometry; the tracker's
    timeout and the separation guard's distance (docs/formation.md)."""
    leader: int
    shape: str                               # "star" or "chain"
    frame: str                               # "heading" or "attitude" (formation.FormationGeometry)
    timeout_s: float
    min_separation_m: float
    followers: dict                          # vehicle id -> FollowerSpec


FORMATION_SHAPES = ("star", "chain")
FORMATION_FRAMES = ("heading", "attitude")


@dataclasses.dataclass(frozen=True)
class VehicleSpec:
    id: int
    airframe_path: Path
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    start: str                               # "airborne" (rotors at hover) or "ground"
    controller: str = ""                     # this vehicle's law; the scenario's [controller] when unset
    gains: str = ""
    command_mode: str = ""                   # "thrust-torque" | "attitude"; the scenario's [controller] when unset


@dataclasses.dataclass(frozen=True)
class ImuSettings:
    gyro_noise_rad_s: float = 0.002
    accel_noise_m_s2: float = 0.05
    gyro_bias_rad_s: float = 0.0
    period_ms: int = 10                      # subscribed IMU period (100 Hz, as the thesis' set-up)


@dataclasses.dataclass(frozen=True)
class MocapSettings:
    rate_hz: float = 50.0
    latency_s: float = 0.005
    position_noise_m: float = 0.0005
    rotation_noise_rad: float = 0.001
    dropout: float = 0.0
    outage_start_s: float | None = None      # plant time at which the stream stops ...
    outage_duration_s: float = float("inf")  # ... for this long


@dataclasses.dataclass(frozen=True)
class LinkSettings:
    baud: int = 57600
    latency_s: float = 0.002
    loss: float = 0.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    file: Path
    description: str
    thesis_ref: str
    path: str
    controller: str
    gains: str
    control_rate_hz: float
    duration_s: float
    capture_s: float
    kind: str                                 # "path" or "attitude"
    seed: int
    vehicles: tuple[VehicleSpec, ...]
    conditions: dict[str, Condition]
    imu: ImuSettings
    mocap: MocapSettings
    link: LinkSettings
    iterations: int | None = None             # iLQR iterations per control step ([controller] iterations)
    formation: FormationSpec | None = None    # [formation]: a leader–follower team
    mavlink_link: object = None               # [mavlink_link]: sim_vehicle.links.impairment.Impairment between vehicles
    command_mode: str = "thrust-torque"       # [controller] command_mode (onboard.control.attitude_mode)

    @property
    def controller_options(self) -> dict:
        """Options of the scenario's [controller] for onboard.control.make_controller."""
        return {} if self.iterations is None else {"iterations": self.iterations}

    def options_for(self, spec: VehicleSpec) -> dict:
        """The [controller] options apply to the vehicles that fly the scenario's controller;
        a vehicle with a controller of its own takes that controller's defaults."""
        return self.controller_options if spec.controller == self.controller else {}

    def command_mode_for(self, spec: VehicleSpec) -> str:
        """A vehicle's command mode: its own [[vehicles]] command_mode, else the [controller]'s."""
        return spec.command_mode or self.command_mode

    def with_command_mode(self, mode: str | None) -> "Scenario":
        """The same scenario with every vehicle in command mode `mode` (sim_vehicle fly
        --command-mode); ValueError for an unknown mode."""
        if mode is None:
            return self
        from onboard.control.attitude_mode import check_command_mode
        check_command_mode(mode)
        return dataclasses.replace(self, command_mode=mode,
                                   vehicles=tuple(dataclasses.replace(v, command_mode="") for v in self.vehicles))

    def with_iterations(self, iterations: int | None) -> "Scenario":
        """The same scenario with another iLQR iteration count (checked like the file's)."""
        if iterations is None:
            return self
        sc = dataclasses.replace(self, iterations=int(iterations))
        _build_controller(sc.controller, sc.gains, sc.controller_options)
        return sc

    def condition(self, name: str) -> Condition:
        try:
            return self.conditions[name]
        except KeyError:
            raise ConfigError(self.file, "conditions",
                              f"scenario {self.name!r} has no condition {name!r} "
                              f"(available: {', '.join(sorted(self.conditions))})") from None


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path: str) -> Path:
    """A scenario name from configs/scenarios/ or a path to a TOML file."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise ConfigError(path, "", f"no scenario named {name_or_path!r} "
                                    f"(available: {', '.join(available_scenarios())})")
    return path


def _read_condition(name: str, cfg: ConfigReader) -> Condition:
    pulses = []
    for p in cfg.tables("force_pulses"):
        pulses.append(ForcePulseSpec(
            axis=p.string("axis", choices=list(AXES)),
            magnitude_n=p.number("magnitude_n"),
            start_s=p.number("start_s", min=0.0),
            duration_s=p.number("duration_s", min=0.0, strict_min=True),
        ))
        p.reject_unknown()
    torque = cfg.raw("torque", None)
    if torque is not None:
        torque = cfg.string("torque", choices=list(TORQUE_DISTURBANCES))
    cond = Condition(
        name=name,
        description=cfg.string("description", ""),
        force_pulses=tuple(pulses),
        torque=torque,
        torque_units=cfg.string("torque_units", "rad/s2", choices=list(TORQUE_UNITS)),
        mass_factor=cfg.number("mass_factor", 1.0, min=0.0, strict_min=True),
        inertia_factor=cfg.number("inertia_factor", 1.0, min=0.0, strict_min=True),
        vehicles=tuple(int(v) for v in cfg.raw("vehicles", [])),
    )
    cfg.reject_unknown()
    return cond


def _read_vehicle(cfg: ConfigReader, index: int, controller: str, gains: str, options: dict) -> VehicleSpec:
    airframe = cfg.string("airframe", "hummingbird")
    airframe_path = VEHICLE_DIR / f"{airframe}.toml"
    if not airframe_path.exists():
        raise cfg.error("airframe", f"no airframe file {airframe_path.name} in configs/vehicles")
    q = cfg.vector("quaternion", 4, [1.0, 0.0, 0.0, 0.0])
    norm = sum(v * v for v in q) ** 0.5
    if abs(norm - 1.0) > 1e-6:
        raise cfg.error("quaternion", f"must be a unit quaternion (norm {norm:.6f})")
    cfg.raw("formation", None)                # read by _read_formation
    spec = VehicleSpec(
        id=cfg.integer("id", index + 1, min=1, max=254),
        airframe_path=airframe_path,
        position_m=tuple(cfg.vector("position_m", 3, [0.0, 0.0, 0.0])),
        quaternion=tuple(q),
        start=cfg.string("start", "airborne", choices=list(START_MODES)),
        controller=cfg.string("controller", controller),
        gains=cfg.string("gains", gains if not cfg.has("controller") else ""),
        command_mode=cfg.string("command_mode", "", choices=list(COMMAND_MODES)) if cfg.has("command_mode") else "",
    )
    if (spec.controller, spec.gains) != (controller, gains):
        if not spec.gains:
            raise cfg.error("gains", f"a vehicle with its own controller ({spec.controller!r}) needs its own gains")
        _check_controller(cfg, spec.controller, spec.gains, options if spec.controller == controller else {})
    cfg.reject_unknown()
    return spec


def load_scenario(name_or_path: str) -> Scenario:
    """Read and validate a scenario; raises ConfigError(file, key, reason)."""
    path = resolve_scenario_path(name_or_path)
    cfg = ConfigReader(load_toml(path), path)

    controller = cfg.table("controller")
    ctrl_name = controller.string("name")
    gains = controller.string("gains")
    rate = controller.number("rate_hz", 50.0, min=1.0, max=1000.0)
    iterations = controller.integer("iterations", min=1, max=50) if controller.has("iterations") else None
    command_mode = controller.string("command_mode", "thrust-torque", choices=list(COMMAND_MODES))
    options = {} if iterations is None else {"iterations": iterations}
    controller.reject_unknown()
    _check_controller(controller, ctrl_name, gains, options, key="iterations" if options else "gains")

    path_cfg = cfg.table("path")
    path_name = path_cfg.string("name")
    path_cfg.reject_unknown()
    _check_path(path_cfg, path_name)

    vehicles = tuple(_read_vehicle(v, i, ctrl_name, gains, options) for i, v in enumerate(cfg.tables("vehicles")))
    if not vehicles:
        raise cfg.error("vehicles", "at least one [[vehicles]] entry is required")
    ids = [v.id for v in vehicles]
    if len(set(ids)) != len(ids):
        raise cfg.error("vehicles", f"vehicle ids must be unique (got {ids})")

    formation = _read_formation(cfg, vehicles) if cfg.has("formation") else None
    from sim_vehicle.links.impairment import Impairment, impairment_from_config
    mavlink_link = (impairment_from_config(cfg.table("mavlink_link")) if cfg.has("mavlink_link")
                    else Impairment.none())

    conditions = dict(STANDARD_CONDITIONS)
    cond_cfg = cfg.table("conditions", required=False)
    for name in list(cond_cfg.data):
        conditions[name] = _read_condition(name, cond_cfg.table(name))
        unknown = sorted(set(conditions[name].vehicles) - set(ids))
        if unknown:
            raise cond_cfg.table(name).error("vehicles", f"no vehicle with id {unknown} (ids: {ids})")

    sensors = cfg.table("sensors", required=False)
    imu_cfg = sensors.table("imu", required=False)
    imu = ImuSettings(
        gyro_noise_rad_s=imu_cfg.number("gyro_noise_rad_s", ImuSettings.gyro_noise_rad_s, min=0.0),
        accel_noise_m_s2=imu_cfg.number("accel_noise_m_s2", ImuSettings.accel_noise_m_s2, min=0.0),
        gyro_bias_rad_s=imu_cfg.number("gyro_bias_rad_s", ImuSettings.gyro_bias_rad_s),
        period_ms=imu_cfg.integer("period_ms", ImuSettings.period_ms, min=1, max=1000),
    )
    imu_cfg.reject_unknown()
    mocap_cfg = sensors.table("mocap", required=False)
    mocap = MocapSettings(
        rate_hz=mocap_cfg.number("rate_hz", MocapSettings.rate_hz, min=1.0, max=100.0),
        latency_s=mocap_cfg.number("latency_s", MocapSettings.latency_s, min=0.0, max=1.0),
        position_noise_m=mocap_cfg.number("position_noise_m", MocapSettings.position_noise_m, min=0.0),
        rotation_noise_rad=mocap_cfg.number("rotation_noise_rad", MocapSettings.rotation_noise_rad, min=0.0),
        dropout=mocap_cfg.number("dropout", MocapSettings.dropout, min=0.0, max=1.0),
        outage_start_s=(mocap_cfg.number("outage_start_s", min=0.0) if mocap_cfg.has("outage_start_s")
                        else mocap_cfg.raw("outage_start_s", None)),
        outage_duration_s=(mocap_cfg.number("outage_duration_s", min=0.0, strict_min=True)
                           if mocap_cfg.has("outage_duration_s") else float("inf")),
    )
    mocap_cfg.reject_unknown()
    sensors.reject_unknown()
    link_cfg = cfg.table("link", required=False)
    link = LinkSettings(
        baud=link_cfg.integer("baud", LinkSettings.baud, min=1200, max=1_000_000),
        latency_s=link_cfg.number("latency_s", LinkSettings.latency_s, min=0.0, max=2.0),
        loss=link_cfg.number("loss", LinkSettings.loss, min=0.0, max=1.0),
    )
    link_cfg.reject_unknown()

    # Without duration_s a flight lasts as long as its path plus time to settle after it.
    duration = cfg.number("duration_s", None, min=0.0, strict_min=True) if cfg.has("duration_s") else None
    if duration is None:
        cfg.raw("duration_s", None)
        from onboard.guidance.paths import make_path
        duration = make_path(path_name).duration_s + SETTLE_AFTER_PATH_S
    capture = cfg.number("capture_s", 3.0, min=0.0)
    if capture >= duration:
        raise cfg.error("capture_s", f"must be shorter than duration_s ({duration:g} s)")
    scenario = Scenario(
        name=cfg.string("name", path.stem),
        file=path,
        description=cfg.string("description", ""),
        thesis_ref=cfg.string("thesis", ""),
        path=path_name,
        controller=ctrl_name,
        gains=gains,
        control_rate_hz=rate,
        duration_s=duration,
        capture_s=capture,
        kind=cfg.string("kind", "path", choices=["path", "attitude"]),
        seed=cfg.integer("seed", 1, min=0),
        vehicles=vehicles,
        conditions=conditions,
        imu=imu,
        mocap=mocap,
        link=link,
        iterations=iterations,
        formation=formation,
        mavlink_link=mavlink_link,
        command_mode=command_mode,
    )
    cfg.reject_unknown()
    return scenario


def _read_formation(cfg: ConfigReader, vehicles) -> FormationSpec:
    """[formation] plus each follower's optional `formation = {distance_m, incidence_deg,
    bearing_deg}` in its [[vehicles]] entry (defaults: the [formation] table's)."""
    import math

    from onboard.guidance.formation import chain_and_star
    f = cfg.table("formation")
    ids = [v.id for v in vehicles]
    leader = f.integer("leader", ids[0], min=1, max=254)
    if leader not in ids:
        raise f.error("leader", f"no vehicle with id {leader} (ids: {ids})")
    if len(ids) < 2:
        raise cfg.error("vehicles", "a formation needs a leader and at least one follower")
    shape = f.string("shape", "star", choices=list(FORMATION_SHAPES))
    frame = f.string("frame", "heading", choices=list(FORMATION_FRAMES))
    d = f.number("distance_m", 2.0, min=0.0)
    rho = f.number("incidence_deg", 0.0, min=-90.0, max=90.0)
    sigma = f.number("bearing_deg", 0.0, min=-180.0, max=180.0)
    timeout = f.number("timeout_s", 1.0, min=0.05, strict_min=True, max=60.0)
    sep = f.number("min_separation_m", 0.8, min=0.1, max=5.0)     # TDM_SEP_MIN's range
    f.reject_unknown()
    followers_ids = [i for i in ids if i != leader]
    follows = chain_and_star(followers_ids, shape, leader_id=leader)
    followers = {}
    for i, v in zip(ids, cfg.tables("vehicles")):
        if i == leader:
            if v.has("formation"):
                raise v.error("formation", "the leader flies the path; only followers have a formation")
            continue
        g = v.table("formation", required=False)
        followers[i] = FollowerSpec(
            follows=int(follows[i]),
            distance_m=g.number("distance_m", d, min=0.0),
            incidence_rad=math.radians(g.number("incidence_deg", rho, min=-90.0, max=90.0)),
            bearing_rad=math.radians(g.number("bearing_deg", sigma, min=-180.0, max=180.0)),
        )
        g.reject_unknown()
    return FormationSpec(leader=leader, shape=shape, frame=frame, timeout_s=timeout,
                         min_separation_m=sep, followers=followers)


def _build_controller(name: str, gains: str, options: dict):
    from onboard.control import make_controller
    from onboard.model.airframe import load_airframe
    return make_controller(name, load_airframe(), gains, **options)


def _check_controller(cfg: ConfigReader, name: str, gains: str, options: dict | None = None,
                      key: str = "gains") -> None:
    """The controller exists, its gain table loads and takes the options (refused here)."""
    from onboard.control import CONTROLLERS
    key_name = "name" if cfg.has("name") else "controller"
    if name not in CONTROLLERS:
        raise cfg.error(key_name, f"unknown controller {name!r} (available: {', '.join(sorted(CONTROLLERS))})")
    try:
        _build_controller(name, gains, options or {})
    except ConfigError as exc:
        if exc.key == gains:
            # The gain file has no table of that name: the scenario's value is wrong, so
            # name the scenario file and its key (an error inside the table keeps naming
            # the gain file and the table's key, e.g. "path1.k_q").
            raise cfg.error("gains", exc.reason) from None
        raise
    except (KeyError, ValueError) as exc:
        raise cfg.error(key, str(exc)) from None


def _check_path(cfg: ConfigReader, name: str) -> None:
    from onboard.guidance.paths import PATHS
    if name not in PATHS:
        raise cfg.error("name", f"unknown path {name!r} (available: {', '.join(sorted(PATHS))})")

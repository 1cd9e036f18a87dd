"""Airframe parameters: one TOML file per airframe, loaded into SI units.

`Airframe` is what the plant (sim_vehicle) and the design models (onboard) share. Rotor
speeds are rad/s inside; the thrust and moment coefficients are converted from the per-rpm²
values of the thesis (3.50)/(3.51) once, here.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from onboard.config import ConfigReader, load_toml

RPM_TO_RAD_S = 2.0 * np.pi / 60.0
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_AIRFRAME = CONFIG_DIR / "vehicles" / "hummingbird.toml"


@dataclasses.dataclass(frozen=True)
class Airframe:
    name: str
    mass_kg: float
    gravity_m_s2: float
    arm_length_m: float
    inertia_kg_m2: np.ndarray          # (3,) Jx, Jy, Jz
    rotor_inertia_kg_m2: float
    thrust_coeff_n_per_rad_s2: float   # f_i = k_f Ω_i² (3.50), Ω in rad/s
    moment_coeff_nm_per_rad_s2: float  # M_i = k_M Ω_i² (3.51)
    motor_bandwidth_1_s: float         # K_m of (3.52)
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    rotor_speed_idle_rad_s: float
    rotor_position_m: np.ndarray       # (4, 2) x, y in the body frame
    rotor_spin: np.ndarray             # (4,) +1 counter-clockwise seen from above

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return float(np.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coeff_n_per_rad_s2)))

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_coeff_n_per_rad_s2 * self.rotor_speed_max_rad_s ** 2

    def allocation_matrix(self) -> np.ndarray:
        """A with [f, τx, τy, τz] = A Ω², derived from τ = Σ r_i × f_i + drag moments.

        Thrust f_i = k_f Ω_i² along body z at r_i = (x_i, y_i, 0): r × f = (y_i f_i, −x_i f_i, 0).
        A rotor spinning counter-clockwise (+z) feels drag −k_M Ω² about z, so the body gets
        −spin_i k_M Ω_i². With the positions of hummingbird.toml this is (A.27)/(A.38).
        """
        kf, km = self.thrust_coeff_n_per_rad_s2, self.moment_coeff_nm_per_rad_s2
        x, y = self.rotor_position_m[:, 0], self.rotor_position_m[:, 1]
        return np.vstack([
            kf * np.ones(4),
            kf * y,
            -kf * x,
            -km * self.rotor_spin.astype(float),
        ])

    def scaled(self, mass_factor: float = 1.0, inertia_factor: float = 1.0) -> "Airframe":
        """The same airframe with mass and inertia scaled (parameter-uncertainty runs)."""
        return dataclasses.replace(self, mass_kg=self.mass_kg * mass_factor,
                                   inertia_kg_m2=self.inertia_kg_m2 * inertia_factor)


def load_airframe(path: str | Path = DEFAULT_AIRFRAME) -> Airframe:
    """Load and validate an airframe file; raises ConfigError naming file, key and reason."""
    path = Path(path)
    cfg = ConfigReader(load_toml(path), path)

    def value(name: str, **limits) -> float:
        return cfg.table(name).number("value", **limits)

    rpm_min = value("rotor_speed_min", min=0.0)
    rpm_max = value("rotor_speed_max", min=0.0, strict_min=True)
    rpm_idle = value("rotor_speed_idle", min=0.0)
    if not rpm_min < rpm_max:
        raise cfg.error("rotor_speed_max.value", f"must exceed rotor_speed_min ({rpm_min:g} rpm)")
    rotors = cfg.table("rotors")
    arm = value("arm_length", min=0.0, strict_min=True)
    px = rotors.vector("position_x", 4)
    py = rotors.vector("position_y", 4)
    spin = rotors.vector("spin", 4)
    if sorted(spin) != [-1.0, -1.0, 1.0, 1.0]:
        raise rotors.error("spin", "needs two rotors of each direction (+1 and -1)")
    inertia = cfg.table("inertia").vector("value", 3, min=0.0, strict_min=True)
    kf_rpm = value("thrust_coefficient", min=0.0, strict_min=True)
    km_rpm = value("moment_coefficient", min=0.0, strict_min=True)
    per_rpm2 = 1.0 / RPM_TO_RAD_S ** 2
    return Airframe(
        name=cfg.string("name"),
        mass_kg=value("mass", min=0.0, strict_min=True),
        gravity_m_s2=value("gravity", min=0.0, strict_min=True),
        arm_length_m=arm,
        inertia_kg_m2=np.array(inertia),
        rotor_inertia_kg_m2=value("rotor_inertia", min=0.0),
        thrust_coeff_n_per_rad_s2=kf_rpm * per_rpm2,
        moment_coeff_nm_per_rad_s2=km_rpm * per_rpm2,
        motor_bandwidth_1_s=value("motor_time_constant_inverse", min=0.0, strict_min=True),
        rotor_speed_min_rad_s=rpm_min * RPM_TO_RAD_S,
        rotor_speed_max_rad_s=rpm_max * RPM_TO_RAD_S,
        rotor_speed_idle_rad_s=rpm_idle * RPM_TO_RAD_S,
        rotor_position_m=np.column_stack([px, py]) * arm,
        rotor_spin=np.array(spin, dtype=np.int64),
    )

"""Fuzz target: the airframe TOML loader (onboard/model/airframe.py ``load_airframe``).
Input: the file's bytes. A bad file must raise ConfigError; a loaded airframe must be one
the models can use (positive finite mass, inertia, coefficients; a hover speed inside the
rotor range is not required — that is a flight-envelope question, not a file one)."""

import math

import _harness

with _harness.instrumented(__name__):
    import numpy as np
    from onboard.model.airframe import load_airframe

TARGET = "airframe"


def TestOneInput(data: bytes) -> None:
    a = _harness.load_or_refuse("airframe.toml", data, load_airframe)
    if a is None:
        return
    for v in (a.mass_kg, a.gravity_m_s2, a.arm_length_m, a.thrust_coeff_n_per_rad_s2,
              a.moment_coeff_nm_per_rad_s2, a.rotor_speed_max_rad_s):
        assert math.isfinite(v) and v > 0.0, a
    assert np.all(np.isfinite(a.inertia_kg_m2)) and np.all(a.inertia_kg_m2 > 0.0), a
    assert a.rotor_speed_min_rad_s < a.rotor_speed_max_rad_s, a
    assert np.all(np.isfinite(a.allocation_matrix())), a


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

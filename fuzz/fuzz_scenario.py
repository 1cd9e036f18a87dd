"""Fuzz target: the scenario TOML loader (sim_vehicle/experiments/scenario.py ``load_scenario``).
Input: the file's bytes. A bad file must raise ConfigError (file, key, reason) — nothing
else; airframe and gain files it names are the committed ones of configs/."""

import _harness

with _harness.instrumented(__name__):
    from onboard.config import ConfigError
    from sim_vehicle.experiments.scenario import load_scenario

TARGET = "scenario"


def TestOneInput(data: bytes) -> None:
    path = _harness.scratch_file("scenario.toml", data)
    try:
        sc = load_scenario(str(path))
    except ConfigError as exc:
        assert exc.reason, exc
        return
    assert sc.vehicles


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

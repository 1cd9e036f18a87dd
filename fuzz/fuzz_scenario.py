"""Fuzz target: the scenario TOML loader (sim_vehicle/experiments/scenario.py ``load_scenario``).
Input: the file's bytes. A bad file must raise ConfigError (file, key, reason) — nothing
else; airframe and gain files it names are the committed ones of configs/."""

import _harness

with _harness.instrumented(__name__):
    from sim_vehicle.experiments.scenario import load_scenario

TARGET = "scenario"


def TestOneInput(data: bytes) -> None:
    sc = _harness.load_or_refuse("scenario.toml", data, lambda path: load_scenario(str(path)))
    if sc is None:
        return
    assert sc.vehicles


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

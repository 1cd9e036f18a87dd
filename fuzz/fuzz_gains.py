"""Fuzz target: the gain TOML loaders of every controller (onboard/control/*.py
``load_gains`` through onboard/config.py). Input: byte 0 chooses the controller, byte 1 the
family, the rest is the gains file. A bad file must raise ConfigError — nothing else."""

import _harness

with _harness.instrumented(__name__):
    from onboard.control import hinf_euler, hinf_quat, ibs, ilqr, lqr, pd2

TARGET = "gains"
MODULES = (pd2, lqr, ilqr, ibs, hinf_euler, hinf_quat)


def TestOneInput(data: bytes) -> None:
    if len(data) < 2:
        return
    module = MODULES[data[0] % len(MODULES)]
    family = module.FAMILIES[data[1] % len(module.FAMILIES)]
    gains = _harness.load_or_refuse("gains.toml", data[2:], lambda path: module.load_gains(family, path))
    if gains is None:
        return
    assert gains.family == family


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

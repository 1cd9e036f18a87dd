"""Every input a fuzzer found that broke a parser or handler, replayed (fuzz/regressions/).

A file ``<target>-<what>`` is an input of fuzz/fuzz_<target>.py; each was a crash (an
exception escaping the parser, or an invariant broken) before the fix named in its test
below, and must now pass its harness. The direct tests say what the fix does."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from onboard.config import ConfigError, load_toml
from onboard.model.airframe import load_airframe

FUZZ = Path(__file__).resolve().parents[2] / "fuzz"
sys.path.insert(0, str(FUZZ))
REGRESSIONS = sorted((FUZZ / "regressions").iterdir())


@pytest.mark.parametrize("path", REGRESSIONS, ids=[p.name for p in REGRESSIONS])
def test_regression_input_passes_its_harness(path):
    target = path.name.split("-", 1)[0]
    harness = importlib.import_module(f"fuzz_{target}")
    harness.TestOneInput(path.read_bytes())


def test_toml_that_is_not_utf8_is_a_config_error(tmp_path):
    # fuzz_airframe / fuzz_scenario / fuzz_gains: tomllib let UnicodeDecodeError through
    p = tmp_path / "a.toml"
    p.write_bytes((FUZZ / "regressions" / "airframe-not-utf8.toml").read_bytes())
    with pytest.raises(ConfigError) as e:
        load_airframe(p)
    assert "not UTF-8" in e.value.reason and str(p) in str(e.value)
    with pytest.raises(ConfigError):
        load_toml(tmp_path)          # a directory: OSError, not a traceback

"""The fuzz harnesses cannot rot: each one (fuzz/fuzz_<target>.py) runs over its committed
seed corpus and a few hundred mutations of it (seeded, so the same inputs every run), and
must return normally for every input (the harness' invariants hold). The long runs are
``make fuzz`` (fuzz/README.md)."""

from __future__ import annotations

import importlib
import random
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).resolve().parents[2] / "fuzz"
sys.path.insert(0, str(FUZZ))

TARGETS = sorted(p.stem.removeprefix("fuzz_") for p in FUZZ.glob("fuzz_*.py"))
# mutations per harness: the autopilot one flies a vehicle for each input
MUTATIONS = {"autopilot": 10, "scenario": 60, "hlp": 100}
DEFAULT_MUTATIONS = 200


def _mutations(seeds: list[bytes], n: int, rng: random.Random) -> list[bytes]:
    out = []
    for _ in range(n):
        b = bytearray(rng.choice(seeds))
        for _ in range(rng.randint(1, 6)):
            op = rng.randrange(4)
            if op == 0 and b:
                b[rng.randrange(len(b))] = rng.randrange(256)
            elif op == 1:
                b.insert(rng.randrange(len(b) + 1), rng.choice((0, 0xFF, 0x7F, 0x80, 0x2E, 0x0A)))
            elif op == 2 and b:
                del b[rng.randrange(len(b))]
            elif b:
                i = rng.randrange(len(b))
                b[i:i] = b[i:i + rng.randint(1, 16)]
        out.append(bytes(b))
    return out


def test_every_target_has_a_corpus():
    assert TARGETS, "no harnesses found"
    for t in TARGETS:
        corpus = FUZZ / "corpus" / t
        files = list(corpus.iterdir()) if corpus.is_dir() else []
        assert files, f"fuzz/corpus/{t} is empty"
        assert sum(f.stat().st_size for f in files) < 16_000, f"fuzz/corpus/{t} is not small"


@pytest.mark.parametrize("target", TARGETS)
def test_harness_over_corpus_and_mutations(target):
    harness = importlib.import_module(f"fuzz_{target}")
    seeds = [f.read_bytes() for f in sorted((FUZZ / "corpus" / target).iterdir())]
    rng = random.Random(f"tandem-fuzz-{target}")
    for data in seeds + _mutations(seeds, MUTATIONS.get(target, DEFAULT_MUTATIONS), rng):
        harness.TestOneInput(data)


def test_autopilot_harness_invariants_catch_what_they_claim_to():
    """The autopilot harness would notice a wrong vehicle: each invariant, broken on purpose."""
    import numpy as np
    from pymavlink.dialects.v20 import common as M
    from onboard.flight import Mode
    fa = importlib.import_module("fuzz_autopilot")
    sim = fa._snapshot_clone(fa._start(0))
    assert sim.core.mode is Mode.ON_GROUND
    watch = fa._Watch(sim)
    # 3. commands to the HLP
    watch.check_command(1.0, np.zeros(3))
    for thrust, torque in ((float("nan"), np.zeros(3)), (watch.max_thrust * 1.01, np.zeros(3)),
                           (-0.1, np.zeros(3)), (1.0, np.array([0.0, float("inf"), 0.0])),
                           (1.0, np.array([0.0, 0.0, 2 * watch.max_torque_z]))):
        with pytest.raises(fa.Violation):
            watch.check_command(thrust, torque)
    # 2. the mode table: no take-off straight from the floor without arming
    with pytest.raises(fa.Violation, match="ON_GROUND -> TAKEOFF"):
        sim.core._set_mode(sim.t, Mode.TAKEOFF, "info", None)
    # 4. a refusal that changed something
    before = fa._state(sim)
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = M.MAVLink_command_ack_message(M.MAV_CMD_NAV_LAND, M.MAV_RESULT_DENIED)
    fa._check_refusal(msg, [ack], before, before)
    changed = (Mode.LANDING,) + before[1:]
    with pytest.raises(fa.Violation, match="refused"):
        fa._check_refusal(msg, [ack], before, changed)
    # 5. parameters in range
    fa._check_params(sim)
    i = sim.ap.params.index_of("MIS_TAKEOFF_ALT")
    sim.ap.params._values[i] = float("nan")
    with pytest.raises(fa.Violation, match="MIS_TAKEOFF_ALT"):
        fa._check_params(sim)


def test_every_module_a_fuzzer_reports_coverage_of_is_instrumented():
    # fuzz/_harness.py leaves modules that import numba uninstrumented: a numba kernel moved
    # into a decoder's module would silently blind its fuzzer (the Vicon decoder's once was)
    import _harness
    import coverage_report

    excluded = {m.replace(".", "/") + ".py" for m in _harness._numba_modules()}
    blind = {t: sorted(set(mods) & excluded) for t, mods in coverage_report.TARGET_MODULES.items()}
    assert not {t: m for t, m in blind.items() if m}, blind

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

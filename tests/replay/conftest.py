"""The recordings tests/replay/test_replay.py replays: the golden ones, and those of every
``--replay-dir DIR`` (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "golden"


def pytest_generate_tests(metafunc):
    if "recording_path" in metafunc.fixturenames:
        paths = sorted(GOLDEN.glob("*.mcap"))
        for d in metafunc.config.getoption("--replay-dir"):
            found = sorted(Path(d).glob("*.mcap"))
            if not found:
                raise ValueError(f"--replay-dir {d}: no *.mcap recording there")
            paths += found
        metafunc.parametrize("recording_path", paths, ids=[p.name for p in paths])

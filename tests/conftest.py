"""Options of the whole suite.

``--replay-dir DIR``: every ``*.mcap`` recording in DIR (a lab's own flights, recorded with
``onboard ... --record``) becomes a test of tests/replay/test_replay.py, replayed through the
code under test like the golden recordings (docs/recording.md).
"""

from __future__ import annotations


def pytest_addoption(parser):
    parser.addoption("--replay-dir", action="append", default=[], metavar="DIR",
                     help="also replay every *.mcap recording in DIR as a regression test (repeatable)")

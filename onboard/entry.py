"""The `onboard` command: the flight software (onboard/cli.py), or one of its tools —

    onboard --vehicle ... --path ... --gains ...      the flight (onboard/cli.py)
    onboard replay FILE.mcap ...                       replay a recording (docs/recording.md)
    onboard capture-to-mcap IN.cap OUT.mcap            a TNDMCAP capture as MCAP

A module of its own so that the replay, which builds nodes with onboard/cli.py, and the
flight command do not import each other.
"""

from __future__ import annotations

import sys


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "replay":
        from onboard.recording.cli import replay_main
        return replay_main(argv[1:])
    if argv and argv[0] == "capture-to-mcap":
        from onboard.recording.cli import capture_to_mcap_main
        return capture_to_mcap_main(argv[1:])
    from onboard.cli import main as flight_main
    return flight_main(argv)


if __name__ == "__main__":
    sys.exit(main())

"""The ground-station CLI. It arrives with the MAVLink autopilot; until then it says so."""

import sys


def main(argv=None) -> int:
    print("gcs: the ground station is not available yet; it comes with the MAVLink autopilot "
          "(see README, 'Roadmap').", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())

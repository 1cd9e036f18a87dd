"""Tandem's ground station: a MAVLink client for a team of PX4-like vehicles.

Programmatic API (no printing; every call blocks its thread and raises ``GcsError``)::

    from gcs import Team
    with Team(["udpin:0.0.0.0:14550"]) as team:
        for v in team.wait_for_vehicles(timeout_s=3.0):
            v.arm(); v.takeoff(1.5); v.wait_takeoff(1.5, timeout_s=60)

The command line (``gcs``, ``gcs.cli.main``) is a thin printing layer over it; see
gcs/README.md.
"""

from gcs.errors import GcsError
from gcs.vehicle import HomePosition, Param, VehicleLink, VehicleStatus
from gcs.team import DEFAULT_URL, Team

__all__ = ["GcsError", "Team", "VehicleLink", "VehicleStatus", "Param", "HomePosition",
           "DEFAULT_URL"]

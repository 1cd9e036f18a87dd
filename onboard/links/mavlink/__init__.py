"""MAVLink autopilot surface of the onboard process (DESIGN.md §7, mavlink_autopilot.md).

Pure helpers live here so that the autopilot and its tests share them:

* ``frames``    — the only place where Tandem's z-up world / FLU body frames meet MAVLink's
  NED / FRD (DESIGN.md §3: "convert only at the MAVLink boundary, in one module").
* ``px4_modes`` — PX4 ``custom_mode`` / ``base_mode`` encoding, because MAVSDK, pymavlink and
  QGroundControl decode modes PX4-style for ``MAV_AUTOPILOT_PX4``.
* ``params``    — the parameter micro-service and Tandem's parameter table.
* ``missions``  — the vehicle side of the mission micro-service.
* ``commands``  — COMMAND_LONG / COMMAND_INT dispatch: one COMMAND_ACK per command, idempotent retries.
* ``streams``   — per-link message-rate scheduler and the telemetry messages built from a VehicleState.

The services are pure (time injected, pymavlink message objects in and out); the autopilot
that runs them on real links comes with the MAVLink autopilot issue.
"""

"""The AscTec autopilot board: HLP + LLP on one 1 ms tick, with event skipping.

`AutopilotBoard.update(tick, x, specific_force)` runs the HLP mainloop (parse, timeouts,
motor sequence, telemetry) and then the LLP mainloop for that tick and returns the
downlink bytes. `next_event_tick(tick)` is the first later tick at which the board may
change its rotor command or emit something: a runner can advance the plant to it in one
call while the rotor command is constant. While the LLP's own controller (CONTROL_LL,
emergency) or a stick timer runs, that is the very next tick.
"""

from __future__ import annotations

import numpy as np

from onboard.model.airframe import Airframe
from sim_vehicle.firmware.hlp import Hlp
from sim_vehicle.firmware.llp import Llp
from sim_vehicle.firmware.settings import FirmwareSettings


class AutopilotBoard:
    def __init__(self, airframe: Airframe, settings: FirmwareSettings | None = None, *,
                 seed: int = 0, airborne: bool = False, boot_height_m: float = 0.0):
        """`airframe`: what the firmware believes (mixer, inertia, mass). `airborne`: the
        run starts in flight — motors on and the HLP in control holding a hover command
        until the first control packet (the command timeout runs from t = 0)."""
        self.settings = settings or FirmwareSettings()
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        self.llp = Llp(airframe, self.settings.llp, self.settings.sensors, rng=rng,
                       motors_on=airborne, boot_height_m=boot_height_m)
        self.hlp = Hlp(airframe, self.llp, self.settings.hlp, in_control=airborne,
                       hover_command=airborne)
        if airborne:
            # the hover command must reach the LLP before the plant's first step
            self.hlp._write_llp_command(0)
            self.llp.update(0, self.hlp.command, np.zeros(17), np.zeros(3))

    @property
    def rotor_command_rad_s(self) -> np.ndarray:
        return self.llp.rotor_command_rad_s

    def receive(self, data: bytes, tick: int) -> None:
        self.hlp.receive(data, tick)

    def update(self, tick: int, x: np.ndarray, specific_force) -> bytes:
        out = self.hlp.update(tick, x, specific_force)
        self.llp.update(tick, self.hlp.command, x, specific_force)
        return out

    def next_event_tick(self, tick: int) -> int:
        if self.llp.needs_tick:
            return tick + 1
        return self.hlp.next_event_tick(tick)

    def counters(self) -> dict[str, int]:
        h, l, p = self.hlp, self.llp, self.hlp.parser
        return {"rx_packets": h.rx_packets, "rx_packets_good": h.rx_packets_good,
                **{f"rx_{k}": v for k, v in p.stats().items()},
                "control_packets": h.control_packets, "command_timeouts": h.command_timeouts,
                "motor_starts": l.motor_starts, "motor_stops": l.motor_stops,
                "emergencies": l.emergencies, "touchdowns": l.touchdowns}

"""The AscTec autopilot board: HLP + LLP on one 1 ms tick, with event skipping.

`AutopilotBoard.update(tick, x, specific_force)` runs the HLP mainloop (parse, timeouts,
motor sequence, telemetry) and then the LLP mainloop for that tick and returns the
downlink bytes. `next_event_tick(tick)` is the first later tick at which the board may
change its rotor command or emit something: a runner can advance the plant to it in one
call while the rotor command is constant. While the LLP's own controller (CONTROL_LL,
emergency) or a stick timer runs, that is the very next tick.

`step(tick, ...)` is update + next_event_tick for such runners. It also knows when the
HLP's mainloop has nothing to change: after a full mainloop with the LLP flying direct
motor commands or attitude commands, every tick before the HLP's next_change_tick (a motor
sequence, the command timeout, bytes to parse) would only hand the LLP the same command
again and send the telemetry due (which changes nothing the mainloop reads); the LLP keeps
its mode under that command (no stick gesture at flying thrust). At such a tick step runs
the HLP's telemetry due and then the LLP: in attitude mode its mainloop (the controller
runs every tick), in direct mode only its motors-on clock (it runs no controller, timer,
sensor read or random draw; at a tick a runner stopped at for another reason, a Vicon frame
or a control instant, that clock is all). The same outcome as the full mainloop, at a
fraction of the cost. Uplink bytes (receive) end that at the tick they are parsed at, a
direct update() at once, until the next full mainloop.
"""

from __future__ import annotations

import numpy as np

from onboard.model.airframe import Airframe
from sim_vehicle.vehicle.firmware.hlp import Hlp
from sim_vehicle.vehicle.firmware.llp import Llp, LlpMode
from sim_vehicle.vehicle.firmware.settings import FirmwareSettings

_DIRECT, _ATTITUDE = LlpMode.DIRECT, LlpMode.ATTITUDE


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
        self._steady_until = 0       # ticks before this one skip the HLP's mainloop but its telemetry (step)
        # The next event without the 1000-tick bound (see next_event_tick), the same for every
        # tick from _next_from up to it until the state changes (a mainloop, received bytes).
        self._next_from = 0
        self._next_tick = -1         # -1: to be computed
        if airborne:
            # the hover command must reach the LLP before the plant's first step
            self.hlp._write_llp_command(0)
            self.llp.update(0, self.hlp.command, np.zeros(17), np.zeros(3))

    @property
    def rotor_command_rad_s(self) -> np.ndarray:
        return self.llp.rotor_command_rad_s

    def receive(self, data: bytes, tick: int) -> None:
        self.hlp.receive(data, tick)
        # new input: the mainloop that parses it runs in full (the ticks before it see no
        # change: the HLP leaves bytes of a later tick pending)
        if tick < self._steady_until:
            self._steady_until = tick
        # the bytes' tick is one more term of the next event (kept from _next_from on)
        k = tick if tick > self._next_from else self._next_from + 1
        if k < self._next_tick:
            self._next_tick = k

    def update(self, tick: int, x: np.ndarray, specific_force) -> bytes:
        """The full mainloop of `tick` (HLP, then LLP); returns the downlink bytes."""
        self._steady_until = 0
        self._next_tick = -1
        out = self.hlp.update(tick, x, specific_force)
        self.llp.update(tick, self.hlp.command, x, specific_force)
        return out

    def step(self, tick: int, x: np.ndarray, specific_force) -> tuple[bytes, int]:
        """update(tick) and next_event_tick(tick) in one call (see the module docstring)."""
        if tick < self._steady_until:
            llp = self.llp
            if llp.mode == _DIRECT:
                m, k = self._next_tick, self._next_from
                # next_event_tick's kept answer holds at this tick (it was asked at k <= tick:
                # a runner asks at every event); from it, without the call
                kept = k <= tick < m
                if kept and tick != k:           # no event at this tick: nothing to send
                    llp.count_tick(tick)         # all the LLP's mainloop would do at this tick
                    return b"", (m if m - tick <= 1000 else tick + 1000)
                # the HLP first (a STATUS reads the LLP's clock before this tick counts)
                out = self.hlp.telemetry(tick, x, specific_force, [])
                llp.count_tick(tick)
                if kept:
                    return out, (m if m - tick <= 1000 else tick + 1000)
            else:
                out = self.hlp.telemetry(tick, x, specific_force, [])
                llp.update(tick, self.hlp.command, x, specific_force)
            return out, self.next_event_tick(tick)
        out = self.update(tick, x, specific_force)
        m = self.llp.mode
        if m == _DIRECT or m == _ATTITUDE:
            self._steady_until = self.hlp.next_change_tick(tick)
        return out, self.next_event_tick(tick)

    def next_event_tick(self, tick: int) -> int:
        """The first tick after `tick` at which the board may change its rotor command or
        emit something. Until the state changes (a mainloop, received bytes), every tick t
        with k <= t < next_event_tick(k) < k + 1000 has the same answer as k."""
        m = self._next_tick
        if not self._next_from <= tick < m:
            if tick < self._steady_until and self.llp.mode == _DIRECT:
                # direct mode: the HLP's next change is known (step), so only telemetry (the
                # LLP's needs_tick is false in DIRECT: no controller, and the direct command
                # that entered it cleared the stick timer; tested first, a property call less)
                m = self.hlp.next_telemetry_tick(tick)
                if m > self._steady_until:
                    m = self._steady_until
            elif self.llp.needs_tick:
                m = tick + 1
            else:
                hlp = self.hlp
                m = hlp.next_change_tick(tick)
                k = hlp.next_telemetry_tick(tick)
                if k < m:
                    m = k
            self._next_from, self._next_tick = tick, m
        # at least once a second (the HLP's idle mainloop)
        return m if m - tick <= 1000 else tick + 1000

    def counters(self) -> dict[str, int]:
        h, l, p = self.hlp, self.llp, self.hlp.parser
        return {"rx_packets": h.rx_packets, "rx_packets_good": h.rx_packets_good,
                **{f"rx_{k}": v for k, v in p.stats().items()},
                "control_packets": h.control_packets, "command_timeouts": h.command_timeouts,
                "motor_starts": l.motor_starts, "motor_stops": l.motor_stops,
                "emergencies": l.emergencies, "touchdowns": l.touchdowns,
                # CONTROL_LL (0x06) and CONTROL_THRUST_TORQUE (0x30) frames taken: which
                # command mode flew (the attitude mode must send no 0x30)
                "control_ll_packets": h.packets_by_type.get(0x06, 0),
                "thrust_torque_packets": h.packets_by_type.get(0x30, 0),
                "motors_packets": h.packets_by_type.get(0x09, 0),
                "downlink_frames_corrupted": h.frames_corrupted}

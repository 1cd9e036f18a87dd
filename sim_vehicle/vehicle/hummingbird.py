"""SimulatedHummingbird: truth plant + emulated LLP and HLP, driven by injected time.

    hb = SimulatedHummingbird(airframe, x0)
    hb.receive(uplink_bytes, t_s)          # bytes arriving at the HLP's UART at t_s
    for t_emit, data in hb.advance_to(t):  # run plant + firmware to t, collect downlink
        ...

Time is the firmware's 1 ms tick (the plant runs with dt = 1 ms). The firmware mainloop
of tick k runs at the start of the step [k, k+1): bytes received at t_s are parsed at the
first tick ≥ t_s that has not run yet. `advance_to` skips from event to event
(board.step / next_event_tick) so that the plant integrates many steps per call while the
rotor command is constant.
"""

from __future__ import annotations

import math

import numpy as np

from onboard.model.airframe import Airframe
from sim_vehicle.vehicle.firmware import AutopilotBoard, FirmwareSettings
from sim_vehicle.vehicle.plant import Disturbances, Plant

TICK_S = 0.001


class SimulatedHummingbird:
    def __init__(self, airframe_truth: Airframe, x0, *, disturbances: Disturbances | None = None,
                 firmware_settings: FirmwareSettings | None = None, seed: int = 0,
                 airframe_firmware: Airframe | None = None, ground_z_m: float | None = 0.0,
                 airborne: bool | None = None):
        """`airframe_firmware`: the nominal model the HLP mixer and LLP controller use
        (default: the truth). `airborne`: start with motors on and the HLP in control
        holding hover (default: true when x0's rotors spin)."""
        x0 = np.asarray(x0, dtype=float)
        self.plant = Plant(airframe_truth, x0, dt_s=TICK_S, disturbances=disturbances,
                           ground_z_m=ground_z_m)
        if airborne is None:
            airborne = bool(np.any(x0[13:17] > 0.0))
        self.board = AutopilotBoard(airframe_firmware or airframe_truth, firmware_settings,
                                    seed=seed, airborne=airborne, boot_height_m=float(x0[2]))
        self._tick = 0
        # What advance_to hands the firmware and the plant at every event: the live views of
        # the state and of its specific force (the plant keeps both) and the LLP's rotor
        # command (updated in place); with the calls they go to, in one tuple.
        self._event_args = (self.board.step, self.plant.advance_steps, self.plant.finish_touchdown,
                            self.plant.x_view, self.plant.specific_force_view,
                            self.board.rotor_command_rad_s)
        # next_event_s()'s answer, kept by the only two that move it: advance_to (the firmware
        # runs) and receive (input). A runner reads it after every event (VehicleSide._run).
        self.next_s = self.board.next_event_tick(0) * TICK_S

    # ------------------------------------------------------------------ I/O

    def receive(self, data: bytes, t_s: float) -> None:
        """Uplink bytes that arrive at the HLP at t_s (parsed at the first tick ≥ t_s not yet run)."""
        if data:
            tick = math.ceil(t_s * 1000.0 - 1e-6)     # the first tick at or after t_s (to 1 ns; an int)
            board = self.board
            board.receive(data, tick if tick > self._tick else self._tick)
            self.next_s = board.next_event_tick(self._tick) * TICK_S

    def advance_to(self, t_s: float) -> list[tuple[float, bytes]]:
        """Run plant and firmware up to t_s; returns (emission time, bytes) of the downlink."""
        target = math.floor(t_s * 1000.0 + 1e-6)   # the last tick at or before t_s (to 1 ns; an int)
        k = self._tick
        out = []
        if k >= target:
            return out
        step, advance, touchdown, x, sf, rotor_cmd = self._event_args
        # Called at every event of a run (the hot path): one board.step (mainloop + next
        # event) and one compiled plant call per firmware event.
        while True:
            data, nxt = step(k, x, sf)
            if data:
                out.append((k * TICK_S, data))
            end = nxt if nxt < target else target
            r = advance(end - k, rotor_cmd)
            if r:
                touchdown(r, end - k, rotor_cmd)
            if end == target:
                self._tick = target
                # next_s: the step's next event when it is after target and less than 1000
                # ticks after k (then it is the board's answer at target, see next_event_tick)
                if nxt <= target or nxt - k >= 1000:
                    nxt = self.board.next_event_tick(target)
                self.next_s = nxt * TICK_S
                return out
            k = self._tick = nxt

    def next_event_s(self) -> float:
        """The first tick after the pending one (at t_s, which always runs) at which the
        firmware may emit telemetry or change its rotor command, given the input so far.
        A runner that delivers no uplink before then can advance_to it in one call. (The
        attribute next_s, without the call.)"""
        return self.next_s

    # ------------------------------------------------------------------ views

    @property
    def t_s(self) -> float:
        return self._tick * TICK_S

    @property
    def x(self) -> np.ndarray:
        """Truth state (17,), a copy."""
        return self.plant.x

    @property
    def on_ground(self) -> bool:
        return self.plant.on_ground

    @property
    def motors_on(self) -> bool:
        return self.board.llp.motors_on

    @property
    def llp_mode(self):
        return self.board.llp.mode

    @property
    def hlp_in_control(self) -> bool:
        return self.board.hlp.in_control

    @property
    def counters(self) -> dict[str, int]:
        return self.board.counters()

    @property
    def hlp(self):
        return self.board.hlp

    @property
    def llp(self):
        return self.board.llp

"""Fuzz target: the emulated HLP firmware's side of the ground link (sim_vehicle/vehicle/firmware:
``AutopilotBoard.receive`` → the HLP's ``FrameParser("uplink")`` and its packet handlers →
the LLP command), on a vehicle on the floor or in hover.

Input: byte 0 chooses the start (on the floor / airborne) and whether the bytes are framed
by the fuzzer or raw; then chunks of (u8 ticks to wait, u8 length, bytes). In framed mode
each chunk is the payload of one well-formed uplink frame (u8 type, u8 flag first) so that
the fuzzer reaches the handlers behind the CRC. After every mainloop tick: the rotor
command is finite and within [0, rotor_speed_max]; every downlink byte parses as good frames.
"""

import math

import _harness

with _harness.instrumented(__name__):
    import numpy as np
    from onboard.links.asctec import protocol as proto
    from onboard.model.airframe import load_airframe
    from sim_vehicle.vehicle.firmware.board import AutopilotBoard

TARGET = "hlp"
AIRFRAME = load_airframe()
W_MAX = AIRFRAME.rotor_speed_max_rad_s
_STATE = np.zeros(17)
_STATE[6] = 1.0
_STATE[13:] = AIRFRAME.hover_rotor_speed_rad_s
_SF = np.array((0.0, 0.0, AIRFRAME.gravity_m_s2))


def uplink_frame(ptype: int, flag: int, payload: bytes) -> bytes:
    """A well-formed uplink frame around any payload (length and CRC right)."""
    body = bytes((ptype, flag)) + payload
    crc = proto.crc16(body)
    return proto.UPLINK_HEADER + bytes((len(payload),)) + body + bytes((crc & 0xFF, crc >> 8))


def TestOneInput(data: bytes) -> None:
    if not data:
        return
    airborne = bool(data[0] & 1)
    framed = bool(data[0] & 2)
    board = AutopilotBoard(AIRFRAME, airborne=airborne)
    x = _STATE.copy()
    if not airborne:
        x[13:] = 0.0
    down = proto.FrameParser("downlink")
    tick, i = 0, 1
    while i + 2 <= len(data) and tick < 4000:
        wait, n = data[i], data[i + 1]
        chunk = data[i + 2:i + 2 + n]
        i += 2 + n
        if framed:
            if len(chunk) < 2:
                continue
            chunk = uplink_frame(chunk[0], chunk[1], chunk[2:])
        board.receive(chunk, tick)
        for _ in range(wait % 32 + 1):
            out = board.update(tick, x, _SF)
            if out:
                down.feed(out)
            w = board.rotor_command_rad_s
            if not all(math.isfinite(v) and 0.0 <= v <= W_MAX + 1e-9 for v in w.tolist()):
                raise AssertionError(f"rotor command out of range at tick {tick}: {w}")
            tick += 1
    st = down.stats()
    if st["bad_crc"] or st["bad_length"] or st["unknown_type"] or st["bad_value"]:
        raise AssertionError(f"the HLP sent frames its ground cannot parse: {st}")


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

"""Fuzz target: the AscTec HLP link parser, uplink direction (onboard/links/asctec/protocol.py
``FrameParser("uplink")``). Input: a first byte choosing how the stream is cut, then the bytes."""

import _harness

with _harness.instrumented(__name__):
    import _asctec

TARGET = "asctec_uplink"


def TestOneInput(data: bytes) -> None:
    _asctec.check_stream(data, "uplink")


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

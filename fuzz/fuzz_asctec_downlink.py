"""Fuzz target: the AscTec HLP link parser, downlink direction (onboard/links/asctec/protocol.py
``FrameParser("downlink")``). Input: a first byte choosing how the stream is cut, then the bytes."""

import _harness

with _harness.instrumented(__name__):
    import _asctec

TARGET = "asctec_downlink"


def TestOneInput(data: bytes) -> None:
    _asctec.check_stream(data, "downlink")


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

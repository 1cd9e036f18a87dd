"""Fuzz target: the mission files of ``gcs mission upload`` (gcs/mission_file.py: QGC WPL
110 and Tandem's TOML). Input: byte 0 chooses the file name (.txt / .waypoints / .toml),
the rest is the file. A bad file must raise GcsError — nothing else; a good one must resolve
to MISSION_ITEM_INT items (against a home) that write as QGC WPL and read back the same."""

import math

import _harness

with _harness.instrumented(__name__):
    from gcs.errors import GcsError
    from gcs.mission_file import format_qgc_wpl, load_mission, parse_qgc_wpl

TARGET = "mission"
NAMES = ("mission.txt", "mission.waypoints", "mission.toml")
HOME = (47.397742, 8.545594, 488.0)


def _key(item) -> tuple:
    # NaN-aware comparison (a NaN param means "unchanged" in MAVLink)
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                 for v in (item.seq, item.frame, item.command, item.current, item.autocontinue,
                           item.param1, item.param2, item.param3, item.param4, item.x, item.y,
                           item.z, item.mission_type))


def TestOneInput(data: bytes) -> None:
    if not data:
        return
    path = _harness.scratch_file(NAMES[data[0] % len(NAMES)], data[1:])
    try:
        plan = load_mission(path)
        items = plan.resolve(*HOME)
    except GcsError as exc:
        assert str(exc), exc
        return
    text = format_qgc_wpl(items, HOME)
    again = parse_qgc_wpl(text, "<written>").resolve(*HOME)
    assert [_key(i) for i in again] == [_key(i) for i in items], (items, again)


if __name__ == "__main__":
    _harness.main(TestOneInput, TARGET)

"""docs/mavlink.md lists every parameter and the index of every path (a user reads them there)."""

from pathlib import Path

from onboard.guidance.paths import PATHS
from onboard.links.mavlink.params import tandem_param_specs

DOC = (Path(__file__).resolve().parents[2] / "docs" / "mavlink.md").read_text()


def test_every_parameter_is_documented_with_its_type_and_default():
    for s in tandem_param_specs():
        row = next((line for line in DOC.splitlines() if line.startswith(f"| `{s.name}` |")), None)
        assert row is not None, s.name
        assert f"| {s.type} | {s.default:g} |" in row, row


def test_the_fly_path_indices_are_the_registry_order():
    listed = ", ".join(f"{i} {name}" for i, name in enumerate(PATHS))
    assert listed in DOC

"""Controllers (pure maths; DESIGN.md §5) and their registry.

``CONTROLLERS`` maps a controller name to its class. Entries are resolved lazily (the
module is imported on first access) so that importing ``onboard.control.types`` does not
compile every controller's numba kernels. Add a controller by adding one line to
``_ENTRIES``; the contract test picks it up automatically.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Any

_ENTRIES: dict[str, str] = {
    "hinf-quat": "onboard.control.hinf_quat:HinfQuatPath",
    "hinf-quat-attitude": "onboard.control.hinf_quat:HinfQuatAttitude",
    "lqr": "onboard.control.lqr:LqrHover",
}


class _Registry(Mapping):
    """name -> controller class, importing the class's module on first use."""

    def __init__(self, entries: dict[str, str]):
        self._entries = entries
        self._cache: dict[str, type] = {}

    def __getitem__(self, name: str) -> type:
        if name not in self._entries:
            raise KeyError(f"unknown controller {name!r} (known: {', '.join(sorted(self._entries))})")
        if name not in self._cache:
            module, attr = self._entries[name].split(":")
            self._cache[name] = getattr(importlib.import_module(module), attr)
        return self._cache[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


CONTROLLERS: Mapping[str, type] = _Registry(_ENTRIES)


def make_controller(name: str, airframe, gains: Any = None):
    """Build the controller registered as ``name``; ``gains=None`` uses its default gains."""
    return CONTROLLERS[name](airframe, gains)


__all__ = ["CONTROLLERS", "make_controller"]

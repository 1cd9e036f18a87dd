"""Controllers (pure maths; DESIGN.md §5) and their registry.

``CONTROLLERS`` maps a controller name to its class. Entries are resolved lazily (the
module is imported on first access) so that importing ``onboard.control.types`` does not
compile every controller's numba kernels. Add a controller by adding one line to
``_ENTRIES``; the contract test picks it up automatically.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Iterator, Mapping
from typing import Any

_ENTRIES: dict[str, str] = {
    "hinf-quat": "onboard.control.hinf_quat:HinfQuatPath",
    "hinf-quat-attitude": "onboard.control.hinf_quat:HinfQuatAttitude",
    "hinf-euler": "onboard.control.hinf_euler:HinfEulerPath",
    "hinf-euler-attitude": "onboard.control.hinf_euler:HinfEulerAttitude",
    "pd2": "onboard.control.pd2:Pd2Attitude",
    "ibs-quat": "onboard.control.ibs:IbsQuat",
    "ibs-euler": "onboard.control.ibs:IbsEuler",
    "lqr": "onboard.control.lqr:LqrHover",
    "ilqr": "onboard.control.ilqr:Ilqr",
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


def make_controller(name: str, airframe, gains: Any = None, **options):
    """Build the controller registered as ``name``; ``gains=None`` uses its default gains.

    ``options`` replace fields of the loaded gain record (``iterations=5`` for iLQR): a
    run-time choice that is not worth a gain family of its own. An option the controller's
    gains do not have raises ValueError naming it.
    """
    cls = CONTROLLERS[name]
    ctrl = cls(airframe, gains)
    if not options:
        return ctrl
    known = {f.name for f in dataclasses.fields(ctrl.gains)} if dataclasses.is_dataclass(ctrl.gains) else set()
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"controller {name!r} has no option {', '.join(map(repr, unknown))}")
    return cls(airframe, dataclasses.replace(ctrl.gains, **options))


__all__ = ["CONTROLLERS", "make_controller"]

"""The controller contract (DESIGN.md §2, docs/interfaces.md).

Every controller is a pure maths object: no I/O, no clock, no globals. It is built from
the airframe and its gains, maps (VehicleState, Reference) to a Command, and can be reset.
The same object runs in the fast in-process simulation and in the onboard process; time
reaches it only through ``state.t_s`` and ``ref.t_s``.

``tests/unit/test_controller_contract.py`` checks every controller registered in
``onboard.control.CONTROLLERS`` against this contract.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

from onboard.control.types import Command, Reference, VehicleState
from onboard.model.airframe import Airframe


class Controller(abc.ABC):
    """Base class of all Tandem controllers.

    Subclasses set ``name`` (the registry key), implement ``default_gains()`` (the gains
    used when none are given, so that a contract test or a CLI can build any controller
    from its name alone) and ``compute()``. Stateful laws (integrators, filters, previous
    commands) keep their state on the instance and clear it in ``reset()``.
    """

    name: ClassVar[str] = ""

    def __init__(self, airframe: Airframe, gains: Any = None):
        self.airframe = airframe
        self.gains = self.default_gains() if gains is None else gains

    @classmethod
    @abc.abstractmethod
    def default_gains(cls) -> Any:
        """The gains this controller uses when constructed with ``gains=None``."""

    @abc.abstractmethod
    def compute(self, state: VehicleState, ref: Reference) -> Command:
        """One control step: the estimate and the reference in, thrust and body torques out."""

    def reset(self) -> None:
        """Forget any internal state (a pure, memoryless law has none)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, airframe={self.airframe.name!r})"

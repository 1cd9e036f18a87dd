"""The one error type of the ground station."""

from __future__ import annotations

__all__ = ["GcsError"]


class GcsError(Exception):
    """Something a vehicle refused, did not answer, or a request that cannot be made.

    ``reason`` is the human-readable why — for a refusal the vehicle's own STATUSTEXT when it
    sent one. ``sysid`` is the vehicle concerned (None when no vehicle is), ``code`` a short
    machine-readable class: a MAV_RESULT / MAV_MISSION_RESULT / MAV_PARAM_ERROR name without
    its prefix ("DENIED", "UNSUPPORTED_FRAME"), "REJECTED" for a parameter the vehicle kept
    at its old value, "TIMEOUT" when the vehicle did not answer, "USAGE" for a request that
    was refused before anything was sent (bad file, unknown path), or None.
    """

    def __init__(self, reason: str, *, sysid: int | None = None, code: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.sysid = sysid
        self.code = code

    @property
    def is_timeout(self) -> bool:
        return self.code == "TIMEOUT"

    def for_vehicle(self, sysid: int) -> "GcsError":
        """The same error attributed to vehicle ``sysid``."""
        return GcsError(self.reason, sysid=sysid, code=self.code)

    def __str__(self) -> str:
        return self.reason

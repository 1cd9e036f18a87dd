"""How long a ground station or an offboard client has been silent, when the vehicle's clock
and the client's clock may run at different speeds (docs/mavlink.md, "Time").

Pure: the times come in, nothing is read from a clock. The vehicle's control clock `t_s` is the
simulated time in SITL (lock-step or a `--speedup`); a client — a ground station's 1 Hz
heartbeat, MAVSDK's 20 Hz offboard stream — sends on the host's wall clock `wall_s`, which the
driver reads and passes in. A link-loss failsafe must judge such a peer so that it

* does not fire while the peer is alive however fast the simulation runs (at `--speedup 4`
  a 1 Hz heartbeat is 4 s of vehicle time apart, at "max" 20–100 s), and
* does not fire for silence the vehicle never lived through (a lock-step run paused by a
  stopped process or a stalled host: wall time passes, the vehicle's does not, and whatever
  the peer sent meanwhile waits in a socket until time moves again), yet
* still fires when the peer really goes away.

The rule (decision): **a peer's silence is the lesser of the silence on the two clocks**,
``min(t_s − t_heard, wall_s − wall_heard)``, compared with the unchanged timeout (COM_DL_LOSS_T,
TDM_DL_LAND_T, COM_OF_LOSS_T). At a speed-up ≥ 1 that is the wall-clock silence — what PX4
gets by multiplying the timeouts by the speed factor in its SITL start script (rcS,
`PX4_SIM_SPEED_FACTOR`), without needing the factor, which at "max" is not a constant. While
the vehicle's clock runs slower than the wall (a stall, a loaded host) it is the vehicle-time
silence, so a pause never trips a failsafe. A peer that goes away is judged lost after the
timeout on whichever clock is slower: at a speed-up after the timeout of wall time (PX4
likewise), at 1× after exactly the timeout.

`silence_s(t_s)` between two readings of the wall clock (a control step runs before the
driver's next reading reaches the autopilot): the silence at the latest reading of both clocks
plus the control-clock time since then, which is exact at 1× and errs by under one control
period of wall time otherwise.
"""

from __future__ import annotations

import math

__all__ = ["PeerSilence"]


class PeerSilence:
    """When a peer was last heard, on both clocks; `silence_s` is the rule above."""

    def __init__(self) -> None:
        self.heard_t_s: float | None = None      # control clock of the last message heard
        self.heard_wall_s: float | None = None   # wall clock of the same
        self._t_now = -math.inf                  # the latest pair of readings (`now`)
        self._wall_now = -math.inf

    @property
    def heard(self) -> bool:
        return self.heard_t_s is not None

    def now(self, t_s: float, wall_s: float) -> None:
        """The latest readings of both clocks (each `hear` and each tick gives them)."""
        if t_s >= self._t_now:
            self._t_now, self._wall_now = float(t_s), float(wall_s)

    def hear(self, t_s: float, wall_s: float) -> None:
        """The peer was heard at control time `t_s`, wall time `wall_s`."""
        self.heard_t_s, self.heard_wall_s = float(t_s), float(wall_s)
        self.now(t_s, wall_s)

    def silence_between(self, t_s: float, wall_s: float) -> float:
        """Silence at readings `t_s`, `wall_s` of both clocks [s] (inf: never heard)."""
        if self.heard_t_s is None:
            return math.inf
        return max(0.0, min(t_s - self.heard_t_s, wall_s - self.heard_wall_s))

    def silence_s(self, t_s: float, wall_s: float | None = None) -> float:
        """Silence at control time `t_s` [s]; without `wall_s`, the latest wall reading given
        (`now`) plus the control time since it (module docstring)."""
        if wall_s is not None:
            self.now(t_s, wall_s)
            return self.silence_between(t_s, wall_s)
        if self.heard_t_s is None:
            return math.inf
        since = max(0.0, t_s - self._t_now)
        return since + self.silence_between(self._t_now, self._wall_now)

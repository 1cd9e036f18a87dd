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

The rule (decision): **a peer's silence grows, from one reading of the two clocks to the
next, by the lesser of what each clock advanced**, ``Σ min(Δt_s, Δwall_s)`` since the peer was
last heard, and is compared with the unchanged timeout (COM_DL_LOSS_T, TDM_DL_LAND_T,
COM_OF_LOSS_T). At a speed-up ≥ 1 that is the wall-clock silence — what PX4 gets by
multiplying the timeouts by the speed factor in its SITL start script (rcS,
`PX4_SIM_SPEED_FACTOR`), without needing the factor, which at "max" is no constant. While the
vehicle's clock runs slower than the wall (a loaded host) it is the vehicle-time silence, and
while the vehicle's clock stands still (a paused lock-step run) the silence does not grow at
all: whatever the peer sent meanwhile is still unread, so a pause never trips a failsafe,
whether the failsafe check or the reading of those messages comes first afterwards. (The
minimum of the two totals would not do: at 50x a heartbeat a wall second old is already 50 s
of vehicle time, and a pause then adds the wall seconds.) A peer that goes away is judged lost
after the timeout on whichever clock runs slower: at a speed-up after the timeout of wall time
(PX4 likewise), at 1x after exactly the timeout.

`silence_s(t_s)` between two readings of the wall clock (a control step runs before the
driver's next reading reaches the autopilot): the silence at the latest reading plus the
control-clock time since, grown at the rate of the last interval between readings
(min(1, Δwall/Δt)) — exact at a steady speed, and never more than one control period off.
"""

from __future__ import annotations

import math

__all__ = ["PeerSilence"]


class PeerSilence:
    """When a peer was last heard, and its silence by the rule above."""

    def __init__(self) -> None:
        self.heard_t_s: float | None = None      # control clock of the last message heard
        self.heard_wall_s: float | None = None   # wall clock of the same
        self._t_now = -math.inf                  # the latest pair of readings (`now`)
        self._wall_now = -math.inf
        self._silence_s = 0.0                    # accumulated up to the latest readings
        self._rate = 1.0                         # min(1, Δwall/Δt) of the last interval

    @property
    def heard(self) -> bool:
        return self.heard_t_s is not None

    def now(self, t_s: float, wall_s: float) -> None:
        """A reading of both clocks (every tick and every message give one); the silence
        grows by the lesser advance. Readings older on the control clock are ignored, a wall
        clock read backwards advances nothing."""
        t_s, wall_s = float(t_s), float(wall_s)
        if t_s < self._t_now:
            return
        dt, dwall = t_s - self._t_now, max(0.0, wall_s - self._wall_now)
        if self.heard_t_s is not None:
            self._silence_s += min(dt, dwall)
        if 0.0 < dt < math.inf:
            self._rate = min(1.0, dwall / dt)
        self._t_now, self._wall_now = t_s, max(wall_s, self._wall_now)

    def hear(self, t_s: float, wall_s: float) -> None:
        """The peer was heard at control time `t_s`, wall time `wall_s`."""
        self.now(t_s, wall_s)                    # a reading too (the rate of its interval)
        self.heard_t_s, self.heard_wall_s = float(t_s), float(wall_s)
        self._t_now, self._wall_now = float(t_s), float(wall_s)
        self._silence_s = 0.0

    def silence_s(self, t_s: float, wall_s: float | None = None) -> float:
        """Silence at control time `t_s` [s] (inf: never heard). With `wall_s` a reading of
        both clocks (`now`); without it, the silence at the latest reading plus the control
        time since at the last interval's rate (module docstring)."""
        if self.heard_t_s is None:
            return math.inf
        if wall_s is not None:
            self.now(t_s, wall_s)
        return self._silence_s + max(0.0, float(t_s) - self._t_now) * self._rate

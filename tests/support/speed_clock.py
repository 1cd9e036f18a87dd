"""A wall clock as a function of the simulated (control) clock, for tests of what a wall-paced
client sees of a vehicle at a speed factor: 1x, 4x, "max" (the machine's pace, 20–100x and
changing) or paused (a lock-step run standing still while the wall runs on)."""

from __future__ import annotations

import bisect
import math

import numpy as np


class Clock:
    """The wall clock as a function of the control clock: piecewise constant speed factors
    (`segments`: (control seconds, factor) in order; factor 0: a pause, `seconds` of wall time
    at that instant with the control clock standing still). Past the end the last segment's
    factor goes on."""

    def __init__(self, segments):
        self.t_edges, self.wall_edges, self.factors = [0.0], [0.0], []
        for seconds, factor in segments:
            t0, w0 = self.t_edges[-1], self.wall_edges[-1]
            if factor == 0:                           # a pause: wall jumps, control stands
                self.t_edges.append(t0)
                self.wall_edges.append(w0 + seconds)
                self.factors.append(math.inf)
                continue
            self.t_edges.append(t0 + seconds)
            self.wall_edges.append(w0 + seconds / factor)
            self.factors.append(factor)

    def wall(self, t_s: float) -> float:
        # the wall reading at control instant t (after any pause at t)
        i = min(bisect.bisect_right(self.t_edges, t_s + 1e-12) - 1, len(self.factors) - 1)
        f = self.factors[i]
        return self.wall_edges[i + 1] if math.isinf(f) else self.wall_edges[i] + (t_s - self.t_edges[i]) / f

    @property
    def end_s(self) -> float:
        return self.t_edges[-1]


def max_speed(seconds: float, seed: int = 7) -> list:
    """"max": the machine's pace, 20–100x, changing every control second."""
    rng = np.random.default_rng(seed)
    return [(1.0, float(rng.uniform(20.0, 100.0))) for _ in range(int(seconds))]

"""Norm and finiteness of the small vectors the guidance and the MAVLink frames handle per
message: `math` on a few floats instead of numpy calls, which cost several times more for three
or four elements (a follower takes ~10⁴ norms per second of flight)."""

from __future__ import annotations

import math

import numpy as np


def norm(v: np.ndarray) -> float:
    """‖v‖ of a 1-D float64 array, bit for bit np.linalg.norm's (which computes sqrt(v.dot(v)))."""
    return math.sqrt(float(v.dot(v)))


def all_finite(a: np.ndarray) -> bool:
    """np.all(np.isfinite(a)) for a short 1-D array."""
    return all(map(math.isfinite, a.tolist()))

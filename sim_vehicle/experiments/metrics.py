"""Flight records and the figures the thesis reports: RMSE, maximum error, capture time.

A `FlightRecord` is sampled at the control rate: the truth state from the plant, the
reference the path gave at the same path time, and what the controller commanded. Both
the in-process runner and the `--processes` orchestrator produce one, so the same
numbers come out of both.

Error definitions (docs/results.md):
* position error p_d − p per axis, in m;
* quaternion error q_d,i − q_i per component with q put in q_d's hemisphere (q ≡ −q, so a
  run starting from Q(0) = [−1, 0, 0, 0] at the identity has zero error). For attitude
  runs q_d is the desired attitude; for path runs it is the path's heading-only attitude
  (q3d of Section 3.3.2), so q1, q2 there include the tilt the path needs and only q3 is
  comparable with Tables 3.3–3.4;
* RMSE over the whole run (as the thesis' tables) and over t ≥ capture_s;
* yaw error ψ_d − ψ (rad, wrapped to (−π, π]), the Z-Y-X yaw of q_d and of q, reported
  as ``yaw_rad`` for Euler-form controllers (Tables 3.5 and 5.3 print ψ);
* caught_s: the first time |p̃| < 0.05 m (attitude runs: |q̃| < 0.01, the norm of the vector
  part of q⁻¹ ⊗ q_d).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from onboard.model import quaternion as quat

ERROR_KEYS = ("x_m", "y_m", "z_m", "q0", "q1", "q2", "q3")
CAUGHT_POSITION_M = 0.05
CAUGHT_ATTITUDE = 0.01


@dataclasses.dataclass
class FlightRecord:
    t_s: np.ndarray                 # (N,) path time
    truth: np.ndarray               # (N, 17) plant state
    ref_position_m: np.ndarray      # (N, 3)
    ref_quaternion: np.ndarray      # (N, 4)
    thrust_n: np.ndarray            # (N,)
    torque_body_nm: np.ndarray      # (N, 3)
    estimate_position_m: np.ndarray | None = None   # (N, 3)
    commanded_quaternion: np.ndarray | None = None  # (N, 4) the controller's q_d (plots only)

    @classmethod
    def empty(cls) -> "FlightRecordBuilder":
        return FlightRecordBuilder()

    def save(self, path) -> None:
        np.savez_compressed(path, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                                     if getattr(self, f.name) is not None})

    @classmethod
    def load(cls, path) -> "FlightRecord":
        data = np.load(path)
        return cls(**{f.name: data[f.name] if f.name in data else None for f in dataclasses.fields(cls)})


_NAN3, _NAN4 = (np.nan,) * 3, (np.nan,) * 4      # a sample's missing estimate / commanded attitude


def _copy(values):
    """A sample's copy of an array (or sequence): build() makes it float, as np.array(values,
    dtype=float) would (ndarray.copy costs about half of that, and a control tick copies six)."""
    return values.copy() if type(values) is np.ndarray else np.array(values, dtype=float)


class FlightRecordBuilder:
    """Appends samples cheaply (a tuple of copies each), then freezes into arrays."""

    COLUMNS = ("t_s", "truth", "ref_position_m", "ref_quaternion", "thrust_n", "torque_body_nm",
               "estimate_position_m", "commanded_quaternion")      # a sample tuple's order

    def __init__(self):
        self._samples: list[tuple] = []

    def append(self, t_s, truth, ref_position_m, ref_quaternion, thrust_n, torque_body_nm,
               estimate_position_m=None, commanded_quaternion=None) -> None:
        self._samples.append((
            t_s, _copy(truth), _copy(ref_position_m), _copy(ref_quaternion), float(thrust_n),
            _copy(torque_body_nm),
            _NAN3 if estimate_position_m is None else _copy(estimate_position_m),
            _NAN4 if commanded_quaternion is None else _copy(commanded_quaternion)))

    def __len__(self) -> int:
        return len(self._samples)

    def build(self) -> FlightRecord:
        if not self._samples:
            raise ValueError("the flight recorded no samples")
        # one (N,) or (N, k) array per field: np.array of the rows (the values of np.vstack,
        # without its per-row atleast_2d)
        return FlightRecord(**{name: np.array(column, dtype=float)
                               for name, column in zip(self.COLUMNS, zip(*self._samples))})


def errors(record: FlightRecord) -> dict[str, np.ndarray]:
    """Per-sample errors under the keys of the results JSON."""
    p_err = record.ref_position_m - record.truth[:, 0:3]
    q = record.truth[:, 6:10].copy()
    flip = np.sum(q * record.ref_quaternion, axis=1) < 0.0
    q[flip] *= -1.0
    q_err = record.ref_quaternion - q
    out = {"x_m": p_err[:, 0], "y_m": p_err[:, 1], "z_m": p_err[:, 2]}
    for i in range(4):
        out[f"q{i}"] = q_err[:, i]
    return out


def is_euler_form(controller: str) -> bool:
    """Euler-angle controllers are registered with "euler" in their name (hinf-euler, ibs-euler)."""
    return "euler" in controller


def _yaw(q: np.ndarray) -> np.ndarray:
    """Z-Y-X yaw (quaternion.to_euler) of each row of an (N, 4) scalar-first quaternion array."""
    return np.array([quat.to_euler(np.ascontiguousarray(row))[2] for row in q])


def yaw_error_rad(record: FlightRecord) -> np.ndarray:
    d = _yaw(record.ref_quaternion) - _yaw(record.truth[:, 6:10])
    return (d + np.pi) % (2.0 * np.pi) - np.pi


def attitude_error_norm(record: FlightRecord) -> np.ndarray:
    return np.array([np.linalg.norm(quat.error(qd, q)[1:])
                     for qd, q in zip(record.ref_quaternion, record.truth[:, 6:10])])


def rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values ** 2))) if values.size else float("nan")


def caught_time_s(record: FlightRecord, kind: str) -> float | None:
    if kind == "attitude":
        metric, threshold = attitude_error_norm(record), CAUGHT_ATTITUDE
    else:
        metric = np.linalg.norm(record.ref_position_m - record.truth[:, 0:3], axis=1)
        threshold = CAUGHT_POSITION_M
    below = np.nonzero(metric < threshold)[0]
    return float(record.t_s[below[0]]) if below.size else None


def summary(record: FlightRecord, capture_s: float, yaw: bool = False) -> dict:
    """RMSE (whole run, after capture) and maximum error after capture per key; with `yaw`
    also ``yaw_rad``."""
    e = errors(record)
    keys = ERROR_KEYS
    if yaw:
        e["yaw_rad"] = yaw_error_rad(record)
        keys = ERROR_KEYS + ("yaw_rad",)
    after = record.t_s >= capture_s
    return {
        "rmse": {k: rmse(e[k]) for k in keys},
        "rmse_after_capture": {k: rmse(e[k][after]) for k in keys},
        "max_abs_error_after_capture": {k: float(np.max(np.abs(e[k][after]))) if after.any() else float("nan")
                                        for k in keys},
    }


def disturbance_recovery(record: FlightRecord, pulses, threshold_m: float = CAUGHT_POSITION_M,
                         hold_s: float = 0.5) -> list[dict]:
    """For each force pulse: how long from its start until the position error is back
    below `threshold_m` and stays there for `hold_s`; and the peak error it caused."""
    err = np.linalg.norm(record.ref_position_m - record.truth[:, 0:3], axis=1)
    t = record.t_s
    out = []
    for p in pulses:
        window = (t >= p.start_s) & (t <= p.start_s + 10.0)
        idx = np.nonzero(window)[0]
        entry = {"axis": p.axis, "magnitude_n": p.magnitude_n, "start_s": p.start_s,
                 "peak_error_m": float(err[idx].max()) if idx.size else float("nan"),
                 "recovery_s": None}
        for i in idx:
            if t[i] < p.start_s + p.duration_s or err[i] >= threshold_m:
                continue
            stay = (t >= t[i]) & (t <= t[i] + hold_s)
            if np.all(err[stay] < threshold_m):
                entry["recovery_s"] = float(t[i] - p.start_s)
                break
        out.append(entry)
    return out

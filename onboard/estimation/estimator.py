"""State estimation from motion capture and the IMU (thesis Section 3.6.1, Fig. 3.20).

What the thesis' set-up measures: position and attitude from Vicon at 50 Hz, angular rates
and accelerations from the Hummingbird's IMU (streamed by the HLP at up to 100 Hz). The
velocity is not measured; it is estimated here.

* Angular velocity: the latest gyro sample (the LLP already filters it).
* Attitude: the latest Vicon quaternion, propagated with the gyro between frames
  (q ← q ⊗ exp(½ ω Δt)) so that the controller does not see a 20 ms staircase.
* Position and velocity: one Kalman filter per world axis with state [p, v], driven by the
  measured acceleration a = R_q f_b − g e (f_b: accelerometer specific force) and corrected
  by each Vicon position. Process noise is the accelerometer's white noise; measurement
  noise is the Vicon position noise. Between IMU samples the filter is predicted to the
  control instant with the last acceleration.

The class has no I/O and no clock: every input carries its time stamp in seconds. Its state
is one float64 vector that numba kernels update in place, one call per input: the inputs come
at 100-150 Hz and each is a few dozen scalar operations, for which Python's (or numpy's)
per-operation cost was several times the arithmetic. The kernels do the operations of the
formulas below term for term, so the floats are those of the same code in Python.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from onboard.control.types import VehicleState
from onboard.model.quaternion import multiply_scalars


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    gravity_m_s2: float = 9.81
    accel_noise_m_s2: float = 0.5          # spectral density of the acceleration input (incl. model error)
    mocap_position_noise_m: float = 0.002  # Vicon position σ (mm-level plus latency effects)
    max_prediction_s: float = 0.1          # never predict further than this on stale inputs


# Layout of the state vector: position, velocity, attitude, angular velocity, the latest rotor
# speeds (the estimate's part, copied as one block), then the per-axis covariance [p00, p01, p11]
# (the three axes see the same time steps and the same measurement noise, so their
# covariances are equal: one symmetric 2×2 [[p00, p01], [p01, p11]] serves all), world
# acceleration, body specific force, the times the filter and the attitude were last advanced
# to (NaN: not yet), 1.0 once a specific force came (else 0.0); then the settings' constants
# the kernels use (in the vector, so that no call passes them).
_POS, _VEL, _Q, _W, _ROTOR = 0, 3, 6, 10, 13
_NY = 17                               # the estimate's part: position to rotor speeds
_COV, _ACC, _F = 17, 20, 23
_T_FILTER, _T_Q, _HAVE_FORCE = 26, 27, 28
_MAX_DT, _QA, _GRAVITY, _R2 = 29, 30, 31, 32      # max prediction s, accel noise², g, Vicon σ²
_NX = 33


@njit(cache=True)
def _update_accel_world(x, g):
    # a = R_q f_b − g e: the translational part of (3.7) with the measured force.
    # R_q (B.12) as quat.rotation_matrix writes it, times f_b.
    q0, q1, q2, q3 = x[_Q], x[_Q + 1], x[_Q + 2], x[_Q + 3]
    f0, f1, f2 = x[_F], x[_F + 1], x[_F + 2]
    r00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    r01 = 2.0 * (q1 * q2 - q0 * q3)
    r02 = 2.0 * (q1 * q3 + q0 * q2)
    r10 = 2.0 * (q1 * q2 + q0 * q3)
    r11 = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    r12 = 2.0 * (q2 * q3 - q0 * q1)
    r20 = 2.0 * (q1 * q3 - q0 * q2)
    r21 = 2.0 * (q2 * q3 + q0 * q1)
    r22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    x[_ACC] = r00 * f0 + r01 * f1 + r02 * f2          # − g·0: x − 0.0 is x, even for −0.0
    x[_ACC + 1] = r10 * f0 + r11 * f1 + r12 * f2
    x[_ACC + 2] = (r20 * f0 + r21 * f1 + r22 * f2) - g


@njit(cache=True)
def _step_s(t_last, t_s, max_dt_s):
    """min(t_s − t_last, max_dt_s), or NaN when there is no step: t_last NaN (not yet set)
    or t_s not after it."""
    if t_last != t_last:
        return math.nan
    dt = t_s - t_last
    if dt <= 0.0:
        return math.nan
    if max_dt_s < dt:                  # min(dt, max_dt_s)
        dt = max_dt_s
    return dt


@njit(cache=True)
def _predict(x, t_s, max_dt_s, qa):
    dt = _step_s(x[_T_FILTER], t_s, max_dt_s)
    if dt != dt:                       # no position yet, or no time passed
        return
    # p += v dt + ½ dt² a; v += a dt
    h = 0.5 * dt * dt
    for i in range(3):
        a = x[_ACC + i]
        v = x[_VEL + i]
        x[_POS + i] = x[_POS + i] + (v * dt + h * a)
        x[_VEL + i] = v + a * dt
    # P ← F P Fᵀ + Q with F = [[1, dt], [0, 1]] and white-acceleration Q.
    p00, p01, p11 = x[_COV], x[_COV + 1], x[_COV + 2]
    x[_COV] = p00 + 2.0 * dt * p01 + dt * dt * p11 + qa * math.pow(dt, 3.0) / 3.0
    x[_COV + 1] = p01 + dt * p11 + qa * dt * dt / 2.0
    x[_COV + 2] = p11 + qa * dt
    x[_T_FILTER] = t_s


@njit(cache=True)
def _propagate_attitude(x, t_s, max_dt_s):
    dt = _step_s(x[_T_Q], t_s, max_dt_s)
    if dt != dt:                       # no attitude yet, or no time passed
        return
    wx, wy, wz = x[_W], x[_W + 1], x[_W + 2]
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    if rate * dt > 1e-12:
        half = 0.5 * rate * dt
        k = math.sin(half) / rate
        # q ⊗ dq, dq = [cos, ω̂ sin] (B.5), then q/|q|: quat.multiply and quat.normalize
        # term for term in their order.
        m0, m1, m2, m3 = multiply_scalars(x[_Q], x[_Q + 1], x[_Q + 2], x[_Q + 3],
                                          math.cos(half), wx * k, wy * k, wz * k)
        n = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
        x[_Q], x[_Q + 1], x[_Q + 2], x[_Q + 3] = m0 / n, m1 / n, m2 / n, m3 / n
    x[_T_Q] = t_s


@njit(cache=True)
def _advance(x, t_s, max_dt_s, qa):
    """Attitude and filter to t_s with the latest gyro and acceleration."""
    _propagate_attitude(x, t_s, max_dt_s)
    _predict(x, t_s, max_dt_s, qa)


@njit(cache=True)
def _estimate(x, y, t_s):
    """_advance, then the estimate's part of the state copied into y (written in place: an
    array a kernel returns costs its boxing, more than the copy)."""
    _advance(x, t_s, x[_MAX_DT], x[_QA])
    for i in range(_NY):
        y[i] = x[i]


@njit(cache=True)
def _imu_step(x, t_s, w0, w1, w2, f0, f1, f2, have_rotor, r0, r1, r2, r3):
    _advance(x, t_s, x[_MAX_DT], x[_QA])
    x[_W], x[_W + 1], x[_W + 2] = w0, w1, w2
    x[_F], x[_F + 1], x[_F + 2] = f0, f1, f2
    if have_rotor:
        x[_ROTOR], x[_ROTOR + 1], x[_ROTOR + 2], x[_ROTOR + 3] = r0, r1, r2, r3
    x[_HAVE_FORCE] = 1.0
    _update_accel_world(x, x[_GRAVITY])


@njit(cache=True)
def _mocap_step(x, t_s, z0, z1, z2, q0, q1, q2, q3):
    # Keep the hemisphere continuous: q and −q are one attitude (DESIGN.md §3).
    if q0 * x[_Q] + q1 * x[_Q + 1] + q2 * x[_Q + 2] + q3 * x[_Q + 3] < 0.0:
        q0, q1, q2, q3 = -q0, -q1, -q2, -q3
    first_attitude = x[_T_Q] != x[_T_Q]
    x[_Q], x[_Q + 1], x[_Q + 2], x[_Q + 3] = q0, q1, q2, q3
    x[_T_Q] = t_s
    if first_attitude and x[_HAVE_FORCE] != 0.0:
        # An IMU sample that came before the first frame was rotated by the identity
        # (the attitude was unknown): take it again with the measured attitude.
        _update_accel_world(x, x[_GRAVITY])
    if x[_T_FILTER] != x[_T_FILTER]:
        x[_POS], x[_POS + 1], x[_POS + 2] = z0, z1, z2
        x[_VEL], x[_VEL + 1], x[_VEL + 2] = 0.0, 0.0, 0.0
        x[_T_FILTER] = t_s
        return
    _predict(x, t_s, x[_MAX_DT], x[_QA])
    # Kalman update with H = [1, 0]: gain k = P Hᵀ / (H P Hᵀ + r).
    p00, p01, p11 = x[_COV], x[_COV + 1], x[_COV + 2]
    s = p00 + x[_R2]
    k0, k1 = p00 / s, p01 / s
    # innovation = z − p; p += k0 innovation; v += k1 innovation
    i0, i1, i2 = z0 - x[_POS], z1 - x[_POS + 1], z2 - x[_POS + 2]
    x[_POS], x[_POS + 1], x[_POS + 2] = x[_POS] + k0 * i0, x[_POS + 1] + k0 * i1, x[_POS + 2] + k0 * i2
    x[_VEL], x[_VEL + 1], x[_VEL + 2] = x[_VEL] + k1 * i0, x[_VEL + 1] + k1 * i1, x[_VEL + 2] + k1 * i2
    x[_COV], x[_COV + 1], x[_COV + 2] = (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01


class StateEstimator:
    def __init__(self, settings: EstimatorSettings = EstimatorSettings()):
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        s = self.settings
        x = np.zeros(_NX)
        x[_COV], x[_COV + 2] = 1.0, 1.0
        x[_Q] = 1.0
        x[_T_FILTER] = x[_T_Q] = math.nan
        # the kernels' constants, as the Python expressions computed them
        x[_MAX_DT] = float(s.max_prediction_s)
        x[_QA] = float(s.accel_noise_m_s2 ** 2)
        x[_GRAVITY] = float(s.gravity_m_s2)
        x[_R2] = float(s.mocap_position_noise_m ** 2)
        self._x = x
        self._have_rotor = False    # rotor speeds came with an IMU sample: the estimate carries them
        self.t_last_mocap: float | None = None
        self.t_last_imu: float | None = None
        self.mocap_frames = 0
        self.imu_samples = 0

    @property
    def initialised(self) -> bool:
        return self.t_last_mocap is not None and self.t_last_imu is not None

    # -- inputs ---------------------------------------------------------------------
    def on_imu(self, t_s: float, angular_velocity_rad_s, specific_force_body_m_s2,
               rotor_speed_rad_s=None) -> None:
        # The kernels take the components as they come (the codec's Python floats; numpy
        # scalars of an array): each is widened to float64 where it is stored or first meets a
        # float64, exactly as np.asarray(v, float) would have widened it.
        w0, w1, w2 = angular_velocity_rad_s
        f0, f1, f2 = specific_force_body_m_s2
        if rotor_speed_rad_s is None:
            _imu_step(self._x, float(t_s), w0, w1, w2, f0, f1, f2, False, 0.0, 0.0, 0.0, 0.0)
        else:
            r0, r1, r2, r3 = rotor_speed_rad_s
            _imu_step(self._x, float(t_s), w0, w1, w2, f0, f1, f2, True, r0, r1, r2, r3)
            self._have_rotor = True
        self.t_last_imu = t_s
        self.imu_samples += 1

    def on_mocap(self, t_s: float, position_m, quaternion) -> None:
        q0, q1, q2, q3 = quaternion
        z0, z1, z2 = position_m
        _mocap_step(self._x, float(t_s), z0, z1, z2, q0, q1, q2, q3)
        self.t_last_mocap = t_s
        self.mocap_frames += 1

    # -- outputs --------------------------------------------------------------------
    def estimate(self, t_s: float) -> VehicleState | None:
        if not self.initialised:
            return None
        # one copy, whose slices the state's vectors are (each its own contiguous float64
        # vector; one allocation instead of five)
        y = np.empty(_NY)
        _estimate(self._x, y, float(t_s))
        return VehicleState(t_s, y[_POS:_POS + 3], y[_VEL:_VEL + 3], y[_Q:_Q + 4], y[_W:_W + 3],
                            y[_ROTOR:_ROTOR + 4] if self._have_rotor else None)

    def mocap_age_s(self, t_s: float) -> float:
        return float("inf") if self.t_last_mocap is None else t_s - self.t_last_mocap

    def imu_age_s(self, t_s: float) -> float:
        return float("inf") if self.t_last_imu is None else t_s - self.t_last_imu

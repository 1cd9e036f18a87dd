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

The class has no I/O and no clock: every input carries its time stamp in seconds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from onboard.control.types import VehicleState
from onboard.model import quaternion as quat


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    gravity_m_s2: float = 9.81
    accel_noise_m_s2: float = 0.5          # spectral density of the acceleration input (incl. model error)
    mocap_position_noise_m: float = 0.002  # Vicon position σ (mm-level plus latency effects)
    max_prediction_s: float = 0.1          # never predict further than this on stale inputs


def _floats(v) -> tuple[float, ...]:
    """A vector input as a tuple of Python floats (the values np.asarray(v, float) holds)."""
    return tuple(map(float, v)) if type(v) is tuple else tuple(np.asarray(v, dtype=float).tolist())


class StateEstimator:
    def __init__(self, settings: EstimatorSettings = EstimatorSettings()):
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        # The state is kept in tuples of Python floats, arrays made only by estimate(): every
        # input runs a few dozen scalar operations, for which numpy's per-call cost on 3- and
        # 4-vectors was several times the arithmetic. The operations are those of the array
        # form, element by element in the same order, so the floats are the same.
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        # The three axes see the same time steps and the same measurement noise, so their
        # covariances are equal: one symmetric 2×2 [[p00, p01], [p01, p11]] serves all.
        self._p00, self._p01, self._p11 = 1.0, 0.0, 1.0
        self._t_filter: float | None = None
        self._accel_world = (0.0, 0.0, 0.0)
        self._gravity_world = (0.0, 0.0, float(self.settings.gravity_m_s2))
        self._force_body: tuple[float, float, float] | None = None
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._t_q: float | None = None
        self._omega = (0.0, 0.0, 0.0)
        self._rotor: tuple[float, ...] | None = None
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
        self._propagate_attitude(t_s)
        self._predict(t_s)
        self._omega = _floats(angular_velocity_rad_s)
        self._force_body = _floats(specific_force_body_m_s2)
        self._update_accel_world()
        if rotor_speed_rad_s is not None:
            self._rotor = _floats(rotor_speed_rad_s)
        self.t_last_imu = t_s
        self.imu_samples += 1

    def on_mocap(self, t_s: float, position_m, quaternion) -> None:
        q0, q1, q2, q3 = q = _floats(quaternion)
        # Keep the hemisphere continuous: q and −q are one attitude (DESIGN.md §3).
        s0, s1, s2, s3 = self._q
        if q0 * s0 + q1 * s1 + q2 * s2 + q3 * s3 < 0.0:
            q = (-q0, -q1, -q2, -q3)
        first_attitude = self._t_q is None
        self._q = q
        self._t_q = t_s
        if first_attitude and self._force_body is not None:
            # An IMU sample that came before the first frame was rotated by the identity
            # (the attitude was unknown): take it again with the measured attitude.
            self._update_accel_world()
        z0, z1, z2 = _floats(position_m)
        if self._t_filter is None:
            self._pos = (z0, z1, z2)
            self._vel = (0.0, 0.0, 0.0)
            self._t_filter = t_s
        else:
            self._predict(t_s)
            # Kalman update with H = [1, 0]: gain k = P Hᵀ / (H P Hᵀ + r).
            p00, p01, p11 = self._p00, self._p01, self._p11
            s = p00 + self.settings.mocap_position_noise_m ** 2
            k0, k1 = p00 / s, p01 / s
            # innovation = z − p; p += k0 innovation; v += k1 innovation
            p0, p1, p2 = self._pos
            v0, v1, v2 = self._vel
            i0, i1, i2 = z0 - p0, z1 - p1, z2 - p2
            self._pos = (p0 + k0 * i0, p1 + k0 * i1, p2 + k0 * i2)
            self._vel = (v0 + k1 * i0, v1 + k1 * i1, v2 + k1 * i2)
            self._p00, self._p01, self._p11 = (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01
        self.t_last_mocap = t_s
        self.mocap_frames += 1

    # -- outputs --------------------------------------------------------------------
    def estimate(self, t_s: float) -> VehicleState | None:
        if not self.initialised:
            return None
        self._propagate_attitude(t_s)
        self._predict(t_s)
        return VehicleState(
            t_s=t_s,
            position_m=np.array(self._pos),
            velocity_m_s=np.array(self._vel),
            quaternion=np.array(self._q),
            angular_velocity_rad_s=np.array(self._omega),
            rotor_speed_rad_s=None if self._rotor is None else np.array(self._rotor),
        )

    def mocap_age_s(self, t_s: float) -> float:
        return float("inf") if self.t_last_mocap is None else t_s - self.t_last_mocap

    def imu_age_s(self, t_s: float) -> float:
        return float("inf") if self.t_last_imu is None else t_s - self.t_last_imu

    # -- internals ------------------------------------------------------------------
    def _update_accel_world(self) -> None:
        # a = R_q f_b − g e: the translational part of (3.7) with the measured force.
        # R_q (B.12) as quat.rotation_matrix writes it, times f_b (the numba call and the
        # 3×3 array cost more than the math; the same floats).
        q0, q1, q2, q3 = self._q
        f0, f1, f2 = self._force_body
        r00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
        r01 = 2.0 * (q1 * q2 - q0 * q3)
        r02 = 2.0 * (q1 * q3 + q0 * q2)
        r10 = 2.0 * (q1 * q2 + q0 * q3)
        r11 = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
        r12 = 2.0 * (q2 * q3 - q0 * q1)
        r20 = 2.0 * (q1 * q3 - q0 * q2)
        r21 = 2.0 * (q2 * q3 + q0 * q1)
        r22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
        g0, g1, g2 = self._gravity_world
        self._accel_world = ((r00 * f0 + r01 * f1 + r02 * f2) - g0,
                             (r10 * f0 + r11 * f1 + r12 * f2) - g1,
                             (r20 * f0 + r21 * f1 + r22 * f2) - g2)

    def _predict(self, t_s: float) -> None:
        if self._t_filter is None:
            return
        dt = t_s - self._t_filter
        if dt <= 0.0:
            return
        dt = min(dt, self.settings.max_prediction_s)
        # p += v dt + ½ dt² a; v += a dt
        a0, a1, a2 = self._accel_world
        p0, p1, p2 = self._pos
        v0, v1, v2 = self._vel
        h = 0.5 * dt * dt
        self._pos = (p0 + (v0 * dt + h * a0), p1 + (v1 * dt + h * a1), p2 + (v2 * dt + h * a2))
        self._vel = (v0 + a0 * dt, v1 + a1 * dt, v2 + a2 * dt)
        # P ← F P Fᵀ + Q with F = [[1, dt], [0, 1]] and white-acceleration Q.
        qa = self.settings.accel_noise_m_s2 ** 2
        p00, p01, p11 = self._p00, self._p01, self._p11
        self._p00 = p00 + 2.0 * dt * p01 + dt * dt * p11 + qa * dt ** 3 / 3.0
        self._p01 = p01 + dt * p11 + qa * dt * dt / 2.0
        self._p11 = p11 + qa * dt
        self._t_filter = t_s

    def _propagate_attitude(self, t_s: float) -> None:
        if self._t_q is None:
            return
        dt = t_s - self._t_q
        if dt <= 0.0:
            return
        dt = min(dt, self.settings.max_prediction_s)
        wx, wy, wz = self._omega
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)
        if rate * dt > 1e-12:
            half = 0.5 * rate * dt
            k = math.sin(half) / rate
            # q ⊗ dq, dq = [cos, ω̂ sin] (B.5), then q/|q|: quat.multiply and quat.normalize
            # written out (their numba dispatch cost more than the math), term for term in
            # their order, so the same floats.
            b0, b1, b2, b3 = math.cos(half), wx * k, wy * k, wz * k
            a0, a1, a2, a3 = self._q
            m0 = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
            m1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
            m2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
            m3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
            n = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
            self._q = (m0 / n, m1 / n, m2 / n, m3 / n)
        self._t_q = t_s

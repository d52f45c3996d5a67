"""The attitude and rate estimator: what the control law flies on when the
sensors are real (``AHRS_SRC`` 1), from ``HIL_SENSOR`` alone plus the
navigation velocity.

A nonlinear complementary filter on the rotation group (Mahony, Hamel and
Pflimlin, "Nonlinear complementary filters on the special orthogonal
group", IEEE TAC 53(5), 2008) with the drift correction of ArduPilot's DCM
(Premerlani and Bizard, "Direction Cosine Matrix IMU: Theory", 2009;
``AP_AHRS_DCM::drift_correction``):

* the attitude quaternion is propagated with the bias-corrected gyro
  (exact exponential map over each control period);
* roll and pitch are corrected by comparing the accelerometer's specific
  force, rotated to the earth frame and summed over a window
  (``window_s``), with what the velocity says it must be,
  ``dv - g dt``: so a multicopter's thrust-dominated accelerometer and a
  turning aircraft's centripetal acceleration do not tilt the estimate
  (a plain accelerometer-levelling filter does both);
* heading is corrected from the magnetometer (the field's horizontal
  direction, declination 0), about the estimated vertical only;
* the gyro bias is the integral of the same corrections (``ki``), clipped
  to ``bias_max``.

Gains are higher while disarmed and during the first ``settle_s`` (the
filter settles on the ground, as a real autopilot's does before it arms).
Rates out are the gyro minus the estimated bias. The filter starts
level-from-accelerometer and north-from-magnetometer at its first sample.

Pure: floats in, floats out, no clock (dt is given), no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from kernel.state import GRAVITY_MPS2

#: Specific gas constant of dry air, J/(kg K): air density from the baro.
R_AIR = 287.05


@dataclass(frozen=True)
class EstimatorGains:
    """Gains of the filter (rad/s per unit error; ``ki`` 1/s^2).

    ``kp_tilt``, ``kp_yaw``, ``ki`` in flight (ArduPilot's AHRS_RP_P and
    AHRS_YAW_P default 0.2); ``fast`` multiplies them while disarmed and
    during the first ``settle_s`` s; ``window_s``: the drift-correction
    window; ``bias_max``: bound of the gyro-bias estimate, rad/s;
    ``airspeed_tau_s``: low-pass time constant of the pitot airspeed.
    """

    kp_tilt: float = 0.2
    kp_yaw: float = 0.2
    ki: float = 0.01
    fast: float = 10.0
    settle_s: float = 2.0
    window_s: float = 0.1
    bias_max: float = 0.05
    airspeed_tau_s: float = 0.05


def _mul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _rotate(q: tuple[float, float, float, float], v: tuple[float, float, float]):
    """R(q) v: a body vector in the earth (NED) frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def _rotate_t(q: tuple[float, float, float, float], v: tuple[float, float, float]):
    """R(q)^T v: an earth vector in body axes."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n) if n > 1e-9 else None


def euler_of(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) rad of a body-to-NED quaternion."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class AttitudeEstimator:
    """The filter's state and one :meth:`update` per control step.

    After an update: ``q`` (w, x, y, z) body to NED, ``roll``, ``pitch``,
    ``yaw`` rad, ``p``, ``q_rate``, ``r`` rad/s (gyro less bias), ``bias``
    rad/s, ``airspeed`` m/s (pitot, low-passed), ``ready`` (a sample was
    taken).
    """

    def __init__(self, gains: EstimatorGains = EstimatorGains()) -> None:
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.roll = self.pitch = self.yaw = 0.0
        self.p = self.q_rate = self.r = 0.0
        self.airspeed = 0.0
        self._airspeed_seen = False
        self.ready = False
        self._t0 = 0.0
        self._corr = (0.0, 0.0, 0.0)
        self._acc_sum = [0.0, 0.0, 0.0]
        self._win_t = 0.0
        self._v0: tuple[float, float, float] | None = None

    def _initialise(self, accel, mag, t: float) -> None:
        """Level from the accelerometer, heading from the magnetometer."""
        ax, ay, az = accel
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.hypot(ay, az))
        q = _from_euler(roll, pitch, 0.0)
        mn, me, _ = _rotate(q, mag)
        self.q = _from_euler(roll, pitch, -math.atan2(me, mn) if math.hypot(mn, me) > 1e-6 else 0.0)
        self._t0 = t
        self.ready = True

    def update(self, t: float, dt: float, gyro, accel, mag, velocity_ned, *, armed: bool = True,
               diff_pressure_pa: float = math.nan, static_pressure_pa: float = math.nan,
               temperature_c: float = math.nan) -> bool:
        """One step at simulated time ``t`` s over ``dt`` s: ``gyro`` rad/s,
        ``accel`` m/s^2 (specific force), ``mag`` (any unit) in body axes;
        ``velocity_ned`` m/s (the navigation velocity: GPS); pitot and baro
        for the airspeed. False (nothing changed) if an input is not finite."""
        vals = (*gyro, *accel, *mag, *velocity_ned, t, dt)
        if not all(math.isfinite(v) for v in vals) or dt <= 0.0:
            return False
        g = self.gains
        if not self.ready:
            self._initialise(accel, mag, t)
        fast = g.fast if (not armed or t - self._t0 < g.settle_s) else 1.0
        q = self.q
        # -- drift correction over the window: sum R f dt against dv - g dt
        a_e = _rotate(q, accel)
        s = self._acc_sum
        s[0] += a_e[0] * dt
        s[1] += a_e[1] * dt
        s[2] += a_e[2] * dt
        self._win_t += dt
        if self._v0 is None:
            self._v0 = tuple(velocity_ned)
            self._win_t = 0.0
            s[0] = s[1] = s[2] = 0.0
        elif self._win_t >= g.window_s - 1e-9:
            T = self._win_t
            v0 = self._v0
            meas = (velocity_ned[0] - v0[0], velocity_ned[1] - v0[1],
                    velocity_ned[2] - v0[2] - GRAVITY_MPS2 * T)
            est_u, meas_u = _unit(s), _unit(meas)
            e_tilt = (0.0, 0.0, 0.0)
            if est_u is not None and meas_u is not None:
                e_tilt = _rotate_t(q, _cross(est_u, meas_u))
            # heading: the magnetometer's horizontal direction against north
            e_yaw = (0.0, 0.0, 0.0)
            m_e = _rotate(q, mag)
            h = math.hypot(m_e[0], m_e[1])
            if h > 1e-6:
                # rotation about down that turns the field's horizontal part to north
                err = -math.atan2(m_e[1], m_e[0])
                down_b = _rotate_t(q, (0.0, 0.0, 1.0))
                e_yaw = (down_b[0] * err, down_b[1] * err, down_b[2] * err)
            kp_t, kp_y = g.kp_tilt * fast, g.kp_yaw * fast
            self._corr = tuple(kp_t * e_tilt[i] + kp_y * e_yaw[i] for i in range(3))
            ki = g.ki * fast
            b = self.bias
            for i in range(3):
                b[i] -= ki * (e_tilt[i] + e_yaw[i]) * T
                b[i] = max(-g.bias_max, min(g.bias_max, b[i]))
            self._v0 = tuple(velocity_ned)
            self._win_t = 0.0
            s[0] = s[1] = s[2] = 0.0
        # -- propagate: exact exponential map of the corrected rate
        b = self.bias
        wx, wy, wz = gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2]
        c = self._corr
        ox, oy, oz = wx + c[0], wy + c[1], wz + c[2]
        ang = math.sqrt(ox * ox + oy * oy + oz * oz) * dt
        if ang > 1e-12:
            k = math.sin(0.5 * ang) / (ang / dt)
            dq = (math.cos(0.5 * ang), ox * k, oy * k, oz * k)
        else:
            dq = (1.0, 0.5 * ox * dt, 0.5 * oy * dt, 0.5 * oz * dt)
        q = _mul(q, dq)
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self.roll, self.pitch, self.yaw = euler_of(self.q)
        self.p, self.q_rate, self.r = wx, wy, wz
        # -- airspeed from the pitot (density from the baro)
        if math.isfinite(diff_pressure_pa) and math.isfinite(static_pressure_pa) and math.isfinite(temperature_c):
            rho = static_pressure_pa / (R_AIR * (temperature_c + 273.15))
            v = math.sqrt(2.0 * max(diff_pressure_pa, 0.0) / rho) if rho > 0.0 else 0.0
            if self._airspeed_seen:
                self.airspeed += dt / (g.airspeed_tau_s + dt) * (v - self.airspeed)
            else:  # the first reading as it is: no lag from zero
                self.airspeed, self._airspeed_seen = v, True
        return True


__all__ = ["AttitudeEstimator", "EstimatorGains", "euler_of", "R_AIR"]

"""The sensor model of the SIL: what ``HIL_SENSOR`` reads, from the truth state.

Pure and clock-free: a :class:`SensorModel` turns one
:class:`~kernel.state.VehicleState` per control step into the arguments of
one ``HIL_SENSOR``; the random generator is passed in (the flight seeds it
from ``--seed``, :func:`sil.seeds.rng_for`), so a run with noise is as
repeatable as one without.

What each sensor reads (SI units but for the wire's hPa and gauss):

* IMU, every control step (its samples averaged over the period, as PX4
  and ArduPilot integrate the FIFO): body rates ``p, q, r`` (rad/s) and the
  specific force at the CG (m/s^2, about (0, 0, -9.81) at rest), each plus a
  constant residual bias (what the boot calibration leaves), a slowly
  wandering first-order Gauss-Markov bias and white noise, read
  ``imu_delay_s`` late (the FIFO and the sensor's anti-alias filter);
* magnetometer: the earth field at home rotated into body axes, plus a
  residual hard-iron offset and white noise (gauss);
* barometer at ``baro_rate_hz``, held between samples: static pressure
  (hPa) plus a Gauss-Markov drift and white noise, its ISA pressure
  altitude (m) and the air temperature (degC), read ``baro_delay_s`` late
  (its conversion time);
* pitot at ``pitot_rate_hz``, held: differential pressure = dynamic
  pressure (an ideal probe aligned with the flow) plus a residual offset and
  white noise, quantised to the sensor's count (hPa), ``pitot_delay_s`` late.

``fields_updated`` sets the bits of what was sampled at this step (the
IMU and magnetometer every step, the barometer and pitot at their rates).
The figures of :meth:`SensorSpec.typical` and their sources are in
``docs/air-and-sensors.md``; :meth:`SensorSpec.ideal` reads the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from kernel.errors import ConfigError
from kernel.state import VehicleState
from sil.wire.messages import SENSOR_FIELDS_ALL, SensorSample

P0_HPA = 1013.25
"""ISA sea-level pressure, hPa."""

# HIL_SENSOR.fields_updated bits (HIL_SENSOR_UPDATED_FLAGS)
IMU_BITS = 0x3F  # accel and gyro x, y, z
MAG_BITS = 0x1C0
BARO_BITS = 0x200 | 0x800 | 0x1000  # absolute pressure, pressure altitude, temperature
PITOT_BITS = 0x400

_DEG = math.pi / 180.0
_G = 9.80665


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA (troposphere) altitude of a static pressure, m."""
    if pressure_hpa <= 0.0:
        return math.nan
    return 44330.77 * (1.0 - (pressure_hpa / P0_HPA) ** 0.190263)


@dataclass(frozen=True, slots=True)
class EarthField:
    """The earth's magnetic field at home in NED, gauss."""

    north_g: float
    east_g: float
    down_g: float


HOME_FIELD = EarthField(north_g=0.398, east_g=0.001, down_g=-0.099)
"""Approximately the field at the home point (1.86 N, 103.09 E): total
intensity about 0.41 G, inclination about -14 deg, declination near 0 (rounded
from the World Magnetic Model 2020; a SIL needs the right shape, not the
last nanotesla)."""


@dataclass(frozen=True)
class SensorSpec:
    """Error model of each sensor (0 everywhere = the ideal sensors).

    IMU per axis: ``gyro_nd`` rad/s/sqrt(Hz) and ``accel_nd`` m/s^2/sqrt(Hz)
    white-noise densities (per-sample sigma = nd * sqrt(rate), the
    two-sided convention of Kalibr, RotorS and PX4's simulators);
    ``gyro_bias_rps``, ``accel_bias_mps2``: sigma of the constant residual
    bias per run; ``gyro_drift_rps``, ``accel_drift_mps2`` with
    ``drift_tau_s``: sigma and correlation time of the Gauss-Markov drift;
    ``imu_delay_s``: read latency (up to one control period). Magnetometer:
    ``mag_sigma_g`` white, ``mag_offset_g`` residual hard iron (gauss).
    Barometer: ``baro_sigma_pa`` white, ``baro_drift_pa`` Gauss-Markov over
    ``baro_tau_s``, ``baro_rate_hz``, ``baro_delay_s``; ``temperature_sigma_c``.
    Pitot: ``pitot_sigma_pa`` white, ``pitot_offset_pa`` residual zero
    offset, ``pitot_lsb_pa`` quantum (0 = none), ``pitot_rate_hz``,
    ``pitot_delay_s``.
    """

    gyro_nd: float = 0.0
    accel_nd: float = 0.0
    gyro_bias_rps: float = 0.0
    accel_bias_mps2: float = 0.0
    gyro_drift_rps: float = 0.0
    accel_drift_mps2: float = 0.0
    drift_tau_s: float = 300.0
    imu_delay_s: float = 0.0
    mag_sigma_g: float = 0.0
    mag_offset_g: float = 0.0
    baro_sigma_pa: float = 0.0
    baro_drift_pa: float = 0.0
    baro_tau_s: float = 300.0
    baro_rate_hz: float = 0.0  # 0: every control step
    baro_delay_s: float = 0.0
    temperature_sigma_c: float = 0.0
    pitot_sigma_pa: float = 0.0
    pitot_offset_pa: float = 0.0
    pitot_lsb_pa: float = 0.0
    pitot_rate_hz: float = 0.0
    pitot_delay_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"SensorSpec.{f.name} must be a finite number >= 0, got {v!r}", key=f.name)
        for name in ("drift_tau_s", "baro_tau_s"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"SensorSpec.{name} must be > 0, got {getattr(self, name)!r}", key=name)

    @classmethod
    def ideal(cls) -> "SensorSpec":
        """The truth, sampled every step, no delay."""
        return cls()

    @classmethod
    def typical(cls) -> "SensorSpec":
        """A small autopilot's sensors (sources in docs/air-and-sensors.md):

        IMU: the noise densities of the ADIS16448-based IMU model of RotorS
        and PX4's simulators, twice the datasheet's for vibration (gyro
        3.39e-4 rad/s/sqrt(Hz), accel 4.0e-3 m/s^2/sqrt(Hz)); residual bias
        after the boot calibration 0.05 deg/s and 3 mg; Gauss-Markov drift
        0.05 deg/s and 5 mg over 300 s; 2.5 ms latency. Magnetometer: 4 mG
        white, 5 mG residual hard iron. Barometer MS5611 at its highest
        oversampling: 1.2 Pa rms (datasheet 0.012 mbar), 50 Hz, 10 ms
        conversion, 10 Pa drift over 300 s. Pitot MS4525DO (1 psi,
        14 bit): 1.5 Pa rms, 1.05 Pa quantum, 2 Pa residual zero offset,
        100 Hz, 10 ms.
        """
        return cls(gyro_nd=2.0 * 35.0 / 3600.0 * _DEG, accel_nd=2.0 * 2.0e-3,
                   gyro_bias_rps=0.05 * _DEG, accel_bias_mps2=0.003 * _G,
                   gyro_drift_rps=0.05 * _DEG, accel_drift_mps2=0.005 * _G, drift_tau_s=300.0,
                   imu_delay_s=0.0025, mag_sigma_g=0.004, mag_offset_g=0.005,
                   baro_sigma_pa=1.2, baro_drift_pa=10.0, baro_tau_s=300.0, baro_rate_hz=50.0,
                   baro_delay_s=0.010, temperature_sigma_c=0.01,
                   pitot_sigma_pa=1.5, pitot_offset_pa=2.0, pitot_lsb_pa=2.0 * 6894.757 / 13107.0,
                   pitot_rate_hz=100.0, pitot_delay_s=0.010)

    @property
    def is_ideal(self) -> bool:
        return all(getattr(self, f.name) == getattr(SensorSpec, f.name) for f in fields(self)
                   if f.name not in ("drift_tau_s", "baro_tau_s"))

    def to_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


SENSOR_SPECS = {"typical": SensorSpec.typical, "ideal": SensorSpec.ideal}
"""The sensor sets a flight can fly with (``--sensors``)."""


def body_field(qw: float, qx: float, qy: float, qz: float,
               field: EarthField) -> tuple[float, float, float]:
    """An NED vector rotated into body axes by the body-to-NED quaternion
    (``R(q)^T v``)."""
    n, e, d = field.north_g, field.east_g, field.down_g
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (
        (1.0 - 2.0 * (yy + zz)) * n + 2.0 * (xy + wz) * e + 2.0 * (xz - wy) * d,
        2.0 * (xy - wz) * n + (1.0 - 2.0 * (xx + zz)) * e + 2.0 * (yz + wx) * d,
        2.0 * (xz + wy) * n + 2.0 * (yz - wx) * e + (1.0 - 2.0 * (xx + yy)) * d,
    )


class _Sampler:
    """Sample-and-hold at ``rate_hz`` of a value read ``delay`` control steps
    late (0 Hz: every step). Sample instants are step k with
    floor(k * rate * dt) > floor((k - 1) * rate * dt): at most one per step."""

    def __init__(self, rate_hz: float, delay_s: float, dt: float) -> None:
        self.ratio = rate_hz * dt if rate_hz > 0.0 else 1.0
        self.delay = int(round(delay_s / dt))
        self.history: list[float] = []
        self.held = math.nan

    def due(self, k: int) -> bool:
        return self.ratio >= 1.0 or math.floor(k * self.ratio + 1e-9) > math.floor((k - 1) * self.ratio + 1e-9)

    def push(self, truth: float) -> float:
        """Record this step's truth; the value ``delay`` steps ago (the
        oldest kept at the start)."""
        h = self.history
        h.append(truth)
        if len(h) > self.delay + 1:
            del h[0]
        return h[0]


# Normals drawn per step, always the same number so a sensor's settings never
# shift another's draws: gyro 3, accel 3, gyro drift 3, accel drift 3, mag 3,
# baro 1, baro drift 1, temperature 1, pitot 1.
_PER_STEP = 19


class SensorModel:
    """Builds ``HIL_SENSOR`` readings from truth states, one per control step.

    ``spec``: the error model (default: ideal); ``rng``: generator for the
    errors (required unless ideal); ``dt``: the control period, s;
    ``field``: earth field at home, NED gauss; ``sensor_id``: the IMU
    instance. :meth:`fields` must be called once per control step, in order
    (the model keeps the biases, the delay lines and the held samples).
    """

    def __init__(self, spec: SensorSpec | None = None, rng: np.random.Generator | None = None,
                 dt: float = 0.01, field: EarthField = HOME_FIELD, sensor_id: int = 0) -> None:
        spec = spec if spec is not None else SensorSpec.ideal()
        if not isinstance(spec, SensorSpec):
            raise ConfigError(f"SensorModel: spec must be a SensorSpec, got {type(spec).__name__}")
        if not spec.is_ideal and not isinstance(rng, np.random.Generator):
            raise ConfigError("SensorModel: sensor errors need a seeded numpy Generator (rng=)")
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError(f"SensorModel: dt must be a positive control period in s, got {dt!r}")
        if spec.imu_delay_s > dt:
            raise ConfigError(f"SensorModel: imu_delay_s {spec.imu_delay_s:g} s is longer than the "
                              f"control period {dt:g} s")
        self.spec = spec
        self.field = field
        self.sensor_id = sensor_id
        self.dt = float(dt)
        self.ideal = spec.is_ideal
        self._rng = rng
        self._k = 0
        s = spec
        if self.ideal:
            return
        rate = 1.0 / dt
        self._sig_g = s.gyro_nd * math.sqrt(rate)
        self._sig_a = s.accel_nd * math.sqrt(rate)
        a = math.exp(-dt / s.drift_tau_s)
        self._drift_a, self._drift_b = a, math.sqrt(1.0 - a * a)
        ab = math.exp(-dt / s.baro_tau_s)
        self._baro_a, self._baro_b = ab, math.sqrt(1.0 - ab * ab)
        assert rng is not None
        # Per run: the residual biases and the stationary start of the drifts.
        c = rng.standard_normal(14)
        self._gyro_bias = (c[0:3] * s.gyro_bias_rps).tolist()
        self._accel_bias = (c[3:6] * s.accel_bias_mps2).tolist()
        self._gyro_drift = (c[6:9] * s.gyro_drift_rps).tolist()
        self._accel_drift = (c[9:12] * s.accel_drift_mps2).tolist()
        self._baro_drift = float(c[12]) * s.baro_drift_pa
        self._pitot_offset = float(c[13]) * s.pitot_offset_pa
        self._mag_offset = (rng.standard_normal(3) * s.mag_offset_g).tolist()
        self._imu_frac = s.imu_delay_s / dt
        self._imu_prev: tuple[float, ...] | None = None
        self._baro = _Sampler(s.baro_rate_hz, s.baro_delay_s, dt)
        self._pitot = _Sampler(s.pitot_rate_hz, s.pitot_delay_s, dt)
        self._baro_held = (math.nan, math.nan, math.nan)
        self._pitot_held = math.nan

    def sample(self, s: VehicleState, time_usec: int) -> SensorSample:
        """The reading at truth state ``s``, stamped ``time_usec``."""
        return SensorSample(*self.fields(s, time_usec))

    def fields(self, s: VehicleState, time_usec: int) -> tuple:
        """This step's reading as ``HIL_SENSOR`` constructor arguments (the
        flight's per-step path: no dataclass in between)."""
        mx, my, mz = body_field(s.qw, s.qx, s.qy, s.qz, self.field)
        p_hpa = s.static_pressure_pa * 0.01
        if self.ideal:
            return (time_usec, s.ax, s.ay, s.az, s.p, s.q, s.r, mx, my, mz, p_hpa,
                    s.dynamic_pressure_pa * 0.01, pressure_altitude_m(p_hpa), s.temperature_c,
                    SENSOR_FIELDS_ALL, self.sensor_id)
        spec = self.spec
        k = self._k
        self._k = k + 1
        w = self._rng.standard_normal(_PER_STEP).tolist()  # type: ignore[union-attr]
        # IMU: the truth imu_delay_s ago (linear between this step and the last)
        imu = (s.p, s.q, s.r, s.ax, s.ay, s.az)
        prev = self._imu_prev or imu
        self._imu_prev = imu
        f = self._imu_frac
        late = [x + f * (y - x) for x, y in zip(imu, prev)] if f else list(imu)
        da, db = self._drift_a, self._drift_b
        gd, ad = self._gyro_drift, self._accel_drift
        gb, ab = self._gyro_bias, self._accel_bias
        sg, sa = self._sig_g, self._sig_a
        out_imu = []
        for i in range(3):
            gd[i] = da * gd[i] + db * spec.gyro_drift_rps * w[6 + i]
            out_imu.append(late[i] + gb[i] + gd[i] + sg * w[i])
        for i in range(3):
            ad[i] = da * ad[i] + db * spec.accel_drift_mps2 * w[9 + i]
            out_imu.append(late[3 + i] + ab[i] + ad[i] + sa * w[3 + i])
        mo = self._mag_offset
        sm = spec.mag_sigma_g
        mag = (mx + mo[0] + sm * w[12], my + mo[1] + sm * w[13], mz + mo[2] + sm * w[14])
        updated = IMU_BITS | MAG_BITS
        # barometer: its drift runs every step, the reading at its samples
        self._baro_drift = self._baro_a * self._baro_drift + self._baro_b * spec.baro_drift_pa * w[16]
        baro = self._baro
        p_late = baro.push(s.static_pressure_pa)
        t_late = s.temperature_c
        if baro.due(k):
            p = (p_late + self._baro_drift + spec.baro_sigma_pa * w[15]) * 0.01
            self._baro_held = (p, pressure_altitude_m(p), t_late + spec.temperature_sigma_c * w[17])
            updated |= BARO_BITS
        pitot = self._pitot
        q_late = pitot.push(s.dynamic_pressure_pa)
        if pitot.due(k):
            q = q_late + self._pitot_offset + spec.pitot_sigma_pa * w[18]
            lsb = spec.pitot_lsb_pa
            if lsb > 0.0:
                q = round(q / lsb) * lsb
            self._pitot_held = q * 0.01
            updated |= PITOT_BITS
        bp, balt, bt = self._baro_held
        if bp != bp:  # before the first sample (a delayed first step): the truth
            bp, balt, bt = p_hpa, pressure_altitude_m(p_hpa), s.temperature_c
        dp = self._pitot_held
        if dp != dp:
            dp = s.dynamic_pressure_pa * 0.01
        return (time_usec, out_imu[3], out_imu[4], out_imu[5], out_imu[0], out_imu[1], out_imu[2],
                mag[0], mag[1], mag[2], bp, dp, balt, bt, updated, self.sensor_id)


__all__ = ["SensorModel", "SensorSpec", "SENSOR_SPECS", "EarthField", "HOME_FIELD", "body_field",
           "pressure_altitude_m", "P0_HPA"]

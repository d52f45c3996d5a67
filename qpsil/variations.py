"""What a Monte Carlo campaign varies from one flight to the next, within
stated limits, drawn from the campaign's seed.

One :class:`Variation` is one flight's world: the steady wind and the
turbulence level, the airframe (:class:`sil.airframe.Airframe`: total mass,
CG, per-rotor and pusher thrust factors), the actuators' constants (motor
and servo time constants, servo rate limit), the sensors (noise level and
IMU delay) and the flight's own seed (turbulence and sensor noise streams).
:class:`VariationLimits` holds the limits (uniform draws within them; the
defaults and why in ``docs/scale.md``); :func:`draw` makes flight ``index``
of a campaign from ``(campaign seed, index)`` alone, so a campaign's flights
are the same whichever worker flies them, in whatever order.

The physics takes a variation as JSBSim property values
(:meth:`Variation.properties`, :meth:`sil.fdm.FlightModel.set_properties`)
and a :class:`kernel.state.Wind`; the sensors as a
:class:`sil.sensors.SensorSpec` (:meth:`Variation.sensors`: the typical
sensors with every error scaled, the IMU read late by the drawn delay),
whose ``HIL_SENSOR`` readings feed the autopilot's estimator, so the noise
and the delay reach the control law as they do in a session.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Callable

import numpy as np

from kernel.errors import ConfigError
from kernel.state import MAX_SEED, TURBULENCE, Wind
from sil.airframe import MASS_KG, Airframe
from sil.seeds import rng_for
from sil.sensors import SensorSpec

#: The JSBSim properties of the actuators' constants (sil/aircraft/quadplane/quadplane.xml):
#: the lift rotors' and the pusher's speed lag 1/tau (1/s), the servos' lag
#: (1/s) and rate limit (full-scale units/s).
ACTUATOR_PROPERTIES = {
    "motor": ("propulsion/rotors/lag-per-s", "propulsion/pusher/lag-per-s"),
    "servo": ("fcs/surface/lag-per-s",),
    "servo_rate": ("fcs/surface/rate-limit-per-s",),
}

#: The error sigmas of a SensorSpec that ``sensor_noise`` scales (the rates,
#: correlation times, delays and the pitot's quantum are the sensors' own).
SENSOR_ERRORS = ("gyro_nd", "accel_nd", "gyro_bias_rps", "accel_bias_mps2", "gyro_drift_rps",
                 "accel_drift_mps2", "mag_sigma_g", "mag_offset_g", "baro_sigma_pa", "baro_drift_pa",
                 "temperature_sigma_c", "pitot_sigma_pa", "pitot_offset_pa")

_STREAM = 0x4D43  # the campaign's variation stream ("MC"), apart from every flight's own


@dataclass(frozen=True)
class VariationLimits:
    """The limits of a campaign's draws (each uniform within them).

    ``wind_mps``: steady horizontal wind speed 0..this, from any direction
    (m/s); ``turbulence``: the MIL-F-8785C levels drawn from, equally likely;
    ``mass``: total mass x(1 +- this); ``cg_x_m``, ``cg_y_m``: CG offset
    +-this (m, forward, right); ``thrust``: each lift rotor's and the
    pusher's thrust x(1 +- this); ``motor_tau``, ``servo_tau``: the motors'
    and servos' time constants x(1 +- this); ``servo_rate``: the servos'
    rate limit x(1 +- this); ``sensor_noise``: every error of the typical
    sensors (:meth:`sil.sensors.SensorSpec.typical`: noise, residual bias,
    drift, offsets) times 0..this; ``sensor_delay_s``: the IMU's read
    latency 0..this (s; at most the 10 ms control period).
    """

    wind_mps: float = 5.0
    turbulence: tuple[str, ...] = ("none", "light", "moderate")
    mass: float = 0.10
    cg_x_m: float = 0.015
    cg_y_m: float = 0.005
    thrust: float = 0.05
    motor_tau: float = 0.25
    servo_tau: float = 0.25
    servo_rate: float = 0.20
    sensor_noise: float = 2.0
    sensor_delay_s: float = 0.005

    def __post_init__(self) -> None:
        his = {"wind_mps": 20.0, "mass": 0.2, "cg_x_m": 0.05, "cg_y_m": 0.05, "thrust": 0.2, "motor_tau": 0.5,
               "servo_tau": 0.5, "servo_rate": 0.5, "sensor_noise": 10.0, "sensor_delay_s": 0.01}
        for name, hi in his.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 <= v <= hi):
                raise ConfigError(f"variation limit {name} must be a number in 0..{hi:g}, got {v!r}", key=name)
            object.__setattr__(self, name, float(v))
        levels = tuple(self.turbulence)
        bad = [x for x in levels if x not in TURBULENCE]
        if bad or not levels:
            raise ConfigError(f"variation turbulence levels must be some of {', '.join(TURBULENCE)}, "
                              f"got {levels!r}", key="turbulence")
        object.__setattr__(self, "turbulence", levels)

    def to_json(self) -> dict[str, object]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict[str, object]) -> "VariationLimits":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown variation limit {unknown[0]!r} (limits: {', '.join(sorted(names))})")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})  # type: ignore[arg-type]


#: No variation at all: the nominal flight.
NONE = VariationLimits(wind_mps=0.0, turbulence=("none",), mass=0.0, cg_x_m=0.0, cg_y_m=0.0, thrust=0.0,
                       motor_tau=0.0, servo_tau=0.0, servo_rate=0.0, sensor_noise=0.0, sensor_delay_s=0.0)


@dataclass(frozen=True)
class Variation:
    """One flight's world (see the module doc). ``index`` is the flight's
    number in its campaign (-1: the nominal flight); ``seed`` its own seed
    (the turbulence and sensor-noise streams, as a session's ``--seed``);
    ``wind`` steady NED wind and turbulence level; ``motor_tau``,
    ``servo_tau``, ``servo_rate`` factors on the nominal constants;
    ``sensor_noise`` times the typical sensors' errors; ``sensor_delay_s``
    the IMU's latency, s (both 0: the ideal sensors, :meth:`sensors`)."""

    index: int = -1
    seed: int = 0
    wind: Wind = Wind()
    airframe: Airframe = Airframe()
    motor_tau: float = 1.0
    servo_tau: float = 1.0
    servo_rate: float = 1.0
    sensor_noise: float = 0.0
    sensor_delay_s: float = 0.0

    @property
    def nominal(self) -> bool:
        return (self.wind == Wind() and self.airframe.nominal and self.motor_tau == self.servo_tau
                == self.servo_rate == 1.0 and self.sensor_noise == 0.0 and self.sensor_delay_s == 0.0)

    def sensors(self) -> SensorSpec:
        """The flight's sensors: the typical ones with every error in
        :data:`SENSOR_ERRORS` times ``sensor_noise`` and the IMU read
        ``sensor_delay_s`` late; the ideal sensors (the truth) when both are 0."""
        if self.sensor_noise == 0.0 and self.sensor_delay_s == 0.0:
            return SensorSpec.ideal()
        typical = SensorSpec.typical()
        scaled = {name: getattr(typical, name) * self.sensor_noise for name in SENSOR_ERRORS}
        return replace(typical, **scaled, imu_delay_s=self.sensor_delay_s)

    def properties(self, defined: Callable[[str], float]) -> dict[str, float]:
        """The JSBSim property values of this variation (airframe and
        actuators); ``defined(name)`` is a property's value in the model's
        files (:meth:`sil.fdm.FlightModel.defined_value`), which the
        actuator factors scale."""
        out = self.airframe.properties() if not self.airframe.nominal else {}
        factor = {"motor": 1.0 / self.motor_tau, "servo": 1.0 / self.servo_tau, "servo_rate": self.servo_rate}
        for what, names in ACTUATOR_PROPERTIES.items():
            if factor[what] != 1.0:
                for name in names:
                    out[name] = defined(name) * factor[what]
        return out

    @property
    def wind_speed_mps(self) -> float:
        return math.hypot(self.wind.north_mps, self.wind.east_mps)

    def describe(self) -> str:
        """One line for tables: what differs from nominal."""
        if self.nominal:
            return "nominal"
        w = self.wind
        a = self.airframe
        parts = [f"wind {self.wind_speed_mps:.1f} m/s from {math.degrees(math.atan2(-w.east_mps, -w.north_mps)) % 360:.0f} deg"
                 f", {w.turbulence} turbulence",
                 f"mass {a.mass_kg:.2f} kg, CG {a.cg_x_m * 1000:+.0f}/{a.cg_y_m * 1000:+.0f} mm",
                 f"thrust x{min(a.rotor_thrust):.3f}..{max(a.rotor_thrust):.3f}, pusher x{a.pusher_thrust:.3f}",
                 f"motor tau x{self.motor_tau:.2f}, servo tau x{self.servo_tau:.2f}, rate x{self.servo_rate:.2f}",
                 f"sensor noise x{self.sensor_noise:.2f}, delay {self.sensor_delay_s * 1000:.1f} ms"]
        return "; ".join(parts)

    def to_json(self) -> dict[str, object]:
        w = self.wind
        return {"index": self.index, "seed": self.seed,
                "wind": {"north_mps": w.north_mps, "east_mps": w.east_mps, "down_mps": w.down_mps,
                         "turbulence": w.turbulence},
                "airframe": self.airframe.to_dict(), "motor_tau": self.motor_tau, "servo_tau": self.servo_tau,
                "servo_rate": self.servo_rate, "sensor_noise": self.sensor_noise,
                "sensor_delay_s": self.sensor_delay_s}


#: ``sensor_noise`` and ``sensor_delay_s`` of a session's sensor sets
#: (``--sensors``): the typical sensors as they are, or the ideal ones.
SENSOR_SETS = {"typical": (1.0, SensorSpec.typical().imu_delay_s), "ideal": (0.0, 0.0)}


def with_sensors(var: Variation, sensors: str) -> Variation:
    """``var`` flown with a session's sensor set (``typical`` or ``ideal``)."""
    if sensors not in SENSOR_SETS:
        raise ConfigError(f"sensors must be one of {', '.join(SENSOR_SETS)}, got {sensors!r}")
    noise, delay = SENSOR_SETS[sensors]
    return replace(var, sensor_noise=noise, sensor_delay_s=delay)


def nominal(seed: int = 0, sensors: str = "ideal") -> Variation:
    """The nominal flight (calm air, the nominal airframe and actuators)
    with the ``ideal`` (default) or the ``typical`` sensors; ``seed`` the
    flight's own."""
    return with_sensors(Variation(index=-1, seed=seed), sensors)


def of_session(seed: int, wind: Wind = Wind(), sensors: str = "typical", airframe: str = "varied") -> Variation:
    """The world a lockstep session of ``seed`` flies (``qpsil run --seed
    --sensors --airframe``): the airframe drawn from the seed as the flight
    process draws it (``varied``) or the nominal one, the typical sensors
    (``sensor_noise`` 1, the typical IMU delay) or the ideal ones."""
    if airframe not in ("varied", "nominal"):
        raise ConfigError(f"a session flies a varied or nominal airframe, got {airframe!r}")
    af = Airframe.draw(rng_for(seed, "airframe")) if airframe == "varied" else Airframe()
    return with_sensors(Variation(index=-1, seed=int(seed), wind=wind, airframe=af), sensors)


def draw(campaign_seed: int, index: int, limits: VariationLimits = VariationLimits()) -> Variation:
    """Flight ``index`` of the campaign ``campaign_seed``: a function of the
    two numbers and the limits alone (never of which worker flies it)."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise ConfigError(f"flight index must be an integer >= 0, got {index!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(campaign_seed), int(index), _STREAM]))
    lim = limits
    seed = int(rng.integers(0, MAX_SEED + 1))
    u = rng.uniform(-1.0, 1.0, 12)
    speed = lim.wind_mps * (0.5 * (u[0] + 1.0))
    towards = math.pi * u[1]  # the direction the air moves to, rad from north
    level = lim.turbulence[int(rng.integers(0, len(lim.turbulence)))]
    wind = Wind(speed * math.cos(towards), speed * math.sin(towards), 0.0, level)
    airframe = Airframe(mass_kg=MASS_KG * (1.0 + lim.mass * u[2]), cg_x_m=lim.cg_x_m * u[3],
                        cg_y_m=lim.cg_y_m * u[4],
                        rotor_thrust=tuple(1.0 + lim.thrust * x for x in u[5:9]),  # type: ignore[arg-type]
                        pusher_thrust=1.0 + lim.thrust * u[9])
    v = rng.uniform(-1.0, 1.0, 3)
    return Variation(index=int(index), seed=seed, wind=wind, airframe=airframe,
                     motor_tau=1.0 + lim.motor_tau * v[0], servo_tau=1.0 + lim.servo_tau * v[1],
                     servo_rate=1.0 + lim.servo_rate * v[2],
                     sensor_noise=lim.sensor_noise * 0.5 * (u[10] + 1.0),
                     sensor_delay_s=lim.sensor_delay_s * 0.5 * (u[11] + 1.0))


__all__ = ["Variation", "VariationLimits", "NONE", "draw", "nominal", "ACTUATOR_PROPERTIES", "SENSOR_ERRORS",
           "of_session", "with_sensors", "SENSOR_SETS"]

"""The truth state of the simulated vehicle, as the flight process reads it
from JSBSim each control step. SI units, NED navigation frame, body axes
x forward, y right, z down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Home of the bundled scenarios: UTHM, Batu Pahat, Malaysia (the paper's
# university), on the ground at sea level.
HOME_LAT_DEG = 1.8587
HOME_LON_DEG = 103.0856
HOME_ELEVATION_M = 0.0

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, for flat-earth NED
GRAVITY_MPS2 = 9.80665


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) rotating body to NED from ZYX Euler
    angles in rad (the inverse of ``sil.messages.quaternion_to_euler``)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One sample of the vehicle's truth state.

    Position ``north_m, east_m, down_m`` is relative to the home point of the
    initial condition; ``alt_agl_m`` is height of the CG above ground.
    ``ax, ay, az`` are specific force in body axes (what an accelerometer
    reads: about (0, 0, -9.81) at rest). Quaternion ``qw..qz`` rotates body
    to NED.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    alt_agl_m: float
    north_m: float
    east_m: float
    down_m: float
    vn: float
    ve: float
    vd: float
    qw: float
    qx: float
    qy: float
    qz: float
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    ax: float
    ay: float
    az: float
    airspeed_mps: float  # true airspeed
    ias_mps: float  # indicated (calibrated) airspeed
    alpha_rad: float
    beta_rad: float
    static_pressure_pa: float
    dynamic_pressure_pa: float
    temperature_c: float
    on_ground: bool
    motor_rpm: tuple[float, float, float, float]
    pusher_rpm: float

    def is_finite(self) -> bool:
        """False if any numeric field is NaN or infinite."""
        for name in self.__slots__:  # type: ignore[attr-defined]
            v = getattr(self, name)
            if isinstance(v, tuple):
                if not all(math.isfinite(x) for x in v):
                    return False
            elif isinstance(v, float) and not math.isfinite(v):
                return False
        return True

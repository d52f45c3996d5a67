"""The aircraft's small differences from one airframe to the next: what
``--seed`` varies besides the air and the sensors.

No two builds of a quadplane are the same: the battery sits a little
forward or aft, the payload differs, the motors and props of one batch
differ in thrust by a few per cent. An identification and a tuning that
only ever see the nominal airframe are checked against nothing; a second
flight with another seed is another airframe of the same design.

:class:`Airframe` holds one draw, applied to the JSBSim model
(``sil/aircraft/quadplane``) through properties:

* the battery point mass (nominal 1.2 kg at the CG; total 5.0 kg): its
  weight moves the total mass within +-3 % (+-0.15 kg), its position the
  CG within +-10 mm along x and +-5 mm along y (both from where the battery
  and payload sit; a few per cent of the 0.3 m mean chord);
* each lift rotor's thrust factor (``propulsion/rotor[i]/thrust-scale``)
  and the pusher's static thrust, each within +-3 % (motor Kv, prop and ESC
  spread of one production batch).

The bounds are engineering choices, documented in docs/air-and-sensors.md;
the draws are uniform within them. Pure (no JSBSim import): the flight
applies it with :meth:`Airframe.properties`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from kernel.errors import ConfigError

#: The nominal battery point mass, kg (quadplane.xml's ``battery``).
BATTERY_KG = 1.2
#: Total nominal mass, kg.
MASS_KG = 5.0
#: Pusher static thrust at full command, N (quadplane.xml).
PUSHER_THRUST_N = 34.4

#: Half-widths of the uniform draws.
MASS_SPREAD = 0.03  # of the total mass
CG_X_SPREAD_M = 0.010
CG_Y_SPREAD_M = 0.005
THRUST_SPREAD = 0.03  # of each rotor's and the pusher's thrust

_KG_TO_LB = 2.2046226218
_M_TO_IN = 39.37007874


@dataclass(frozen=True)
class Airframe:
    """One airframe: mass and CG offsets from nominal, thrust factors.

    ``mass_kg``: total mass, kg; ``cg_x_m``, ``cg_y_m``: CG offset (x
    forward, y right), m; ``rotor_thrust``: four factors on the lift
    rotors' thrust (kernel.channels motor order); ``pusher_thrust``: factor
    on the pusher's.
    """

    mass_kg: float = MASS_KG
    cg_x_m: float = 0.0
    cg_y_m: float = 0.0
    rotor_thrust: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    pusher_thrust: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor_thrust", tuple(float(x) for x in self.rotor_thrust))
        if len(self.rotor_thrust) != 4:
            raise ConfigError(f"airframe: four rotor thrust factors, got {self.rotor_thrust!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            for x in (v if isinstance(v, tuple) else (v,)):
                if not math.isfinite(x):
                    raise ConfigError(f"airframe {f.name} must be finite, got {v!r}")
        battery = self.battery_kg
        if not 0.2 <= battery <= 3.0:
            raise ConfigError(f"airframe mass {self.mass_kg:g} kg leaves a battery of {battery:g} kg "
                              f"(0.2..3 kg)")
        if abs(self.cg_x_m) > 0.05 or abs(self.cg_y_m) > 0.05:
            raise ConfigError(f"airframe CG offset ({self.cg_x_m:g}, {self.cg_y_m:g}) m beyond 0.05 m")
        for x in (*self.rotor_thrust, self.pusher_thrust):
            if not 0.8 <= x <= 1.2:
                raise ConfigError(f"airframe thrust factor {x:g} outside 0.8..1.2")

    @classmethod
    def draw(cls, rng: np.random.Generator) -> "Airframe":
        """A random airframe within the documented bounds (uniform)."""
        u = rng.uniform(-1.0, 1.0, 8)
        return cls(mass_kg=MASS_KG * (1.0 + MASS_SPREAD * u[0]), cg_x_m=CG_X_SPREAD_M * u[1],
                   cg_y_m=CG_Y_SPREAD_M * u[2],
                   rotor_thrust=tuple(1.0 + THRUST_SPREAD * x for x in u[3:7]),  # type: ignore[arg-type]
                   pusher_thrust=1.0 + THRUST_SPREAD * u[7])

    @property
    def nominal(self) -> bool:
        return self == Airframe()

    @property
    def battery_kg(self) -> float:
        return BATTERY_KG + (self.mass_kg - MASS_KG)

    def battery_position_m(self) -> tuple[float, float]:
        """Where the battery sits (x forward, y right, m) so that the CG moves
        by the offsets: the rest of the airframe's CG is at the origin."""
        b = self.battery_kg
        return self.cg_x_m * self.mass_kg / b, self.cg_y_m * self.mass_kg / b

    def properties(self) -> dict[str, float]:
        """JSBSim property values of this airframe (the structural frame's x
        points aft, so a forward CG offset is a negative x)."""
        bx, by = self.battery_position_m()
        out = {"inertia/pointmass-weight-lbs[0]": self.battery_kg * _KG_TO_LB,
               "inertia/pointmass-location-X-inches[0]": -bx * _M_TO_IN,
               "inertia/pointmass-location-Y-inches[0]": by * _M_TO_IN,
               "inertia/pointmass-location-Z-inches[0]": 0.0,
               "propulsion/pusher/thrust-static-max-N": PUSHER_THRUST_N * self.pusher_thrust}
        for i, k in enumerate(self.rotor_thrust):
            out[f"propulsion/rotor[{i}]/thrust-scale"] = k
        return out

    def to_dict(self) -> dict[str, object]:
        return {"mass_kg": self.mass_kg, "cg_x_m": self.cg_x_m, "cg_y_m": self.cg_y_m,
                "rotor_thrust": list(self.rotor_thrust), "pusher_thrust": self.pusher_thrust}

    def describe(self) -> str:
        return (f"mass {self.mass_kg:.3f} kg, CG {self.cg_x_m * 1000:+.1f} mm x {self.cg_y_m * 1000:+.1f} mm y, "
                f"rotor thrust x{', x'.join(f'{k:.3f}' for k in self.rotor_thrust)}, "
                f"pusher x{self.pusher_thrust:.3f}")


__all__ = ["Airframe", "MASS_SPREAD", "CG_X_SPREAD_M", "CG_Y_SPREAD_M", "THRUST_SPREAD"]

"""The navigation state the control law flies on, one sample per step.

:meth:`Nav.update` copies the state of a
:class:`sil.wire.messages.StateSample` and derives what the loops want, in SI
units with altitude positive up; with sensors, the control law then
overwrites attitude, rates, airspeed and specific force with the
estimator's (:mod:`autopilot.estimator`), position and velocity stay the
state's. One :class:`Nav` is reused for every step (no allocation on the
control path).

Ground level is the home elevation (the SIL's terrain is flat), so
``alt`` is the height of the centre of gravity above the ground.
"""

from __future__ import annotations

import math

from kernel.state import GRAVITY_MPS2


class Nav:
    """Time ``t`` s; attitude ``roll, pitch, yaw`` rad; body rates ``p, q,
    r`` rad/s; position ``north, east`` m from home, ``alt`` m up;
    velocity ``vn, ve`` m/s, ``climb`` m/s up; ``ground_speed`` m/s;
    ``airspeed`` m/s (true); body specific force ``ax, ay, az`` m/s^2."""

    __slots__ = ("t", "time_usec", "roll", "pitch", "yaw", "p", "q", "r", "north", "east", "alt",
                 "vn", "ve", "climb", "ground_speed", "airspeed", "ax", "ay", "az", "valid")

    def __init__(self) -> None:
        self.t = 0.0
        self.time_usec = 0
        self.roll = self.pitch = self.yaw = 0.0
        self.p = self.q = self.r = 0.0
        self.north = self.east = self.alt = 0.0
        self.vn = self.ve = self.climb = self.ground_speed = 0.0
        self.airspeed = 0.0
        self.ax = self.ay = 0.0
        self.az = -GRAVITY_MPS2
        self.valid = False

    def update(self, s) -> bool:
        """Take a :class:`sil.wire.messages.StateSample`; False (and ``valid``
        False) if any value the loops use is not finite."""
        self.t = s.time_s
        self.time_usec = s.time_usec
        self.roll = s.roll
        self.pitch = s.pitch
        self.yaw = s.yaw
        self.p = s.p
        self.q = s.q
        self.r = s.r
        self.north = s.north_m
        self.east = s.east_m
        self.alt = -s.down_m
        self.vn = s.vn
        self.ve = s.ve
        self.climb = -s.vd
        self.ground_speed = math.hypot(s.vn, s.ve)
        self.airspeed = s.airspeed_mps
        self.ax = s.ax
        self.ay = s.ay
        self.az = s.az
        isfinite = math.isfinite
        self.valid = (isfinite(self.roll + self.pitch + self.yaw + self.p + self.q + self.r)
                      and isfinite(self.north + self.east + self.alt + self.climb + self.ground_speed)
                      and isfinite(self.airspeed + self.ax + self.ay + self.az))
        return self.valid
